"""The chain game's planned policies: today's planner or a calibrated variant (:func:`planned_policy`),
a budget variant's chain-game keywords (:func:`chain_budget_variant`) and the pass-through first-action
counter of ``paired`` runs (:class:`FirstActionCount`, :func:`first_action_record`).

Example:
    >>> from torchcomm.objectives import Chain
    >>> cfg = ChainGameConfig(calibrated=True, calibrated_variant="calibrated_budget_first_contact")
    >>> pol = planned_policy(cfg, Chain(4, 4), 0.2)   # a budget variant: the number is its share
    >>> pol.budget_share, pol.unheard_sigma, pol.theta
    (0.2, None, inf)
"""

from __future__ import annotations

import math

import torch

from torchcomm.comm import make_policy
from torchcomm.experiment.chain_game.config import ChainGameConfig

__all__ = ["planned_policy", "chain_budget_variant", "FirstActionCount", "first_action_record", "NEVER_HEARD"]

#: The :class:`~torchcomm.staleness.CalibratedPlanner` keywords that act only on never-heard teammates
#: (dropped in the chain game, where every copy starts at the true ``q0``).
NEVER_HEARD = ("unheard_sigma", "unheard_floor")


def planned_policy(cfg: ChainGameConfig, objective, theta):
    """The sweep's policy: today's planner (measured if ``cfg.calibration``) or the calibrated one."""
    from torchcomm.staleness import CALIBRATED_VARIANTS, CalibratedPlanner, MeasuredPolicy

    if cfg.calibrated:
        # every chain-game copy starts at the true q0: no teammate is never heard, so the never-heard
        # keywords would only spend first requests on non-neighbours, whose σ is 0 (particles_floor's
        # first contact did exactly that: 1 request per non-neighbour pair and trial)
        variant = {k: v for k, v in CALIBRATED_VARIANTS[cfg.calibrated_variant].items() if k not in NEVER_HEARD}
        if "budget_share" in variant:  # theta is the share here (budget_sweep)
            variant = chain_budget_variant(cfg, variant, theta)
            theta = math.inf
        return CalibratedPlanner(objective, cfg.horizon, theta, num_particles=cfg.particles, alpha=cfg.alpha,
                                 noise_scale=cfg.noise_scale, **variant)
    kw = dict(objective=objective, horizon=cfg.horizon, theta=theta, num_particles=cfg.particles, alpha=cfg.alpha,
              noise_scale=cfg.noise_scale)
    if cfg.belief != "particles":
        kw["belief"] = cfg.belief
    policy = make_policy("planned", **kw)
    return MeasuredPolicy(policy, objective, cfg.alpha) if cfg.calibration else policy


def chain_budget_variant(cfg: ChainGameConfig, variant: dict, share: float) -> dict:
    """A budget row's :class:`~torchcomm.staleness.CalibratedPlanner` keywords in the chain game:
    the sweep's ``share``; ``budget_iterations`` (front-loaded rows) = the config's iterations; the
    never-heard keywords dropped (every chain-game copy starts at the true ``q0``: no teammate is
    never heard, so ``unheard_sigma`` would only spend first requests on non-neighbours whose σ is 0)."""
    out = {k: v for k, v in variant.items() if k not in NEVER_HEARD}
    out["budget_share"] = float(share)
    if "budget_iterations" in out:
        out["budget_iterations"] = cfg.iterations
    return out


class FirstActionCount:
    """Pass-through (``paired``): per trial, the off-diagonal pair-iterations where the θ rule's
    horizon-``T`` schedule starts differently from the ``T = 1`` rule on the first row of the same
    σ table (``counts [E]``, ``pairs [E]``). Changes no decision and no random draw."""

    def __init__(self, policy, theta):
        self.policy, self.theta, self.counts, self.pairs = policy, theta, None, 0

    def __getattr__(self, k):
        return getattr(self.policy, k)

    def init(self, views):
        return self.policy.init(views)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        from torchcomm.schedule import plan

        d = self.policy.decide(state, views, *ctx, betas=betas, generator=generator)
        R = views.shape[-2]
        off = ~torch.eye(R, dtype=torch.bool, device=views.device)
        if d.sigma is not None and d.schedule is not None and d.sigma.shape[-2] > 1:
            g, _ = plan(d.sigma[..., :1, :2], self.theta)
            c = ((g[..., 0] != d.schedule[..., 0]) & off).sum((-1, -2)).double()
            self.counts = c if self.counts is None else self.counts + c
        self.pairs += R * (R - 1)
        return d

    def observe(self, state, decision, delivered, views):
        return self.policy.observe(state, decision, delivered, views)


def first_action_record(differ, pairs: int) -> dict:
    """``{"n_differ", "n_pair_iterations", "rate"}`` over a row's trials (``differ`` ``[n]`` or None)."""
    d = 0.0 if differ is None else float(differ.sum())
    p = pairs * (1 if differ is None else differ.numel())
    return {"n_differ": int(round(d)), "n_pair_iterations": int(p), "rate": d / p if p else None}
