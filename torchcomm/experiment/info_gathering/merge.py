"""Merging the sweep's chunks of one information-gathering point (:func:`merge_info_gathering`):
trial-weighted means, pooled stds, per-trial lists concatenated, σ-calibration sums added, the
claims recomputed on the merged numbers (:func:`merge_claims`: with ``none``'s own-view measures
and the references' solo paths, so a merged point has every claim an unchunked run has); and a
chunk's deterministic run name (:func:`ig_name`).
"""

from __future__ import annotations

import json
import math

import torch

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.errors import SweepError
from torchcomm.experiment.info_gathering.claims import compute_claims, solo_target
from torchcomm.experiment.info_gathering.references import REFERENCE_CONVERGED_POINTS  # re-exported (the same rule)
from torchcomm.experiment.info_gathering.results import ScenarioResult
from torchcomm.experiment.stats import pooled_std_n1, sum_tree, weighted_mean

__all__ = ["merge_info_gathering", "ig_name", "merge_sigma_calibration", "merge_claims", "merge_own_view",
           "merge_references", "merge_solo_ratios", "REFERENCE_CONVERGED_POINTS"]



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
    chunk_claims = [r["claims"] for r in results]
    own_view = merge_own_view([c.get("none_own_view") for c in chunk_claims])  # SweepError: mixed chunks
    references = merge_references([c.get("references") for c in chunk_claims], trials)
    try:
        objs = {k: ScenarioResult.from_dict(v) for k, v in scen.items()}
        claims = merge_claims(cfg, objs, torch.tensor(overlap, dtype=torch.float64), chunk_claims,
                              own_view=own_view, references=references)
        claims = json.loads(json.dumps(_log.to_jsonable(claims), allow_nan=False))
    except SweepError:
        raise
    except (AttributeError, TypeError, KeyError, ValueError):  # the claims helper changed: keep the chunks'
        claims = {"chunks": chunk_claims}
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


def merge_claims(cfg, scen: dict, overlap: torch.Tensor, chunk_claims: list, *, own_view=None,
                 references=None) -> dict:
    """The claims of a merged point, with the keys (in the order) of an unchunked run's.

    :func:`~torchcomm.experiment.info_gathering.claims.compute_claims` on the merged scenarios
    and overlaps, given ``none``'s own-view measures and the references' solo paths of all
    trials (:func:`merge_own_view`, :func:`merge_references`: the chunks' per-trial lists in
    trial order), so ``strength.none_own_view_ratio`` / ``none_own_view_ceiling`` are those of
    all trials. The per-scenario solo ratios (``strength.<s>_solo_ratio``), whose per-trial
    plans ``results.json`` does not keep, are pooled from the chunks' summaries
    (:func:`merge_solo_ratios`).

    Args:
        cfg: the point's config.
        scen: ``{name: ScenarioResult}`` merged.
        overlap: ``[E, R, R]`` the merged reachable overlaps.
        chunk_claims: the chunks' ``claims`` in chunk (trial) order.
        own_view: :func:`merge_own_view` of the chunks (``None``: not measured).
        references: :func:`merge_references` of the chunks (``None``: no references ran).
    """
    solo = references.get("solo_fraction") if references else None
    claims = compute_claims(cfg, scen, overlap, reference_solo=solo, own_view=own_view)
    claims["strength"].update(merge_solo_ratios([c.get("strength") or {} for c in chunk_claims]))
    if references is not None:
        claims["references"] = references
    first = chunk_claims[0]
    claims["strength"] = _in_order(claims["strength"], first.get("strength") or {})
    return _in_order(claims, first)


def _in_order(d: dict, like: dict) -> dict:
    """``d`` with the keys that ``like`` has first, in ``like``'s order (the rest after)."""
    return {**{k: d[k] for k in like if k in d}, **{k: v for k, v in d.items() if k not in like}}


def merge_solo_ratios(strengths: list) -> dict:
    """Pool the chunks' ``<s>_solo_ratio`` summaries (``{mean, min, n}`` over a chunk's robots and
    trials) into those of all trials: the ``n``-weighted mean, the least min, the summed ``n``;
    and ``none_solo_target`` on the pooled ``none`` ratio. A ratio some chunks lack is an error.

    Example:
        >>> a = {"none_solo_ratio": {"mean": 1.0, "min": 0.9, "n": 2}}
        >>> b = {"none_solo_ratio": {"mean": 0.7, "min": 0.7, "n": 1}}
        >>> m = merge_solo_ratios([a, b])
        >>> round(m["none_solo_ratio"]["mean"], 12), m["none_solo_ratio"]["min"], m["none_solo_target"]["holds"]
        (0.9, 0.7, False)
    """
    keys = [k for k in strengths[0] if k.endswith("_solo_ratio")]
    if any([k for k in s if k.endswith("_solo_ratio")] != keys for s in strengths):
        raise SweepError(f"info_gathering merge: chunks differ in their solo ratios: "
                         f"{[sorted(k for k in s if k.endswith('_solo_ratio')) for s in strengths]}")
    out = {}
    for k in keys:
        parts = [s[k] for s in strengths if s[k]["n"]]
        n = sum(p["n"] for p in parts)
        out[k] = {"mean": math.fsum(p["mean"] * p["n"] for p in parts) / n if n else None,
                  "min": min(p["min"] for p in parts) if n else None, "n": n}
    if "none_solo_ratio" in out and out["none_solo_ratio"]["mean"] is not None:
        out["none_solo_target"] = solo_target(out["none_solo_ratio"]["mean"])
    return out


def merge_own_view(parts: list):
    """Merge the chunks' ``claims["none_own_view"]`` (``none``'s own-view measures,
    :func:`~torchcomm.experiment.info_gathering.own_view.own_view_measures`): the per-trial
    ``[E][R]`` lists concatenated in trial order, the searched rows and times summed (each chunk
    searches its own; a view shared by trials of two chunks is searched in both), one beam width.

    Returns:
        the merged measures, or ``None`` if no chunk has them.

    Raises:
        SweepError: some chunks have them and some do not, the beam widths differ, or a field
            this merge does not know (it would be dropped).
    """
    if all(p is None for p in parts):
        return None
    if any(p is None for p in parts):
        raise SweepError("info_gathering merge: some chunks have none's own-view measures and some do not")
    known = {"view_ratio", "plan_full", "ceiling_full", "searched_views", "beam_width", "time_s"}
    extra = set().union(*parts) - known
    if extra:
        raise SweepError(f"info_gathering merge: unknown own-view fields {sorted(extra)}")
    if len({p["beam_width"] for p in parts}) != 1:
        raise SweepError(f"info_gathering merge: chunks differ in the own-view beam width: "
                         f"{[p['beam_width'] for p in parts]}")
    out = {}
    for k in parts[0]:
        if k in ("view_ratio", "plan_full", "ceiling_full"):  # [E][R]: trials first
            out[k] = [x for p in parts for x in p[k]]
        elif k == "beam_width":
            out[k] = parts[0][k]
        elif k == "searched_views":
            out[k] = sum(p[k] for p in parts)
        else:  # time_s
            out[k] = math.fsum(p[k] for p in parts)
    return out


def merge_references(parts: list, trials: list):
    """Merge the chunks' ``claims["references"]`` (the ``centralised`` / ``independent`` runs'
    ``solo_fraction``, beam width, depth and beam-width ``convergence`` check).

    ``solo_fraction [E][R]`` is concatenated in trial order; per reference of ``convergence`` the
    mean change and the 2x-beam reward are trial-weighted means (the chunks' value when they
    agree: the paper protocol checks its one world in every chunk), the max change the max, the
    times summed and ``converged`` decided again on the merged mean change
    (:data:`REFERENCE_CONVERGED_POINTS`).

    Returns:
        the merged dict, or ``None`` if no chunk ran a reference.

    Raises:
        SweepError: mixed chunks, other beam widths / depths, or an unknown field.
    """
    if all(p is None for p in parts):
        return None
    if any(p is None for p in parts):
        raise SweepError("info_gathering merge: some chunks have reference records and some do not")
    extra = set().union(*parts) - {"solo_fraction", "beam_width", "max_depth", "convergence"}
    if extra:
        raise SweepError(f"info_gathering merge: unknown reference fields {sorted(extra)}")
    out = {}
    for k in parts[0]:
        if k == "solo_fraction":
            if any("solo_fraction" not in p for p in parts):
                raise SweepError("info_gathering merge: some chunks have the references' solo_fraction and some do not")
            out[k] = [x for p in parts for x in p[k]]
        elif k == "convergence":
            out[k] = _merge_convergence([p.get(k) or {} for p in parts], trials)
        else:
            if len({json.dumps(p.get(k)) for p in parts}) != 1:
                raise SweepError(f"info_gathering merge: chunks differ in the references' {k}: {[p.get(k) for p in parts]}")
            out[k] = parts[0][k]
    return out


def _merge_convergence(parts: list, trials: list) -> dict:
    names = list(parts[0])
    if any(list(p) != names for p in parts):
        raise SweepError(f"info_gathering merge: chunks differ in the references checked: {[list(p) for p in parts]}")
    out = {}
    for name in names:
        cs = [p[name] for p in parts]
        extra = set().union(*cs) - {"beam_width_2x", "mean_change_points", "max_abs_change_points",
                                    "reward_percent_2x_mean", "converged", "time_s"}
        if extra:
            raise SweepError(f"info_gathering merge: unknown convergence fields {sorted(extra)}")
        row = {}
        for k in cs[0]:
            vals = [c[k] for c in cs]
            if k in ("mean_change_points", "reward_percent_2x_mean"):
                row[k] = vals[0] if len(set(vals)) == 1 else weighted_mean(vals, trials)
            elif k == "max_abs_change_points":
                row[k] = max(vals)
            elif k == "time_s":
                row[k] = math.fsum(vals)
            elif k == "converged":
                row[k] = None  # decided below, on the merged mean change
            else:  # beam_width_2x
                if len(set(vals)) != 1:
                    raise SweepError(f"info_gathering merge: chunks differ in the references' {k}: {vals}")
                row[k] = vals[0]
        if "converged" in row:
            row["converged"] = bool(abs(row["mean_change_points"]) < REFERENCE_CONVERGED_POINTS)
        out[name] = row
    return out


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
