"""One scenario over a batch of trials: the Dec-MCTS team under one communication policy
(:func:`run_scenario`), its delivered rates, its plans' solo values and its :class:`ScenarioResult`."""

from __future__ import annotations

import sys
import time

import torch

from torchcomm.decmcts import DecMCTS, TrialCoverage, plan_reward
from torchcomm.experiment.info_gathering.config import InfoGatheringConfig
from torchcomm.experiment.info_gathering.policies import (FirstActionProbe, TimedPolicy, make_scenario_policy,
                                                          search_options)
from torchcomm.experiment.info_gathering.results import ScenarioResult
from torchcomm.experiment.info_gathering.worlds import TrialBatch
from torchcomm.staleness import MeasuredPolicy, calibration_record
from torchcomm.team import run_team

__all__ = ["run_scenario", "trial_rates", "plan_solo", "scenario_result"]


def _planner_class():
    """The planner class the runs build: ``DecMCTS``, looked up on the package, so that setting
    ``torchcomm.experiment.info_gathering.DecMCTS`` (``scripts/info_ablation.py`` does, to pass a
    variant's keywords) still swaps it as it did when the experiment was one module."""
    return getattr(sys.modules.get(__package__), "DecMCTS", DecMCTS)


def run_scenario(cfg: InfoGatheringConfig, batch: TrialBatch, name: str, theta, policy_seed: int, bar=None,
                 share: int = 1, measure: dict | None = None, *, search_seed: int | None = None):
    """One scenario over a batch of trials: (reward [I, E] fraction, TeamResult, planner, timing).

    ``policy_seed`` seeds the policy's and channel's generator, ``search_seed`` the tree
    searches' (default :meth:`InfoGatheringConfig.search_seed`, the evaluation's).

    ``measure``: a dict to fill with ``"sigma_calibration"`` — planned / greedy are then run
    inside :class:`~torchcomm.staleness.MeasuredPolicy` and a first-action counter, which
    change no decision and no random draw (tested)."""
    dev = batch.weights.device
    objective = TrialCoverage(batch.weights)
    planner = _planner_class()(batch.graph, batch.roots, batch.budget, objective, iterations=cfg.iterations,
                                 alpha=cfg.alpha, **cfg.decmcts_kwargs(depth=cfg.depth), share_draws=share,
                                 generator=torch.Generator(device=dev).manual_seed(
                                     cfg.search_seed() if search_seed is None else search_seed),
                                 **search_options(cfg))
    timed = policy = TimedPolicy(make_scenario_policy(name, cfg, objective, theta, batch))
    measured = probe = None
    if measure is not None and name in ("planned", "greedy"):
        measured = MeasuredPolicy(timed, objective, cfg.alpha)
        policy = probe = FirstActionProbe(measured, theta)
    T = cfg.horizon if name == "planned" else 1
    q0, ctx = planner.initial()
    rewards = []

    def cb(n, state, u, req, dl):
        rewards.append(plan_reward(state.q, state.own_ctx[0], batch.weights))

    t0 = time.perf_counter()
    res = run_team(objective, q0, policy, iterations=cfg.iterations, local_step=planner.local_step,
                   beta_schedule=cfg.beta.schedule(), horizon=T,
                   own_ctx=ctx, callback=cb, progress=bar,
                   generator=torch.Generator(device=dev).manual_seed(policy_seed))
    timing = {"run_s": time.perf_counter() - t0, "search_s": planner.timing["search_s"],
              "select_update_s": planner.timing["select_s"] + planner.timing["update_s"], "planner_s": timed.seconds}
    if measured is not None:
        rec = calibration_record(measured.stats(res.final.comm))
        rec["first_action"] = probe.record()
        budget_fa = (rec.get("planner") or {}).get("budget_first_action")
        if budget_fa is not None:  # a budget plan has no θ-rule schedule: its own record (horizon vs one step)
            rec["first_action"] = {**budget_fa, "source": "budget plan"}
        measure["sigma_calibration"] = rec
    return torch.stack(rewards), res, planner, timing


def trial_rates(res, mask=None):
    """Delivered rate per trial ``[E]``."""
    I, E, R, _ = res.delivered.shape
    return res.delivered.double().sum((0, 2, 3)) / (R * (R - 1) * I)


def plan_solo(planner: DecMCTS, q: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``[E, R]`` fraction of the total weight robot ``i``'s argmax plan covers alone."""
    k = q.argmax(-1)  # [E, R]
    cover = planner.state.cover.view(planner.E, planner.R, planner.K, -1)
    c = cover.gather(2, k[..., None, None].expand(*k.shape, 1, cover.shape[-1])).squeeze(2).to(weights.dtype)
    return ((c * weights[:, None, :]).sum(-1) / weights.sum(-1, keepdim=True)).double().cpu()


def scenario_result(cfg, name, theta, reward, res, planner, timing, batch=None) -> ScenarioResult:
    pct = 100 * reward.double().cpu()  # [I, E]
    I, E = pct.shape
    std = pct.std(1) if E > 1 else torch.zeros(I, dtype=torch.float64)
    idx = [n - 1 for n in cfg.count_iterations]
    req = res.requests.double().cpu()
    dl = res.delivered.double().cpu()
    plans = planner.plans(res.final.q)[cfg.example_trial]
    if batch is not None:
        off = batch.offset[cfg.example_trial]
    else:
        off = cfg.example_trial * (planner.graph.succ.shape[0] // planner.E)
    plans = torch.where(plans >= 0, plans - off, plans)
    return ScenarioResult(
        name=name, theta=None if theta is None else float(theta),
        comm_rate=float(res.comm_rate),
        reward_percent_mean=pct.mean(1)[idx].tolist(), reward_percent_std=std[idx].tolist(),
        reward_percent_curve_mean=pct.mean(1).tolist(), reward_percent_curve_std=std.tolist(),
        request_rates=req.mean((0, 1)).tolist(), delivered_rates=dl.mean((0, 1)).tolist(),
        requests_per_iteration=req.sum((-1, -2)).mean(1).tolist(),
        request_rates_by_trial=req.mean(0).tolist(),
        reward_percent_final_by_trial=pct[-1].tolist(),
        reward_percent_by_trial=pct[idx].tolist(),
        example_paths=[[v for v in p if v >= 0] for p in plans.tolist()],
        time_s=timing)
