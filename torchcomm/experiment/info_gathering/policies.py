"""The communication policy of a scenario (:func:`make_scenario_policy`), the pass-through wrappers that
measure it (:class:`FirstActionProbe`, :class:`TimedPolicy`) and the Dec-MCTS search options of a config."""

from __future__ import annotations

import math
import time

import torch

from torchcomm.comm import make_policy
from torchcomm.decmcts import FirstContact
from torchcomm.experiment.info_gathering.config import CALIBRATED_BELIEFS, CALIBRATED_VARIANTS, InfoGatheringConfig
from torchcomm.experiment.info_gathering.worlds import TrialBatch, prior_cover
from torchcomm.schedule import plan as _plan_schedule
from torchcomm.staleness import CalibratedPlanner
from torchcomm.staleness.plans import COVER_BINS, PlanPrior, direct_path_moments
from torchcomm.staleness.prior import solo_plan_covers, target_path_covers, walk_covers

__all__ = ["make_scenario_policy", "FirstActionProbe", "TimedPolicy", "search_options"]


def make_scenario_policy(name: str, cfg: InfoGatheringConfig, objective, theta, batch: "TrialBatch | None" = None):
    if name == "random":
        return make_policy("random", p=cfg.random_p)
    if name in ("planned", "greedy"):
        T = cfg.horizon if name == "planned" else 1
        if cfg.belief in CALIBRATED_BELIEFS:
            if batch is None:
                raise ValueError(f"batch: the {cfg.belief!r} belief needs the trials' batch for its prior, got None")
            p0 = prior_cover(cfg, batch)  # [E, R, D] -> every prior candidate covers p0: [E, R, K, D]
            pctx = (p0.unsqueeze(2).expand(*p0.shape[:2], cfg.num_candidates, p0.shape[-1]).contiguous(),)
            b = cfg.belief
            variant = dict(CALIBRATED_VARIANTS[b])
            if "budget_share" in variant:  # a budget: the config's target traffic, θ unused
                variant["budget_share"] = cfg.target_rate
                if "budget_iterations" in variant:  # a front-loaded budget spreads over this run's length
                    variant["budget_iterations"] = cfg.iterations
                theta = math.inf if theta is None else theta
            if "prior_kind" in variant:  # the reachable prior (§11): the walks whose mean is p0, one per walk
                variant["prior_walks"] = prior_walks(cfg, batch, variant.get("prior_plans", "walks"))
            pol = CalibratedPlanner(objective, T, theta, num_particles=cfg.particles, alpha=cfg.alpha,
                                    noise_scale=cfg.noise_scale, prior_ctx=pctx, **variant)
            return FirstContact(pol) if b == "calibrated_first_contact" else pol
        kw = dict(objective=objective, theta=theta, num_particles=cfg.particles, alpha=cfg.alpha,
                  noise_scale=cfg.noise_scale)
        if cfg.belief != "particles":  # the option is new: pass it only when asked for
            kw["belief"] = cfg.belief
        if name == "planned":
            kw["horizon"] = cfg.horizon
        return FirstContact(make_policy(name, **kw))
    return make_policy(name)


def prior_walks(cfg: InfoGatheringConfig, batch: "TrialBatch", plans: str = "walks") -> torch.Tensor:
    """bool ``[E, R, W, D]``: the ``cfg.prior_walks`` reachable plans of every robot — random walks whose
    mean cover is :func:`~torchcomm.experiment.info_gathering.worlds.prior_cover` (the same generator and
    draws), or (``plans="paths"``) direct paths to reachable targets drawn with that generator, or
    (``plans="solo"``) best solo plans under random views (beam width 32); ``"all_paths"`` / ``"learned"`` /
    ``"learned_paths"``: a :class:`~torchcomm.staleness.plans.PlanPrior` (:func:`direct_path_prior`; the last
    with the ``"paths"`` as its fallback); ``"learned_prior"`` / ``"learned_scaled"``: the learned model with its
    rates as a posterior around the direct paths' (one plan's weight), or rescaled per teammate
    (docs/belief_learned_early.md)."""
    g = batch.graph
    if plans in ("all_paths", "learned"):  # §13: every direct path's moments (and the learned cover model)
        return direct_path_prior(batch, bins=COVER_BINS if plans == "learned" else 0)
    if plans == "learned_paths":  # §13: the learned cover model, before any reply the sampled direct paths
        return direct_path_prior(batch, bins=COVER_BINS)._replace(fallback=prior_walks(cfg, batch, "paths"))
    if plans == "learned_prior":  # docs/belief_learned_early.md: the learned rates as a posterior, one plan at the direct paths
        return direct_path_prior(batch, bins=COVER_BINS)._replace(prior_weight=1.0)
    if plans == "learned_scaled":  # docs/belief_learned_early.md §4: each teammate's direct paths rescaled to the heard plans' size
        return direct_path_prior(batch, bins=COVER_BINS)._replace(shape="scaled")
    gen = torch.Generator(device=batch.weights.device).manual_seed(cfg.prior_seed())
    if plans == "paths":
        if batch.shared:
            return target_path_covers(g.succ, g.edge_len, g.vertex_cover, batch.roots, batch.budget,
                                      walks=cfg.prior_walks, generator=gen)
        # generated worlds: each world's own graph (the stacked graph's Bellman-Ford would run over every world)
        out = []
        for e, w in enumerate(batch.worlds):
            el = w.edge_len.to(device=batch.weights.device, dtype=g.edge_len.dtype)
            out.append(target_path_covers(w.succ.to(el.device), el, w.vertex_cover.to(el.device),
                                          batch.roots[e:e + 1] - batch.offset[e], batch.budget[e:e + 1],
                                          walks=cfg.prior_walks, generator=gen))
        return torch.cat(out)
    if plans == "solo":
        return solo_plan_covers(g, batch.roots, batch.budget, batch.weights, walks=cfg.prior_walks, beam_width=32,
                                max_depth=cfg.depth, generator=gen)
    return walk_covers(g.succ, g.edge_len, g.vertex_cover, batch.roots, batch.budget, walks=cfg.prior_walks,
                       max_depth=cfg.depth,
                       generator=torch.Generator(device=batch.weights.device).manual_seed(cfg.prior_seed()))


def direct_path_prior(batch: "TrialBatch", bins: int = 0) -> PlanPrior:
    """The :class:`~torchcomm.staleness.plans.PlanPrior` of every direct path of every robot (one trial's
    moments shared by all when the trials are one world's; else each world on its own graph)."""
    g = batch.graph
    if batch.shared:
        return direct_path_moments(g.succ, g.edge_len, g.vertex_cover, batch.roots[:1], batch.budget[:1], bins=bins)
    parts = []
    for e, w in enumerate(batch.worlds):
        el = w.edge_len.to(device=batch.weights.device, dtype=g.edge_len.dtype)
        parts.append(direct_path_moments(w.succ.to(el.device), el, w.vertex_cover.to(el.device),
                                         batch.roots[e:e + 1] - batch.offset[e], batch.budget[e:e + 1], bins=bins))
    return PlanPrior(*(torch.cat(x) for x in zip(*(p[:4] for p in parts))), bins)


class FirstActionProbe:
    """Pass-through: counts, over off-diagonal pair-iterations, how often the horizon-``T`` DP's
    first action differs from the ``T = 1`` DP (greedy) on the first row of the same σ table."""

    def __init__(self, policy, theta):
        self.policy, self.theta = policy, theta
        self.differ, self.pairs = 0, 0
        self.horizon = getattr(policy, "horizon", None)

    def init(self, views):
        return self.policy.init(views)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        d = self.policy.decide(state, views, *ctx, betas=betas, generator=generator)
        if d.sigma is not None and d.schedule is not None:
            R = views.shape[-2]
            off = ~torch.eye(R, dtype=torch.bool, device=views.device)
            if d.sigma.shape[-2] > 1:
                g, _ = _plan_schedule(d.sigma[..., :1, :2], self.theta)
                self.differ += int(((g[..., 0] != d.schedule[..., 0]) & off).sum())
            self.pairs += int(off.sum()) * (d.requests.numel() // (R * R))
        return d

    def observe(self, state, decision, delivered, views):
        return self.policy.observe(state, decision, delivered, views)

    def record(self) -> dict:
        return {"n_differ": self.differ, "n_pair_iterations": self.pairs,
                "rate": self.differ / self.pairs if self.pairs else None}


class TimedPolicy:
    """Adds the time of ``decide`` to ``self.seconds`` (the comm planner's share)."""

    def __init__(self, policy):
        self.policy, self.seconds = policy, 0.0

    def __getattr__(self, k):
        return getattr(self.policy, k)

    def init(self, views):
        return self.policy.init(views)

    def decide(self, *a, **k):
        t = time.perf_counter()
        try:
            return self.policy.decide(*a, **k)
        finally:
            self.seconds += time.perf_counter() - t

    def observe(self, *a, **k):
        return self.policy.observe(*a, **k)


def search_options(cfg: InfoGatheringConfig) -> dict:
    """The Dec-MCTS search-strength keyword arguments of ``cfg`` (only those it sets)."""
    out = {}
    if cfg.rollout != "uniform":
        out.update(rollout=cfg.rollout, rollout_temperature=cfg.rollout_temperature, rollout_epsilon=cfg.rollout_epsilon)
    if cfg.normalise_uct:
        out["normalise_uct"] = True
    if cfg.candidates != "mean":
        out["candidates"] = cfg.candidates
    return out
