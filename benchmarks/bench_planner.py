"""Benchmark: one team step of the communication planner, batched vs a per-pair loop.

One team step = every robot's uncertainty table about every teammate (all R(R-1) pairs)
plus the request DP — ``BeliefPlanner.decide`` — on the coverage objective (K = 10
candidates, D = 200 disks), one trial. The baseline is a straightforward per-pair loop
written from the same equations (``torchcomm._reference``: per pair, per DAG node, per
particle, with the objective evaluated for every particle, then the DP for that pair). The
loop is timed on a sample of pairs and scaled to all R(R-1) pairs (said in the table).

    python benchmarks/bench_planner.py                     # full grid, writes docs/results_planner.md
    python benchmarks/bench_planner.py --quick             # a small grid, prints only
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from torchcomm._reference import pair_table  # noqa: E402
from torchcomm.belief import point_belief  # noqa: E402
from torchcomm.comm import BeliefPlanner  # noqa: E402
from torchcomm.objectives import Coverage  # noqa: E402
from torchcomm.schedule import plan  # noqa: E402

K, D = 10, 200
THETA, ALPHA, NOISE = 1e-3, 0.5, 0.05


def make_case(R, P, device, seed=0):
    g = torch.Generator().manual_seed(seed)
    w = torch.rand(D, generator=g)
    cover = torch.rand(R, K, D, generator=g) < 0.05  # each candidate sees ~10 disks
    views = torch.rand(R, R, K, generator=g) + 0.05
    views = views / views.sum(-1, keepdim=True)
    parts = point_belief(views, P)
    # beliefs a few steps old, so particles differ
    parts = (parts + 0.02 * torch.rand(parts.shape, generator=g)).clamp_min(1e-6)
    parts = parts / parts.sum(-1, keepdim=True)
    cover_views = cover.unsqueeze(0).expand(R, R, K, D)
    return Coverage(w.to(device)), cover_views.to(device), views.to(device), parts.to(device)


def time_it(fn, repeats):
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)  # least disturbed run: the machine is shared


def batched_step(obj, cover, views, parts, T, P):
    planner = BeliefPlanner(obj, T, THETA, num_particles=P, alpha=ALPHA, noise_scale=NOISE)
    g = torch.Generator(device=views.device).manual_seed(1)

    def run():
        planner.decide(parts, views, cover, betas=0.2, generator=g)
        if views.is_cuda:
            torch.cuda.synchronize()

    return run


def loop_step(obj, cover, views, parts, T, P, pairs, batch_particles=False):
    R = views.shape[0]
    betas = torch.full((T,), 0.2)
    noise = torch.randn(R, T, P, K, generator=torch.Generator().manual_seed(1))

    def run():
        for (i, j) in pairs:
            sig = pair_table(i, j, views[i], parts[i, j], obj, (cover[i],), ALPHA, betas, NOISE, T, noise[j],
                             batch_particles=batch_particles)
            plan(sig, THETA)

    return run


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small grid, print only")
    ap.add_argument("--robots", default="4,8,16,32,64")
    ap.add_argument("--horizons", default="1,4,8")
    ap.add_argument("--particles", default="10,64")
    ap.add_argument("--loop-pairs", type=int, default=6, help="pairs the loop is timed on (scaled to all)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0 = torch default)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs", "results_planner.md"))
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.quick:
        args.robots, args.horizons, args.particles = "4,8", "1,4", "10"
    Rs = [int(x) for x in args.robots.split(",")]
    Ts = [int(x) for x in args.horizons.split(",")]
    Ps = [int(x) for x in args.particles.split(",")]
    dev = torch.device(args.device)
    rows = []
    for R in Rs:
        for T in Ts:
            for P in Ps:
                obj, cover, views, parts = make_case(R, P, dev)
                tb = time_it(batched_step(obj, cover, views, parts, T, P), args.repeats)
                allp = [(i, j) for i in range(R) for j in range(R) if i != j]
                step = max(1, len(allp) // args.loop_pairs)
                sample = allp[::step][: args.loop_pairs]
                objc, coverc, viewsc, partsc = make_case(R, P, torch.device("cpu"))
                tl = time_it(loop_step(objc, coverc, viewsc, partsc, T, P, sample), 1) / len(sample) * len(allp)
                tv = time_it(loop_step(objc, coverc, viewsc, partsc, T, P, sample, True), 1) / len(sample) * len(allp)
                rows.append((R, T, P, len(allp), tb * 1e3, tl * 1e3, tv * 1e3, len(sample)))
                print(f"R={R:3d} T={T} P={P:3d} pairs={len(allp):5d}  batched {tb * 1e3:9.1f} ms  "
                      f"loop {tl * 1e3:11.1f} ms ({tl / tb:7.1f}x)  loop/particles batched {tv * 1e3:10.1f} ms "
                      f"({tv / tb:6.1f}x)  [loops timed on {len(sample)} pairs]", flush=True)
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, threads {torch.get_num_threads()}, device {dev}"
    lines = [
        "| R | T | P | pairs | batched ms/step | per-pair loop ms/step | speed-up | loop, particles batched ms/step | speed-up |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for R, T, P, n, tb, tl, tv, ns in rows:
        lines.append(f"| {R} | {T} | {P} | {n} | {tb:.1f} | {tl:.0f} | {tl / tb:.0f}x | {tv:.0f} | {tv / tb:.1f}x |")
    table = "\n".join(lines)
    print(table)
    if not args.quick:
        cmd = "python benchmarks/bench_planner.py " + " ".join(argv if argv is not None else sys.argv[1:])
        with open(args.out + ".table", "w") as f:  # merged into the results file by hand
            f.write(f"<!-- {time.strftime('%Y-%m-%d %H:%M')} | {machine} | `{cmd.strip()}` -->\n{table}\n")
        print(f"table written to {args.out}.table (merge into {args.out})")


if __name__ == "__main__":
    main()
