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
this variant only (values parsed as JSON, else kept as strings). ``first.beam_width=W`` runs the
beam search of iteration 0 only at width ``W`` (an emulation, see :func:`_recording`).

    nice -n 10 python scripts/info_ablation.py --trials 50 --variant baseline --variant first256 --variant bw256
    python scripts/info_ablation.py --none-ceiling --ceiling-width 4096       # the own-view ceiling
    python scripts/info_ablation.py --trials 50 --scenarios all-to-all,centralised,independent \
        --variant sims64 --diagnose-below 60                                  # collapsed trials

Columns: final reward (% of total) of all-to-all (mean and worst trial) and none, all-to-all /
centralised (mean per-trial ratio), none's per-robot plan value / best solo path, none's plan
÷ the best path under the robot's own never-heard view (both valued under that view: how well
the search does with the view it has; :func:`own_view_measures`), the own-view ceiling (that
best path at full weights ÷ the best solo path: the most any search under the view can reach on
the solo measure), all-to-all at the first reported count (50 robot-iterations by default),
centralised, independent, wall and search seconds, and the load average (1 min) before and
after the variant. After the table: each variant's paired per-trial difference to the first
variant (all-to-all and none; the variants share the trials' seeds).

The own-view columns need the planners to be attributed to scenarios: they are filled when no
planned / greedy scenario is run (those calibrate θ with planners of their own).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment.info_gathering import InfoGatheringConfig, run_info_gathering  # noqa: E402

#: The default variants (docs/info_gathering_strength.md): the old levers, then the second pass's
#: (rollout ``ratio2``, candidates ``hybrid`` / ``beam``, ``decmcts.reinit=carry``), then session
#: 15's beam widths (the names of its tables; ``sims64`` is the old lever). Every variant is relative
#: to today's defaults: since session 16 ``reinit`` is ``"carry_keep"``, so ``baseline`` / ``sims64`` /
#: ``bw256`` are session 15's ``*_keep`` rows, and its tables need ``--set decmcts.reinit=carry``.
#: A ``planned`` / ``greedy`` scenario, if asked for, runs the default belief (since session 17
#: ``calibrated_budget_stale_first_learned``; ``--set belief=particles`` for the earlier tables).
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
    # session 15 (today's defaults are the base): the champion beam's width and frequency
    "bw64": ["decmcts.beam_width=64"],
    "bw256": ["decmcts.beam_width=256"],
    "every1": ["decmcts.beam_every=1"],
    "first256": ["first.beam_width=256"],
    # reinit="carry_keep": a re-selection keeps the robot's plan in the set (the collapses of sims64 / bw256)
    "keep": ["decmcts.reinit=carry_keep"],
    "sims64_keep": ["sims_per_iteration=64", "decmcts.reinit=carry_keep"],
    "bw256_keep": ["decmcts.beam_width=256", "decmcts.reinit=carry_keep"],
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
    """Split ``decmcts.ARG=VALUE`` items (DecMCTS keyword arguments) and ``first.beam_width=W``
    (key ``"first_beam_width"``, see :func:`_recording`) from config overrides."""
    rest, kw = [], {}
    for item in overrides:
        key, sep, val = item.partition("=")
        if key.startswith("decmcts.") and sep:
            try:
                kw[key[len("decmcts."):]] = json.loads(val)
            except json.JSONDecodeError:
                kw[key[len("decmcts."):]] = val
        elif key == "first.beam_width" and sep:
            kw["first_beam_width"] = int(val)
        else:
            rest.append(item)
    return rest, kw


def _recording(original, kw: dict, log: list):
    """A ``DecMCTS`` factory for the experiment's hook: the variant's keywords win over the
    experiment's own; every planner built is appended to ``log`` and keeps the team state its
    last step planned under (``last_team``) and that step's ``q`` (``last_q``). Reading them
    changes no decision and no random draw.

    ``kw["first_beam_width"]`` (variant key ``first.beam_width=W``; not a ``DecMCTS`` option):
    the beam search of iteration 0 only (``candidates="beam"`` searches at every
    ``beam_every``-th iteration from 0) runs at width ``W``, the later ones at ``beam_width``.
    At iteration 0 every view is the never-heard one, so this is one wide search per robot.
    Emulated here by swapping the planner's static ``params`` for that one step."""
    kw = dict(kw)
    first = kw.pop("first_beam_width", None)

    class Recording(original):
        def __init__(self, *a, **k):
            super().__init__(*a, **{**k, **kw})
            self.last_team = self.last_q = None
            log.append(self)

        def local_step(self, n, state, beta):
            keep = self.params
            if first is not None and n == 0:
                self.params = dataclasses.replace(keep, beam_width=first)
            try:
                q, ctx = super().local_step(n, state, beta)
            finally:
                self.params = keep
            self.last_team, self.last_q = state, q
            return q, ctx

    Recording.__name__ = Recording.__qualname__ = original.__name__
    return Recording


def own_view_measures(planner, *, beam_width: int, max_depth: int) -> dict:
    """Each robot's final plan against the best path under the robot's own (last) view.

    The view is the team state of the recorded planner's last step (``last_team``, its plan
    ``last_q``; for ``none``: the never-heard view, copies that stay at the start). The measure is
    the package's :func:`torchcomm.experiment.info_gathering.own_view_measures` (``view_ratio``,
    ``ceiling_full``, ``plan_full`` per robot and trial; the experiment reports it for ``none`` in
    ``results.json``); this wrapper passes the recorded planner's last step.
    """
    from torchcomm.experiment.info_gathering import own_view_measures as measures

    return measures(planner, planner.last_team, planner.last_q, beam_width=beam_width, max_depth=max_depth)


def _mean(x) -> float:
    import torch

    return float(torch.tensor(x, dtype=torch.float64).mean())


def run_variant(base: InfoGatheringConfig, overrides: list, diagnose_below: float | None = None) -> dict:
    import torch

    import torchcomm.experiment.info_gathering as IG

    overrides, kw = _planner_kwargs(overrides)
    cfg = C.apply_overrides(base, overrides)
    original = IG.DecMCTS
    built: list = []
    IG.DecMCTS = _recording(original, kw, built)  # the experiment builds its planners through this name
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
        row[f"{s}_by_trial"] = sc[s].reward_percent_final_by_trial
        row[f"{s}_by_count_trial"] = sc[s].reward_percent_by_trial  # [counts][E]
        if sc[s].comm_rate is not None:
            row[f"{s}_comm_rate"] = sc[s].comm_rate
    row["timing"] = res.timing.get("breakdown_s")
    row["scenario_time_s"] = {s: sc[s].time_s for s in sc}
    row["total_s"] = res.timing.get("total_s")
    row["a2a_over_centralised"] = st.get("all-to-all_over_centralised", {}).get("mean")
    row["none_solo_ratio"] = st.get("none_solo_ratio", {}).get("mean")
    row["a2a_solo_ratio"] = st.get("all-to-all_solo_ratio", {}).get("mean")
    # the planners built, in the experiment's scenario order (no calibration run: no planned / greedy)
    ran = [s for s in IG.SCENARIOS if s in cfg.scenarios]
    if "none" in ran and len(built) == len(ran) and "independent" in sc:
        m = own_view_measures(built[ran.index("none")], beam_width=cfg.reference_beam_width, max_depth=cfg.depth)
        solo = res.claims.get("references", {}).get("solo_fraction")
        solo = torch.tensor(solo, dtype=torch.float64) if solo is not None else None
        ceil = torch.tensor(m["ceiling_full"], dtype=torch.float64)
        plan = torch.tensor(m["plan_full"], dtype=torch.float64)
        row["none_view_ratio"] = _mean(m["view_ratio"])
        row["none_view_ratio_min"] = float(torch.tensor(m["view_ratio"]).min())
        row["none_plan_over_view_best"] = float((plan / ceil).mean())
        if solo is not None:
            row["none_view_ceiling"] = float((ceil / solo).mean())
            row["none_plan_solo_by_robot"] = (plan / solo).mean(0).tolist()
        row["none_own_view"] = m
    elif "none" in ran:
        row["none_view_ratio"] = None  # planned / greedy calibrations also build planners: not attributed
    if diagnose_below is not None and "all-to-all" in ran and len(built) == len(ran):
        row["a2a_collapses"] = collapses(built[ran.index("all-to-all")], sc["all-to-all"], diagnose_below)
    return row


def collapses(planner, result, below: float) -> list:
    """The trials whose final reward (%) is below ``below``, each with its reward at every reported
    count, every robot's largest ``q`` and plan slot (``K - 1`` = the champion), its champion
    changes, and the most disks its plan shares with one teammate's plan."""
    import torch

    fin = torch.tensor(result.reward_percent_final_by_trial)
    by = torch.tensor(result.reward_percent_by_trial)  # [counts, E]
    E, R, K = planner.E, planner.R, planner.K
    q = planner.last_q
    cover = planner.state.cover.view(E, R, K, -1)
    out = []
    for e in torch.nonzero(fin < below).flatten().tolist():
        k = q[e].argmax(-1)
        c = cover[e, torch.arange(R), k].to(torch.float64)  # [R, D] the plans' disks
        shared = c @ c.T
        shared.fill_diagonal_(0)
        out.append({"trial": e, "curve": by[:, e].tolist(), "max_q": q[e].max(-1).values.tolist(),
                    "plan_slot": k.tolist(), "champion_changes": planner.champion_changes[e].tolist(),
                    "max_shared_disks": shared.max(-1).values.tolist()})
    return out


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


def paired(rows: dict, key: str, base: str) -> dict:
    """``{variant: (mean, se)}`` of the per-trial difference ``variant - base`` of scenario
    ``key``'s final reward (points; the trials share seeds, so the difference is paired)."""
    import math

    import torch

    out = {}
    if base not in rows or f"{key}_by_trial" not in rows[base]:
        return out
    b = torch.tensor(rows[base][f"{key}_by_trial"], dtype=torch.float64)
    for name, r in rows.items():
        if name == base or f"{key}_by_trial" not in r:
            continue
        d = torch.tensor(r[f"{key}_by_trial"], dtype=torch.float64) - b
        out[name] = (float(d.mean()), float(d.std() / math.sqrt(d.numel())) if d.numel() > 1 else 0.0)
    return out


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
    p.add_argument("--ceiling-width", type=int, default=2048, help="beam width of --none-ceiling")
    p.add_argument("--diagnose-below", type=float, default=None, metavar="PERCENT",
                   help="print every all-to-all trial ending below PERCENT: curve, q, champion changes, shared disks")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    if args.none_ceiling:
        print(json.dumps(none_ceiling(args.ceiling_width)))
        return 0
    base = C.apply_overrides(InfoGatheringConfig(), [f"trials={args.trials}", f"scenarios={args.scenarios}",
                                                     "reference_check=false"] + args.overrides)
    variants = [parse_variant(v) for v in (args.variant or list(VARIANTS))]
    rows = {}
    print(f"base: protocol={base.protocol} trials={base.trials} sims={base.sims_per_iteration} "
          f"depth={base.depth} beam={base.reference_beam_width} overrides={args.overrides}", flush=True)
    print("| variant | all-to-all | a2a worst trial | none | a2a/centralised | none solo ratio | none ÷ own-view best | "
          "own-view ceiling | a2a @first | centralised | independent | wall s | search s | load |", flush=True)
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|", flush=True)

    def f(x, fmt="{:.1f}"):
        return "—" if x is None else fmt.format(x)

    for name, ov in variants:
        r = run_variant(base, ov, args.diagnose_below)
        rows[name] = r
        worst = min(r["all-to-all_by_trial"]) if "all-to-all_by_trial" in r else None
        print(f"| {name} | {f(r.get('all-to-all'))} | {f(worst)} | {f(r.get('none'))} | {f(r['a2a_over_centralised'], '{:.3f}')} | "
              f"{f(r['none_solo_ratio'], '{:.3f}')} | {f(r.get('none_view_ratio'), '{:.3f}')} | "
              f"{f(r.get('none_view_ceiling'), '{:.3f}')} | {f(r.get('all-to-all_first'))} | "
              f"{f(r.get('centralised'))} | {f(r.get('independent'))} | {r['wall_s']:.0f} | {r['search_s']:.0f} | "
              f"{f(r['load'][0])}–{f(r['load'][1])} |", flush=True)
        for c in r.get("a2a_collapses", []):
            print(f"  {name} trial {c['trial']}: curve {[round(x, 1) for x in c['curve']]}, max q "
                  f"{[round(x, 2) for x in c['max_q']]}, plan slot {c['plan_slot']}, champion changes "
                  f"{c['champion_changes']}, most disks shared with one teammate {[int(x) for x in c['max_shared_disks']]}",
                  flush=True)
        if args.out is not None:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"base": C.to_dict(base), "rows": rows}, indent=1))
    first = next(iter(rows), None)
    for key in ("all-to-all", "none"):
        d = paired(rows, key, first)
        if d:
            print(f"paired {key} - {first} (points, mean ± SE over {base.trials} trials): "
                  + "; ".join(f"{n} {m:+.2f} ± {se:.2f}" for n, (m, se) in d.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
