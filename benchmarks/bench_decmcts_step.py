"""Benchmark: one Dec-MCTS iteration (``torchcomm.decmcts.step``) with the search on the torch
kernels vs the native numba backend, side by side, interleaved; also the search checked every
step (``sim_options=None``: each step calls ``torchcomm.mcts.search``, torch backend).

    .venv/bin/python benchmarks/bench_decmcts_step.py [--trials 4] [--iterations 10] [--repeats 3] [--out FILE]

Two planner configurations on the paper world (``sims.info_world.PAPER_WORLD``, float32): the
information-gathering experiment's default (``InfoGatheringConfig()``: ratio rollout, epsilon 0,
``candidates="beam"``, ``reinit="carry"``, its depth and D-UCT constants) and the
:class:`~torchcomm.decmcts.DecMCTS` defaults (uniform rollout, ``candidates="mean"``). Prints one
line per variant: median seconds per run of ``iterations`` steps and of their search part, the
ratio to the torch backend, whether the states are identical, the machine and the load average.
The numba JIT compile is excluded (one warm-up run first).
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


def _run(params, iterations):
    s = init(params)
    q, ctx = initial(params, s)
    R = params.R
    team = TeamState(q, q[:, None].expand(-1, R, -1, -1), ctx, (ctx[0][:, None].expand(-1, R, -1, -1, -1),), None)
    gen = torch.Generator().manual_seed(0)
    timing = {}
    t = time.perf_counter()
    for n in range(iterations):
        s, q, c = step(params, s, n, team._replace(q=q), torch.tensor(0.05), generator=gen, timing=timing)
    return time.perf_counter() - t, timing.get("search_s", 0.0), (s, q)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sims", type=int, default=16)
    ap.add_argument("--out", default=None, help="also write the lines (with the command) to this file")
    a = ap.parse_args()
    torch.set_num_threads(1)
    from torchcomm.experiment.info_gathering import InfoGatheringConfig

    cfg = InfoGatheringConfig()
    ws = [make_world(PAPER_WORLD, s) for s in range(a.trials)]
    g, V = stack_graphs([w.succ for w in ws], [w.edge_len.float() for w in ws], [w.vertex_cover for w in ws])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
    obj = TrialCoverage(torch.stack([w.weights for w in ws]).float())
    exp_kw = dict(cfg.decmcts_kwargs(depth=cfg.depth), sims_per_iteration=a.sims, rollout=cfg.rollout,
                  rollout_epsilon=cfg.rollout_epsilon, candidates=cfg.candidates)
    configs = {"experiment default (ratio, beam)": exp_kw,
               "DecMCTS default (uniform, mean)": dict(sims_per_iteration=a.sims)}
    lines = ["command: " + " ".join(["python", *sys.argv])]
    for cname, kw in configs.items():
        base = make_params(g, roots, PAPER_WORLD.budget, obj, iterations=a.iterations, backend="torch", **kw)
        variants = {"torch": base, "numba": dataclasses.replace(base, backend="numba")}
        if cname.startswith("DecMCTS"):
            variants["torch, checked every step (search)"] = dataclasses.replace(base, sim_options=None)
        _run(variants["numba"], 1)  # JIT compile / cache load
        times = {k: [] for k in variants}
        search_s = {k: [] for k in variants}
        final = {}
        for _ in range(a.repeats):
            for name, params in variants.items():
                t, ts, final[name] = _run(params, a.iterations)
                times[name].append(t)
                search_s[name].append(ts)
        ref = statistics.median(times["torch"])
        ref_s = statistics.median(search_s["torch"])
        load = os.getloadavg()
        for name, ts in times.items():
            m, ms = statistics.median(ts), statistics.median(search_s[name])
            same = all(torch.equal(x, y) for x, y in zip(final["torch"][0].tree, final[name][0].tree)) and \
                torch.equal(final["torch"][1], final[name][1])
            lines.append(f"{cname} | {name}: {m:.3f} s per {a.iterations} steps (search {ms:.3f} s; "
                         f"B = {base.E * base.R} trees, S = {a.sims}, max_depth {base.max_depth}), "
                         f"step speed-up {ref / m:.2f}x, search speed-up {ref_s / ms:.2f}x, same trees and q: {same} | "
                         f"{platform.processor() or platform.machine()}, load {load[0]:.2f} {load[1]:.2f}, "
                         f"torch {torch.__version__}")
    print("\n".join(lines))
    if a.out:
        with open(a.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
