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

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: make the repository importable without install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment.chain_game import ChainGameConfig, check_device, run_chain_game  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="chain_game.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="config keys: " + ", ".join(C.flat_keys(ChainGameConfig)))
    p.add_argument("--out", type=Path, default=None, help="run folder (default: runs/<run name>)")
    p.add_argument("--config", type=Path, default=None, help="JSON config (a config.json of an earlier run works)")
    p.add_argument("--trials", help="trials per θ and per reference policy")
    p.add_argument("--iterations", help="planning iterations per trial")
    p.add_argument("--thetas", help="comma-separated θ values, e.g. 0,1e-3,1e-2")
    p.add_argument("--seed", help="base seed")
    p.add_argument("--device", help="torch device (cpu, cuda)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key (dotted for nested: beta.gamma=0.9); repeatable")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: these small tensors run fastest on one thread — "
                        "the full sweep took 32 s on 1 thread and 210 s on 2 on a shared 2-core machine; "
                        "0 keeps torch's default)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a TTY")
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    return p


def resolve_config(args) -> ChainGameConfig:
    """Defaults < --config < shortcut flags < --set; raises ConfigError."""
    cfg = ChainGameConfig()
    if args.config is not None:
        cfg = C.load_config(ChainGameConfig, args.config)
    shortcuts = [f"{k}={getattr(args, k)}" for k in ("trials", "iterations", "thetas", "seed", "device")
                 if getattr(args, k) is not None]
    return C.apply_overrides(cfg, shortcuts + list(args.overrides))


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = resolve_config(args)
        check_device(cfg)
    except (C.ConfigError, OSError, json.JSONDecodeError) as e:
        parser.error(str(e))  # exits with status 2
    if args.print_config:
        print(json.dumps(C.to_dict(cfg), indent=2))
        return 0
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    name = C.run_name("chain_game", cfg.scenario, cfg)
    out = args.out or Path("runs") / name
    from torchcomm.experiment.cli import exit_on_error

    with exit_on_error('chain_game.py'):  # a refused run folder, a damaged record: one line, exit 2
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
