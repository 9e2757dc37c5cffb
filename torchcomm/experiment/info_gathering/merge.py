"""Merging the sweep's chunks of one information-gathering point (:func:`merge_info_gathering`):
trial-weighted means, pooled stds, per-trial lists concatenated, σ-calibration sums added, the
claims recomputed on the merged numbers; and a chunk's deterministic run name (:func:`ig_name`).
"""

from __future__ import annotations

import json

import torch

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.errors import SweepError
from torchcomm.experiment.info_gathering.claims import compute_claims
from torchcomm.experiment.info_gathering.results import ScenarioResult
from torchcomm.experiment.stats import pooled_std_n1, sum_tree, weighted_mean

__all__ = ["merge_info_gathering", "ig_name", "merge_sigma_calibration"]


def merge_info_gathering(results: list, trials: list, cfg) -> dict:
    """Merge information-gathering chunk results (``InfoGatheringResults.to_dict()``).

    Chunks hold consecutive trial ranges (``trial_offset`` = the first: the big run's
    worlds). Per scenario: curves and rates are trial-weighted means, ``*_std`` pooled
    sample stds, the ``*_by_trial`` lists and ``overlap`` are concatenated in trial order,
    ``example_paths`` come from the chunk holding ``example_trial``, times are summed. Every
    chunk calibrates θ on the same calibration worlds and streams (hashed sub-seeds of the
    point's seed, independent of the chunk), so the chunks' θ are the big run's; the merged
    ``theta`` is the trial-weighted mean (equal to each) and ``calibration[s]["chunks"]``
    keeps every chunk's calibration. The claims are recomputed on the merged numbers.
    """
    if len(results) == 1:
        return results[0]
    first = results[0]
    for key in ("counts", "count_iterations"):
        if any(r[key] != first[key] for r in results):
            raise SweepError(f"info_gathering merge: chunks differ in {key!r}")
    names = [list(r["scenarios"]) for r in results]
    if any(n != names[0] for n in names):
        raise SweepError(f"info_gathering merge: chunks have different scenarios: {names}")
    starts = [sum(trials[:k]) for k in range(len(trials))]
    holder = next(k for k, (a, n) in enumerate(zip(starts, trials)) if a <= cfg.example_trial < a + n)
    scen = {}
    for s in names[0]:
        parts = [r["scenarios"][s] for r in results]
        row = {"name": s}
        thetas = [p["theta"] for p in parts]
        row["theta"] = None if None in thetas else (thetas[0] if len(set(thetas)) == 1 else weighted_mean(thetas, trials))
        row["comm_rate"] = weighted_mean([p["comm_rate"] for p in parts], trials)
        for m in ("reward_percent", "reward_percent_curve"):
            row[f"{m}_mean"] = weighted_mean([p[f"{m}_mean"] for p in parts], trials)
            row[f"{m}_std"] = pooled_std_n1([p[f"{m}_mean"] for p in parts], [p[f"{m}_std"] for p in parts], trials)
        for key in ("request_rates", "delivered_rates", "requests_per_iteration"):
            row[key] = weighted_mean([p[key] for p in parts], trials)
        for key in ("request_rates_by_trial", "reward_percent_final_by_trial"):  # [E, ...]: trials first
            row[key] = [x for p in parts for x in p[key]]
        if "reward_percent_by_trial" in parts[0]:  # [counts][E]: trials second
            row["reward_percent_by_trial"] = [[x for p in parts for x in p["reward_percent_by_trial"][j]]
                                              for j in range(len(parts[0]["reward_percent_by_trial"]))]
        row["example_paths"] = parts[holder]["example_paths"]
        if "sigma_calibration" in parts[0]:  # planned / greedy: the calibration sums add up
            row["sigma_calibration"] = merge_sigma_calibration([p.get("sigma_calibration") for p in parts])
        row["time_s"] = sum_tree([p["time_s"] for p in parts])
        extra = set(parts[0]) - set(row)
        if extra:
            raise SweepError(f"info_gathering merge: unknown scenario fields {sorted(extra)}")
        scen[s] = {k: row[k] for k in parts[0]}  # the field order of ScenarioResult
    calibration = {}
    for s in dict.fromkeys(k for r in results for k in r["calibration"]):
        chunks = [r["calibration"].get(s) for r in results]
        calibration[s] = {"theta": scen[s]["theta"] if s in scen else None, "chunks": chunks}
        if s in scen:
            calibration[s]["evaluation_rate"] = scen[s]["comm_rate"]
            calibration[s]["within_tolerance"] = abs(scen[s]["comm_rate"] - cfg.target_rate) <= cfg.rate_tolerance
    overlap = [x for r in results for x in r["overlap"]]
    try:
        objs = {k: ScenarioResult.from_dict(v) for k, v in scen.items()}
        claims = _log.to_jsonable(compute_claims(cfg, objs, torch.tensor(overlap, dtype=torch.float64)))
        claims = json.loads(json.dumps(claims, allow_nan=False))
    except (AttributeError, TypeError, KeyError, ValueError):  # the claims helper changed: keep the chunks'
        claims = {"chunks": [r["claims"] for r in results]}
    extra = set(first) - {"experiment", "run_name", "config", "counts", "count_iterations", "scenarios",
                          "calibration", "overlap", "claims", "timing", "environment"}
    if extra:
        raise SweepError(f"info_gathering merge: unknown result fields {sorted(extra)}")
    timing = sum_tree([r.get("timing", {}) for r in results])
    timing["chunks"] = len(results)
    return {"experiment": first.get("experiment", "info_gathering"), "run_name": ig_name(cfg),
            "config": _config.to_dict(cfg), "counts": first["counts"], "count_iterations": first["count_iterations"],
            "scenarios": scen, "calibration": calibration, "overlap": overlap, "claims": claims, "timing": timing,
            "environment": first.get("environment", {})}


def merge_sigma_calibration(parts: list):
    """Merge the chunks' ``sigma_calibration`` records (None for scenarios that measure nothing):
    the per-τ sums add, the summary is recomputed; the first-action counts add."""
    if all(p is None for p in parts):
        return None
    if any(p is None for p in parts):
        raise SweepError("info_gathering merge: some chunks have a sigma_calibration record and some do not")
    from torchcomm.staleness import merge_calibration_records

    try:
        out = merge_calibration_records(parts)
    except ValueError as e:
        raise SweepError(f"info_gathering merge: sigma_calibration: {e}") from None
    fa = [p.get("first_action") for p in parts]
    if all(f is not None for f in fa):
        d, n = sum(f["n_differ"] for f in fa), sum(f["n_pair_iterations"] for f in fa)
        out["first_action"] = {"n_differ": d, "n_pair_iterations": n, "rate": d / n if n else None}
    return out


def ig_name(cfg) -> str:
    """Deterministic run name of a chunk (no date)."""
    return f"info_gathering_{cfg.scenario}_{_config.config_hash(cfg)}"


# the old private names, kept as aliases this session (issue #10: no private name imported across modules)
_merge_sigma_calibration = merge_sigma_calibration
