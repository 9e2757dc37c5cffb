"""Merging chain-game chunk results (the sweep's chunks of one point) into one result of the
same form: trial-weighted means and pooled standard deviations; the calibration of σ
(``calibration=true`` / ``calibrated=true`` runs) by adding its summed statistics, so the
merged calibration is that of all the chunks' delivered replies.

Example:
    >>> from torchcomm.experiment.chain_game.config import ChainGameConfig
    >>> from torchcomm.experiment.chain_game.run import run_chain_game
    >>> cfg = ChainGameConfig(trials=2, iterations=3, thetas=(0.0,), references=("none",))
    >>> a = run_chain_game(cfg, progress=False).to_dict()
    >>> b = run_chain_game(ChainGameConfig(trials=1, iterations=3, thetas=(0.0,), references=("none",), seed=9),
    ...                    progress=False).to_dict()
    >>> m = merge_chain_game([a, b], [2, 1], ChainGameConfig(trials=3, iterations=3, thetas=(0.0,), references=("none",)))
    >>> [r["name"] for r in m["results"]], len(m["results"][0]["utility_mean"])
    (['planned_theta=0', 'none'], 3)
"""

from __future__ import annotations

import math

from torchcomm.experiment import config as _config
from torchcomm.experiment.errors import SweepError
from torchcomm.experiment.stats import pooled_std, sum_or_none, weighted_mean

__all__ = ["merge_chain_game", "merge_sigma_calibration", "chain_name"]


def merge_chain_game(results: list, trials: list, cfg) -> dict:
    """Merge chain-game chunk results (``ChainGameResults.to_dict()``) into one of the same form.

    Per row (θ / reference policy, matched by name): every per-trial mean (utility curve,
    rates, request matrices, confidence) becomes the trial-weighted mean, ``utility_std`` the
    pooled sample std of all trials, ``utility_final`` / ``utility_auc`` are recomputed from
    the merged curve and ``comm_rate_rel_theta0`` from the merged rates. Sums use
    ``math.fsum`` in chunk order, so the result depends only on the chunk results. Timing is
    summed over chunks; ``config`` is the point's config. One chunk is returned unchanged.

    Args:
        results: chunk result dicts, in chunk order.
        trials: trials of each chunk.
        cfg: the point's :class:`~torchcomm.experiment.chain_game.ChainGameConfig`.
    """
    if len(results) == 1:
        return results[0]
    names = [[r["name"] for r in res["results"]] for res in results]
    if any(n != names[0] for n in names):
        raise SweepError(f"chain_game merge: chunks have different rows: {names}")
    rows = []
    for k in range(len(names[0])):
        parts = [res["results"][k] for res in results]
        for key in ("name", "policy", "theta"):
            if any(p[key] != parts[0][key] for p in parts):
                raise SweepError(f"chain_game merge: row {k} differs in {key!r} across chunks")
        mean = weighted_mean([p["utility_mean"] for p in parts], trials)
        row = {"name": parts[0]["name"], "policy": parts[0]["policy"], "theta": parts[0]["theta"],
               "comm_rate": weighted_mean([p["comm_rate"] for p in parts], trials),
               "comm_rate_rel_theta0": None,
               "utility_mean": mean,
               "utility_std": pooled_std([p["utility_mean"] for p in parts], [p["utility_std"] for p in parts],
                                         trials),
               "utility_final": mean[-1],
               "utility_auc": None if None in mean else math.fsum(mean) / len(mean)}
        for key in ("requests", "requests_per_iteration", "comm_rate_per_iteration", "requests_by_iteration",
                    "confidence"):
            row[key] = weighted_mean([p[key] for p in parts], trials)
        merge_optional(row, parts, k)
        extra = {key for key in set(parts[0]) - set(row) if not (key in OPTIONAL_ROW_FIELDS and parts[0][key] is None)}
        if extra:  # a field this merge does not know: refuse rather than drop it
            raise SweepError(f"chain_game merge: unknown row fields {sorted(extra)}")
        rows.append(row)
    base = next((r for r in rows if r["theta"] == 0.0), None)
    if base is not None and base["comm_rate"]:
        for r in rows:
            r["comm_rate_rel_theta0"] = r["comm_rate"] / base["comm_rate"]
    timings = [res.get("timing", {}) for res in results]
    its = [t.get("sweep_iteration_s") or [] for t in timings]
    refs = sorted({k for t in timings for k in (t.get("references_s") or {})})
    timing = {"sweep_s": sum_or_none([t.get("sweep_s") for t in timings]),
              "sweep_iteration_s": [math.fsum(x) for x in zip(*its)] if all(its) else [],
              "references_s": {k: sum_or_none([(t.get("references_s") or {}).get(k) for t in timings])
                               for k in refs},
              "total_s": sum_or_none([t.get("total_s") for t in timings]),
              "chunks": len(results)}
    first = results[0]
    extra = set(first) - {"experiment", "run_name", "config", "timing", "environment", "results", "sigma_calibration"}
    if extra:
        raise SweepError(f"chain_game merge: unknown result fields {sorted(extra)}")
    out = {"experiment": first.get("experiment", "chain_game"), "run_name": chain_name(cfg),
           "config": _config.to_dict(cfg), "timing": timing, "environment": first.get("environment", {}),
           "results": rows}
    if any("sigma_calibration" in res for res in results):
        out["sigma_calibration"] = merge_sigma_calibration([res.get("sigma_calibration") for res in results],
                                                           first["results"])
    return out


#: the row fields only some runs have (a budget sweep's ``share``, a ``paired`` run's per-trial data);
#: unset (``None``) they are absent
OPTIONAL_ROW_FIELDS = ("share", "utility_trials", "first_action")


def merge_optional(row: dict, parts: list, k: int) -> None:
    """The optional row fields (budget ``share``, ``paired`` runs' ``utility_trials`` and
    ``first_action``): the share must agree, the per-trial curves are concatenated in chunk order
    (``[I][E]``), the first-action counts add up. Present in some chunks only: refused."""
    for key in OPTIONAL_ROW_FIELDS:
        have = [p.get(key) is not None for p in parts]  # a row's unset field (None) is absent, not data
        if not any(have):
            continue
        if not all(have):
            raise SweepError(f"chain_game merge: row {k}: {key!r} in some chunks only")
        if key == "share":
            if any(p["share"] != parts[0]["share"] for p in parts):
                raise SweepError(f"chain_game merge: row {k} differs in 'share' across chunks")
            row["share"] = parts[0]["share"]
        elif key == "utility_trials":
            row[key] = [sum((p[key][n] for p in parts), []) for n in range(len(parts[0][key]))]
        else:
            d = sum(p[key]["n_differ"] for p in parts)
            n = sum(p[key]["n_pair_iterations"] for p in parts)
            row[key] = {"n_differ": d, "n_pair_iterations": n, "rate": d / n if n else None}


def merge_sigma_calibration(parts: list, rows: list) -> dict:
    """Merge the chunks' ``sigma_calibration`` (in chunk order): per θ row the summed
    statistics add up (:func:`torchcomm.staleness.merge_calibration_records`) and the summary
    is recomputed from them; the report θ's summary is its merged row's.

    Args:
        parts: each chunk's ``sigma_calibration`` dict.
        rows: the result rows of a chunk (to name the report θ's row).

    Raises:
        SweepError: some chunks measured and some did not, they disagree on the planner, the
            report θ or the rows, or a chunk's summaries lack the summed statistics (a results
            file written before they were recorded: its numbers cannot be pooled exactly).
    """
    from torchcomm.staleness import merge_calibration_records

    if any(p is None for p in parts):
        raise SweepError("chain_game merge: sigma_calibration: some chunks measured the calibration and some did not")
    for key in ("planner", "theta", "definition"):
        if any(p.get(key) != parts[0].get(key) for p in parts):
            raise SweepError(f"chain_game merge: sigma_calibration: chunks differ in {key!r}")
    names = [list(p["rows"]) for p in parts]
    if any(n != names[0] for n in names):
        raise SweepError(f"chain_game merge: sigma_calibration: chunks have different rows: {names}")
    merged = {}
    for name in names[0]:
        recs = [p["rows"][name] for p in parts]
        if any("sums" not in r for r in recs):
            raise SweepError(f"chain_game merge: sigma_calibration row {name!r} has no summed statistics ('sums'): "
                             "summaries alone cannot be pooled exactly; rerun the chunks with this version")
        try:
            m = merge_calibration_records(recs)
        except ValueError as e:
            raise SweepError(f"chain_game merge: sigma_calibration row {name!r}: {e}") from None
        merged[name] = m
    theta = parts[0]["theta"]
    report = next((r["name"] for r in rows if r["policy"] == "planned" and r["theta"] == theta), None)
    extra = {}
    if "share" in parts[0]:  # a budget sweep: the report row is the share's
        if any(p.get("share") != parts[0]["share"] for p in parts):
            raise SweepError("chain_game merge: sigma_calibration: chunks differ in 'share'")
        extra = {"share": parts[0]["share"]}
        report = next((r["name"] for r in rows if r.get("share") == parts[0]["share"]), None)
    if report not in merged:
        raise SweepError(f"chain_game merge: sigma_calibration: no row for the report θ {theta!r}")
    out = {"planner": parts[0]["planner"], "theta": theta, **extra, **merged[report], "rows": merged,
           "definition": parts[0]["definition"]}
    out["planner"] = parts[0]["planner"]  # the label (a budget row's own "planner" record stays in its row)
    return out


def chain_name(cfg) -> str:
    """Deterministic run name of a chunk (no date): the same chunk config always yields the same record."""
    return f"chain_game_{cfg.scenario}_{_config.config_hash(cfg)}"
