"""Chain-game experiment (DESIGN §3 A): θ sweep of planned(T=3) + all-to-all / random / none.

Usage:
    python scripts/chain_game.py --out runs/demo
    python scripts/chain_game.py --out runs/small --trials 10 --iterations 50 --thetas 0,1e-3,1e-2
    python scripts/chain_game.py --out runs/x --set beta.gamma=0.9 --set init=uniform
    python scripts/chain_game.py --print-config          # the resolved config as JSON

Precedence: defaults < --config FILE.json < --trials/--iterations/--thetas/--seed/--device
< --set key=value. Writes config.json, results.json, results.csv, requests.md, PNG figures
and TensorBoard runs (``tensorboard --logdir DIR``) into --out (default runs/<run name>).
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: make the repository importable without install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchcomm.experiment import cli  # noqa: E402
from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment.chain_game import ChainGameConfig, check_device, run_chain_game  # noqa: E402

#: The command line, generated from the config dataclass (a flag per config key, ``--set``,
#: ``--config``, ``--print-config``, ``--out``, ``--threads``; one-line errors, exit status 2).
CLI = cli.ConfigCli(ChainGameConfig, prog="chain_game.py", description=__doc__, experiment="chain_game")


def build_parser():
    p = CLI.build_parser()
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a TTY")
    return p


def resolve_config(args) -> ChainGameConfig:
    """Defaults < --config < flags < --set; raises ConfigError."""
    return CLI.resolve(args)


def main(argv=None) -> int:
    args, cfg = CLI.parse(argv, build_parser())
    if args.print_config:
        return 0
    with cli.exit_on_error(CLI.prog):  # a bad device, a refused run folder: one line, exit 2
        check_device(cfg)
        cli.set_threads(args.threads)
        name = C.run_name("chain_game", cfg.scenario, cfg)
        out = args.out or Path("runs") / name
        results = run_chain_game(cfg, out=out, progress=False if args.no_progress else None, run_name=name)
    t = results.timing
    print(results.table())
    print(f"\nrun {results.run_name}: sweep {t['sweep_s'] or 0:.1f} s, total {t['total_s']:.1f} s "
          f"({results.environment['threads']} threads)")
    print(f"wrote {out}/results.json, results.csv, requests.md, utility.png, requests.png, "
          f"requests_per_iteration.png; TensorBoard: tensorboard --logdir {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
