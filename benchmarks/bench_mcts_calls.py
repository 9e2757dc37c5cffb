"""Benchmark: many small ``search`` calls on one growing tree, as ``DecMCTS`` makes them
(frozen pre-issue-#8 baseline vs the new search, torch eager and native numba, interleaved, CPU time).

    python benchmarks/bench_mcts_calls.py [--calls 40] [--sims 16] [--copies 8] [--repeats 3]

Default world of ``sims.info_world`` (V = 1000, A = 42), ``max_depth = ceil(budget / (0.6 r))``,
float32, ``c_p = 0.1``, ``inplace=True`` as ``DecMCTS.local_step``; ``--rollout ratio`` uses the
information-gathering experiment's default rollout (``ratio_policy(0.0)``). The numba backend's
JIT compile is excluded (a warm-up search first). Prints one line.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import _mcts_baseline as baseline  # noqa: E402

from sims.info_world import WorldConfig, make_world  # noqa: E402
from torchcomm import mcts  # noqa: E402
from torchcomm.decmcts.rollouts import ratio_policy  # noqa: E402


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=40)
    ap.add_argument("--sims", type=int, default=16)
    ap.add_argument("--copies", type=int, default=8, help="trees = copies x robots")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rollout", choices=("uniform", "ratio"), default="uniform")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    cfg = WorldConfig()
    world = make_world(cfg, 0)
    g = mcts.Graph(world.succ, world.edge_len, world.vertex_cover)
    md = math.ceil(world.budget / (0.6 * cfg.connection_radius))
    roots = world.starts.repeat(args.copies)
    B = roots.numel()
    w = (world.weights / world.weights.sum()).expand(B, -1).contiguous()
    bud = torch.full((B,), float(world.budget))
    S, calls = args.sims, args.calls
    kw = {} if args.rollout == "uniform" else {"rollout": ratio_policy(0.0)}
    variants = [("new eager", mcts, dict(kw, backend="torch")), ("numba", mcts, dict(kw, backend="numba"))]
    if args.rollout == "uniform":  # the frozen baseline has no ratio rollout
        variants.insert(0, ("baseline", baseline, {}))
    best, trees = {}, {}
    warm = mcts.init_tree(roots[:2], bud[:2], num_nodes=S + 1, max_depth=md, num_actions=g.succ.shape[1])
    mcts.search(warm, g, w[:2], S, c_p=0.1, generator=torch.Generator().manual_seed(0), **variants[-1][2])
    for _ in range(args.repeats):
        for name, mod, extra in variants:
            prep = mod.prepare_graph(g, torch.float32)
            t = mod.init_tree(roots, bud, num_nodes=S * calls + 1, max_depth=md, num_actions=g.succ.shape[1])
            gen = torch.Generator().manual_seed(0)
            t0 = time.process_time()
            for _ in range(calls):
                t = mod.search(t, prep, w, S, c_p=0.1, generator=gen, inplace=True, **extra)
            best[name] = min(best.get(name, math.inf), time.process_time() - t0)
            trees[name] = t
    ref = variants[0][0]
    same = {name: all(torch.equal(x, y) for x, y in zip(trees[ref], trees[name])) for name, _, _ in variants[1:]}
    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"rollout {args.rollout}; CPU s (fastest of {args.repeats}): "
          + ", ".join(f"{k} {v:.2f}" for k, v in best.items())
          + "; speed-up over " + ref + ": " + ", ".join(f"{k} {best[ref] / best[k]:.2f}x" for k, _, _ in variants[1:])
          + f"; bit-identical trees to {ref}: {same}; "
          f"B={B} S={S} calls={calls} max_depth={md} A={g.succ.shape[1]}; load {load}")


if __name__ == "__main__":
    main()
