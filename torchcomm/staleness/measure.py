"""The calibration of ``σ`` at delivered replies: the statistics and :class:`MeasuredPolicy`.

Issue #9, DESIGN §6 "Calibration is the belief's test". Shape letters (DESIGN §4): ``E`` trials
(any leading batch ``...``), ``R`` robots, ``K`` candidates, ``B`` staleness bins.

When robot ``j``'s reply reaches robot ``i`` (in use at step ``n + 1``), the planner's decision
at step ``n`` had predicted ``q^j(n+1)`` (the noiseless prediction, the first step of the
table's prediction) and assigned the node "no reply, one more step" the uncertainty
``σ = sigma[i, j, 0, 1]``. The realised move is::

    e_ij = E_i[f^i | j <- (fresh q^j, fresh X̂^j)] - E_i[f^i | j <- (predicted q^j, old X̂^j)]

with every other robot (``i`` included) at ``i``'s noiseless one-step prediction — exactly the
quantity whose spread ``σ`` models. A calibrated belief has ``z = e / σ`` of unit spread and
about 68% of the replies with ``|e| <= σ``. :class:`CalibrationStats` accumulates, per pair and
per staleness ``τ`` of the reply (iterations since the copy in use was fresh, ``1..B``, the last
bin is ``>= B``), the counts a report needs (reduced in :mod:`torchcomm.staleness.report`).
:class:`MeasuredPolicy` wraps any planned policy and measures it without changing a single
decision or random draw. The measurement happens lazily at the next ``decide``, because the
fresh candidates (the objective context) reach a policy only there.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_positive, check_tensor
from torchcomm.belief import predict
from torchcomm.comm import CommPolicy

__all__ = ["TAU_BINS", "CalibrationStats", "RecordedStats", "init_stats", "update_stats", "set_changed", "MemoDecision", "Pending",
           "Measured", "measure_replies", "one_step_prediction", "MeasuredPolicy", "MeasureState", "own_views",
           "own_context", "rounding_tolerance"]

#: Default number of staleness bins ``B`` (replies staler than ``B`` iterations share the last).
TAU_BINS = 12


class CalibrationStats(NamedTuple):
    """Sufficient statistics of ``z = e / σ`` at delivered replies, per pair and staleness bin."""

    n: Tensor  # [..., R, R, B]  replies measured
    n_pos: Tensor  # [..., R, R, B]  of which sigma > 0
    sum_z: Tensor  # [..., R, R, B]  sum of e / sigma over sigma > 0
    sum_z2: Tensor  # [..., R, R, B]  sum of (e / sigma)^2 over sigma > 0
    covered: Tensor  # [..., R, R, B]  replies with |e| <= sigma (sigma = 0 counts only when e = 0)
    zero_surprise: Tensor  # [..., R, R, B]  sigma = 0 but e != 0
    sum_e2: Tensor  # [..., R, R, B]  sum of e^2
    sum_s2: Tensor  # [..., R, R, B]  sum of sigma^2


class RecordedStats(CalibrationStats):
    """:class:`CalibrationStats` plus ``planner``: the measured planner's own JSON-ready record
    (:meth:`MeasuredPolicy.stats`; :func:`~torchcomm.staleness.report.calibration_record` writes it)."""

    planner: dict | None = None


def init_stats(shape: Sequence[int], bins: int = TAU_BINS, *, dtype=torch.float64, device=None) -> CalibrationStats:
    """Empty statistics for a batch of pairs ``shape = (..., R, R)`` with ``B = bins``."""
    check_int("bins", bins, minimum=1)
    z = torch.zeros((*shape, bins), dtype=dtype, device=device)
    return CalibrationStats(*(z.clone() for _ in CalibrationStats._fields))


def rounding_tolerance(a: Tensor, b: Tensor) -> Tensor:
    """``[...]``: ``|a - b|`` below this is rounding, not a move (``256 ε (|a| + |b|)``)."""
    # |e| below this is rounding, not a move: both terms are sums of O(K D) products
    return 256 * torch.finfo(a.dtype).eps * (a.abs() + b.abs() + torch.finfo(a.dtype).tiny)


def update_stats(stats: CalibrationStats, e: Tensor, sigma: Tensor, tau: Tensor, mask: Tensor,
                 tol: Tensor | None = None) -> CalibrationStats:
    """Add the replies ``mask`` to ``stats`` (pure: returns new statistics).

    Args:
        stats: statistics with fields ``[..., R, R, B]``.
        e: ``[..., R, R]`` realised moves.
        sigma: ``[..., R, R]`` the σ the last table assigned to the reply's step without a reply.
        tau: int ``[..., R, R]`` staleness of each reply (``>= 1``; clamped into the ``B`` bins).
        mask: bool ``[..., R, R]`` which entries are replies to count.
        tol: ``[..., R, R]`` ``|e| <= tol`` counts as ``e = 0`` (default: exact zero).

    Returns:
        the updated :class:`CalibrationStats`.
    """
    B = stats.n.shape[-1]
    dt = stats.n.dtype
    onehot = torch.nn.functional.one_hot((tau.clamp(1, B) - 1).long(), B).to(dt) * mask.unsqueeze(-1).to(dt)
    e, sigma = e.to(dt), sigma.to(dt)
    zero_e = e.abs() <= (0.0 if tol is None else tol.to(dt))
    pos = sigma > 0
    z = torch.where(pos, e / torch.where(pos, sigma, torch.ones_like(sigma)), torch.zeros_like(e))
    cov = torch.where(pos, e.abs() <= sigma, zero_e)

    def add(acc, x):
        return acc + onehot * x.to(dt).unsqueeze(-1)

    return CalibrationStats(n=stats.n + onehot, n_pos=add(stats.n_pos, pos), sum_z=add(stats.sum_z, z),
                            sum_z2=add(stats.sum_z2, z * z), covered=add(stats.covered, cov),
                            zero_surprise=add(stats.zero_surprise, ~pos & ~zero_e), sum_e2=add(stats.sum_e2, e * e),
                            sum_s2=add(stats.sum_s2, sigma * sigma))



# ----------------------------------------------------------------------------- what a reply shows


def set_changed(old: Sequence[Tensor], new: Sequence[Tensor], *, cand_dim: int = 3) -> Tensor:
    """Whether a copy's candidate set changed, as a *set* (reordering is not a change).

    Args:
        old, new: the same number of context tensors with the candidate dim ``K`` at
            ``cand_dim`` (copies ``[E, R, R, K, ...]``: ``cand_dim = 3``); the dims after it
            are one candidate's row.
        cand_dim: index of ``K``.

    Returns:
        bool ``[...]`` (the dims before ``K``): some new candidate is not among the old ones.

    Example:
        >>> a = torch.tensor([[[1, 0], [0, 1]]]).bool()          # [1, K=2, D=2]
        >>> set_changed((a,), (a.flip(1),), cand_dim=1), set_changed((a,), (a[:, :1].expand(1, 2, 2),), cand_dim=1)
        (tensor([False]), tensor([False]))
    """
    if len(old) != len(new) or not old:
        raise ValueError(f"old/new: expected the same number >= 1 of context tensors, got {len(old)} and {len(new)}")
    out = None
    for a, b in zip(old, new):
        a = a.expand(b.shape) if a.shape != b.shape else a
        af = a.flatten(start_dim=cand_dim + 1) if a.dim() > cand_dim + 1 else a.unsqueeze(-1)
        bf = b.flatten(start_dim=cand_dim + 1) if b.dim() > cand_dim + 1 else b.unsqueeze(-1)
        same = (bf.unsqueeze(-2) == af.unsqueeze(-3)).all(-1)  # [..., K(new), K(old)]
        ch = ~same.any(-1).all(-1)
        out = ch if out is None else out | ch
    return out


class MemoDecision(NamedTuple):
    """A :class:`~torchcomm.comm.Decision` plus what :meth:`observe` must carry into the state."""

    requests: Tensor  # bool [..., R, R]
    sigma: Tensor | None = None  # [..., R, R, T, T+1]
    schedule: Tensor | None = None  # bool [..., R, R, T]
    cost: Tensor | None = None  # int64 [..., R, R]
    advanced: Tensor | None = None  # [..., R, R, P, K]
    memo: object = None  # policy-specific


class Pending(NamedTuple):
    """What the last decision predicted, to be compared with the replies at the next decide."""

    pred_views: Tensor  # [E, R, R, K]  noiseless one-step predictions
    pred_ctx: tuple  # the copies' context at that decide, each [E, R, R, K, ...]
    pred_local: Tensor  # [E, R]  E_i[f^i] under i's prediction
    sigma: Tensor  # [E, R, R]  sigma[i, j, 0, 1] of the table (the "no reply" node of the reply's step)
    sigma_ref: Tensor  # [E, R, R]  the particle part at the reference noise (CalibratedPlanner)
    age: Tensor  # int64 [E, R, R]  age of the copy in use at that decide
    delivered: Tensor  # bool [E, R, R]  the replies that arrived (set by observe)
    prior_m2: Tensor | None = None  # [E, R, R]  the never-heard prior m0^2 at that decide (CalibratedPlanner)
    unheard: Tensor | None = None  # bool [E, R, R]  pairs never heard before that decide (CalibratedPlanner)


class Measured(NamedTuple):
    """Result of measuring pending replies."""

    e: Tensor  # [E, R, R]
    tol: Tensor  # [E, R, R]
    tau: Tensor  # int64 [E, R, R]
    changed: Tensor  # bool [E, R, R]
    mask: Tensor  # bool [E, R, R]  the measured replies


def own_views(views: Tensor) -> Tensor:
    """``[..., R, K]``: every robot's own distribution, the diagonal of ``views [..., R, R, K]``."""
    R = views.shape[-2]
    idx = torch.arange(R, device=views.device)
    return views[..., idx, idx, :]


def own_context(c: Tensor) -> Tensor:
    """``[E, R, K, ...]``: every robot's own context, the diagonal of copies ``[E, R, R, K, ...]``."""
    R = c.shape[1]
    idx = torch.arange(R, device=c.device)
    return c[:, idx, idx]


def measure_replies(objective, pending: Pending, views: Tensor, ctx: tuple) -> Measured:
    """e of every pending reply: views/ctx are the copies now, fresh where a reply arrived."""
    R = views.shape[-2]
    mask = pending.delivered & ~torch.eye(R, dtype=torch.bool, device=views.device)
    # the fresh reply of j to i is views[i, j] / ctx[i, j]; substitute it row by row of i
    E = views.shape[0]
    eye = torch.eye(R, dtype=torch.bool, device=views.device)
    pv = pending.pred_views
    vs = torch.where(eye.view(1, 1, R, R, 1), views.unsqueeze(2), pv.unsqueeze(2))  # [E, i, j, l, K]
    cs = []
    for c_old, c_new in zip(pending.pred_ctx, ctx):
        co = c_old.expand(E, R, R, *c_old.shape[3:])
        cn = c_new.expand(E, R, R, *c_new.shape[3:])
        m = eye.view(1, 1, R, R, *([1] * (co.dim() - 3)))
        cs.append(torch.where(m, cn.unsqueeze(2), co.unsqueeze(2)))
    loc = objective.kernel_expected_local(vs, *cs)  # [E, i, j, l]
    idx = torch.arange(R, device=views.device)
    fresh = loc[:, idx, :, idx].movedim(0, 1)  # [E, i, j]
    pred = pending.pred_local.unsqueeze(-1).expand_as(fresh)
    e = fresh - pred
    if ctx:
        changed = set_changed(tuple(c.expand(E, R, R, *c.shape[3:]) for c in pending.pred_ctx),
                              tuple(c.expand(E, R, R, *c.shape[3:]) for c in ctx))
    else:
        changed = torch.zeros_like(mask)
    return Measured(e, rounding_tolerance(fresh, pred), pending.age + 1, changed & mask, mask)


def one_step_prediction(objective, views, ctx, alpha, betas, mask):
    """(pred_views [E, R, R, K], pred_local [E, R]) one step ahead, noiseless."""
    b = torch.as_tensor(betas, dtype=views.dtype, device=views.device)
    b = b.reshape(-1)[:1]
    pred = predict(views, objective, *ctx, alpha=alpha, betas=b, horizon=1, mask=mask)
    pv = pred.views[1]
    pc = objective.prepare(*ctx, dtype=views.dtype) if hasattr(objective, "prepare") else tuple(ctx)
    loc = objective.kernel_expected_local(pv, *pc)  # [E, R(view), R]
    return pv, loc.diagonal(dim1=-2, dim2=-1)


class MeasureState(NamedTuple):
    """State of :class:`MeasuredPolicy`."""

    inner: object  # the wrapped policy's state
    stats: CalibrationStats  # [E, R, R, B]
    pending: object  # Pending | None: the last decision's predictions
    age: Tensor  # int64 [E, R, R]  iterations since the copy in use was fresh


class MeasuredPolicy(CommPolicy):
    """Measure the calibration of a planned policy's σ without changing any decision.

    At each decide it records ``i``'s noiseless one-step prediction and the σ of node
    ``(t = 1, τ = 1)`` of the table the wrapped policy returned; at the next decide it
    compares, for every reply that arrived, the fresh copy with that prediction (module
    docstring). The wrapped policy sees exactly the calls it would see unwrapped, so decisions,
    random draws and results are unchanged. Batched views ``[E, R, R, K]`` (one trial dim).

    Args:
        policy: a policy whose decisions carry ``sigma [E, R, R, T, T+1]`` (e.g.
            :class:`~torchcomm.comm.BeliefPlanner`, or ``FirstContact(BeliefPlanner(...))``).
        objective: the objective the planner models.
        alpha: the step size of the modelled update ``Q``.
        mask: optional valid-candidate mask, as the planner's.
        bins: staleness bins ``B``.

    Attributes: ``stats(state)`` returns the accumulated :class:`CalibrationStats`.
    """

    def __init__(self, policy: CommPolicy, objective, alpha: float, mask: Tensor | None = None, bins: int = TAU_BINS):
        self.policy, self.objective = policy, objective
        check_positive("alpha", alpha)
        self.alpha, self.mask, self.bins = float(alpha), mask, check_int("bins", bins, minimum=1)
        self.name = getattr(policy, "name", "policy")

    def __repr__(self) -> str:
        return f"MeasuredPolicy({self.policy!r})"

    def __getattr__(self, k):  # theta, horizon, ... of the wrapped planner
        if k == "policy":
            raise AttributeError(k)
        return getattr(self.policy, k)

    def init(self, views):
        check_tensor("views", views, min_dim=4, floating=True)
        if views.dim() != 4:
            raise ValueError(f"views: expected shape [E, R, R, K], got {tuple(views.shape)}")
        return MeasureState(self.policy.init(views), init_stats(views.shape[:-1], self.bins, device=views.device),
                             None, torch.zeros(views.shape[:-1], dtype=torch.int64, device=views.device))

    def stats(self, state) -> CalibrationStats:
        """The accumulated statistics; a :class:`RecordedStats` carrying the wrapped planner's own
        record when it has one (``planner_record(state)``, e.g. a budget planner's first actions)."""
        record = getattr(self.policy, "planner_record", None)
        rec = record(state.inner) if callable(record) else None
        if rec is None:
            return state.stats
        out = RecordedStats(*state.stats)
        out.planner = rec
        return out

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        stats = state.stats
        if state.pending is not None and bool(state.pending.delivered.any()):
            m = measure_replies(self.objective, state.pending, views, ctx)
            stats = update_stats(stats, m.e, state.pending.sigma, m.tau, m.mask, m.tol)
        d = self.policy.decide(state.inner, views, *ctx, betas=betas, generator=generator)
        if d.sigma is None:
            raise ValueError(f"policy: expected decisions with a sigma table, got none from {self.policy!r}")
        pv, loc = one_step_prediction(self.objective, views, ctx, self.alpha, betas, self.mask)
        s1 = d.sigma[..., 0, 1]
        return MemoDecision(d.requests, d.sigma, d.schedule, d.cost, d.advanced,
                            memo=(d, stats, pv, tuple(ctx), loc, s1))

    def observe(self, state, decision, delivered, views):
        d, stats, pv, ctx, loc, s1 = decision.memo
        inner = self.policy.observe(state.inner, d, delivered, views)
        pending = Pending(pv, ctx, loc, s1, s1, state.age, delivered)
        return MeasureState(inner, stats, pending, torch.where(delivered, 0, state.age + 1))
