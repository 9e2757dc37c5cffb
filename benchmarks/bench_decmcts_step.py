"""Benchmark: one Dec-MCTS iteration (``torchcomm.decmcts.step``) with the search checked every
step (``sim_options=None``: each step calls ``torchcomm.mcts.search``) vs checked once in
``make_params`` (the default: the unchecked simulation kernels), side by side, interleaved.

    .venv/bin/python benchmarks/bench_decmcts_step.py [--trials 4] [--iterations 10] [--repeats 3] [--out FILE]

Prints one line per variant: median seconds per run of ``iterations`` steps, the ratio, the
machine and the load average.
"""

import argparse
import dataclasses
import os
import platform
import statistics
import sys
import time

import torch

from sims.info_world import PAPER_WORLD, make_world
from torchcomm.decmcts import TrialCoverage, init, initial, make_params, stack_graphs, step
from torchcomm.team import TeamState


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sims", type=int, default=16)
    ap.add_argument("--out", default=None, help="also write the lines (with the command) to this file")
    a = ap.parse_args()
    torch.set_num_threads(1)
    ws = [make_world(PAPER_WORLD, s) for s in range(a.trials)]
    g, V = stack_graphs([w.succ for w in ws], [w.edge_len.float() for w in ws], [w.vertex_cover for w in ws])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
    obj = TrialCoverage(torch.stack([w.weights for w in ws]).float())
    p = make_params(g, roots, PAPER_WORLD.budget, obj, iterations=a.iterations, sims_per_iteration=a.sims)
    variants = {"checked every step (search)": dataclasses.replace(p, sim_options=None), "checked once (default)": p}
    times = {k: [] for k in variants}
    for _ in range(a.repeats):
        for name, params in variants.items():
            s = init(params)
            q, ctx = initial(params, s)
            R = params.R
            team = TeamState(q, q[:, None].expand(-1, R, -1, -1), ctx, (ctx[0][:, None].expand(-1, R, -1, -1, -1),), None)
            gen = torch.Generator().manual_seed(0)
            t = time.perf_counter()
            for n in range(a.iterations):
                s, q, c = step(params, s, n, team._replace(q=q), torch.tensor(0.05), generator=gen)
            times[name].append(time.perf_counter() - t)
    base = statistics.median(times["checked every step (search)"])
    load = os.getloadavg()
    lines = ["command: " + " ".join(["python", *sys.argv])]
    for name, ts in times.items():
        m = statistics.median(ts)
        lines.append(f"{name}: {m:.3f} s per {a.iterations} steps (B = {p.E * p.R} trees, S = {a.sims}), "
              f"ratio {base / m:.3f}x | {platform.processor() or platform.machine()}, load {load[0]:.2f} {load[1]:.2f}, "
              f"torch {torch.__version__}")
    print("\n".join(lines))
    if a.out:
        with open(a.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
