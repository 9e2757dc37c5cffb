"""Benchmark: one team step of the communication planner — today's code, fused particles, Gaussian.

One team step = every robot's uncertainty table about every teammate (all R(R-1) pairs)
plus the request DP — ``BeliefPlanner.decide`` — on the coverage objective (K = 10
candidates, D = 200 disks), one trial, float32. Columns, all timed in the same run:

- *today*: the batched particle table as it was before issue #11
  (``torchcomm._reference.uncertainty_table_frozen``) + the DP;
- *fused*: ``BeliefPlanner(belief="particles")`` — blocked over observers, candidate-major,
  eager; *fused+compile*: the same with the block kernel ``torch.compile``-d
  (``compile=True``; compile time excluded, reported separately);
- *gaussian*: ``BeliefPlanner(belief="gaussian")`` (no particles: one value per (R, T));
- *loop*: the per-pair loop reference (``torchcomm._reference.pair_table``), timed on a few
  pairs and scaled to all R(R-1) (small R only).

    python benchmarks/bench_planner.py                     # full grid, writes docs/results_planner.md.table
    python benchmarks/bench_planner.py --quick             # a small grid, prints only
    python benchmarks/bench_planner.py --breakdown 64,8,64 # where the time of one config goes
    python benchmarks/bench_planner.py --threads 1 --clock cpu ...  # CPU time: on a shared machine

The breakdown times today's predict and influence (frozen), the joint conditional / influence
kernel of this code (``predict_influence``), the particle cores and the Gaussian's phases
(``predict_linearise``, adjoint σ, covariance advance) and the DP.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

# one compile worker: the default pool of workers keeps competing for the 2 cores after compiling
os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")

import torch  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from torchcomm import functional as F  # noqa: E402
from torchcomm._reference import coverage_influence_frozen, pair_table, uncertainty_table_frozen  # noqa: E402
from torchcomm.functional.belief import predict_influence  # noqa: E402
from torchcomm.functional.gaussian import predict_linearise  # noqa: E402
from torchcomm.belief import point_belief  # noqa: E402
from torchcomm.comm import BeliefPlanner  # noqa: E402
from torchcomm.gaussian import point_covariance  # noqa: E402
from torchcomm.objectives import Coverage  # noqa: E402
from torchcomm.schedule import plan  # noqa: E402

K, D = 10, 200
THETA, ALPHA, NOISE, BETA = 1e-3, 0.5, 0.05, 0.2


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


#: the clock every timing reads: wall (perf_counter) or this process's CPU time (process_time,
#: which leaves out the time the process waits for a core: on a shared machine it is the less
#: disturbed measure of single-threaded work; set by --clock)
CLOCK = time.perf_counter


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_it(fn, repeats, device):
    fn()  # warm-up (and compile)
    sync(device)
    ts = []
    for _ in range(repeats):
        t = CLOCK()
        fn()
        sync(device)
        ts.append(CLOCK() - t)
    return min(ts)  # least disturbed run: the machine is shared


def today_step(obj, cover, views, parts, T, P):
    R = views.shape[-2]
    g = torch.Generator(device=views.device).manual_seed(1)
    betas = torch.full((T,), BETA, dtype=views.dtype, device=views.device)

    def run():
        noise = torch.randn((1, R, T, P, K), generator=g, dtype=views.dtype, device=views.device)
        sigma, _ = uncertainty_table_frozen(views, parts, obj, (cover,), ALPHA, betas, NOISE, T, None, noise)
        plan(sigma, THETA)

    return run


def planner_step(obj, cover, views, state, T, P, belief, compile=False):
    planner = BeliefPlanner(obj, T, THETA, num_particles=P, alpha=ALPHA, noise_scale=NOISE, belief=belief, compile=compile)
    g = torch.Generator(device=views.device).manual_seed(1)

    def run():
        planner.decide(state, views, cover, betas=BETA, generator=g)

    return run


def loop_step(obj, cover, views, parts, T, P, pairs):
    R = views.shape[0]
    betas = torch.full((T,), BETA)
    noise = torch.randn(R, T, P, K, generator=torch.Generator().manual_seed(1))

    def run():
        for (i, j) in pairs:
            sig = pair_table(i, j, views[i], parts[i, j], obj, (cover[i],), ALPHA, betas, NOISE, T, noise[j])
            plan(sig, THETA)

    return run


def breakdown(R, T, P, device, repeats, compiled=True):
    """Time the parts of one team step (particles, both paths, and Gaussian)."""
    obj, cover, views, parts = make_case(R, P, device)
    ctx = obj.prepare(cover, dtype=views.dtype)
    betas = torch.full((T,), BETA, dtype=views.dtype, device=device)
    noise = torch.randn((1, R, T, P, K), dtype=views.dtype, device=device)
    with torch.no_grad():
        pred = F.predict(views, obj, ctx, ALPHA, betas, T, None)
        infl = obj.kernel_influence(pred.views[1:], *ctx)
        infl = infl - infl[..., :1]
        nkp = noise.transpose(-1, -2).contiguous()
        sig = F.uncertainty_table(views, parts, obj, ctx, ALPHA, betas, NOISE, T, None, noise).sigma
        cov = point_covariance(views)
        lins = [F.linearise(pred.views[s], pred.cond[s], ALPHA, betas[s]) for s in range(T)]
        from torchcomm.functional.belief import _nograd_block, block_kernel, block_size, compiled_block_kernel

        bs = block_size(1, R, P, K, T)

        def core(fn, cm):
            nz = nkp if cm else noise

            def run():
                for i0 in range(0, R, bs):
                    fn(parts[i0:i0 + bs], pred.views[:, i0:i0 + bs], pred.cond[:, i0:i0 + bs], infl[:, i0:i0 + bs], nz,
                       betas, ALPHA, NOISE, None, cm)
            return run

        parts_t = {
            "today: predict (T steps, coverage_conditional)": lambda: F.predict(views, obj, ctx, ALPHA, betas, T, None),
            "today: influence vectors (T steps, frozen coverage_influence)": lambda: coverage_influence_frozen(
                pred.views[1:], ctx[0], obj.weights),
            "predict + influence, joint kernel (T + 1 evaluations)": lambda: predict_influence(
                views, obj, ctx, ALPHA, betas, T, None),
            "today's particle loop (frozen, incl. predict+influence)": lambda: uncertainty_table_frozen(
                views, parts, obj, (cover,), ALPHA, betas, NOISE, T, None, noise),
            f"fused particle core, eager in place (blocks of {bs} observers)": core(_nograd_block, False),
            f"fused particle core, eager pure (blocks of {bs} observers)": core(block_kernel, False),
            f"fused particle core, compiled (blocks of {bs} observers)": core(compiled_block_kernel(), True),
            "gaussian: predict + linearise + influence (T + 1 evaluations)": lambda: predict_linearise(
                views, obj, ctx, ALPHA, betas, T, None),
            "gaussian: adjoint sigma": lambda: F.gaussian_sigma(cov, lins, infl, NOISE),
            "gaussian: advance covariance": lambda: F.advance_covariance(cov, lins[0], NOISE),
            "DP (plan)": lambda: plan(sig, THETA),
        }
        if not compiled:
            parts_t = {k: v for k, v in parts_t.items() if "compiled" not in k}
        out = []
        for name, fn in parts_t.items():
            t = time_it(fn, repeats, device)
            out.append((name, t * 1e3))
            print(f"  {name:60s} {t * 1e3:9.1f} ms", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small grid, print only")
    ap.add_argument("--robots", default="8,16,64,128,256")
    ap.add_argument("--horizons", default="1,4,8")
    ap.add_argument("--particles", default="10,64")
    ap.add_argument("--loop-pairs", type=int, default=4, help="pairs the loop is timed on (scaled to all)")
    ap.add_argument("--loop-max-robots", type=int, default=16, help="time the loop only up to this R")
    ap.add_argument("--today-max-robots", type=int, default=128, help="time today's code only up to this R")
    ap.add_argument("--compile-max-robots", type=int, default=256, help="time the compiled path only up to this R")
    ap.add_argument("--compile-horizons", default="4,8", help="horizons T at which the compiled path is timed ('' = none)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch intra-op threads (0 = torch default)")
    ap.add_argument("--breakdown", default="", help="R,T,P: time the parts of this config and exit")
    ap.add_argument("--no-compile-breakdown", action="store_true", help="leave the compiled core out of the breakdown")
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall time, or this process's CPU time (less disturbed on a shared machine)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "..", "docs", "results_planner.md"))
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    dev = torch.device(args.device)
    machine = (f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
               f"threads {torch.get_num_threads()}, clock {args.clock}, device {dev}"
               + (f" ({torch.cuda.get_device_name(dev)})" if dev.type == "cuda" else ""))
    cmd = "python benchmarks/bench_planner.py " + " ".join(argv if argv is not None else sys.argv[1:])
    print(f"# {machine} | load {open('/proc/loadavg').read().split()[:3]} | `{cmd.strip()}`", flush=True)
    if args.breakdown:
        R, T, P = (int(x) for x in args.breakdown.split(","))
        print(f"breakdown R={R} T={T} P={P}:")
        rows = breakdown(R, T, P, dev, args.repeats, compiled=not args.no_compile_breakdown)
        lines = [f"<!-- {time.strftime('%Y-%m-%d %H:%M')} | {machine} | load {open('/proc/loadavg').read().split()[:3]} | `{cmd.strip()}` -->",
                 "| part | ms |", "|---|---:|"] + [f"| {n} | {t:.1f} |" for n, t in rows]
        if not args.quick:
            with open(args.out + f".breakdown_{R}_{T}_{P}", "w") as f:
                f.write("\n".join(lines) + "\n")
        return
    if args.quick:
        args.robots, args.horizons, args.particles, args.compile_horizons = "8,16", "1,4", "10", ""
    Rs = [int(x) for x in args.robots.split(",")]
    Ts = [int(x) for x in args.horizons.split(",")]
    Ps = [int(x) for x in args.particles.split(",")]
    rows = []
    Ct = [int(x) for x in args.compile_horizons.split(",")] if args.compile_horizons else []
    for R in Rs:
        for T in Ts:
            for P in Ps:
                obj, cover, views, parts = make_case(R, P, dev)
                reps = args.repeats if R <= 64 else 1
                runs = {}
                if R <= args.today_max_robots:
                    runs["today"] = today_step(obj, cover, views, parts, T, P)
                runs["fused"] = planner_step(obj, cover, views, parts, T, P, "particles")
                if R <= args.compile_max_robots and T in Ct:
                    runs["compiled"] = planner_step(obj, cover, views, parts, T, P, "particles", compile=True)
                runs["gaussian"] = planner_step(obj, cover, views, point_covariance(views), T, P, "gaussian")
                best = {k: float("inf") for k in runs}
                ctime = float("nan")
                with torch.no_grad():
                    warm = 0.0
                    for k, fn in runs.items():  # warm-up (and compile)
                        t0 = time.perf_counter()
                        fn()
                        sync(dev)
                        if k == "compiled":
                            ctime = time.perf_counter() - t0
                            fn()  # a second warm-up: the timed calls must not recompile
                        else:
                            warm += time.perf_counter() - t0
                    # cheap configs get more rounds (the minimum over more runs is less disturbed)
                    reps = max(reps, min(20, int(2.0 / max(warm, 1e-3))))
                    for _ in range(reps):  # interleaved, so load drifts hit every column alike
                        for k, fn in runs.items():
                            t0 = CLOCK()
                            fn()
                            sync(dev)
                            best[k] = min(best[k], CLOCK() - t0)
                get = lambda k: best.get(k, float("nan"))  # noqa: E731
                today, fused, comp, gauss = get("today"), get("fused"), get("compiled"), get("gaussian")
                loop = float("nan")
                if R <= args.loop_max_robots and dev.type == "cpu":
                    allp = [(i, j) for i in range(R) for j in range(R) if i != j]
                    step = max(1, len(allp) // args.loop_pairs)
                    sample = allp[::step][: args.loop_pairs]
                    loop = time_it(loop_step(obj, cover, views, parts, T, P, sample), 1, dev) / len(sample) * len(allp)
                load = open("/proc/loadavg").read().split()[0]
                rows.append((R, T, P, R * (R - 1), today, fused, comp, ctime, gauss, loop, load))
                print(f"R={R:3d} T={T} P={P:3d}  today {today * 1e3:9.1f}  fused {fused * 1e3:9.1f}  compiled {comp * 1e3:9.1f} "
                      f"(compile {ctime:5.1f} s)  gaussian {gauss * 1e3:8.1f}  loop {loop * 1e3:10.0f} ms  load {load}", flush=True)
    f1 = lambda x: "–" if x != x else f"{x * 1e3:.1f}"  # noqa: E731
    f0 = lambda x: "–" if x != x else f"{x * 1e3:.0f}"  # noqa: E731
    ratio = lambda a, b: "–" if (a != a or b != b) else f"{a / b:.1f}×"  # noqa: E731
    lines = [
        "| R | T | P | pairs | today ms | fused ms | fused+compile ms | gaussian ms | today/fused | today/compiled | today/gaussian | loop ms | loop/fused | loop/compiled | loop/gaussian | load |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for R, T, P, n, today, fused, comp, ctime, gauss, loop, load in rows:
        lines.append(f"| {R} | {T} | {P} | {n} | {f1(today)} | {f1(fused)} | {f1(comp)} | {f1(gauss)} | {ratio(today, fused)} | "
                     f"{ratio(today, comp)} | {ratio(today, gauss)} | {f0(loop)} | {ratio(loop, fused)} | {ratio(loop, comp)} | {ratio(loop, gauss)} | {load} |")
    table = "\n".join(lines)
    print(table)
    ctimes = ", ".join(f"R={R} T={T} P={P}: {c:.0f} s" for R, T, P, _, _, _, _, c, _, _, _ in rows if c == c)
    print("compile times:", ctimes)
    if not args.quick:
        with open(args.out + ".table", "w") as f:  # merged into the results file by hand
            f.write(f"<!-- {time.strftime('%Y-%m-%d %H:%M')} | {machine} | `{cmd.strip()}` -->\n{table}\n\ncompile times: {ctimes}\n")
        print(f"table written to {args.out}.table (merge into {args.out})")


if __name__ == "__main__":
    main()
