"""The ``centralised`` / ``independent`` reference rows (:mod:`torchcomm.centralised`): the
coordination potential's two bounds, with their beam-width convergence check."""

from __future__ import annotations

import dataclasses
import time

import torch

from torchcomm.experiment.info_gathering.config import InfoGatheringConfig
from torchcomm.experiment.info_gathering.results import ScenarioResult
from torchcomm.experiment.info_gathering.worlds import TrialBatch

__all__ = ["run_references", "REFERENCE_CONVERGED_POINTS"]

#: the reference beam search counts as converged when doubling its width changes the mean by less
#: than this many points (the sweep merge re-decides it with the same number)
REFERENCE_CONVERGED_POINTS = 0.3


def run_references(cfg: InfoGatheringConfig, batch: TrialBatch, *, log=None) -> dict:
    """The ``centralised`` / ``independent`` rows (:mod:`torchcomm.centralised`) of ``batch``.

    A reference plans once with full knowledge: its reward is the same after every iteration
    (a flat row), its communication rate is not defined (``None``). With ``reference_check``
    the references are recomputed at twice the beam width (``convergence``: the reward
    change in points; converged when < 0.3).

    Returns:
        ``{"scenarios": {name: ScenarioResult dict}, "solo_fraction": [E][R] (independent's
        best solo values), "beam_width", "max_depth", "convergence": {...}}``.
    """
    from torchcomm import centralised as C

    # the paper protocol's trials share one world: plan it once and repeat the rows
    one = batch.shared
    E = 1 if one else batch.E
    roots, budget, weights = batch.roots[:E], batch.budget[:E], batch.weights[:E]
    out = {"scenarios": {}, "beam_width": cfg.reference_beam_width, "max_depth": cfg.depth}
    fns = {"centralised": C.centralised, "independent": C.independent}
    conv = {}
    I = cfg.iterations
    idx = [n - 1 for n in cfg.count_iterations]
    R = cfg.robots
    for name in cfg.references:
        t = time.perf_counter()
        plan = fns[name](batch.graph, roots, budget, weights, beam_width=cfg.reference_beam_width, max_depth=cfg.depth)
        dt = time.perf_counter() - t
        pct = (100 * plan.reward.double().cpu()).expand(batch.E) if one else 100 * plan.reward.double().cpu()
        if cfg.reference_check:
            t2 = time.perf_counter()
            p2 = fns[name](batch.graph, roots, budget, weights, beam_width=2 * cfg.reference_beam_width,
                           max_depth=cfg.depth)
            d = 100 * (p2.reward.double().cpu() - plan.reward.double().cpu())
            conv[name] = {"beam_width_2x": 2 * cfg.reference_beam_width, "mean_change_points": float(d.mean()),
                          "max_abs_change_points": float(d.abs().max()),
                          "reward_percent_2x_mean": float(100 * p2.reward.double().mean()),
                          "converged": bool(abs(float(d.mean())) < REFERENCE_CONVERGED_POINTS), "time_s": time.perf_counter() - t2}
        if name == "independent":
            so = plan.solo.double().cpu()
            out["solo_fraction"] = (so.expand(batch.E, -1) if one else so).tolist()
        ex = plan.paths[0 if one else cfg.example_trial].cpu()
        off = batch.offset[cfg.example_trial]
        ex = torch.where(ex >= 0, ex - off, ex)
        m, sd = float(pct.mean()), float(pct.std()) if batch.E > 1 else 0.0
        zeros = [[0.0] * R for _ in range(R)]
        out["scenarios"][name] = dataclasses.asdict(ScenarioResult(
            name=name, theta=None, comm_rate=None,
            reward_percent_mean=[m] * len(idx), reward_percent_std=[sd] * len(idx),
            reward_percent_curve_mean=[m] * I, reward_percent_curve_std=[sd] * I,
            request_rates=zeros, delivered_rates=zeros, requests_per_iteration=[0.0] * I,
            request_rates_by_trial=[zeros] * batch.E, reward_percent_final_by_trial=pct.tolist(),
            reward_percent_by_trial=[pct.tolist()] * len(idx),
            example_paths=[[v for v in p if v >= 0] for p in ex.tolist()],
            time_s={"run_s": dt, "search_s": 0.0, "select_update_s": 0.0, "planner_s": 0.0}))
        if log is not None:
            log(f"{name}: {m:.1f}% (beam width {cfg.reference_beam_width}) in {dt:.1f} s"
                + (f"; 2x beam: {conv[name]['mean_change_points']:+.2f} points" if name in conv else ""))
    out["convergence"] = conv
    return out
