"""Search-strength ablation of the information-gathering Dec-MCTS (issue #8), rerunnable.

Each variant is a list of ``--set``-style overrides on a reduced base (default: the paper
protocol, 10 trials, scenarios all-to-all, none, centralised, independent). Prints one row
per variant: final reward of all-to-all and none, all-to-all / centralised (mean per-trial
ratio), none's per-robot plan value / best solo path (mean over robots and trials), reward at
the first reported count, and the wall time; writes the rows as JSON to ``--out``.

Usage:
    nice -n 10 python scripts/info_ablation.py --out runs/ablation.json
    python scripts/info_ablation.py --trials 4 --variant base --variant "softmax:rollout=softmax"
    python scripts/info_ablation.py --set protocol=worlds --out runs/ablation_worlds.json

A variant is ``name`` (one of :data:`VARIANTS`) or ``name:key=value,key=value``. A key
``decmcts.ARG`` (e.g. ``decmcts.hybrid_margin=0.02``, ``decmcts.rollout_top=4``) sets a keyword
argument of :class:`torchcomm.decmcts.DecMCTS` that has no config field (the numeric knobs of
the named rollout / candidate rules): the experiment's planner is built with that keyword for
this variant only (values parsed as JSON, else kept as strings).

Columns: final reward (% of total) of all-to-all and none, all-to-all / centralised (mean
per-trial ratio), none's per-robot plan value / best solo path, all-to-all at the first reported
count (50 robot-iterations by default), centralised, independent, wall and search seconds, and
the load average (1 min) before and after the variant.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment.info_gathering import InfoGatheringConfig, run_info_gathering  # noqa: E402

#: The default variants (docs/info_gathering_strength.md): the old levers, then this study's
#: (rollout ``ratio2``, candidates ``hybrid`` / ``beam``, ``decmcts.reinit=carry``).
VARIANTS = {
    "baseline": [],
    "sims64": ["sims_per_iteration=64"],
    "softmax": ["rollout=softmax"],
    "greedy_eps": ["rollout=greedy"],
    "normalise": ["normalise_uct=true"],
    "value_cands": ["candidates=value"],
    "ratio2_s16": ["rollout=ratio2", "sims_per_iteration=16"],
    "ratio2_s16_hybrid_carry": ["rollout=ratio2", "sims_per_iteration=16", "candidates=hybrid", "decmcts.reinit=carry"],
    "ratio2_s16_beam_carry": ["rollout=ratio2", "sims_per_iteration=16", "candidates=beam", "decmcts.reinit=carry"],
    "ratio2_s16_beam_values": ["rollout=ratio2", "sims_per_iteration=16", "candidates=beam"],
}


def parse_variant(text: str) -> tuple[str, list]:
    if ":" in text:
        name, rest = text.split(":", 1)
        return name, [x for x in rest.split(",") if x]
    if text not in VARIANTS:
        raise SystemExit(f"unknown variant {text!r}; known: {', '.join(VARIANTS)} (or name:key=value,...)")
    return text, VARIANTS[text]


def _load() -> float | None:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None


def _planner_kwargs(overrides: list) -> tuple[list, dict]:
    """Split ``decmcts.ARG=VALUE`` items (DecMCTS keyword arguments) from config overrides."""
    rest, kw = [], {}
    for item in overrides:
        key, sep, val = item.partition("=")
        if key.startswith("decmcts.") and sep:
            try:
                kw[key[len("decmcts."):]] = json.loads(val)
            except json.JSONDecodeError:
                kw[key[len("decmcts."):]] = val
        else:
            rest.append(item)
    return rest, kw


def run_variant(base: InfoGatheringConfig, overrides: list) -> dict:
    import torchcomm.experiment.info_gathering as IG

    overrides, kw = _planner_kwargs(overrides)
    cfg = C.apply_overrides(base, overrides)
    original = IG.DecMCTS
    if kw:  # the experiment builds its planners through its module's DecMCTS name
        def planner(*a, **k):  # the variant's keywords win over the experiment's own
            return original(*a, **{**k, **kw})

        IG.DecMCTS = planner
    load0 = _load()
    t = time.perf_counter()
    try:
        res = run_info_gathering(cfg, progress=False)
    finally:
        IG.DecMCTS = original
    wall = time.perf_counter() - t
    st = res.claims["strength"]
    sc = res.scenarios
    row = {"overrides": overrides, "decmcts": kw, "wall_s": wall, "load": [load0, _load()],
           "search_s": sum(v.time_s["search_s"] for v in sc.values())}
    for s in sc:
        row[s] = sc[s].reward_percent_mean[-1]
        row[f"{s}_first"] = sc[s].reward_percent_mean[0]
        if sc[s].comm_rate is not None:
            row[f"{s}_comm_rate"] = sc[s].comm_rate
    row["timing"] = res.timing.get("breakdown_s")
    row["total_s"] = res.timing.get("total_s")
    row["a2a_over_centralised"] = st.get("all-to-all_over_centralised", {}).get("mean")
    row["none_solo_ratio"] = st.get("none_solo_ratio", {}).get("mean")
    row["a2a_solo_ratio"] = st.get("all-to-all_solo_ratio", {}).get("mean")
    return row


def none_ceiling(beam_width: int = 2048) -> dict:
    """The best a ``none`` robot can reach on the paper world's solo-ratio measure.

    A robot that never hears from anyone plans against copies that stay at the start (the
    initial candidates), i.e. under value weights that treat the disks at the others' start
    vertices as taken. Its best path under that view (beam search of ``beam_width``), valued
    at full weights, divided by its best solo path: per robot and the mean.
    """
    import torch

    from sims.info_world import paper_world
    from torchcomm import centralised as CE
    from torchcomm.decmcts import DecMCTS, TrialCoverage
    from torchcomm.mcts import Graph

    w = paper_world()
    dt = torch.float32
    g = Graph(w.succ, w.edge_len.to(dt), w.vertex_cover)
    R = w.starts.numel()
    W = w.weights[None].to(dt)
    cfg = InfoGatheringConfig()
    pl = DecMCTS(g, w.starts[None], float(w.budget), TrialCoverage(W), iterations=1)
    q0, (c0,) = pl.initial()
    views = q0[:, None].expand(1, R, R, -1)
    copies = c0[:, None].expand(1, R, R, *c0.shape[2:])
    vw = pl.own_value_weights(views, copies)[0]  # [R, D]
    solo = CE.independent(g, w.starts[None], float(w.budget), W, beam_width=beam_width, max_depth=cfg.depth).solo[0]
    p, _ = CE.best_paths(g, w.starts, float(w.budget), vw.clamp(min=0), beam_width=beam_width, max_depth=cfg.depth)
    cov = (g.vertex_cover[p.clamp(min=0)] & (p >= 0)[..., None]).any(-2).to(dt)
    full = (cov * W[0]).sum(-1) / W[0].sum()
    r = (full.double() / solo.double())
    return {"per_robot": r.tolist(), "mean": float(r.mean()), "beam_width": beam_width}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--scenarios", default="all-to-all,none,centralised,independent")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override of the base of every variant")
    p.add_argument("--variant", action="append", default=None, help="name or name:key=value,... (repeatable)")
    p.add_argument("--out", type=Path, default=None, help="JSON file for the rows")
    p.add_argument("--none-ceiling", action="store_true",
                   help="print the best solo ratio a no-comm robot can reach on the paper world, then exit")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if args.none_ceiling:
        print(json.dumps(none_ceiling()))
        return 0
    base = C.apply_overrides(InfoGatheringConfig(), [f"trials={args.trials}", f"scenarios={args.scenarios}",
                                                     "reference_check=false"] + args.overrides)
    variants = [parse_variant(v) for v in (args.variant or list(VARIANTS))]
    rows = {}
    print(f"base: protocol={base.protocol} trials={base.trials} sims={base.sims_per_iteration} "
          f"depth={base.depth} beam={base.reference_beam_width} overrides={args.overrides}", flush=True)
    print("| variant | all-to-all | none | a2a/centralised | none solo ratio | a2a @first | centralised | "
          "independent | wall s | search s | load |", flush=True)
    print("|---|---|---|---|---|---|---|---|---|---|---|", flush=True)
    for name, ov in variants:
        r = run_variant(base, ov)
        rows[name] = r

        def f(x, fmt="{:.1f}"):
            return "—" if x is None else fmt.format(x)

        print(f"| {name} | {f(r.get('all-to-all'))} | {f(r.get('none'))} | {f(r['a2a_over_centralised'], '{:.3f}')} | "
              f"{f(r['none_solo_ratio'], '{:.3f}')} | {f(r.get('all-to-all_first'))} | {f(r.get('centralised'))} | "
              f"{f(r.get('independent'))} | {r['wall_s']:.0f} | {r['search_s']:.0f} | "
              f"{f(r['load'][0])}–{f(r['load'][1])} |", flush=True)
        if args.out is not None:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"base": C.to_dict(base), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
