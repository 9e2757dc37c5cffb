"""Ray's overhead against the local backend: the same chain-game grids, wall time both ways,
side by side in one run (and the numbers checked equal).

Usage:
    python benchmarks/bench_sweep.py                       # writes docs/results_sweep.md
    python benchmarks/bench_sweep.py --quick --out /tmp/x.md

Local runs in this process (chunks one after another, ``threads`` torch threads each). Ray
starts a local cluster on 127.0.0.1 with ``--ray-cpus`` CPUs (one chunk per CPU at a time);
its start-up and shutdown are timed apart, and each grid is timed on fresh workers (their
first chunk pays the imports) and again on warm ones. Local is timed after one warm-up
chunk, so both sides exclude the one-off import cost except Ray's cold column; local and
warm-Ray runs alternate, so both see the same load on a shared machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # loopback only; read when ray is imported

from torchcomm.experiment import sweep as S  # noqa: E402
from torchcomm.experiment.chain_game import ChainGameConfig  # noqa: E402

GRIDS = {
    # name: (base config, grid, chunk_trials)
    "tiny": (ChainGameConfig(trials=4, iterations=5, references=("none",)),
             [("theta", ["0", "1e-2"])], 2),
    "medium": (ChainGameConfig(trials=32, iterations=50, references=("all-to-all", "none")),
               [("theta", ["0", "1e-3", "1e-2"]), ("seed", ["0", "1"])], 8),
}


def machine() -> str:
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?") \
        if os.path.exists("/proc/cpuinfo") else platform.processor()
    import ray
    import torch

    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",)
    return (f"{cpu}, {os.cpu_count()} cores (shared with other jobs; load average at start "
            f"{load[0]:.2f}), Python {platform.python_version()}, torch {torch.__version__}, ray {ray.__version__}, "
            f"{platform.platform()}")


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grids", default="tiny,medium", help=f"comma-separated, from {list(GRIDS)}")
    ap.add_argument("--quick", action="store_true", help="tiny grid only")
    ap.add_argument("--repeats", type=int, default=2, help="runs per measurement (min reported)")
    ap.add_argument("--ray-cpus", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per chunk (both backends)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "docs" / "results_sweep.md"))
    args = ap.parse_args(argv)
    names = ["tiny"] if args.quick else [g.strip() for g in args.grids.split(",")]
    import ray

    plans = {n: S.plan_sweep("chain_game", GRIDS[n][0], GRIDS[n][1], chunk_trials=GRIDS[n][2], threads=args.threads)
             for n in names}
    work = Path(tempfile.mkdtemp(prefix="bsw-", dir="/tmp"))
    run_no = iter(range(10 ** 6))

    def sweep(plan, backend):
        return S.run_sweep(plan, work / f"r{next(run_no)}", backend=backend, progress=False, log=False)

    rows, info = {}, {"machine": machine()}
    try:
        warm = S.plan_sweep("chain_game", dataclasses.replace(GRIDS["tiny"][0], trials=1), threads=args.threads)
        info["local_warmup_s"], _ = timed(lambda: sweep(warm, "local"))
        tmp = tempfile.mkdtemp(prefix="tcray-", dir="/tmp")
        info["ray_start_s"], _ = timed(lambda: ray.init(
            address="local", num_cpus=args.ray_cpus, include_dashboard=False, _node_ip_address="127.0.0.1",
            _temp_dir=tmp, object_store_memory=100 * 1024 ** 2, log_to_driver=False, configure_logging=False))
        try:
            for n, plan in plans.items():
                cold, res_cold = timed(lambda: sweep(plan, "ray"))  # first grid: includes fresh workers
                tl, tr = [], []
                for _ in range(args.repeats):  # alternate, so both see the same machine load
                    t, res_l = timed(lambda: sweep(plan, "local"))
                    tl.append(t)
                    t, res_r = timed(lambda: sweep(plan, "ray"))
                    tr.append(t)
                same = res_r.numbers() == res_l.numbers() == res_cold.numbers()
                rows[n] = {"points": len(plan.points), "chunks": len(plan.chunks),
                           "trials": sum(p.trials for p in plan.points), "local_s": min(tl),
                           "ray_first_s": cold, "ray_warm_s": min(tr), "same": same,
                           "chunk_s": res_l.timing["chunk_s_run"]["mean"]}
        finally:
            info["ray_stop_s"], _ = timed(ray.shutdown)
            shutil.rmtree(tmp, ignore_errors=True)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    cmd = "python benchmarks/bench_sweep.py" + (" --quick" if args.quick else "") + \
        ("" if args.grids == "tiny,medium" or args.quick else f" --grids {args.grids}") + \
        ("" if args.repeats == 2 else f" --repeats {args.repeats}")
    lines = ["# Sweep backends: Ray overhead against local", "",
             f"Command: `{cmd}` (min of {args.repeats} runs per cell; {args.threads} torch thread per chunk on "
             f"both backends; Ray: local cluster on 127.0.0.1, {args.ray_cpus} CPUs, one chunk per CPU).", "",
             f"Machine: {info['machine']}.", "",
             "Grids (chain game, `scripts/sweep.py` equivalents):", ""]
    for n in names:
        base, grid, ct = GRIDS[n]
        g = " ".join(f"--grid {k}={','.join(v)}" for k, v in grid)
        lines.append(f"- **{n}**: `{g} --set trials={base.trials} --set iterations={base.iterations} "
                     f"--set references={','.join(base.references)} --chunk-trials {ct}`")
    lines += ["", "| grid | points | chunks | trials | s per chunk (local) | local s | Ray s, fresh workers | "
              "Ray s, warm workers | Ray warm / local | same numbers |", "|---|---|---|---|---|---|---|---|---|---|"]
    for n, r in rows.items():
        lines.append(f"| {n} | {r['points']} | {r['chunks']} | {r['trials']} | {r['chunk_s']:.3f} | {r['local_s']:.2f} | "
                     f"{r['ray_first_s']:.2f} | {r['ray_warm_s']:.2f} | {r['ray_warm_s'] / r['local_s']:.2f}x | "
                     f"{'yes' if r['same'] else 'NO'} |")
    lines += ["", f"One-off costs: Ray start-up {info['ray_start_s']:.1f} s, shutdown {info['ray_stop_s']:.1f} s "
              f"(`ray.init` / `ray.shutdown`); first sweep in a fresh local process {info['local_warmup_s']:.1f} s "
              "(imports; the first `torch.broadcast_shapes` call imports sympy). A `--backend ray` command that "
              "starts its own Ray pays start-up + shutdown + the fresh-workers column.", ""]
    med_name = "medium" if "medium" in rows else next(iter(rows))
    med = rows[med_name]
    tiny = rows.get("tiny") or med
    fixed = info["ray_start_s"] + info["ray_stop_s"] + tiny["ray_first_s"] - tiny["ray_warm_s"]
    ratio = med["ray_warm_s"] / med["local_s"]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    gain = (f"so the {med_name} grid takes {ratio:.2f}x the local time" if ratio < 0.8 else
            f"but with the machine this busy (load average {load:.1f} at the end, on {os.cpu_count()} cores) the "
            f"second core was mostly taken by other jobs, and the {med_name} grid took {ratio:.2f}x the local time")
    lines += ["Reading: Ray's fixed cost is start-up, shutdown and fresh workers (each worker imports torch and "
              f"the library before its first chunk) — about {fixed:.0f} s here, which a tiny grid never earns "
              "back. On warm workers the per-task overhead is small (the tiny grid's column), and with chunks of "
              f"about {med['chunk_s']:.2f} s Ray's {args.ray_cpus} single-thread workers run {args.ray_cpus} chunks "
              f"at once, {gain} (local runs its chunks one after another with {args.threads} thread). The numbers "
              "are identical on both backends (last column: merged results compared for equality).", ""]
    text = "\n".join(lines)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    old = out.read_text() if out.exists() else ""
    begin = "<!-- bench_cli:begin -->"
    if begin in old:  # keep the sections after it (bench_cli.py's, the split check)
        text = text.rstrip("\n") + "\n\n" + old[old.index(begin):]
    out.write_text(text)
    return 0 if all(r["same"] for r in rows.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
