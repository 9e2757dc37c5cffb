"""The paper's claims on the chain game, paired, for several beliefs side by side (issue #9, deliver 5).

For every belief two chain-game runs with ``paired=true`` (per-trial utility curves and the
first-action record): the planner at its horizon (``T = 3``, the default) and the same planner at
``T = 1`` (``greedy``). Both runs share the initial distributions and the reference streams, so
every row is paired trial by trial with ``random`` (p = 0.2) and with the other run.

The row compared at 20% traffic is, for a θ-rule belief, the swept θ whose traffic is nearest the
random reference's (in each run separately: greedy's θ is its own); for a budget belief the share
nearest ``random_p`` (= 0.2: 20% of the teammates per iteration by construction, no θ at all).

Usage:
    nice -n 10 python scripts/chain_game_claims.py --out runs/h31/chain --trials 30 --threads 1
    python scripts/chain_game_claims.py --out runs/h31/chain --table-only      # the tables again

Beliefs (``--beliefs``): ``today`` (the particle θ rule, measured), ``calibrated`` (the second
calibrated version, θ rule) and any budget or floor row of ``torchcomm.staleness.CALIBRATED_VARIANTS``.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from torchcomm.experiment.chain_game import ChainGameConfig, ChainGameResults, claims, run_chain_game  # noqa: E402

BELIEFS = ("today", "calibrated", "calibrated_budget", "particles_budget", "calibrated_budget_first_contact_early")
COUNTS = (10, 25, 50, 100)  # iterations at which the paired differences are reported


def config(belief: str, horizon: int, trials: int, iterations: int) -> ChainGameConfig:
    kw = dict(trials=trials, iterations=iterations, horizon=horizon, paired=True)
    if belief == "today":
        return ChainGameConfig(calibration=True, **kw)
    cfg = ChainGameConfig(calibrated=True, calibrated_variant=belief, **kw)
    if cfg.budget_variant and horizon == 1:  # greedy is compared at the random reference's share only
        cfg = ChainGameConfig(calibrated=True, calibrated_variant=belief, budget_shares=(cfg.random_p,), **kw)
    return cfg


def run_or_load(folder: Path, cfg: ChainGameConfig) -> ChainGameResults:
    if (folder / "results.json").is_file():
        res = ChainGameResults.load(folder)
        if res.config != cfg:
            raise SystemExit(f"{folder}: holds another config; remove it or pick another --out")
        return res
    return run_chain_game(cfg, out=folder, progress=False)


def at_traffic(res: ChainGameResults):
    """The planned row at the random reference's traffic (see the module docstring)."""
    rnd = res.row(policy="random")
    sweep = res.sweep
    if sweep[0].share is not None:
        return min(sweep, key=lambda r: abs(r.share - res.config.random_p))
    return min(sweep, key=lambda r: abs(r.comm_rate - rnd.comm_rate))


def paired(a, b, k: int | None) -> tuple:
    """Mean ± SE over trials of ``a − b`` at iteration ``k`` (1-based), or of the AUC with ``k`` None."""
    ua, ub = torch.tensor(a.utility_trials), torch.tensor(b.utility_trials)  # [I, E]
    d = (ua.mean(0) - ub.mean(0)) if k is None else (ua[k - 1] - ub[k - 1])
    return float(d.mean()), float(d.std() / math.sqrt(d.numel())) if d.numel() > 1 else float("nan")


def fmt(m_se: tuple) -> str:
    return f"{m_se[0]:+.3f} ± {m_se[1]:.3f}"


def largest_cut(res: ChainGameResults, keep: float = 0.99):
    """The largest traffic cut against the sweep's base row that keeps ``keep`` of its final utility."""
    base = max(res.sweep, key=lambda r: r.comm_rate_rel_theta0 or 0.0)
    ok = [1 - r.comm_rate_rel_theta0 for r in res.sweep
          if r.comm_rate_rel_theta0 is not None and r.utility_final >= keep * base.utility_final]
    return max(ok) if ok else None


def summary(belief: str, h: ChainGameResults, g: ChainGameResults) -> dict:
    R, I = h.config.robots, h.config.iterations
    row, grow, rnd = at_traffic(h), at_traffic(g), h.row(policy="random")
    assert rnd.utility_trials == g.row(policy="random").utility_trials, "random differs between the runs"
    M = row.requests
    nb = [(i, j) for i in range(R) for j in range(R) if abs(i - j) == 1]
    far = [(i, j) for i in range(R) for j in range(R) if abs(i - j) > 1]
    ends = (M[1][0] + M[R - 2][R - 1]) / 2
    mids = [M[i][j] for i, j in nb if 0 < j < R - 1]
    half = I // 2
    sc = (h.sigma_calibration or {}).get("rows", {}).get(row.name, {})
    cl = {c["id"]: c for c in claims(h)}
    return {
        "belief": belief, "row": row.name, "traffic": row.comm_rate, "traffic_random": rnd.comm_rate,
        "greedy_row": grow.name, "traffic_greedy": grow.comm_rate,
        "vs_random": {k: paired(row, rnd, min(k, I)) for k in COUNTS}, "vs_random_auc": paired(row, rnd, None),
        "vs_greedy": paired(row, grow, I), "vs_greedy_auc": paired(row, grow, None),
        "first_action": (row.first_action or {}).get("rate"),
        "neighbour_rate": sum(M[i][j] for i, j in nb) / len(nb) / I,
        "non_neighbour_rate": sum(M[i][j] for i, j in far) / len(far) / I,
        "ends_per_neighbour": ends, "middles_per_neighbour": sum(mids) / len(mids),
        "early": sum(row.requests_per_iteration[:half]), "late": sum(row.requests_per_iteration[half:]),
        "largest_cut": largest_cut(h),
        "z_std": sc.get("z_std"), "coverage": sc.get("coverage_1sigma"), "n": sc.get("n"),
        "claims": {k: v["holds"] for k, v in cl.items()},
        "final": row.utility_final, "final_random": rnd.utility_final,
    }


def tables(rows: list) -> str:
    head = ("| belief | row (20%) | traffic planned / random | " + " | ".join(f"planned − random @{k}" for k in COUNTS)
            + " | planned − random AUC | horizon − greedy @100 / AUC (greedy row) | first action ≠ greedy"
            " | asked per pair-iteration: neighbours / non-neighbours | asked per neighbour: ends / middles"
            " | requests 1st / 2nd half | largest cut with ≥ 99% utility | z_std | coverage ±1σ | n |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for s in rows:
        fa = "—" if s["first_action"] is None else f"{100 * s['first_action']:.2f}%"
        cut = "—" if s["largest_cut"] is None else f"{100 * s['largest_cut']:.0f}%"
        z = "—" if s["z_std"] is None else f"{s['z_std']:.3g}"
        cov = "—" if s["coverage"] is None else f"{s['coverage']:.2f}"
        lines.append(
            f"| {s['belief']} | {s['row'].removeprefix('planned_')} | {100 * s['traffic']:.1f}% / "
            f"{100 * s['traffic_random']:.1f}% | " + " | ".join(fmt(s["vs_random"][k]) for k in COUNTS)
            + f" | {fmt(s['vs_random_auc'])} | {fmt(s['vs_greedy'])} / {fmt(s['vs_greedy_auc'])} "
            f"({s['greedy_row'].removeprefix('planned_')}, {100 * s['traffic_greedy']:.1f}%) | {fa} | "
            f"{s['neighbour_rate']:.3f} / {s['non_neighbour_rate']:.3f} | {s['ends_per_neighbour']:.1f} / "
            f"{s['middles_per_neighbour']:.1f} | {s['early']:.1f} / {s['late']:.1f} | {cut} | {z} | {cov} | {s['n']} |")
    lines += ["", "| belief | " + " | ".join(rows[0]["claims"]) + " |", "|---" * (len(rows[0]["claims"]) + 1) + "|"]
    for s in rows:
        lines.append(f"| {s['belief']} | " + " | ".join({True: "✓", False: "✗", None: "—"}[v]
                                                       for v in s["claims"].values()) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--beliefs", default=",".join(BELIEFS))
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--table-only", action="store_true", help="only read finished runs")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    out = []
    for b in args.beliefs.split(","):
        runs = []
        for T, tag in ((3, "T3"), (1, "T1")):
            folder = args.out / f"{b}_{tag}"
            cfg = config(b, T, args.trials, args.iterations)
            if args.table_only and not (folder / "results.json").is_file():
                break
            runs.append(run_or_load(folder, cfg))
            print(f"{folder}: {runs[-1].timing['total_s']:.1f} s", file=sys.stderr, flush=True)
        if len(runs) == 2:
            out.append(summary(b, *runs))
    text = tables(out)
    print(text)
    (args.out / "claims.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
