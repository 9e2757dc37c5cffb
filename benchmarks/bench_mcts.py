"""Benchmark: batched D-UCT search (torch eager, ``compile=True`` and the native numba backend)
vs the frozen pre-issue-#8 search (``benchmarks/_mcts_baseline.py``) and the one-tree-at-a-time
plain-Python reference.

All run on the same random geometric graph, side by side in one run (interleaved, CPU time of
this single-threaded process); the reference is timed on fewer trees and reported per tree.
Also counts aten dispatches per simulation and times the new search's kernels. Writes
``benchmarks/results_mcts.md`` (its hand-written notes section and the ablation section are
kept).

    python benchmarks/bench_mcts.py [--trials 50] [--robots 8] [--sims 200] [--ref-trees 40]
        [--scale-trees 4000] [--repeats 3] [--scale-repeats 2] [--no-compile] [--no-jit-cost] [--ablation]

Both tree counts run with given draws and with generator draws. The numba backend's one-off JIT
compile is excluded from its timings (a warm-up call) and measured apart, in fresh processes:
with an empty numba cache (cold) and again with the cache that run filled (``cache=True``).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import _mcts_baseline as baseline  # noqa: E402  (the frozen search before issue #8)

from torchcomm._mcts_reference import RefGraph, RefTree  # noqa: E402
from torchcomm.mcts import Graph, init_tree, path_cost, prepare_graph, search, top_candidates  # noqa: E402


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


ABLATION_MARK = "<!-- ablation (python benchmarks/bench_mcts.py --ablation) -->"
NOTES_MARK = "<!-- notes (hand-written; kept when the timings above are regenerated) -->"

ABLATION_CONFIGS = [  # (label, search keyword arguments); c_p = 0.1 is the experiment's default
    ("default: uniform rollout, D-UCT, c_p=0.1", dict(c_p=0.1)),
    ("D-UCT, c_p=0.707 (module default)", dict(c_p=1 / math.sqrt(2))),
    ("normalise_uct, c_p=0.1", dict(c_p=0.1, normalise_uct=True)),
    ("normalise_uct, c_p=0.3", dict(c_p=0.3, normalise_uct=True)),
    ("rollout=greedy, epsilon=0.1", dict(c_p=0.1, rollout="greedy", rollout_epsilon=0.1)),
    ("rollout=greedy, epsilon=0.3", dict(c_p=0.1, rollout="greedy", rollout_epsilon=0.3)),
    ("rollout=greedy, epsilon=0.0", dict(c_p=0.1, rollout="greedy", rollout_epsilon=0.0)),
    ("rollout=softmax, T=0.05", dict(c_p=0.1, rollout="softmax", rollout_temperature=0.05)),
    ("rollout=softmax, T=0.2", dict(c_p=0.1, rollout="softmax", rollout_temperature=0.2)),
    ("greedy eps=0.1 + normalise_uct c_p=0.3", dict(c_p=0.3, normalise_uct=True, rollout="greedy", rollout_epsilon=0.1)),
]


def _path_values(paths, cover, w):
    """Value ``[B, K]`` of ``paths [B, K, H]`` (-1 padded) under weights ``w [B, D]``."""
    c = cover[paths.clamp(min=0)] & (paths >= 0)[..., None]
    return (c.any(-2).to(w.dtype) * w[:, None, :]).sum(-1)


def ablation(args) -> list[str]:
    """Best-found and picked path value of one search per robot vs a wide beam search."""
    from sims.info_world import WorldConfig, make_world
    from torchcomm.experiment.info_gathering import TINY_WORLD
    from torchcomm.functional.centralised import beam_graph, beam_search

    out = []
    worlds = [("TINY_WORLD (V=120, D=15, 3 robots)", TINY_WORLD, [0, 1, 2, 3]),
              ("default WorldConfig (V=1000, D=100, 8 robots)", WorldConfig(), [0, 1])]
    reps = args.ablation_reps
    for wname, cfg, seeds in worlds:
        rows = {}
        t0 = time.perf_counter()
        for seed in seeds:
            world = make_world(cfg, seed)
            g = Graph(world.succ, world.edge_len.double(), world.vertex_cover)
            R = world.starts.numel()
            md = math.ceil(world.budget / (0.6 * cfg.connection_radius))
            wt = (world.weights / world.weights.sum()).double()
            roots = world.starts.repeat(reps)
            B = roots.numel()
            budget = torch.full((B,), float(world.budget), dtype=torch.float64)
            w = wt.expand(B, -1).contiguous()
            bg = beam_graph(world.succ, world.edge_len, world.vertex_cover, torch.float64)
            _, best = beam_search(bg, world.starts, budget[:R], w[:R], beam_width=args.ablation_beam, max_depth=md)
            best = best.repeat(reps)
            prep = prepare_graph(g, torch.float64)
            for S in args.ablation_sims:
                for label, kw in ABLATION_CONFIGS:
                    tree = init_tree(roots, budget, num_nodes=S + 1, max_depth=md, num_actions=g.succ.shape[1])
                    tree = search(tree, prep, w, S, generator=torch.Generator().manual_seed(seed), inplace=True, **kw)
                    found = _path_values(tree.rollout, g.vertex_cover, w).max(-1).values  # best stored rollout
                    picked = _path_values(top_candidates(tree, g, 1)[0], g.vertex_cover, w)[:, 0]
                    acc = rows.setdefault((S, label), [[], []])
                    acc[0].append(found / best)
                    acc[1].append(picked / best)
        el = time.perf_counter() - t0
        out += [f"### {wname}, seeds {seeds}, {reps} independent searches per robot", "",
                f"Reference: `functional.centralised.beam_search`, width {args.ablation_beam}, same budget and "
                f"max_depth (ceil(budget / (0.6 connection_radius))). Values are fractions of the beam's path "
                f"value, mean (± s.e.) over {len(seeds)} worlds x robots x {reps} searches; wall {el:.0f} s.", "",
                "| S | lever (search keywords) | best rollout in tree / beam | top candidate / beam |",
                "|---:|---|---:|---:|"]
        for (S, label), (f, p) in rows.items():
            f, p = torch.cat(f), torch.cat(p)
            se = lambda x: float(x.std() / math.sqrt(x.numel()))
            out.append(f"| {S} | {label} | {float(f.mean()):.3f} ± {se(f):.3f} | {float(p.mean()):.3f} ± {se(p):.3f} |")
        out.append("")
    return out


PHASES = ("select", "expand", "rollout", "coverage_reward", "best_children", "backup")


def profile_phases(roots, budget, w, prep, prep_base, S: int, md: int, A: int) -> dict:
    """Aten dispatches per simulation (baseline vs new eager, ``S`` simulations, given draws)
    and the new search's CPU time per phase (``time.process_time`` around each kernel)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    from torchcomm.functional import mcts as F

    B = roots.numel()
    u = torch.rand(S, B, md + 1, generator=torch.Generator().manual_seed(4))
    counts = {"baseline": 0, "new": 0}
    where = ["baseline"]

    class Count(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            counts[where[0]] += 1
            return func(*args, **(kwargs or {}))

    with Count():
        baseline.search(baseline.init_tree(roots, budget, num_nodes=S + 1, max_depth=md, num_actions=A), prep_base,
                        w, S, uniforms=u)
        where[0] = "new"
        search(init_tree(roots, budget, num_nodes=S + 1, max_depth=md, num_actions=A), prep, w, S, uniforms=u,
               backend="torch")
    spent = {name: 0.0 for name in PHASES}
    stack = []
    # the kernels are looked up in the modules that call them (the package split, issue #10)
    from torchcomm.functional.mcts import backprop, scratch, simulation

    users = {name: [simulation] for name in PHASES}
    users["best_children"] = [backprop, scratch]
    saved = {name: getattr(F, name) for name in PHASES}

    def timed(name, f):
        def g(*a, **k):
            t0 = time.process_time()
            stack.append(0.0)
            try:
                return f(*a, **k)
            finally:
                dt = time.process_time() - t0
                spent[name] += dt - stack.pop()  # own time: nested kernels (best_children in backup) apart
                if stack:
                    stack[-1] += dt
        return g

    try:
        for name in PHASES:
            for mod in users[name]:
                setattr(mod, name, timed(name, saved[name]))
        t0 = time.process_time()
        search(init_tree(roots, budget, num_nodes=S + 1, max_depth=md, num_actions=A), prep, w, S, uniforms=u,
               backend="torch")
        total = time.process_time() - t0
    finally:
        for name, f in saved.items():
            for mod in users[name]:
                setattr(mod, name, f)
    return {"dispatch": {k: v / S for k, v in counts.items()}, "ms": {k: 1e3 * v / S for k, v in spent.items()},
            "total_ms": 1e3 * total / S}


_JIT_SNIPPET = """
import time, torch
torch.set_num_threads(1)
t0 = time.perf_counter()
from torchcomm.mcts import Graph, init_tree, search
g = Graph(torch.tensor([[1, 2], [0, 2], [0, 1]]), torch.ones(3, 2), torch.eye(3, dtype=torch.bool))
t1 = time.perf_counter()
for dt in (torch.float32, torch.float64):
    t = init_tree(torch.tensor([0]), torch.tensor([2.0], dtype=dt), num_nodes=5, max_depth=2, num_actions=2)
    search(t, g, torch.ones(1, 3, dtype=dt), 4, generator=torch.Generator().manual_seed(0), backend="numba")
print(time.perf_counter() - t1)
"""


def jit_cost() -> tuple[float, float]:
    """Seconds of the first native search calls (float32 and float64, one tiny search each) in
    a fresh process: with an empty numba cache (cold JIT) and with the cache it filled."""
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        out = [float(subprocess.run([sys.executable, "-c", _JIT_SNIPPET], env=env, check=True, capture_output=True,
                                    text=True).stdout.split()[-1]) for _ in range(2)]
    return out[0], out[1]


def clock() -> float:
    """CPU seconds of this process: with one torch thread, a fairer measure than wall time when
    other jobs share the cores (waiting for a core is not counted)."""
    return time.process_time()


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
    ap.add_argument("--scale-repeats", type=int, default=2, help="timed runs of each at --scale-trees")
    # One thread: on a shared 2-core machine, two torch threads contend with the other
    # processes and ran ~10x slower in our measurements.
    ap.add_argument("--threads", type=int, default=1, help="torch threads (0 = torch default)")
    ap.add_argument("--no-compile", action="store_true", help="skip the compile=True rows")
    ap.add_argument("--no-jit-cost", action="store_true", help="skip the fresh-process JIT compile timing")
    ap.add_argument("--profile-sims", type=int, default=20,
                    help="simulations of the dispatch count / per-kernel time table (0 = skip)")
    ap.add_argument("--ablation", action="store_true",
                    help="instead of the timings: the search-strength lever ablation (section of --out)")
    ap.add_argument("--ablation-sims", type=int, nargs="+", default=[16, 64, 256])
    ap.add_argument("--ablation-reps", type=int, default=8)
    ap.add_argument("--ablation-beam", type=int, default=256)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("results_mcts.md"))
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    old = args.out.read_text() if args.out.exists() else ""
    head, mark, tail = old.partition(ABLATION_MARK)
    if args.ablation:
        t0 = time.perf_counter()
        lines = ablation(args)
        load = "/".join(f"{x:.1f}" for x in os.getloadavg())
        cmd = "python benchmarks/bench_mcts.py " + " ".join(argv if argv is not None else sys.argv[1:])
        text = "\n".join([ABLATION_MARK, "", "## Search-strength levers (one search per robot, alone)", "",
                          f"Command: `{cmd.strip()}` ({time.perf_counter() - t0:.0f} s, float64, load {load})", ""] + lines)
        print(text)
        args.out.write_text((head.rstrip() + "\n\n" if head.strip() else "") + text)
        return

    graph = geometric_graph(args.vertices, args.degree, args.disks, 0.05, seed=0)
    B = args.trials * args.robots
    B_all = max(B, args.scale_trees)
    gen = torch.Generator().manual_seed(1)
    roots = torch.randint(0, args.vertices, (B_all,), generator=gen)
    budget = torch.full((B_all,), args.budget)
    w = torch.rand(B_all, args.disks, generator=gen)
    w = w / w.sum(-1, keepdim=True)  # total available reward 1 per tree
    S, md = args.sims, args.max_depth
    B_draws = max(B, args.scale_trees)
    uniforms = torch.rand(S, B_draws, md + 1, generator=gen)  # the same draws for all implementations

    prep = prepare_graph(graph, torch.float32)
    prep_base = baseline.prepare_graph(graph, torch.float32)

    def batched(n_trees, draws=True, impl="eager"):
        mod = baseline if impl == "baseline" else None
        mk = baseline.init_tree if mod else init_tree
        tree = mk(roots[:n_trees], budget[:n_trees], num_nodes=S + 1, max_depth=md, num_actions=args.degree)
        kw = {"uniforms": uniforms[:, :n_trees]} if draws else {"generator": torch.Generator().manual_seed(2)}
        t0 = clock()
        if mod:
            tree = baseline.search(tree, prep_base, w[:n_trees], S, **kw)
        else:
            tree = search(tree, prep, w[:n_trees], S, compile=impl == "compiled",
                          backend="numba" if impl == "numba" else "torch", **kw)
        return clock() - t0, tree

    rg = RefGraph(Graph(graph.succ, graph.edge_len.double(), graph.vertex_cover))
    w_list = [w[b].double().tolist() for b in range(args.ref_trees)]
    u_list = [uniforms[:, b].double().tolist() for b in range(args.ref_trees)]

    def reference():
        t0 = clock()
        refs = []
        for b in range(args.ref_trees):
            ref = RefTree(int(roots[b]), float(budget[b]), num_nodes=S + 1, max_depth=md, num_actions=args.degree)
            ref.search(rg, w_list[b], u_list[b])
            refs.append(ref)
        return clock() - t0, refs

    impls = ["baseline", "eager", "numba"] + ([] if args.no_compile else ["compiled"])
    t_compile = {}
    t_warm = {}
    for impl in impls:  # warm-up; the first compiled call of each width compiles (numba: JIT or its cache)
        tw = time.perf_counter()
        batched(min(B, 8), impl=impl)
        t_warm[impl] = time.perf_counter() - tw
        if impl == "compiled":
            for n in {B, args.scale_trees} - {0}:
                tc = time.perf_counter()
                search(init_tree(roots[:n], budget[:n], num_nodes=S + 1, max_depth=md, num_actions=args.degree),
                       prep, w[:n], 1, compile=True, generator=torch.Generator().manual_seed(3))
                t_compile[n] = time.perf_counter() - tc
    # interleave the runs so that load from other processes hits all alike
    best = {}
    trees = {}
    for _ in range(args.repeats):
        for impl in impls:
            tb, trees[impl] = batched(B, impl=impl)
            best[(impl, B)] = min(best.get((impl, B), math.inf), tb)
        tr, refs = reference()
        best[("ref", args.ref_trees)] = min(best.get(("ref", args.ref_trees), math.inf), tr)
        for impl in impls:  # generator draws at B trees
            tb, trees[(impl, "gen")] = batched(B, draws=False, impl=impl)
            best[(impl, B, "gen")] = min(best.get((impl, B, "gen"), math.inf), tb)
    scale = {}
    if args.scale_trees:
        for _ in range(args.scale_repeats):
            for draws in (False, True):
                for impl in impls:
                    ts, tr_ = batched(args.scale_trees, draws=draws, impl=impl)
                    key = (impl, args.scale_trees) + (() if draws else ("gen",))
                    best[key] = min(best.get(key, math.inf), ts)
                    if impl in ("eager", "numba"):
                        scale[(impl, draws)] = tr_
                    del tr_
    same_native = {}  # numba vs torch eager, every field bit-identical
    same_native[(B, "given")] = all(torch.equal(x, y) for x, y in zip(trees["eager"], trees["numba"]))
    same_native[(B, "gen")] = all(torch.equal(x, y) for x, y in zip(trees[("eager", "gen")], trees[("numba", "gen")]))
    for draws in (True, False):
        if ("eager", draws) in scale:
            same_native[(args.scale_trees, "given" if draws else "gen")] = all(
                torch.equal(x, y) for x, y in zip(scale[("eager", draws)], scale[("numba", draws)]))
    scale.clear()
    jit = None if args.no_jit_cost else jit_cost()
    prof = {n: profile_phases(roots[:n], budget[:n], w[:n], prep, prep_base, args.profile_sims, md, args.degree)
            for n in sorted({B, args.scale_trees} - {0})} if args.profile_sims else {}
    tree = trees["eager"]
    paths, _, valid = top_candidates(tree, graph, 10)
    assert bool((path_cost(paths, graph)[valid] <= args.budget + 1e-5).all())
    same_ref = sum(len(r.nodes) == int(tree.num_nodes[b]) for b, r in enumerate(refs))
    same_base = all(torch.equal(x, y) for x, y in zip(trees["baseline"], trees["eager"]))
    same_shape = all(torch.equal(x, y) for x, y in zip(trees["baseline"], trees["eager"]) if not x.is_floating_point())
    rel = max(float(((x - y).abs() / y.abs().clamp(min=1e-30)).max()) for x, y in zip(trees["baseline"], trees["eager"])
              if x.is_floating_point())
    same_comp = None
    if "compiled" in trees:
        same_comp = sum(bool((trees["compiled"].num_nodes[b] == tree.num_nodes[b])
                             and torch.equal(trees["compiled"].children[b], tree.children[b])) for b in range(B))
    mean_len = float((tree.rollout[:, 1:S + 1] >= 0).sum(-1).double().mean())
    names = {"baseline": "baseline (frozen pre-#8 search)", "eager": "new `search`, eager",
             "compiled": "new `search`, `compile=True`", "numba": "new `search`, `backend=\"numba\"`",
             "ref": "plain-Python reference"}
    rows = []
    for key, t in best.items():
        n = key[1]
        rows.append((names[key[0]] + (", generator draws" if len(key) > 2 else ", given draws"), n, t, n * S / t, key))

    def speedup(impl, n, *gen):
        k0, k1 = ("baseline", n, *gen), (impl, n, *gen)
        return best[k0] / best[k1] if k0 in best and k1 in best else None

    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    cmd = "python benchmarks/bench_mcts.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# Batched D-UCT search: new (torch eager, compiled, native numba) vs the frozen baseline and the "
        "plain-Python reference",
        "",
        f"Command: `{cmd.strip()}`  ",
        f"Machine: {platform.machine()} CPU, {os.cpu_count()} cores (shared), torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch thread(s), Python {platform.python_version()}; "
        f"CPU time (`time.process_time`), fastest of {args.repeats} interleaved runs ({args.scale_repeats} at "
        f"{args.scale_trees} trees)  ",
        f"Graph: V={args.vertices} random geometric (unit square, {args.degree}-nearest-neighbour directed edges), "
        f"D={args.disks} disks (radius 0.05), budget {args.budget}, max_depth {md} (H={md + 1}), "
        f"S={S} simulations per tree, float32 (reference: Python floats), "
        f"mean stored sequence length {mean_len:.1f} vertices.",
        "",
        "| implementation | trees | CPU s | tree-simulations / CPU s |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {name} | {n} | {t:.2f} | {rate:,.0f} |" for name, n, t, rate, _ in rows]
    lines += ["", "Speed-up over the baseline (tree-simulations per second, same run):", ""]
    for impl in impls[1:]:
        for key in ((impl, B), (impl, B, "gen"), (impl, args.scale_trees), (impl, args.scale_trees, "gen")):
            r = speedup(*key)
            if r is not None:
                lines.append(f"- {names[impl]}, {key[1]} trees, {'generator' if len(key) > 2 else 'given'} draws: "
                             f"**{r:.2f}x**")
    lines.append("- native vs torch eager, every tree field bit-identical: "
                 + ", ".join(f"{n} trees {d} draws {v}" for (n, d), v in same_native.items()))
    lines.append(f"- numba warm-up call in this process (8 trees; JIT compile or numba's cache): {t_warm['numba']:.1f} s"
                 + ("" if jit is None else f"; fresh process, first float32 + float64 native search: cold JIT "
                    f"{jit[0]:.1f} s, from the cache (`cache=True`) {jit[1]:.1f} s"))
    if t_compile:
        lines.append("- one-off compile (first call per width): " + ", ".join(f"{n} trees {t:.0f} s" for n, t in t_compile.items()))
    lines += [
        "",
        f"New eager search given the same uniforms: every integer field (tree shape, visits, stamps, rollouts) equal "
        f"to the baseline's on all {B} trees: {same_shape}; all fields bit-identical: {same_base} (largest relative "
        f"difference of a float field {rel:.1e}: torch's pow rounds some gamma^k differently in its SIMD and scalar "
        "paths, and the baseline's decay of an edge depends on its position in the batch). "
        f"Same node counts as the plain-Python reference in {same_ref}/{args.ref_trees} trees "
        "(float32 vs float64 may break rare near-ties)."
        + ("" if same_comp is None else f" Compiled: same tree shape as eager in {same_comp}/{B} trees "
           "(Inductor may round differently)."),
        "",
        f"Load average (1/5/15 min) at the end of the run: {load} -- other jobs shared the",
        "2 cores, so absolute rates vary by up to ~2-5x between runs; the runs are",
        "interleaved so that all implementations see the same load.",
        "",
    ]
    if prof:
        lines += ["### Where the time goes (new eager search)", "",
                  f"Aten dispatches per simulation (counted with a `TorchDispatchMode`, {args.profile_sims} simulations "
                  "from fresh trees, the same draws) and the new search's CPU time per kernel (`time.process_time`, "
                  "own time; `backup` excludes its `best_children`; the rest is the simulation glue):", "",
                  "| trees | dispatches: baseline | dispatches: new | new ms / simulation | "
                  + " | ".join(PHASES) + " | glue |",
                  "|---:|---:|---:|---:|" + "---:|" * (len(PHASES) + 1)]
        for n, p in prof.items():
            glue = p["total_ms"] - sum(p["ms"].values())
            lines.append(f"| {n} | {p['dispatch']['baseline']:.0f} | {p['dispatch']['new']:.0f} | {p['total_ms']:.2f} | "
                         + " | ".join(f"{p['ms'][k]:.2f}" for k in PHASES) + f" | {glue:.2f} |")
        lines.append("")
    text = "\n".join(lines)
    print(text)
    notes = head[head.index(NOTES_MARK):].rstrip() + "\n" if NOTES_MARK in head else ""
    args.out.write_text(text + ("\n" + notes if notes else "") + ("\n" + mark + tail if mark else ""))


if __name__ == "__main__":
    main()
