"""Bandwidth-budget experiment (issue #12): utility against a per-robot request budget.

Usage:
    python scripts/budget.py --out runs/budget                     # chain game + Dec-MCTS, full config
    python scripts/budget.py --out runs/b --set experiments=chain --set chain.trials=20
    python scripts/budget.py --out runs/b --set budgets=1,2,3 --set info.trials=4
    python scripts/budget.py --print-config                        # the resolved config as JSON

Precedence: defaults < --config FILE.json < --set key=value (dotted keys for nested parts:
chain.trials, info.world.num_vertices, gap.tables). Writes config.json, results.json,
results.csv, tables.md, budget_<env>.png figures and TensorBoard (``tensorboard --logdir DIR``)
into --out (default runs/<run name>).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: make the repository importable without install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment.budget import BudgetConfig, markdown_tables, run_budget  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="budget.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="config keys: " + ", ".join(C.flat_keys(BudgetConfig)))
    p.add_argument("--out", type=Path, default=None, help="run folder (default: runs/<run name>)")
    p.add_argument("--config", type=Path, default=None, help="JSON config (a config.json of an earlier run works)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key (dotted for nested: chain.trials=20); repeatable")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1; 0 keeps torch's default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a TTY")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    return p


def resolve_config(args) -> BudgetConfig:
    """Defaults < --config < --set; raises ConfigError."""
    cfg = BudgetConfig()
    if args.config is not None:
        cfg = C.load_config(BudgetConfig, args.config)
    return C.apply_overrides(cfg, list(args.overrides))


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = resolve_config(args)
    except (C.ConfigError, OSError, json.JSONDecodeError) as e:
        parser.error(str(e))  # exits with status 2
    if args.print_config:
        print(json.dumps(C.to_dict(cfg), indent=2))
        return 0
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    name = C.run_name("budget", cfg.scenario, cfg)
    out = args.out or Path("runs") / name
    res = run_budget(cfg, out=out, progress=False if args.no_progress else None, run_name=name,
                     log=None if args.quiet else (lambda s: print(s, flush=True)))
    print(markdown_tables(res))
    print(f"run {res.run_name}: total {res.timing['total_s']:.1f} s; wrote {out}/results.json, results.csv, "
          f"tables.md, budget_*.png; TensorBoard: tensorboard --logdir {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
