"""Compare two information-gathering runs of the same trials, trial by trial (paired).

The runs must differ only in planner settings (same protocol, trials, seed, world): then trial
``t`` of both runs is the same environment (paper protocol: the same planner seed; worlds
protocol: the same world) and the per-trial difference ``new - old`` is paired. Prints a
markdown report: the config difference, per scenario the final reward of both, the paired
difference (mean ± SE over trials), how many trials are identical, the trials below a
threshold (``--below``, default 60%), the trials ending 5 or more points below the old run's
same trial, median / worst; the paired difference at every reported count for ``all-to-all``
and ``planned - random``; the strength ratios of both (all-to-all ÷ centralised, none's solo
and own-view ratios).

Usage (session 16: ``reinit=carry_keep`` made the default; the old default is ``--set
reinit=carry``)::

    .venv/bin/python scripts/info_paired_compare.py runs/h27/paper_default runs/h27/paper_carry \
        --names carry_keep,carry

Each argument is a run folder (its ``results.json``) or a ``results.json`` file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

#: config keys that may differ between the two runs without breaking the pairing
PLANNER_KEYS = ("reinit", "sims_per_iteration", "num_candidates", "reselect_every", "duct_gamma", "c_p",
                "rollout", "rollout_temperature", "rollout_epsilon", "normalise_uct", "candidates", "max_depth")


def load(path) -> dict:
    """The results dict of a run folder or a ``results.json``."""
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"info_paired_compare.py: cannot read {p}: {e}")


def mean_se(xs) -> tuple:
    """``(mean, standard error)`` of a list (SE ``nan`` for one value).

    >>> mean_se([1.0, 2.0, 3.0])
    (2.0, 0.5773502691896257)
    """
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, float("nan")
    return m, math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1) / n)


def flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flat(v, key + "."))
        else:
            out[key] = v
    return out


def config_difference(new: dict, old: dict) -> dict:
    """``{key: (new, old)}`` over the flattened configs."""
    a, b = flat(new.get("config", {})), flat(old.get("config", {}))
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def median(xs):
    s = sorted(xs)
    n = len(s)
    return s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])


def scenario_rows(new: dict, old: dict, below: float) -> list:
    """Per scenario in both runs: the dict of the final-reward comparison."""
    rows = []
    for s in [k for k in new["scenarios"] if k in old["scenarios"]]:
        a, b = new["scenarios"][s]["reward_percent_final_by_trial"], old["scenarios"][s]["reward_percent_final_by_trial"]
        if len(a) != len(b):
            raise SystemExit(f"info_paired_compare.py: scenario {s}: {len(a)} vs {len(b)} trials, not paired")
        d = [x - y for x, y in zip(a, b)]
        rows.append({"scenario": s, "new": mean_se(a), "old": mean_se(b), "diff": mean_se(d),
                     "identical": sum(x == y for x, y in zip(a, b)), "trials": len(a),
                     "new_below": [t for t, x in enumerate(a) if x < below],
                     "old_below": [t for t, x in enumerate(b) if x < below],
                     "five_below": [t for t, x in enumerate(d) if x <= -5], "five_above": [t for t, x in enumerate(d) if x >= 5],
                     "new_median_worst": (median(a), min(a)), "old_median_worst": (median(b), min(b)),
                     "rate": (new["scenarios"][s].get("comm_rate"), old["scenarios"][s].get("comm_rate"))})
    return rows


def by_count(res: dict, x: str, y: str | None = None) -> list:
    """Per reported count: the per-trial reward of ``x`` (minus ``y``'s, paired)."""
    rx = res["scenarios"][x]["reward_percent_by_trial"]
    if y is None:
        return rx
    ry = res["scenarios"][y]["reward_percent_by_trial"]
    return [[u - v for u, v in zip(cx, cy)] for cx, cy in zip(rx, ry)]


def strength(res: dict) -> dict:
    s = res.get("claims", {}).get("strength", {})
    get = lambda k: (s.get(k) or {}).get("mean")  # noqa: E731
    return {"all-to-all ÷ centralised": get("all-to-all_over_centralised"), "none ÷ best solo path": get("none_solo_ratio"),
            "none ÷ best own-view path": get("none_own_view_ratio"), "own-view ceiling": get("none_own_view_ceiling"),
            "planned ÷ centralised": get("planned_over_centralised"), "random ÷ centralised": get("random_over_centralised")}


def report(new: dict, old: dict, names=("new", "old"), below: float = 60.0) -> str:
    """The markdown comparison of two results dicts (``new - old``)."""
    n_new, n_old = names
    diff = config_difference(new, old)
    bad = {k: v for k, v in diff.items() if k not in PLANNER_KEYS}
    if bad:
        raise SystemExit(f"info_paired_compare.py: the runs differ beyond planner settings, not paired: {bad}")
    lines = [f"{n_new}: `{new.get('run_name')}`; {n_old}: `{old.get('run_name')}`", "",
             "config difference: " + ("; ".join(f"{k}: {v[1]!r} ({n_old}) -> {v[0]!r} ({n_new})" for k, v in diff.items())
                                      or "none"), "",
             f"Final reward (% of total), mean ± SE over trials; Δ = {n_new} − {n_old} per trial (points, mean ± SE); "
             f"< {below:g}: trials below {below:g}%; ≥ 5 below / above: trials whose Δ ≤ −5 / ≥ +5.", "",
             f"| scenario | {n_old} | {n_new} | Δ | identical trials | < {below:g} ({n_old} / {n_new}) | ≥ 5 below / above "
             f"| median / worst ({n_old}) | median / worst ({n_new}) | comm rate ({n_old} / {n_new}) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in scenario_rows(new, old, below):
        rate = r["rate"]
        rt = "—" if rate[0] is None else f"{100 * rate[1]:.1f} / {100 * rate[0]:.1f}%"
        lines.append(f"| {r['scenario']} | {r['old'][0]:.2f} ± {r['old'][1]:.2f} | {r['new'][0]:.2f} ± {r['new'][1]:.2f} "
                     f"| {r['diff'][0]:+.2f} ± {r['diff'][1]:.2f} | {r['identical']} of {r['trials']} "
                     f"| {len(r['old_below'])} / {len(r['new_below'])} | {len(r['five_below'])} / {len(r['five_above'])} "
                     f"| {r['old_median_worst'][0]:.1f} / {r['old_median_worst'][1]:.1f} "
                     f"| {r['new_median_worst'][0]:.1f} / {r['new_median_worst'][1]:.1f} | {rt} |")
    counts = new.get("counts") or []
    pairs = [("all-to-all", None), ("planned", "random"), ("greedy", "random"), ("all-to-all", "planned")]
    have = [(x, y) for x, y in pairs if x in new["scenarios"] and x in old["scenarios"]
            and (y is None or (y in new["scenarios"] and y in old["scenarios"]))]
    if have and counts:
        lines += ["", f"Per reported count (robot-iterations): each run's value (mean ± SE; a difference of two scenarios "
                  f"is paired within the run) and Δ = {n_new} − {n_old} (paired over trials).", "",
                  "| what | " + " | ".join(str(c) for c in counts) + " |", "|---|" + "---|" * len(counts)]
        for x, y in have:
            what = x if y is None else f"{x} − {y}"
            a, b = by_count(new, x, y), by_count(old, x, y)
            for label, rows in ((n_old, b), (n_new, a), ("Δ", [[u - v for u, v in zip(ca, cb)] for ca, cb in zip(a, b)])):
                cells = [mean_se(c) for c in rows]
                sign = "+" if (y is not None or label == "Δ") else ""
                lines.append(f"| {what}: {label} | " + " | ".join(f"{m:{sign}.2f} ± {s:.2f}" for m, s in cells) + " |")
    sa, sb = strength(new), strength(old)
    lines += ["", f"| strength (mean per trial / per robot) | {n_old} | {n_new} |", "|---|---|---|"]
    for k in sa:
        if sa[k] is not None or sb[k] is not None:
            lines.append(f"| {k} | {'—' if sb[k] is None else f'{sb[k]:.3f}'} | {'—' if sa[k] is None else f'{sa[k]:.3f}'} |")
    tn, to = new.get("timing", {}).get("total_s"), old.get("timing", {}).get("total_s")
    if tn is not None and to is not None:
        lines += ["", f"wall time (results.json timing.total_s): {n_old} {to:.1f} s, {n_new} {tn:.1f} s"]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("new", help="run folder or results.json (the new setting)")
    ap.add_argument("old", help="run folder or results.json (the old setting, same trials)")
    ap.add_argument("--names", default="new,old", help="labels of the two runs, comma-separated (default new,old)")
    ap.add_argument("--below", type=float, default=60.0, help="count the trials ending below this percentage (60)")
    args = ap.parse_args(argv)
    names = tuple(args.names.split(","))
    if len(names) != 2 or not all(names):
        ap.error(f"--names: expected two labels 'a,b', got {args.names!r}")
    print(report(load(args.new), load(args.old), names, args.below), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
