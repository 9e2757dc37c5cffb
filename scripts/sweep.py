"""Sweep an experiment over a grid of config values, in chunks of trials, locally or on Ray;
a killed sweep resumes when the same command is run again.

Usage:
    python scripts/sweep.py chain_game --out runs/sw --grid theta=1e-4,1e-3,1e-2 --grid seed=0:8
    python scripts/sweep.py chain_game --out runs/sw --grid noise_scale=0.05,0.1 --grid seed=0:4 \\
        --set trials=40 --set iterations=50 --chunk-trials 10 --backend ray
    python scripts/sweep.py chain_game --grid theta=0,1e-3 --dry-run     # print the plan only
    python scripts/sweep.py chain_game --backend ray --address auto ...   # an existing Ray cluster

Grid values: ``a,b,c``, an integer range ``start:stop[:step]`` (stop excluded) or a JSON list;
a list-valued field takes one value per point (``thetas=1e-4,1e-3``; the chain game also
takes ``theta``). Base config: defaults < --config FILE.json < --trials/--seed/--device <
--set key=value. Each chunk of ``--chunk-trials`` trials keeps the point's seed and gets
``trial_offset`` = its first trial (hashed sub-seeds: its per-trial draws are the whole run's,
its batched draws its own; torchcomm.experiment.runtime) and is recorded atomically in ``OUT/chunks/``; merged numbers go to ``OUT/results.json`` and
``OUT/results.csv``. Exit status: 0 done, 1 a chunk failed, 2 bad input or a run folder
that is not this sweep's (one line on stderr; nothing written), 130 interrupted (re-run to
resume). ``--print-config`` prints the resolved base config.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: make the repository importable without install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import json  # noqa: E402

from torchcomm.experiment import cli  # noqa: E402
from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment import sweep as S  # noqa: E402
from torchcomm.experiment.errors import RunError  # noqa: E402

PROG = "sweep.py"
#: shortcut flag -> config key (every other key: --set KEY=VALUE)
SHORTCUTS = {"trials": "trials", "seed": "seed", "device": "device"}


def build_parser():
    p = cli.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0], allow_abbrev=False,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiment", help=f"the experiment to sweep ({', '.join(S.experiments())}, or any "
                                      "torchcomm.experiment module that registers itself)")
    p.add_argument("--out", type=Path, default=None,
                   help="run folder (default runs/<experiment>_sweep_<sweep hash>: the same command resumes)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=VALUES",
                   help="a grid axis: KEY=a,b,c | KEY=start:stop[:step] | KEY=[json list]; repeatable")
    cli.add_config_options(p, config_help="JSON base config (a run's config.json works)",
                           set_help="override a base config key (dotted for nested); repeatable")
    p.add_argument("--trials", help="trials per grid point (shortcut for --set trials=N)")
    p.add_argument("--seed", help="base seed (shortcut for --set seed=N)")
    p.add_argument("--device", help="torch device of every chunk: cpu, cuda, cuda:N")
    p.add_argument("--chunk-trials", type=int, default=None,
                   help="trials per chunk, the unit of recording and of Ray tasks (default: one chunk per point)")
    p.add_argument("--backend", choices=S.BACKENDS, default="local", help="local (default) or ray")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (default: start a local Ray on 127.0.0.1)")
    p.add_argument("--ray-cpus", type=int, default=2, help="CPUs of the local Ray (one chunk each; default 2)")
    p.add_argument("--gpus-per-chunk", type=float, default=None,
                   help="GPUs per Ray task (default 1 with a cuda device, else 0)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads inside each chunk, on every backend (part of the sweep hash; default 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar or per-chunk lines")
    p.add_argument("--quiet", action="store_true", help="no status lines (errors still go to stderr)")
    p.add_argument("--dry-run", action="store_true", help="print the plan (points, chunks, seeds, hash) and exit")
    return p


def resolve(args):
    """(experiment, base config, plan) from the parsed arguments; raises ConfigError / SweepError."""
    exp = S.get_experiment(args.experiment)
    keys = set(C.flat_keys(exp.config_cls))
    if args.device is not None and "device" not in keys:
        raise C.ConfigError(f"--device: experiment {exp.name} has no device field")
    base = cli.resolve_config(exp.config_cls, args, flags={k: v for k, v in SHORTCUTS.items() if v in keys})
    for name in ("chunk_trials", "threads", "ray_cpus"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise S.SweepError(f"--{name.replace('_', '-')}: expected an int >= 1, got {v}")
    if args.gpus_per_chunk is not None and args.gpus_per_chunk < 0:
        raise S.SweepError(f"--gpus-per-chunk: expected >= 0, got {args.gpus_per_chunk}")
    plan = S.plan_sweep(exp, base, S.parse_grid(args.grid), chunk_trials=args.chunk_trials, threads=args.threads)
    if args.backend == "local" or args.address is None:  # a remote cluster's devices are checked there
        for dev in sorted({str(getattr(p.config, "device", "cpu")) for p in plan.points}):
            S.check_device(dev)
    return exp, base, plan


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)  # argparse errors: one line, exit 2
    with cli.exit_on_error(PROG):
        exp, base, plan = resolve(args)
        if args.print_config:
            print(json.dumps(C.to_dict(base), indent=2))
            return 0
        if args.dry_run:
            print(plan.describe())
            return 0
        out = args.out or Path("runs") / f"{exp.name}_sweep_{plan.hash}"
        cli.check_out(out)  # a file or an unwritable place: refused before anything starts
    log = False if args.quiet else None
    progress = False if (args.no_progress or args.quiet) else None
    try:
        res = S.run_sweep(plan, out, backend=args.backend, address=args.address, num_cpus=args.ray_cpus,
                          gpus_per_chunk=args.gpus_per_chunk, progress=progress, log=log)
    except (C.ConfigError, RunError) as e:
        print(f"{PROG}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; finished chunks are recorded in {out}/chunks; "
              "run the same command again to resume", file=sys.stderr)
        return 130
    rows = res.summary_rows()
    if rows and not args.quiet:
        cols = [k for k in rows[0] if k in ("point", "name", "scenario", "comm_rate", "utility_final", "utility_auc",
                                          "reward_percent_final", "experiment", "channel", "policy", "budget",
                                          "requests_per_robot", "utility_final_mean")]
        print("  ".join(f"{c:>14}" for c in cols))
        for r in rows:
            print("  ".join(f"{r[c]:>14.4f}" if isinstance(r[c], float) else f"{'':>14}" if r[c] is None else f"{str(r[c]):>14}" for c in cols))
    print(f"wrote {out}/results.json, results.csv ({len(res.points)} points, sweep {res.sweep_hash})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
