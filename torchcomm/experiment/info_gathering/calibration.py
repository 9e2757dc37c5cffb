"""θ calibration of ``planned`` / ``greedy`` to the target communication rate: a batched G-ary
search in ``log θ`` on calibration trials disjoint from the evaluation (:func:`calibrate`)."""

from __future__ import annotations

import math
import time

import torch

from torchcomm.experiment.info_gathering.config import InfoGatheringConfig
from torchcomm.experiment.info_gathering.scenario import trial_rates, run_scenario
from torchcomm.experiment.info_gathering.worlds import TrialBatch

__all__ = ["calibrate"]


def calibrate(cfg: InfoGatheringConfig, name: str, worlds, *, bar=None, log=None) -> dict:
    """Calibrate θ of ``planned`` / ``greedy`` to ``cfg.target_rate`` on ``worlds``.

    Batched G-ary search in ``log θ`` (module docstring). Returns ``{"theta", "rate",
    "history": [[theta, rate], ...], "time_s"}`` where ``rate`` is the interpolated
    estimate at ``theta``.
    """
    t_start = time.perf_counter()
    dtype, dev = getattr(torch, cfg.dtype), torch.device(cfg.device)
    # the paper protocol calibrates on its one environment, C trials with search and policy streams
    # of their own (hashed sub-seeds "calibration/<name>/..."); the worlds protocol on C worlds
    # disjoint from the evaluation worlds
    per = cfg.calibration_trials if cfg.protocol == "paper" else None
    G, C = cfg.calibration_grid, len(worlds) * (per or 1)
    batch = TrialBatch(worlds, G, dtype, dev, trials=per)
    lo, hi = math.log(cfg.theta_bracket[0]), math.log(cfg.theta_bracket[1])
    history = []
    target = cfg.target_rate
    r_lo, r_hi = None, None  # rates at the bracket ends (unknown for the initial bracket)
    for rnd in range(cfg.calibration_rounds):
        logs = [lo + (hi - lo) * (g + 1) / (G + 1) for g in range(G)]
        thetas = torch.tensor([math.exp(x) for x in logs], dtype=dtype, device=dev)
        theta = thetas.repeat_interleave(C).view(G * C, 1, 1)
        _, res, _, _ = run_scenario(cfg, batch, name, theta, cfg.calibration_policy_seed(name, rnd), bar=bar,
                                    share=G, search_seed=cfg.calibration_search_seed(name))
        rates = trial_rates(res).view(G, C).mean(1).tolist()
        for x, r in zip(logs, rates):
            history.append([math.exp(x), r])
        if log is not None:
            log(f"calibration {name} round {rnd}: " + ", ".join(f"θ={math.exp(x):.3g}→{r:.3f}" for x, r in zip(logs, rates)))
        pts = [(lo, r_lo)] + list(zip(logs, rates)) + [(hi, r_hi)]
        # rate decreases with θ: first adjacent pair with rate(left) >= target >= rate(right)
        k = next((k for k in range(len(pts) - 1)
                  if (pts[k][1] is None or pts[k][1] >= target) and (pts[k + 1][1] is None or pts[k + 1][1] <= target)
                  and (pts[k][1] is not None or pts[k + 1][1] is not None)), None)
        if k is None:  # not monotone on this grid: take the point nearest the target
            best = min(zip(logs, rates), key=lambda p: abs(p[1] - target))
            k = pts.index(best)
            k = min(k, len(pts) - 2)
        (lo, r_lo), (hi, r_hi) = pts[k], pts[k + 1]
    if r_lo is not None and r_hi is not None and r_lo != r_hi:
        x = lo + (hi - lo) * (r_lo - target) / (r_lo - r_hi)
        rate = target
    elif r_lo is None:
        x, rate = hi, r_hi
    elif r_hi is None:
        x, rate = lo, r_lo
    else:
        x, rate = 0.5 * (lo + hi), r_lo
    theta = math.exp(x)
    # an end of the initial bracket never evaluated: the target lies outside theta_range
    at_edge = r_lo is None or r_hi is None
    if at_edge and log is not None:
        log(f"calibration {name}: target {target} not bracketed inside the θ range {cfg.theta_bracket}; widen it")
    # verify: the calibrated θ on the calibration worlds alone (C trials, cheap)
    _, res, _, _ = run_scenario(cfg, TrialBatch(worlds, 1, dtype, dev, trials=per), name, theta,
                                cfg.calibration_policy_seed(name, cfg.calibration_rounds), bar=bar,
                                search_seed=cfg.calibration_search_seed(name))
    verified = float(trial_rates(res).mean())
    if log is not None:
        log(f"calibration {name}: θ = {theta:.3g}, interpolated rate {rate:.3f}, verified {verified:.3f}")
    return {"theta": theta, "rate": rate, "verified_rate": verified, "at_range_edge": at_edge, "history": history,
            "calibration_seeds": [w.seed for w in worlds],
            "calibration_search_seed": cfg.calibration_search_seed(name),
            "calibration_planner_seeds": [cfg.calibration_policy_seed(name, r) for r in range(cfg.calibration_rounds + 1)],
            "evaluation_planner_seed": cfg.search_seed(), "protocol": cfg.protocol, "trials": C,
            "time_s": time.perf_counter() - t_start}
