"""Benchmark: batched D-UCT search vs the one-tree-at-a-time plain-Python reference.

Both run on the same random geometric graph, side by side in one run; the reference is
timed on fewer trees and reported per tree. Writes ``benchmarks/results_mcts.md``.

    python benchmarks/bench_mcts.py [--trees 400] [--sims 100] [--ref-trees 8] [--threads 0]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import sys
import time
from pathlib import Path

import torch

from torchcomm._mcts_reference import RefGraph, RefTree
from torchcomm.mcts import Graph, init_tree, path_cost, search, top_candidates


def geometric_graph(V: int, degree: int, D: int, disk_radius: float, seed: int, dtype=torch.float32) -> Graph:
    """Directed ``degree``-nearest-neighbour graph on ``V`` uniform points of the unit square."""
    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(V, 2, generator=g, dtype=torch.float64)
    dist = torch.cdist(pts, pts)
    dist.fill_diagonal_(math.inf)
    lens, succ = dist.topk(degree, dim=1, largest=False)
    centers = torch.rand(D, 2, generator=g, dtype=torch.float64)
    cover = torch.cdist(pts, centers) <= disk_radius
    return Graph(succ, lens.to(dtype), cover)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, default=1000)
    ap.add_argument("--degree", type=int, default=10)
    ap.add_argument("--disks", type=int, default=200)
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--robots", type=int, default=8)
    ap.add_argument("--sims", type=int, default=200)
    ap.add_argument("--max-depth", type=int, default=29, help="H = max_depth + 1")
    ap.add_argument("--budget", type=float, default=1.0)
    ap.add_argument("--ref-trees", type=int, default=40)
    ap.add_argument("--scale-trees", type=int, default=4000, help="one extra batched run this wide (0 = skip)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each; the fastest is reported")
    # One thread: on a shared 2-core machine, two torch threads contend with the other
    # processes and ran ~10x slower in our measurements.
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0 = torch default)")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_mcts.md"))
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    graph = geometric_graph(args.vertices, args.degree, args.disks, 0.05, seed=0)
    B = args.trials * args.robots
    B_all = max(B, args.scale_trees)
    gen = torch.Generator().manual_seed(1)
    roots = torch.randint(0, args.vertices, (B_all,), generator=gen)
    budget = torch.full((B_all,), args.budget)
    w = torch.rand(B_all, args.disks, generator=gen)
    w = w / w.sum(-1, keepdim=True)  # total available reward 1 per tree
    S, md = args.sims, args.max_depth
    uniforms = torch.rand(S, B, md + 1, generator=gen)  # the same draws for both implementations

    def batched(n_trees, draws=True):
        tree = init_tree(roots[:n_trees], budget[:n_trees], num_nodes=S + 1, max_depth=md, num_actions=args.degree)
        t0 = time.perf_counter()
        if draws:
            tree = search(tree, graph, w[:n_trees], S, uniforms=uniforms[:, :n_trees])
        else:  # realistic use: draws from a generator inside the search
            tree = search(tree, graph, w[:n_trees], S, generator=torch.Generator().manual_seed(2))
        return time.perf_counter() - t0, tree

    rg = RefGraph(Graph(graph.succ, graph.edge_len.double(), graph.vertex_cover))
    w_list = [w[b].double().tolist() for b in range(args.ref_trees)]
    u_list = [uniforms[:, b].double().tolist() for b in range(args.ref_trees)]

    def reference():
        t0 = time.perf_counter()
        refs = []
        for b in range(args.ref_trees):
            ref = RefTree(int(roots[b]), float(budget[b]), num_nodes=S + 1, max_depth=md, num_actions=args.degree)
            ref.search(rg, w_list[b], u_list[b])
            refs.append(ref)
        return time.perf_counter() - t0, refs

    batched(min(B, 8))  # warm-up
    # interleave the runs so that load from other processes hits both alike
    t_batch = t_small = t_ref = t_gen = math.inf
    for _ in range(args.repeats):
        tb, tree = batched(B)
        ts, _ = batched(args.ref_trees)
        tr, refs = reference()
        tg, _ = batched(B, draws=False)
        t_batch, t_small, t_ref, t_gen = min(t_batch, tb), min(t_small, ts), min(t_ref, tr), min(t_gen, tg)
    t_scale = batched(args.scale_trees, draws=False)[0] if args.scale_trees else None

    paths, _, valid = top_candidates(tree, graph, 10)
    assert bool((path_cost(paths, graph)[valid] <= args.budget + 1e-5).all())
    same = sum(len(r.nodes) == int(tree.num_nodes[b]) for b, r in enumerate(refs))
    mean_len = float((tree.rollout[:, 1:S + 1] >= 0).sum(-1).double().mean())

    rows = [
        ("batched `search`, given draws", B, t_batch, B * S / t_batch),
        ("batched `search`, given draws", args.ref_trees, t_small, args.ref_trees * S / t_small),
        ("plain-Python reference, given draws", args.ref_trees, t_ref, args.ref_trees * S / t_ref),
        ("batched `search`, generator draws", B, t_gen, B * S / t_gen),
    ]
    if t_scale is not None:
        rows.append(("batched `search`, generator draws (1 run)", args.scale_trees, t_scale, args.scale_trees * S / t_scale))
    ratio = rows[0][3] / rows[2][3]
    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    cmd = "python benchmarks/bench_mcts.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# Batched D-UCT search vs one-tree-at-a-time reference",
        "",
        f"Command: `{cmd.strip()}`  ",
        f"Machine: {platform.machine()} CPU, {os.cpu_count()} cores (shared), torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch thread(s), Python {platform.python_version()}; "
        f"fastest of {args.repeats} interleaved runs  ",
        f"Graph: V={args.vertices} random geometric (unit square, {args.degree}-nearest-neighbour directed edges), "
        f"D={args.disks} disks (radius 0.05), budget {args.budget}, max_depth {md} (H={md + 1}), "
        f"S={S} simulations per tree, float32 (reference: Python floats), "
        f"mean stored sequence length {mean_len:.1f} vertices.",
        "",
        "| implementation | trees | wall s | tree-simulations / s |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {name} | {n} | {t:.2f} | {rate:,.0f} |" for name, n, t, rate in rows]
    lines += [
        "",
        f"Batched ({B} trees) / reference: **{ratio:.1f}x** tree-simulations per second. "
        f"Same node counts as the reference in {same}/{args.ref_trees} trees given the same uniforms "
        "(float32 vs float64 may break rare near-ties).",
        "",
        "The batched search issues a fixed number of tensor ops per simulation (selection:",
        "~30 per depth level; rollout: ~10 per step) whatever the number of trees, so with",
        "few trees it is bound by per-op overhead (compare its rows at different widths); the",
        "reference's rate per tree does not depend on the number of trees.",
        f"Load average (1/5/15 min) at the end of the run: {load} -- other jobs shared the",
        "2 cores, so absolute rates vary by up to ~2-3x between runs, and the ratio too",
        "(the many small ops of the batched search suffer more from contention); the runs",
        "are interleaved so that both implementations see the same load.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
