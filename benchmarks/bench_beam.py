"""One DecMCTS-style beam call (``candidates="beam"``), before vs after, side by side in one run.

*Before*: the beam-search kernels of ``torchcomm/functional/centralised.py`` at an older commit
(read with ``git show``; default 24fd73e, the start of session 15) swapped into
:mod:`torchcomm.centralised`, and ``best_paths`` without ``prepared`` (the tables rebuilt on
every call, as DecMCTS did). *After*: the current kernels and ``best_paths(...,
prepared=prepare_beam(graph, dtype))`` built once (as DecMCTS did in session 15; since session 16
it calls the same kernels through ``torchcomm.functional.centralised``, ``bench_beam_champion.py``). The workload
is the information-gathering default: the paper world stacked ``E`` times (``E * 8`` trees),
width 16, depth 10, budget 60, float32, view weights = the disk weights times U(0, 1). Calls
alternate (before, after, before, ...); the median CPU time (``time.process_time``, one thread)
of each is reported, and every pair of results must be bit-identical (exit 1 otherwise). A third
column, the current kernels with the tables rebuilt per call, splits the gain between the two.

    nice -n 10 .venv/bin/python benchmarks/bench_beam.py [--commit 24fd73e] [--trials 20 50] [--reps 7]
        [--out benchmarks/results_beam.md]
"""
import argparse
import importlib.util
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
torch.set_num_threads(1)
ap = argparse.ArgumentParser()
ap.add_argument("--commit", default="24fd73e")
ap.add_argument("--trials", type=int, nargs="+", default=[20, 50])
ap.add_argument("--reps", type=int, default=7)
ap.add_argument("--width", type=int, default=16)
ap.add_argument("--out", default=None)
args = ap.parse_args()

import torchcomm.centralised as CE  # noqa: E402
from sims.info_world import paper_world  # noqa: E402
from torchcomm.decmcts import stack_graphs  # noqa: E402

tmp = tempfile.NamedTemporaryFile("w", suffix=".py", delete=False)
tmp.write(subprocess.run(["git", "show", f"{args.commit}:torchcomm/functional/centralised.py"], check=True,
                         capture_output=True, text=True, cwd=Path(__file__).resolve().parents[1]).stdout)
tmp.close()
spec = importlib.util.spec_from_file_location("centralised_before", tmp.name)
old = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = old
spec.loader.exec_module(old)
os.unlink(tmp.name)

NAMES = ("beam_graph", "beam_search", "projected_beam_search")
NEW = {k: getattr(CE, k) for k in NAMES}


def before(g, roots, budget, vw):
    try:
        for k in NAMES:
            setattr(CE, k, getattr(old, k))
        return CE.best_paths(g, roots, budget, vw, beam_width=args.width, max_depth=10)
    finally:
        for k, v in NEW.items():
            setattr(CE, k, v)


w = paper_world()
load0 = open("/proc/loadavg").read().split()[:3]
rows, ok = [], True
for E in args.trials:
    g, V = stack_graphs([w.succ] * E, [w.edge_len] * E, [w.vertex_cover] * E)
    roots = (w.starts[None] + torch.arange(E)[:, None] * V).reshape(-1)
    B = roots.numel()
    vw = torch.rand(B, w.weights.numel(), generator=torch.Generator().manual_seed(E)) * w.weights
    budget = torch.full((B,), float(w.budget))
    t = time.process_time()
    bg = CE.prepare_beam(g, budget.dtype)  # once per DecMCTS run
    prep = time.process_time() - t

    def after():
        return CE.best_paths(g, roots, budget, vw, beam_width=args.width, max_depth=10, prepared=bg)

    def kernels_only():  # the current kernels, tables rebuilt per call: splits the gain in two
        return CE.best_paths(g, roots, budget, vw, beam_width=args.width, max_depth=10)

    tb, ta, tk = [], [], []
    for _ in range(args.reps):
        t = time.process_time()
        rb = before(g, roots, budget, vw)
        tb.append(time.process_time() - t)
        t = time.process_time()
        ra = after()
        ta.append(time.process_time() - t)
        t = time.process_time()
        rk = kernels_only()
        tk.append(time.process_time() - t)
        ok &= all(torch.equal(rb[i], r[i]) for r in (ra, rk) for i in (0, 1))
    mb, ma, mk = statistics.median(tb), statistics.median(ta), statistics.median(tk)
    rows.append((E, B, mb, mk, ma, prep))
    print(f"E={E} B={B} trees: before {mb * 1e3:.0f} ms, new kernels + tables per call {mk * 1e3:.0f} ms, after "
          f"{ma * 1e3:.0f} ms, x{mb / ma:.2f} (prepare_beam once: {prep * 1e3:.0f} ms); identical: {ok}", flush=True)
load1 = open("/proc/loadavg").read().split()[:3]

cmd = "nice -n 10 .venv/bin/python benchmarks/bench_beam.py " + " ".join(sys.argv[1:])
lines = [
    "# One DecMCTS-style beam call: before vs after (benchmarks/bench_beam.py)",
    "",
    f"Machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} cores (shared), torch "
    f"{torch.__version__}, one thread. Load average (1/5/15 min) at start {' '.join(load0)}, at end "
    f"{' '.join(load1)}.",
    f"Command: `{cmd.strip()}`",
    "",
    f"Before: kernels of commit {args.commit}, tables rebuilt per call (best_paths without `prepared`). After: "
    "current kernels, `prepared=prepare_beam(graph, dtype)` built once. Middle column: current kernels, tables per call. Paper world stacked E times, width "
    f"{args.width}, depth 10, float32; median CPU seconds of {args.reps} alternating calls each.",
    "",
    "| trials E | trees B | before (ms) | new kernels, tables per call (ms) | after (ms) | speed-up | "
    "prepare_beam once (ms) |",
    "|---:|---:|---:|---:|---:|---:|---:|",
]
lines += [f"| {E} | {B} | {mb * 1e3:.0f} | {mk * 1e3:.0f} | {ma * 1e3:.0f} | {mb / ma:.2f}x | {p * 1e3:.0f} |"
          for E, B, mb, mk, ma, p in rows]
lines += ["", f"Every before/after pair bit-identical (paths and values): {ok}.", ""]
if args.out:
    Path(args.out).write_text("\n".join(lines))
print("\n".join(lines))
sys.exit(0 if ok else 1)
