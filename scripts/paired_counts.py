"""Paired differences of the information-gathering experiment at every reported count.

For run folders holding per-trial rewards (``results.json`` → ``scenarios[s].reward_percent_by_trial``
``[counts][trials]``): ``a − b`` per trial, mean ± SE at each robot-iteration count, for scenario
pairs given as ``RUN:SCENARIO``. ``--trials lo:hi`` restricts to a range of trials (worlds).

Usage:
    python scripts/paired_counts.py runs/x:planned runs/x:random
    python scripts/paired_counts.py runs/x:planned runs/y:planned --trials 0:50
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path


def load(spec: str) -> tuple:
    run, scen = spec.rsplit(":", 1)
    d = json.loads((Path(run) / "results.json").read_text())
    return d["counts"], d["scenarios"][scen]["reward_percent_by_trial"], d["scenarios"][scen]["comm_rate"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--trials", default=None, help="lo:hi, a half-open range of trial indices")
    args = ap.parse_args(argv)
    ca, ra, ta = load(args.a)
    cb, rb, tb = load(args.b)
    if ca != cb or len(ra[0]) != len(rb[0]):
        raise SystemExit(f"the runs differ in counts or trials: {ca} / {cb}, {len(ra[0])} / {len(rb[0])}")
    lo, hi = (0, len(ra[0])) if args.trials is None else map(int, args.trials.split(":"))
    cells = []
    for k, c in enumerate(ca):
        d = [x - y for x, y in zip(ra[k][lo:hi], rb[k][lo:hi])]
        m = sum(d) / len(d)
        se = math.sqrt(sum((x - m) ** 2 for x in d) / (len(d) - 1) / len(d)) if len(d) > 1 else float("nan")
        cells.append(f"@{c}: {m:+.2f} ± {se:.2f}")
    print(f"{args.a} − {args.b} (trials {lo}..{hi - 1}; traffic {100 * ta:.1f}% / {100 * tb:.1f}%): " + ", ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
