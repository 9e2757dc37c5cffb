"""Choose the paper protocol's one environment, and measure the references' beam convergence.

Issue #8 item 4: one fixed environment in the spirit of the paper's Fig. 3, chosen by
properties measured *before* any planner comparison. The thresholds below were fixed before
the scan; the scan goes through seeds in order and takes the first seed that meets all of
them, printing every scanned seed's properties.

    python scripts/select_paper_world.py scan [--first 0] [--count 20] [--beam-width 1024]
    python scripts/select_paper_world.py convergence [--world default|paper] [--seeds 0:10]
        [--widths 8,16,32,64,128,256,512,1024] [--max-depth 10] [--rank projected|value]
    python scripts/select_paper_world.py timing [--beam-width 256] [--trials 50] [--cache DIR]
    python scripts/select_paper_world.py figure [--beam-width 1024] [--out docs/paper_world.png]

Properties of a world (``R`` robots, overlap = :func:`reachable_overlap`, the Jaccard overlap
of the vertex sets each robot reaches within its budget, Dijkstra over the PRM):

* ``visible``: fraction of disks visible from some vertex (a vertex inside the disk);
* ``reach_w``: fraction of the total weight on disks some robot can reach within its budget;
* ``pair``: the largest overlap of two robots, and which pair;
* ``iso``: the smallest mean overlap of one robot with the others, and which robot;
* ``cen``, ``ind``: rewards (% of the total weight) of :func:`torchcomm.centralised.centralised`
  and :func:`torchcomm.centralised.independent`; ``ratio = ind / cen``; ``potential = cen - ind``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time

import torch

from sims.info_world import PAPER_SEED, PAPER_WORLD, WorldConfig, make_world, plot_world
from torchcomm.centralised import centralised, independent
from torchcomm.decmcts import stack_graphs
from torchcomm.experiment.info_gathering import reachable_overlap
from torchcomm.mcts import Graph

#: The candidate config, fixed before the scan (from a pilot on seeds 1000-1002, see
#: docs/paper_world.md): 7 robots start in a square of 8% of the map side around the centre,
#: robot 7 anywhere at least 45 from the centre; everything else is the default world
#: (1000-vertex PRM, 8 obstacles, 100 weighted disks, budget 60).
CANDIDATE = WorldConfig(start_spread=0.08, isolated_robots=1, isolation_distance=45.0)

#: Thresholds, fixed before the scan.
THRESHOLDS = {
    "visible": 1.0,  # every disk visible from some vertex (>=)
    "pair": 0.9,  # the most-overlapping pair's Jaccard overlap (>=)
    "iso": 0.5,  # the most isolated robot's mean overlap with the others (<=)
    "ratio": 0.5,  # independent reward / centralised reward (<=)
}
MAX_DEPTH = 10  # budget 60, edges of median length ~12: the beam never gains past 10 (measured)


def properties(world, *, beam_width: int, max_depth: int = MAX_DEPTH) -> dict:
    """Measured properties of one world (see the module docstring)."""
    import networkx as nx

    J = reachable_overlap([world])[0]
    R = J.shape[0]
    off = J - torch.eye(R, dtype=J.dtype)
    flat = int(off.argmax())
    i, j = divmod(flat, R)
    mean = off.sum(1) / (R - 1)
    iso = int(mean.argmin())
    reach = set()
    for s in world.starts.tolist():
        reach |= set(nx.single_source_dijkstra_path_length(world.graph, s, cutoff=world.budget, weight="length"))
    reach_cover = world.vertex_cover[sorted(reach)].any(0)
    w = world.weights.double()
    g = Graph(world.succ, world.edge_len, world.vertex_cover)
    kw = dict(beam_width=beam_width, max_depth=max_depth)
    cen = centralised(g, world.starts[None], world.budget, world.weights[None], **kw)
    ind = independent(g, world.starts[None], world.budget, world.weights[None], **kw)
    c, d = 100 * float(cen.reward[0]), 100 * float(ind.reward[0])
    return {
        "visible": float(world.vertex_cover.any(0).double().mean()),
        "reach_w": float((w * reach_cover).sum() / w.sum()),
        "pair": float(off[i, j]),
        "pair_ij": (min(i, j), max(i, j)),
        "iso": float(mean[iso]),
        "iso_robot": iso,
        "mean_overlap": [round(float(x), 3) for x in mean],
        "overlap": [[round(float(x), 2) for x in row] for row in J],
        "cen": c,
        "ind": d,
        "ratio": d / c,
        "potential": c - d,
        "cen_solo": [round(100 * float(x), 2) for x in cen.solo[0]],
        "ind_solo": [round(100 * float(x), 2) for x in ind.solo[0]],
        "cen_paths": cen.paths[0],
    }


def passes(p: dict) -> dict:
    return {
        "visible": p["visible"] >= THRESHOLDS["visible"],
        "pair": p["pair"] >= THRESHOLDS["pair"],
        "iso": p["iso"] <= THRESHOLDS["iso"],
        "ratio": p["ratio"] <= THRESHOLDS["ratio"],
    }


def _env() -> str:
    return (f"machine: {platform.node()} {platform.machine()} {os.cpu_count()} cpus, torch {torch.__version__}, "
            f"threads {torch.get_num_threads()}, loadavg {open('/proc/loadavg').read().split()[:3]}")


def scan(args) -> None:
    print(f"candidate config: {CANDIDATE}")
    print(f"thresholds: {THRESHOLDS}; beam_width {args.beam_width}, max_depth {MAX_DEPTH}")
    print("| seed | visible | reach_w | pair (i,j) | iso (robot) | centralised % | independent % | ratio | potential | pass |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    chosen = None
    for seed in range(args.first, args.first + args.count):
        t0 = time.perf_counter()
        p = properties(make_world(CANDIDATE, seed), beam_width=args.beam_width)
        ok = passes(p)
        flag = "yes" if all(ok.values()) else "no: " + ", ".join(k for k, v in ok.items() if not v)
        print(f"| {seed} | {p['visible']:.2f} | {p['reach_w']:.3f} | {p['pair']:.3f} {p['pair_ij']} | "
              f"{p['iso']:.3f} ({p['iso_robot']}) | {p['cen']:.2f} | {p['ind']:.2f} | {p['ratio']:.3f} | "
              f"{p['potential']:.2f} | {flag} |  <!-- {time.perf_counter() - t0:.1f} s -->", flush=True)
        if chosen is None and all(ok.values()):
            chosen = seed
            if not args.all:
                break
    print(f"first seed meeting all thresholds: {chosen}")
    print(_env())


def _worlds(kind: str, seeds: list[int], cache: str | None = None):
    if kind == "paper":
        return [make_world(PAPER_WORLD, PAPER_SEED)]
    if cache is None:
        return [make_world(WorldConfig(), s) for s in seeds]
    from sims.info_world import load_world, save_world

    os.makedirs(cache, exist_ok=True)
    out = []
    for s in seeds:
        path = os.path.join(cache, f"default_{s}.pt")
        w = load_world(path) if os.path.exists(path) else None
        if w is None or w.config != WorldConfig():
            w = make_world(WorldConfig(), s)
            save_world(w, path)
        out.append(w)
    return out


def _batch(worlds, copies: int = 1):
    ws = [w for w in worlds for _ in range(copies)]
    if len(worlds) == 1:  # one environment: every trial shares one graph
        w = worlds[0]
        g = Graph(w.succ, w.edge_len, w.vertex_cover)
        return g, w.starts.expand(len(ws), -1).contiguous(), w.weights.expand(len(ws), -1).contiguous(), w.budget
    g, V = stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
    return g, roots, torch.stack([w.weights for w in ws]), ws[0].budget


def convergence(args) -> None:
    lo, hi = (int(x) for x in args.seeds.split(":"))
    worlds = _worlds(args.world, list(range(lo, hi)), args.cache)
    g, roots, weights, budget = _batch(worlds)
    print(f"world {args.world} ({len(worlds)} worlds), max_depth {args.max_depth}, rank {args.rank}, {_env()}")
    print("| beam_width | centralised % | change | independent % | change | centralised s | independent s |")
    print("|---|---|---|---|---|---|---|")
    prev = None
    for W in (int(x) for x in args.widths.split(",")):
        t0 = time.perf_counter()
        kw = dict(beam_width=W, max_depth=args.max_depth, rank=args.rank)
        c = 100 * float(centralised(g, roots, budget, weights, **kw).reward.mean())
        t1 = time.perf_counter()
        i = 100 * float(independent(g, roots, budget, weights, **kw).reward.mean())
        t2 = time.perf_counter()
        dc = "" if prev is None else f"{c - prev[0]:+.2f}"
        di = "" if prev is None else f"{i - prev[1]:+.2f}"
        print(f"| {W} | {c:.2f} | {dc} | {i:.2f} | {di} | {t1 - t0:.2f} | {t2 - t1:.2f} |", flush=True)
        prev = (c, i)
    print(_env())


def timing(args) -> None:
    print(f"beam_width {args.beam_width}, max_depth {args.max_depth}, {_env()}")
    for kind in ("default", "paper"):
        worlds = _worlds(kind, list(range(args.trials)), args.cache)
        g, roots, weights, budget = _batch(worlds, copies=args.trials if kind == "paper" else 1)
        for fn in (centralised, independent):
            t0 = time.perf_counter()
            fn(g, roots, budget, weights, beam_width=args.beam_width, max_depth=args.max_depth)
            print(f"{kind} E={roots.shape[0]} R={roots.shape[1]} {fn.__name__}: {time.perf_counter() - t0:.2f} s, "
                  f"loadavg {open('/proc/loadavg').read().split()[:3]}", flush=True)


def figure(args) -> None:
    from matplotlib.figure import Figure

    w = make_world(PAPER_WORLD, PAPER_SEED)
    p = properties(w, beam_width=args.beam_width)
    fig = Figure(figsize=(8, 8))
    ax = fig.add_subplot()
    plot_world(w, paths=p["cen_paths"], ax=ax,
               title=f"paper world (seed {PAPER_SEED}): centralised paths, {p['cen']:.1f}% "
                     f"(independent {p['ind']:.1f}%)")
    # disks sized by weight: the world is drawn with one radius; outline circles scale with weight
    from matplotlib.patches import Circle

    wmax = float(w.weights.max())
    for (x, y), wt in zip(w.disk_xy.tolist(), w.weights.tolist()):
        ax.add_patch(Circle((x, y), 0.6 + 2.4 * wt / wmax, facecolor="none", edgecolor="0.1", linewidth=0.6, zorder=5))
    v = w.vertices
    for r, s in enumerate(w.starts.tolist()):
        ax.annotate(str(r), (float(v[s, 0]), float(v[s, 1])), textcoords="offset points", xytext=(4, 4),
                    fontsize=9, fontweight="bold", zorder=9)
    import io

    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=args.dpi, bbox_inches="tight")
    # a 256-colour palette keeps the figure well under the repository's 300 KB limit
    Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(args.out, optimize=True)
    p["cen_paths"] = p["cen_paths"].tolist()
    print(f"wrote {args.out}")
    for k, v in p.items():
        print(f"{k}: {v}")
    print(_env())


def main(argv=None) -> None:
    torch.set_num_threads(1)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("scan")
    s.add_argument("--first", type=int, default=0)
    s.add_argument("--count", type=int, default=20)
    s.add_argument("--beam-width", type=int, default=1024)
    s.add_argument("--all", action="store_true", help="scan all --count seeds (default: stop at the first pass)")
    c = sub.add_parser("convergence")
    c.add_argument("--world", choices=("default", "paper"), default="default")
    c.add_argument("--seeds", default="0:10")
    c.add_argument("--widths", default="8,16,32,64,128,256,512,1024")
    c.add_argument("--max-depth", type=int, default=MAX_DEPTH)
    c.add_argument("--rank", choices=("projected", "value"), default="projected")
    c.add_argument("--cache", default=None, help="folder to keep the default worlds in (generated once)")
    t = sub.add_parser("timing")
    t.add_argument("--beam-width", type=int, default=256)
    t.add_argument("--max-depth", type=int, default=MAX_DEPTH)
    t.add_argument("--trials", type=int, default=50)
    t.add_argument("--cache", default=None, help="folder to keep the default worlds in (generated once)")
    f = sub.add_parser("figure")
    f.add_argument("--beam-width", type=int, default=1024)
    f.add_argument("--out", default="docs/paper_world.png")
    f.add_argument("--dpi", type=int, default=90)
    args = ap.parse_args(argv)
    {"scan": scan, "convergence": convergence, "timing": timing, "figure": figure}[args.cmd](args)


if __name__ == "__main__":
    main()
