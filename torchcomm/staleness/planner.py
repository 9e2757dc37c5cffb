"""The calibrated belief: :class:`CalibratedPlanner` and its state (issue #9).

``planned(T, θ)`` with a belief that models what makes a copy stale
(``docs/belief_calibration.md``): today's particle table plus (1) a learned model of how a
copy's move grows with its staleness — a hazard of the teammate's candidate set changing times
the size of a change, or a staleness curve — folded into every DAG node; (2) the noise scale
fitted online per pair from the observed ``z``; (3) a prior for never-heard teammates from how
much their reachable candidates could change the observer's utility (no first-contact rule).
The estimators are :mod:`torchcomm.staleness.learn`; the replies are measured by
:func:`torchcomm.staleness.measure.measure_replies`. :data:`CALIBRATED_VARIANTS` names the
versions and their ablations.

Shape letters (DESIGN §4): ``E`` trials, ``R`` robots, ``K`` candidates, ``P`` particles,
``T`` horizon, ``B`` staleness bins.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_positive, check_tensor
from torchcomm.belief import point_belief, uncertainty_table
from torchcomm.comm import CommPolicy
from torchcomm.functional.budget import BUDGET_METHODS
from torchcomm.functional.schedule import plan  # unchecked: theta is checked once here, sigma is the planner's own
from torchcomm.staleness.budget import (first_action_differs, front_loaded_budgets, share_budgets, team_budget_plan,
                                        unheard_fill)
from torchcomm.staleness.budget import unheard_floor as floor_unheard
from torchcomm.staleness import learn as _learn_mod
from torchcomm.staleness.variants import CALIBRATED_BELIEFS, CALIBRATED_VARIANTS  # noqa: F401  (kept importable here)
from torchcomm.staleness.learn import change_probability
from torchcomm.staleness.prior import PRIOR_KINDS, PRIOR_PLANS, reachable_prior_m2
from torchcomm.staleness.plans import PlanPrior, plan_prior_m2
from torchcomm.staleness.measure import (TAU_BINS, CalibrationStats, MemoDecision, Measured, Pending, init_stats,
                                         measure_replies, one_step_prediction)

__all__ = ["CalibratedState", "CalibratedPlanner"]

class CalibratedState(NamedTuple):
    """State of :class:`CalibratedPlanner` (trial dim ``E``; ``B`` staleness bins)."""

    particles: Tensor  # [E, R, R, P, K]  the particle beliefs (advanced at the reference noise)
    age: Tensor  # int64 [E, R, R]  iterations since the copy in use was fresh
    heard: Tensor  # bool [E, R, R]  i has had a reply from j (or knew j's candidates from the start)
    pending: object  # Pending | None  the last decision's predictions
    stats: CalibrationStats  # [E, R, R, B]  calibration of the full sigma
    hist_changed: Tensor  # [E, R, R, B]  replies that showed a candidate-set change, per staleness
    hist_same: Tensor  # [E, R, R, B]  replies that showed none
    sum_e2_changed: Tensor  # [E, R, R]  sum of e^2 over changed replies
    sum_z2_same: Tensor  # [E, R, R]  sum of (e / sigma_ref)^2 over unchanged replies with sigma_ref > 0
    n_same: Tensor  # [E, R, R]  their count
    sum_e2_same: Tensor | None = None  # [E, R, R]  sum of e^2 over those replies (noise_fit="moment")
    sum_s2_same: Tensor | None = None  # [E, R, R]  sum of sigma_ref^2 over those replies
    sum_e2_prior: Tensor | None = None  # [E, R, R]  sum of e^2 over changed replies with a prior (prior_scale)
    sum_m02_prior: Tensor | None = None  # [E, R, R]  sum of the prior m0^2 at those replies
    n_prior: Tensor | None = None  # [E, R, R]  their count
    sum_r2_drift: Tensor | None = None  # [E, R, R]  sum of max(e^2 - sigma_ref^2, 0) over unchanged replies (drift)
    sum_tau_drift: Tensor | None = None  # [E, R, R]  sum of their staleness tau
    sum_e2_bin: Tensor | None = None  # [E, R, R, B]  sum of e^2 over every measured reply, per staleness bin (curve)
    n: Tensor | None = None  # int64 []  iteration counter (the budgets of budget_share)
    fa_differ: Tensor | None = None  # [E]  pair-iterations whose first action differs from the one-step budget plan
    fa_pairs: Tensor | None = None  # [E]  off-diagonal pair-iterations counted
    sum_s_bin: Tensor | None = None  # [E, R, R, B]  sum of the pair factors s_ij at the curve's replies (curve_fit="pair")


class CalibratedPlanner(CommPolicy):
    """``planned(T, θ)`` with a belief that models what makes a copy stale (issue #9).

    Per pair ``(i, j)`` and node ``(t, τ)`` of the DAG (``docs/belief_calibration.md``)::

        σ²[t-1, τ] = κ²_ij σ̃²[t-1, τ] + H_ij(τ_eff) m²_ij          (heard from j)
        σ²[t-1, t] = κ²_ij σ̃²[t-1, t] + m⁰²_ij                      (never heard, τ = t)

    ``σ̃`` is today's particle table at the reference noise ``noise_scale``; ``κ_ij`` the noise
    multiplier fitted from the unchanged replies' ``z̃ = e / σ̃`` (``κ² = mean z̃²``, the
    Gaussian MLE of a scale); ``H(τ) = 1 - (1 - h_ij)^τ`` with ``h_ij`` the interval-censored
    MLE of the per-step hazard of ``j``'s candidate set changing; ``m²_ij`` the mean squared
    ``e`` of the replies that showed a change; ``τ_eff = τ`` for ``τ < t`` and
    ``age_ij + t`` for ``τ = t``; ``m⁰_ij = |E_i[f^i | j <- prior] - E_i[f^i | j <- copy]|``
    with ``prior_ctx`` the teammates' prior candidates (e.g. the mean cover of random
    reachable paths). Pair estimates are shrunk with ``shrink`` pseudo-replies towards observer
    ``i``'s pool over all its teammates (decentralised: ``i`` only pools its own replies) — ``m²``
    towards the pair's own prior ``m⁰²`` when ``prior_ctx`` is given (an isolated teammate stays
    at 0 after it was heard).

    Args:
        objective: deterministic objective.
        horizon: ``T``.
        theta: bound ``θ`` (number or tensor broadcastable to ``[E, R, R]``).
        num_particles: ``P``.
        alpha: step of the modelled ``Q``.
        noise_scale: the reference noise ``s0`` of the particles (the fitted scale is
            ``κ_ij s0``; ``κ = 1`` before any reply).
        mask: valid-candidate mask.
        prior_ctx: optional tuple of ``[E, R, K, ...]`` prior candidates of every robot (used
            with a uniform ``q``); without it never-heard teammates use the pooled change model.
        change: model candidate-set changes (ablation switch).
        fit_noise: fit ``κ`` (ablation switch; ``False`` keeps ``κ = 1``).
        prior: use ``prior_ctx`` for never-heard teammates (ablation switch).
        shrink: pseudo-replies of the observer's pool in every pair estimate.
        bins: staleness bins ``B``.
        noise_fit: ``"mean"`` (default): ``κ² = mean z̃²`` over the unchanged replies (the
            Gaussian MLE of a scale; one reply with a tiny ``σ̃`` can make it explode);
            ``"moment"``: ``κ² = Σ e² / Σ σ̃²`` over them (the moment estimator: ``κ σ̃`` has the
            replies' mean square whatever the spread of ``σ̃``), pooled and shrunk alike (``"moment_pool"``: the
            pair's pseudo-replies at the pool's mean ``σ̃²``, :func:`~torchcomm.staleness.learn.estimates`);
            ``"drift"``: ``κ = 1`` and an additive drift ``d²_ij τ_eff`` in every node, fitted from
            the unchanged replies' residual ``d² = Σ max(e² − σ̃², 0) / Σ τ`` (what moves a copy
            whose candidates did not change beyond the modelled noise, e.g. the teammate's replies
            from others; bounded by the observed moves, so it cannot explode), shrunk towards the
            observer's pool (prior 0).
        staleness: how the learned move grows with the staleness ``τ``: ``"hazard"`` (default):
            ``H(τ) m²`` (a per-step hazard of a candidate-set change times the size of a change);
            ``"curve"``: ``s_ij g_i(τ)``, with ``g_i(τ)`` observer ``i``'s mean squared move of
            the replies of staleness ``τ`` over all its teammates (per bin, shrunk towards its
            overall mean, made non-decreasing in ``τ``) and ``s_ij`` the pair's factor
            ``(Σ e² + λ M s⁰_ij) / (Σ_b n_b g_i(b) + λ M)`` (``M`` the mean of ``g_i``, ``s⁰`` the
            pair's relative prior ``m⁰²_ij / mean_j' m⁰²_ij'``, 1 without a prior) — no change
            model in between: the curve is learned from every reply, changed or not. Both need
            candidate sets (a context): without one only the noise term applies.
        forget: every learned count and sum is multiplied by this each iteration (exponential
            forgetting, ``1`` = none, the default): the moves of a Dec-MCTS teammate shrink as its
            search converges, and a cumulative mean lags behind.
        prior_scale: learn observer ``i``'s factor ``c_i`` between the prior and the moves it
            sees, ``c_i = (Σ e² + λ M) / (Σ m⁰² + λ M)`` over its changed replies with a prior
            (``M`` their mean ``m⁰²``; ``c = 1`` before any), and use ``c_i m⁰²`` as the
            never-heard prior and as the shrinkage target of ``m²`` (``False``: ``c = 1``, today).
        budget_share: ``None`` (default): ask where ``σ > θ`` (the DP of :func:`~torchcomm.schedule.plan`).
            A number in ``(0, 1]``: a per-step request budget instead (DESIGN §6 "budgets swap
            objective and constraint", :mod:`torchcomm.staleness.budget`): every requester asks
            ``b = budget_share · (R - 1)`` teammates per iteration (fractional budgets alternate),
            those that minimise its accumulated σ over the horizon — the traffic is
            ``budget_share`` by construction and ``theta`` is not used. The decision's
            ``schedule`` is then ``None`` (the θ-rule's first-action probes do not apply); the
            horizon-``T`` first actions are compared with the one-step budget plan in the state
            (:meth:`planner_record`).
        budget_method: :data:`torchcomm.schedule.BUDGET_METHODS` (``"auto"``: exact on small problems).
        unheard_sigma: ``None`` (default) or a number ``> 0``: the "no reply since the start" node of
            a never-heard teammate gets this σ in the plan (with ``budget_share``: never-heard
            teammates are asked first, within the budget; with the θ rule and ``unheard_sigma > θ``:
            each is asked at once, the first-contact rule); the σ reported and measured is the
            belief's own.
        max_age: ``None`` (default) or an int ``>= 1``: a floor rate per pair for the θ rule —
            ``i`` also asks every teammate whose copy would be ``max_age`` iterations old at the
            next step and whose one-step σ is positive (a teammate that cannot move ``E[f^i]`` is
            never asked), so no such pair is starved. The floor's requests are not in the
            decision's ``schedule`` (the DP's), only in ``requests``. Not with ``budget_share``.
        budget_iterations: ``None`` (default): the flat budget ``b`` per iteration
            (:func:`~torchcomm.staleness.budget.share_budgets`). An int ``N >= 1`` (with
            ``budget_share``): the same total over a run of ``N`` iterations, front-loaded — the
            budget of iteration ``n`` decays linearly from ``2b`` to 0
            (:func:`~torchcomm.staleness.budget.front_loaded_budgets`; none from ``n = N`` on);
            ``budget_front`` ``f`` in ``[0, 1]`` mixes it with the flat one (``w = 1 + f (w_lin - 1)``).
        unheard_floor: ``None`` (default) or a quantile ``q`` in ``[0, 1]``: the "no reply since the
            start" node of a never-heard teammate has at least the ``q``-quantile of the variances
            observer ``i`` assigns to all its teammates at the same node
            (:func:`~torchcomm.staleness.budget.unheard_floor`), in the σ that is planned on,
            reported and measured (``unheard_sigma``, if given, still overrides the plan's).
        prior_walks: ``None`` (default: the prior ``m⁰²`` from ``prior_ctx``, a uniform ``q`` over the
            mean cover) or bool ``[E, R, W, D]``: every robot's reachable plans (e.g.
            :func:`~torchcomm.staleness.prior.walk_covers`, coverage objectives only). The prior of
            every pair is then the mean squared move of ``i``'s utility over them
            (:func:`~torchcomm.staleness.prior.reachable_prior_m2`, ``docs/belief_calibration.md`` §11):
            exactly 0 for a teammate that can reach nothing the observer values, positive for one that
            overlaps. It replaces ``m⁰²`` everywhere (the never-heard node, the shrinkage targets, the
            learned factor ``c_i``). Or a :class:`~torchcomm.staleness.plans.PlanPrior` (§13: every direct
            path's moments, or the cover model learned from the heard teammates' plans).
        prior_kind: the observer side of the reachable prior, one of
            :data:`~torchcomm.staleness.prior.PRIOR_KINDS` (``"reach"``: ``i`` at its own reachable
            plans; ``"current"``: at its current candidates and ``q^i``); used with ``prior_walks`` only.
        prior_plans: which reachable plans the caller builds for ``prior_walks``, one of
            :data:`~torchcomm.staleness.prior.PRIOR_PLANS` (``"walks"``: random walks; ``"paths"``:
            direct paths to reachable targets; ``"solo"``: best solo plans under random views); a label of the
            variant rows that the planner records.
        prior_fit: what the prior factor ``c_i`` learns from (``prior_scale``): ``"changed"`` (default) every
            changed reply with a positive prior; ``"first"``: the first replies of never-heard teammates
            only, which then feed no other learned sum (:func:`~torchcomm.staleness.learn.learn`); ``"first_curve"``:
            as ``"first"``, and the first replies feed the staleness curve too, at their true staleness.
        curve_fit: ``"pooled"`` (default) or ``"pair"``: the curve ``g_i(τ)`` as the ratio estimator of
            ``e² = s_ij g_i(τ)`` (each reply weighted by its pair factor; :func:`~torchcomm.staleness.learn.curve`).
        curve_prior: ``"zero"`` (default) or ``"prior"`` (pooled curve, with a prior): the curve's ``λ`` pseudo-replies
            at the never-heard prior ``c_i σ⁰²`` instead of 0 (``learn.curve``'s ``prior_level``, docs/belief_outliers.md);
            ``"first"`` (with ``prior_fit="first"``): at the observer's first replies' level ``learn.first_level``.
        unheard_model: the "no reply since the start" node of a never-heard pair: ``"prior"``
            (default) its prior ``c_i m⁰²`` alone; ``"stale"``: the copy is the teammate's start plan,
            which every observer knew exactly at iteration 0, so it is a copy of staleness
            ``age + t`` like any other — the learned staleness term at ``τ_eff = age + t`` (the
            pair factor shrunk towards the relative prior ``s⁰_ij``: 0 for a teammate that cannot
            move ``E[f^i]``) — and at least the prior ``c_i m⁰²`` (before any reply the learned
            term is 0). Only with a prior and candidate sets (a context).
    """

    name = "planned"

    def __init__(self, objective, horizon: int, theta, num_particles: int = 10, alpha: float = 0.5,
                 noise_scale: float = 0.1, mask: Tensor | None = None, prior_ctx: Sequence[Tensor] | None = None,
                 change: bool = True, fit_noise: bool = True, prior: bool = True, shrink: float = 2.0,
                 bins: int = TAU_BINS, noise_fit: str = "mean", forget: float = 1.0, prior_scale: bool = False,
                 staleness: str = "hazard", budget_share: float | None = None, budget_method: str = "auto",
                 unheard_sigma: float | None = None, max_age: int | None = None,
                 budget_iterations: int | None = None, unheard_floor: float | None = None, budget_front: float = 1.0,
                 prior_walks: "Tensor | PlanPrior | None" = None, prior_kind: str = "reach", unheard_model: str = "prior",
                 prior_plans: str = "walks", prior_fit: str = "changed", curve_fit: str = "pooled",
                 curve_prior: str = "zero"):
        self.objective = objective
        self.horizon = check_int("horizon", horizon, minimum=1)
        check_positive("theta", theta, allow_zero=True, allow_inf=True)
        self.theta = theta
        self.num_particles = check_int("num_particles", num_particles, minimum=1)
        check_positive("alpha", alpha)
        check_positive("noise_scale", noise_scale)
        check_positive("shrink", shrink)
        self.alpha, self.noise_scale, self.shrink = float(alpha), float(noise_scale), float(shrink)
        self.mask = mask
        self.prior_ctx = None if prior_ctx is None else tuple(prior_ctx)
        self.change, self.fit_noise, self.use_prior = bool(change), bool(fit_noise), bool(prior)
        self.bins = check_int("bins", bins, minimum=1)
        if noise_fit not in ("mean", "moment", "moment_pool", "drift"):
            raise ValueError(f"noise_fit: expected 'mean', 'moment', 'moment_pool' or 'drift', got {noise_fit!r}")
        if not (isinstance(forget, (int, float)) and 0 < forget <= 1):
            raise ValueError(f"forget: expected a number in (0, 1], got {forget!r}")
        self.noise_fit, self.forget, self.prior_scale = noise_fit, float(forget), bool(prior_scale)
        if staleness not in ("hazard", "curve"):
            raise ValueError(f"staleness: expected 'hazard' or 'curve', got {staleness!r}")
        self.staleness = staleness
        if budget_share is not None and not (isinstance(budget_share, (int, float)) and not isinstance(budget_share, bool)
                                             and 0 < budget_share <= 1):
            raise ValueError(f"budget_share: expected None or a number in (0, 1], got {budget_share!r}")
        if budget_method not in BUDGET_METHODS:
            raise ValueError(f"budget_method: expected one of {BUDGET_METHODS}, got {budget_method!r}")
        if unheard_sigma is not None:
            check_positive("unheard_sigma", unheard_sigma)
        if max_age is not None:
            check_int("max_age", max_age, minimum=1)
            if budget_share is not None:
                raise ValueError(f"max_age: expected None with budget_share (a floor of the θ rule), got {max_age!r}")
        self.max_age = max_age
        self.budget_share = None if budget_share is None else float(budget_share)
        self.budget_method = budget_method
        self.unheard_sigma = None if unheard_sigma is None else float(unheard_sigma)
        if budget_iterations is not None:
            check_int("budget_iterations", budget_iterations, minimum=1)
            if budget_share is None:
                raise ValueError(f"budget_iterations: expected None without budget_share, got {budget_iterations!r}")
        self.budget_iterations = budget_iterations
        if not (isinstance(budget_front, (int, float)) and not isinstance(budget_front, bool) and 0 <= budget_front <= 1):
            raise ValueError(f"budget_front: expected a number in [0, 1], got {budget_front!r}")
        self.budget_front = float(budget_front)
        if unheard_floor is not None and not (isinstance(unheard_floor, (int, float))
                                              and not isinstance(unheard_floor, bool) and 0 <= unheard_floor <= 1):
            raise ValueError(f"unheard_floor: expected None or a quantile in [0, 1], got {unheard_floor!r}")
        self.unheard_floor = None if unheard_floor is None else float(unheard_floor)
        if prior_kind not in PRIOR_KINDS:
            raise ValueError(f"prior_kind: expected one of {PRIOR_KINDS}, got {prior_kind!r}")
        if isinstance(prior_walks, PlanPrior):
            w = getattr(objective, "weights", None)
            if not isinstance(w, Tensor) or w.shape[-1] != prior_walks.mean.shape[-1]:
                raise ValueError(f"prior_walks: expected a coverage objective with weights [.., D={prior_walks.mean.shape[-1]}]"
                                 f", got {type(objective).__name__}")
        elif prior_walks is not None:
            check_tensor("prior_walks", prior_walks, min_dim=4)
            if prior_walks.dim() != 4:
                raise ValueError(f"prior_walks: expected shape [E, R, W, D], got {tuple(prior_walks.shape)}")
            w = getattr(objective, "weights", None)
            if not isinstance(w, Tensor) or w.shape[-1] != prior_walks.shape[-1]:
                raise ValueError(f"prior_walks: expected a coverage objective with weights [.., D={prior_walks.shape[-1]}], "
                                 f"got {type(objective).__name__} with weights {None if w is None else tuple(w.shape)}")
        self.prior_walks, self.prior_kind = prior_walks, prior_kind
        if unheard_model not in ("prior", "stale"):
            raise ValueError(f"unheard_model: expected 'prior' or 'stale', got {unheard_model!r}")
        self.unheard_model = unheard_model
        if prior_plans not in PRIOR_PLANS:
            raise ValueError(f"prior_plans: expected one of {PRIOR_PLANS}, got {prior_plans!r}")
        self.prior_plans = prior_plans
        self.prior_fit, self.curve_fit = _learn_mod.check_learning(prior_fit, curve_fit)
        if curve_prior not in ("zero", "prior", "first") or (curve_prior != "zero" and curve_fit != "pooled") \
                or (curve_prior == "first" and prior_fit != "first"):
            raise ValueError(f"curve_prior: expected 'zero', or 'prior' / 'first' with curve_fit='pooled' ('first' with "
                             f"prior_fit='first'), got {curve_prior!r} (curve_fit={curve_fit!r}, prior_fit={prior_fit!r})")
        self.curve_prior = curve_prior

    def __repr__(self) -> str:
        extra = "" if (self.noise_fit, self.forget, self.prior_scale, self.staleness) == ("mean", 1.0, False, "hazard") \
            else (f", noise_fit={self.noise_fit!r}, forget={self.forget}, prior_scale={self.prior_scale}, "
                  f"staleness={self.staleness!r}")
        if self.budget_share is not None:
            extra += f", budget_share={self.budget_share}, unheard_sigma={self.unheard_sigma}"
            if self.budget_iterations is not None:
                extra += f", budget_iterations={self.budget_iterations}, budget_front={self.budget_front}"
        if self.unheard_floor is not None:
            extra += f", unheard_floor={self.unheard_floor}"
        if self.prior_walks is not None:
            W = "moments" if isinstance(self.prior_walks, PlanPrior) else self.prior_walks.shape[2]
            extra += (f", prior_walks=W{W}, prior_kind={self.prior_kind!r}, "
                      f"prior_plans={self.prior_plans!r}")
        if self.unheard_model != "prior":
            extra += f", unheard_model={self.unheard_model!r}"
        if self.prior_fit != "changed":
            extra += f", prior_fit={self.prior_fit!r}"
        if self.curve_fit != "pooled":
            extra += f", curve_fit={self.curve_fit!r}"
        if self.curve_prior != "zero":
            extra += f", curve_prior={self.curve_prior!r}"
        return (f"CalibratedPlanner(horizon={self.horizon}, theta={self.theta}, num_particles={self.num_particles}, "
                f"noise_scale={self.noise_scale}, change={self.change}, fit_noise={self.fit_noise}, "
                f"prior={self._has_prior}{extra})")

    @property
    def _has_prior(self) -> bool:
        """Whether never-heard teammates get a prior (``prior`` on and prior candidates or walks given)."""
        return self.use_prior and (self.prior_ctx is not None or self.prior_walks is not None)

    def init(self, views):
        check_tensor("views", views, min_dim=4, floating=True)
        if views.dim() != 4 or views.shape[1] != views.shape[2]:
            raise ValueError(f"views: expected shape [E, R, R, K], got {tuple(views.shape)}")
        shape = views.shape[:-1]
        dev = views.device
        R = views.shape[1]
        heard = torch.ones(shape, dtype=torch.bool, device=dev)
        if self._has_prior or self.unheard_sigma is not None \
                or self.unheard_floor is not None:
            heard = torch.eye(R, dtype=torch.bool, device=dev).expand(shape).clone()
        z = torch.zeros(shape, dtype=torch.float64, device=dev)
        zb = torch.zeros((*shape, self.bins), dtype=torch.float64, device=dev)
        return CalibratedState(point_belief(views, self.num_particles), torch.zeros(shape, dtype=torch.int64, device=dev),
                               heard, None, init_stats(shape, self.bins, device=dev), zb, zb.clone(), z, z.clone(),
                               z.clone(), z.clone(), z.clone(), z.clone(), z.clone(), z.clone(), z.clone(), z.clone(),
                               zb.clone(), n=torch.zeros((), dtype=torch.int64, device=dev),
                               fa_differ=torch.zeros(shape[:-2], dtype=torch.float64, device=dev),
                               fa_pairs=torch.zeros(shape[:-2], dtype=torch.float64, device=dev))

    # -- the learned quantities, all [E, R, R] -----------------------------------------

    # -- the learned quantities, all [E, R, R] (torchcomm.staleness.learn) ---------------

    def _pool(self, x: Tensor) -> Tensor:
        """Observer i's pool over its teammates j (off-diagonal sum), broadcast back to [E, R, R]."""
        return _learn_mod.pool(x)

    def estimates(self, state: CalibratedState, prior_m2: Tensor | None = None):
        """``(kappa2, hazard, m2)``, each ``[E, R, R]`` float64 (:func:`~torchcomm.staleness.learn.estimates`)."""
        return _learn_mod.estimates(state, prior_m2, shrink=self.shrink, noise_fit=self.noise_fit,
                                    fit_noise=self.fit_noise, prior_scale=self.prior_scale)

    def curve(self, state: CalibratedState, prior_m2: Tensor | None = None) -> tuple:
        """``(g [E, R, R, B], s [E, R, R])``: the staleness curve and the pair factors
        (:func:`~torchcomm.staleness.learn.curve`)."""
        level = None  # the curve's target: 0, the prior c_i σ⁰² (docs/belief_outliers.md) or the first replies' level
        if self.curve_prior == "prior" and prior_m2 is not None:
            level = prior_m2 * self.prior_factor(state) if self.prior_scale else prior_m2
        elif self.curve_prior == "first":  # docs/belief_justheard.md
            level = _learn_mod.first_level(state, shrink=self.shrink)
        return _learn_mod.curve(state, prior_m2, shrink=self.shrink, curve_fit=self.curve_fit, prior_level=level)

    def drift(self, state: CalibratedState) -> Tensor:
        """``[E, R, R]`` float64: the drift variance per step ``d²`` (:func:`~torchcomm.staleness.learn.drift`)."""
        return _learn_mod.drift(state, shrink=self.shrink, noise_fit=self.noise_fit, fit_noise=self.fit_noise)

    def prior_factor(self, state: CalibratedState) -> Tensor:
        """``[E, R, R]`` float64: observer ``i``'s factor ``c_i`` on the prior
        (:func:`~torchcomm.staleness.learn.prior_factor`)."""
        return _learn_mod.prior_factor(state, shrink=self.shrink, prior_scale=self.prior_scale)

    def _prior_m2(self, views, ctx, heard=None):
        """``[E, R, R]`` float64: m⁰² of every pair under the current views (0 on the diagonal), or None."""
        if not self._has_prior:
            return None
        if isinstance(self.prior_walks, PlanPrior):  # §13: a plan model (moments / learned covers)
            return plan_prior_m2(self.prior_walks, views, ctx[0], self.objective.weights, heard, kind=self.prior_kind)
        if self.prior_walks is not None:  # the reachable plans' mean squared move (§11)
            return reachable_prior_m2(views, ctx[0], self.objective.weights, self.prior_walks, kind=self.prior_kind)
        return _learn_mod.prior_m2(self.objective, views, ctx, self.prior_ctx)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        st = state
        measured = None
        if st.pending is not None and self.forget < 1.0:
            st = self._decay(st)
        if st.pending is not None and bool(st.pending.delivered.any()):
            measured = measure_replies(self.objective, st.pending, views, ctx)
            st = self._learn(st, measured)
        T = self.horizon
        table = uncertainty_table(views, st.particles, self.objective, *ctx, alpha=self.alpha, betas=betas,
                                  noise_scale=self.noise_scale, horizon=T, mask=self.mask, generator=generator)
        prior_m2 = None
        if self._has_prior and (self.prior_walks is None or ctx):  # walks need the candidates' cover
            pctx = self.objective.prepare(*ctx, dtype=views.dtype) if hasattr(self.objective, "prepare") else ctx
            prior_m2 = self._prior_m2(views, tuple(pctx), heard=st.heard)
        kappa2, hazard, m2 = self.estimates(st, prior_m2)
        sig2 = kappa2[..., None, None] * table.sigma.double() ** 2  # [E, R, R, T, T+1]
        if self.change and ctx:  # candidate sets: without them (the chain game) only the noise moves a copy
            t = torch.arange(1, T + 1, dtype=torch.float64, device=views.device).view(T, 1)
            tau = torch.arange(0, T + 1, dtype=torch.float64, device=views.device).view(1, T + 1)
            eff = torch.where(tau >= t, st.age.double()[..., None, None] + t, tau.expand(T, T + 1))  # [E, R, R, T, T+1]
            valid = (tau <= t).to(torch.float64)
            if self.staleness == "curve":
                g, sf = self.curve(st, prior_m2)  # [E, R, R, B], [E, R, R]
                b = (eff.clamp(1, self.bins) - 1).long()  # [E, R, R, T, T+1]
                gb = torch.gather(g.unsqueeze(-2).expand(*g.shape[:-1], T, self.bins), -1, b)  # [E, R, R, T, T+1]
                ch = sf[..., None, None] * gb * valid
            else:
                ch = change_probability(hazard[..., None, None], eff) * m2[..., None, None] * valid
            if prior_m2 is not None:
                never = ~st.heard
                col = (tau == t).expand(T, T + 1)  # the no-reply nodes
                p0 = prior_m2 * self.prior_factor(st) if self.prior_scale else prior_m2
                p0 = p0[..., None, None].expand_as(ch)
                if self.unheard_model == "stale":  # a copy from the start: the staleness term at its age, at least p0
                    p0 = torch.maximum(p0, ch)
                ch = torch.where(never[..., None, None] & col, p0, ch)
            ch[..., 0] = 0.0
            sig2 = sig2 + ch
        if self.fit_noise and self.noise_fit == "drift":
            t = torch.arange(1, T + 1, dtype=torch.float64, device=views.device).view(T, 1)
            tau = torch.arange(0, T + 1, dtype=torch.float64, device=views.device).view(1, T + 1)
            eff = torch.where(tau >= t, st.age.double()[..., None, None] + t, tau.expand(T, T + 1))
            dr = self.drift(st)[..., None, None] * eff * (tau <= t).to(torch.float64)
            dr[..., 0] = 0.0
            sig2 = sig2 + dr
        if self.unheard_floor is not None:  # a never-heard copy is at least as uncertain as the observer's median
            sig2 = floor_unheard(sig2, st.heard, self.unheard_floor)
        R = views.shape[1]
        eye = torch.eye(R, dtype=torch.bool, device=views.device)
        sigma = sig2.sqrt().to(views.dtype).masked_fill(eye[..., None, None], 0.0)
        if self.budget_share is None:
            s = sigma if self.unheard_sigma is None else unheard_fill(sigma, st.heard, self.unheard_sigma)
            schedule, cost = plan(s, torch.as_tensor(self.theta, dtype=s.dtype, device=s.device))
            requests = schedule[..., 0] & ~eye
            if self.max_age is not None:  # the floor: no copy that can move E[f^i] gets older than max_age
                requests = requests | ((st.age + 1 >= self.max_age) & (sigma[..., 0, 1] > 0) & ~eye)
        else:
            schedule, cost, requests, st = self._plan_budget(st, sigma)
        pv, loc = one_step_prediction(self.objective, views, ctx, self.alpha, betas, self.mask)
        memo = (st, pv, tuple(ctx), loc, sigma[..., 0, 1], table.sigma[..., 0, 1], prior_m2)
        return MemoDecision(requests, sigma, schedule, cost, table.advanced, memo=memo)


    def _plan_budget(self, st: CalibratedState, sigma: Tensor):
        """(None, cost [E, R, R], requests [E, R, R], state with the first-action counts) of the budget plan."""
        R, T = sigma.shape[-4], sigma.shape[-2]
        n = st.n if st.n is not None else torch.zeros((), dtype=torch.int64, device=sigma.device)
        if self.budget_iterations is None:
            bud = share_budgets(self.budget_share, n, sigma.shape[:-3], T, device=sigma.device)  # [E, R, T]
        else:
            bud = front_loaded_budgets(self.budget_share, n, sigma.shape[:-3], T, self.budget_iterations,
                                       front=self.budget_front, device=sigma.device)
        s = sigma if self.unheard_sigma is None else unheard_fill(sigma, st.heard, self.unheard_sigma)
        sched = team_budget_plan(s, bud, method=self.budget_method)  # [E, R, R, T]
        requests = sched[..., 0]
        if T > 1:
            differ = first_action_differs(s, bud, requests, method=self.budget_method).double()
        else:
            differ = torch.zeros(sigma.shape[:-4], dtype=torch.float64, device=sigma.device)
        fd = differ if st.fa_differ is None else st.fa_differ + differ
        fp = (0 if st.fa_pairs is None else st.fa_pairs) + float(R * (R - 1))
        return None, sched.sum(-1), requests, st._replace(fa_differ=fd, fa_pairs=fp)

    def planner_record(self, state) -> dict | None:
        """JSON-ready record of the budget plan (``None`` without ``budget_share``): its share and
        how often the horizon-``T`` first action differs from the one-step budget plan's
        (``budget_first_action``: ``n_differ``, ``n_pair_iterations``, ``rate``)."""
        if self.budget_share is None or getattr(state, "fa_pairs", None) is None:
            return None
        d, p = float(state.fa_differ.sum()), float(torch.as_tensor(state.fa_pairs).sum())
        extra = {k: v for k, v in (("budget_iterations", self.budget_iterations), ("unheard_floor", self.unheard_floor))
                 if v is not None}  # only when set: the existing variants' records stay as they were
        return {"budget_share": self.budget_share, "unheard_sigma": self.unheard_sigma, **extra,
                "budget_first_action": {"n_differ": int(round(d)), "n_pair_iterations": int(round(p)),
                                        "rate": d / p if p else None}}

    #: the learned counts and sums that ``forget`` discounts every iteration
    _LEARNED = _learn_mod.LEARNED

    def _decay(self, st: CalibratedState) -> CalibratedState:
        return _learn_mod.decay(st, self.forget)

    def _learn(self, st: CalibratedState, m: Measured) -> CalibratedState:
        return _learn_mod.learn(st, m, self.bins, prior_fit=self.prior_fit, curve_fit=self.curve_fit, shrink=self.shrink)

    def observe(self, state, decision, delivered, views):
        if delivered.shape != views.shape[:-1]:
            raise ValueError(f"delivered: expected shape {tuple(views.shape[:-1])}, got {tuple(delivered.shape)}")
        st, pv, ctx, loc, s1, sref, prior_m2 = decision.memo
        point = views.unsqueeze(-2).expand_as(decision.advanced)
        particles = torch.where(delivered[..., None, None], point, decision.advanced)
        pending = Pending(pv, ctx, loc, s1, sref, st.age, delivered, prior_m2, unheard=~st.heard)
        age = torch.where(delivered, 0, st.age + 1)
        n = None if st.n is None else st.n + 1
        return st._replace(particles=particles, age=age, heard=st.heard | delivered, pending=pending, n=n)

    def stats(self, state) -> CalibrationStats:
        return state.stats
