"""Benchmark: the search of Dec-MCTS's ``candidates="beam"`` champion, as it was called before
issue #10's switch (the checked ``torchcomm.centralised.best_paths`` with the prepared tables,
validating roots, budget and weights on every call) and as it is called now
(``torchcomm.functional.centralised.chunked_beam_search``, the checks once per params), side by
side, interleaved in one process, on the same inputs; checks that both give the same paths.

    .venv/bin/python benchmarks/bench_beam_champion.py [--trials 1 4] [--repeats 15] [--out FILE]

Paper world (``sims.info_world.PAPER_WORLD``, float32), width 16, depth 10 (the experiment's
beam); value weights: the trial weights times a fixed random factor per disk and robot.
"""

import argparse
import os
import platform
import statistics
import sys
import time

import torch

import torchcomm.centralised as CE
import torchcomm.functional.centralised as FC
from sims.info_world import PAPER_WORLD, make_world
from torchcomm.decmcts import TrialCoverage, make_params, stack_graphs
from torchcomm.decmcts.candidates import beam_tables


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--out", default=None, help="also write the lines (with the command) to this file")
    a = ap.parse_args()
    torch.set_num_threads(1)
    lines = ["command: " + " ".join(["python", *sys.argv])]
    for trials in a.trials:
        ws = [make_world(PAPER_WORLD, s) for s in range(trials)]
        g, V = stack_graphs([w.succ for w in ws], [w.edge_len.float() for w in ws], [w.vertex_cover for w in ws])
        roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
        obj = TrialCoverage(torch.stack([w.weights for w in ws]).float())
        p = make_params(g, roots, PAPER_WORLD.budget, obj, iterations=2, candidates="beam", beam_width=16,
                        max_depth=10)
        B = p.E * p.R
        gen = torch.Generator().manual_seed(0)
        vw = obj.weights.repeat_interleave(p.R, 0) * torch.rand(B, obj.weights.shape[1], generator=gen)
        bg = beam_tables(p)
        root = p.roots.reshape(-1)

        def before():
            return CE.best_paths(p.graph, root, p.budget, vw.clamp(min=0), beam_width=p.beam_width,
                                 max_depth=p.max_depth, prepared=bg)

        def now():
            return FC.chunked_beam_search(bg, root, p.budget.to(bg.step.dtype), vw.clamp(min=0),
                                          beam_width=p.beam_width, max_depth=p.max_depth, rank="projected")

        x, y = before(), now()
        same = torch.equal(x[0], y[0]) and torch.equal(x[1], y[1])
        tb, tn = [], []
        for _ in range(a.repeats):
            t = time.perf_counter()
            before()
            tb.append(time.perf_counter() - t)
            t = time.perf_counter()
            now()
            tn.append(time.perf_counter() - t)
        mb, mn = statistics.median(tb), statistics.median(tn)
        load = os.getloadavg()
        lines.append(f"B = {B} trees, width {p.beam_width}, depth {p.max_depth}: before (checked best_paths, "
                     f"prepared tables) {mb * 1e3:.2f} ms, now (functional) {mn * 1e3:.2f} ms per call, "
                     f"before/now {mb / mn:.3f}, identical paths and values: {same} | "
                     f"{platform.processor() or platform.machine()}, load {load[0]:.2f} {load[1]:.2f}, "
                     f"torch {torch.__version__}")
        print(lines[-1], flush=True)
    if a.out:
        with open(a.out, "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
