"""Recorded comparison (issue #10): the beam-search kernels of torchcomm/functional/centralised.py at
an older commit (read with ``git show``; default 677aff8, before the hash codes were drawn on the
inputs' device) vs the current ones, on the CPU: best paths and values of ``beam_search`` and
``projected_beam_search`` (dedupe on and off), and ``centralised`` / ``independent`` through the
checked API, on the paper world (widths 16-1024) and three tiny worlds with random value weights,
float32 and float64 lengths, and ``best_paths(..., prepared=prepare_beam(...))`` (the tables built
once, as DecMCTS's beam rule calls it; not at commits before it existed) vs the old kernels
rebuilding them per call. Every output must be bit-identical. Session 15 (H5): run with
``--commit 24fd73e`` (before the index_select / prepared-table changes).

    .venv/bin/python benchmarks/check_centralised_old_new.py [--commit 677aff8]   # exit 1 on a difference
"""
import argparse
import contextlib
import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
torch.set_num_threads(1)
ap = argparse.ArgumentParser()
ap.add_argument("--commit", default="677aff8")
args = ap.parse_args()

import torchcomm.centralised as CE  # noqa: E402
import torchcomm.functional.centralised as new  # noqa: E402
from sims.info_world import WorldConfig, make_world, paper_world  # noqa: E402
from torchcomm.mcts import Graph  # noqa: E402

tmp = tempfile.NamedTemporaryFile("w", suffix=".py", delete=False)
tmp.write(subprocess.run(["git", "show", f"{args.commit}:torchcomm/functional/centralised.py"], check=True,
                         capture_output=True, text=True).stdout)
tmp.close()
spec = importlib.util.spec_from_file_location("centralised_orig", tmp.name)
old = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = old
spec.loader.exec_module(old)


@contextlib.contextmanager
def old_kernels():
    """The checked API with the old kernels swapped in: the tables (``CE.beam_graph``) and the
    searches the functional chunked runner calls (``new.beam_search`` / ``new.projected_beam_search``)."""
    targets = [(CE, "beam_graph"), (new, "beam_search"), (new, "projected_beam_search")]
    saved = [(m, k, getattr(m, k)) for m, k in targets]
    try:
        for m, k in targets:
            setattr(m, k, getattr(old, k))
        yield
    finally:
        for m, k, v in saved:
            setattr(m, k, v)

TINY = WorldConfig(width=40.0, height=40.0, num_obstacles=2, num_vertices=120, num_disks=15, num_robots=3,
                   budget=25.0, min_reachable=8)
worlds = [("paper", paper_world(), (16, 128, 1024))] + [(f"tiny{s}", make_world(TINY, s), (4, 16, 64)) for s in range(3)]
ok, n = True, 0


def same(a, b):
    """Field by field bit-equality (NaN == NaN: the edge-length table marks missing edges with NaN)."""
    return all(x.dtype == y.dtype and x.shape == y.shape and bool((x == y).all() if not x.is_floating_point()
               else ((x == y) | (x.isnan() & y.isnan())).all()) for x, y in zip(a, b))


for name, w, widths in worlds:
    g = torch.Generator().manual_seed(11)
    R = w.starts.numel()
    for cdt in (torch.float32, torch.float64):
        vw = torch.cat([w.weights[None].expand(R, -1), torch.rand(R, w.weights.numel(), generator=g) * w.weights], 0)
        roots = torch.cat([w.starts, w.starts])
        budget = torch.full((2 * R,), float(w.budget), dtype=cdt)
        for mod_a, mod_b in ((old, new),):
            bga = mod_a.beam_graph(w.succ, w.edge_len, w.vertex_cover, cdt)
            bgb = mod_b.beam_graph(w.succ, w.edge_len, w.vertex_cover, cdt)
            if not same(bga, bgb):
                ok = False
                print("DIFFERENT beam_graph", name, cdt)
            for W_ in widths:
                for dedupe in (True, False):
                    for fa, fb in ((mod_a.beam_search, mod_b.beam_search),
                                   (mod_a.projected_beam_search, mod_b.projected_beam_search)):
                        ra = fa(bga, roots, budget, vw, beam_width=W_, max_depth=10, dedupe=dedupe)
                        rb = fb(bgb, roots, budget, vw, beam_width=W_, max_depth=10, dedupe=dedupe)
                        n += 1
                        if not same(ra, rb):
                            ok = False
                            print("DIFFERENT", name, cdt, W_, dedupe, fa.__name__)
    # the checked API with the old kernels swapped in vs as it is
    graph = Graph(w.succ, w.edge_len, w.vertex_cover)
    for fn in (CE.centralised, CE.independent):
        ref = fn(graph, w.starts[None], float(w.budget), w.weights[None], beam_width=min(widths[-1], 512), max_depth=10)
        with old_kernels():
            got = fn(graph, w.starts[None], float(w.budget), w.weights[None], beam_width=min(widths[-1], 512), max_depth=10)
        n += 1
        if not same(ref, got):
            ok = False
            print("DIFFERENT", name, fn.__name__)
    # best_paths with the tables prepared once (prepare_beam, as DecMCTS's beam rule now calls it) vs
    # the old kernels rebuilding them per call, at DecMCTS's widths
    vw = torch.rand(R, w.weights.numel(), generator=g) * w.weights
    for cdt in (torch.float32, torch.float64):
        bud = torch.full((R,), float(w.budget), dtype=cdt)
        bg = CE.prepare_beam(graph, cdt)
        for W_ in (1, 4, 16, 64):
            for rank in CE.RANKS:
                got = CE.best_paths(graph, w.starts, bud, vw, beam_width=W_, max_depth=10, rank=rank, prepared=bg)
                with old_kernels():
                    ref = CE.best_paths(graph, w.starts, bud, vw, beam_width=W_, max_depth=10, rank=rank)
                n += 1
                if not same(ref, got):
                    ok = False
                    print("DIFFERENT prepared", name, cdt, W_, rank)
    print(name, "identical so far" if ok else "DIFFERENT", flush=True)
print(f"{n} comparisons vs {args.commit}:", "all bit-identical" if ok else "DIFFERENCES")
sys.exit(0 if ok else 1)
