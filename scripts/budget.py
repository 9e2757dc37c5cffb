"""Bandwidth-budget experiment (issue #12): utility against a per-robot request budget.

Usage:
    python scripts/budget.py --out runs/budget                     # chain game + Dec-MCTS, full config
    python scripts/budget.py --out runs/b --set experiments=chain --set chain.trials=20
    python scripts/budget.py --out runs/b --set budgets=1,2,3 --set info.trials=4
    python scripts/budget.py --print-config                        # the resolved config as JSON

Precedence: defaults < --config FILE.json < a flag per config key (--budgets, --chain.trials,
--info.world.num_vertices, ...) < --set key=value (dotted keys for nested parts). Writes
config.json, results.json (last), results.csv, tables.md, budget_<env>.png figures and TensorBoard
(``tensorboard --logdir DIR``) into --out (default runs/<run name>). A killed run resumes from
DIR/partial when started again with the same config and --out.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: make the repository importable without install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchcomm.experiment import cli  # noqa: E402
from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment.budget import BudgetConfig, markdown_tables, run_budget  # noqa: E402

#: The command line, generated from the config dataclass (a flag per config key, nested keys
#: dotted: ``--chain.trials 20``; ``--set``, ``--config``, ``--print-config``, ``--out``,
#: ``--threads``; one-line errors, exit status 2).
CLI = cli.ConfigCli(BudgetConfig, prog="budget.py", description=__doc__, experiment="budget")


def build_parser():
    p = CLI.build_parser()
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a TTY")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def resolve_config(args) -> BudgetConfig:
    """Defaults < --config < flags < --set; raises ConfigError."""
    return CLI.resolve(args)


def main(argv=None) -> int:
    args, cfg = CLI.parse(argv, build_parser())
    if args.print_config:
        return 0
    log = None if args.quiet else (lambda s: print(s, flush=True))
    with cli.exit_on_error(CLI.prog):  # a refused run folder, a damaged checkpoint: one line, exit 2
        cli.set_threads(args.threads)
        name = C.run_name("budget", cfg.scenario, cfg)
        out = args.out or Path("runs") / name
        res = run_budget(cfg, out=out, progress=False if args.no_progress else None, run_name=name, log=log)
    print(markdown_tables(res))
    print(f"run {res.run_name}: total {res.timing['total_s']:.1f} s; wrote {out}/results.json, results.csv, "
          f"tables.md, budget_*.png; TensorBoard: tensorboard --logdir {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
