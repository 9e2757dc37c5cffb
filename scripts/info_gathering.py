"""Information-gathering experiment (DESIGN §3 B): 8 Dubins robots, Dec-MCTS, five comm scenarios
and two centralised references.

Usage:
    python scripts/info_gathering.py --out runs/info                      # the full run: paper protocol, 50 planner seeds
    python scripts/info_gathering.py --out runs/info_worlds --protocol worlds   # 50 generated worlds (generalisation)
    python scripts/info_gathering.py --out runs/small --trials 10 --scenarios all-to-all,none,centralised
    python scripts/info_gathering.py --out runs/x --set sims_per_iteration=32 --set world.num_vertices=500
    python scripts/info_gathering.py --print-config                         # the resolved config as JSON
    python scripts/info_gathering.py --out runs/cal --set belief=calibrated  # issue #9's calibrated belief (or an ablation)

Scenarios: all-to-all, random, planned, greedy, none (communication policies) and centralised,
independent (references with full knowledge / no coordination, beyond the paper).
Protocols: ``paper`` (default; one fixed environment, ``world`` with ``paper_seed``; trials differ
by their planner draws) or ``worlds`` (one generated world per trial, world ``t`` from the hashed
sub-seed ``subseed(seed, "world", t)``; torchcomm.experiment.runtime).

Precedence: defaults < --config FILE.json < a flag per config key (--trials, --scenarios, --protocol, ...) < --set key=value.
Beliefs of planned / greedy (``--set belief=...``): particles (default), gaussian, calibrated,
calibrated_no_change, calibrated_no_fit, calibrated_no_prior, calibrated_first_contact; whatever the
belief, their σ is measured at every delivered reply (results.json: scenarios[s].sigma_calibration).
Writes config.json, results.json, results.md, reward.png, paths.png, calibration.png, requests_<scenario>.png and
TensorBoard runs (``tensorboard --logdir DIR/tb``) into --out (default runs/<run name>). A killed
run resumes from DIR/partial when started again with the same config and --out.
"""

from __future__ import annotations

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a file: make the repository importable without install
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchcomm.experiment import cli  # noqa: E402
from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment.devices import check_device  # noqa: E402
from torchcomm.experiment.info_gathering import InfoGatheringConfig, run_info_gathering  # noqa: E402

#: The command line, generated from the config dataclass (a flag per config key, ``--set``,
#: ``--config``, ``--print-config``, ``--out``, ``--threads``; one-line errors, exit status 2).
CLI = cli.ConfigCli(InfoGatheringConfig, prog="info_gathering.py", description=__doc__, experiment="info_gathering")


def build_parser():
    p = CLI.build_parser()
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a TTY")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p


def resolve_config(args) -> InfoGatheringConfig:
    """Defaults < --config < flags < --set; raises ConfigError."""
    return CLI.resolve(args)


def main(argv=None) -> int:
    args, cfg = CLI.parse(argv, build_parser())
    if args.print_config:
        return 0
    log = None if args.quiet else (lambda s: print(s, flush=True))
    with cli.exit_on_error(CLI.prog):  # a bad device, a refused run folder, a damaged record: one line, exit 2
        check_device(cfg.device)
        cli.set_threads(args.threads)
        name = C.run_name("info_gathering", cfg.scenario, cfg)
        out = args.out or Path("runs") / name
        results = run_info_gathering(cfg, out=out, progress=False if args.no_progress else None, run_name=name,
                                     log=log)
    t = results.timing
    print(results.table())
    b = t["breakdown_s"]
    print(f"\nrun {results.run_name}: total {t['total_s']:.1f} s = worlds {b['worlds']:.1f} + calibration "
          f"{b['calibration']:.1f} + scenarios {b['scenario_runs']:.1f} (tree search {b['tree_search']:.1f}, "
          f"comm planner {b['comm_planner']:.1f}) ({results.environment['threads']} threads)")
    st = results.claims.get("strength", {})
    if "all-to-all_over_centralised" in st:
        print(f"all-to-all / centralised: {st['all-to-all_over_centralised']['mean']:.3f} (target 0.97)")
    if "none_solo_ratio" in st:
        print(f"none's plans / best solo paths: {st['none_solo_ratio']['mean']:.3f} (target 0.95)")
    if "none_own_view_ratio" in st:
        ceiling = st.get("none_own_view_ceiling")  # needs the best solo paths (independent)
        print(f"none's plans / best paths under their own never-heard view: {st['none_own_view_ratio']['mean']:.3f}"
              + (f" (the view's ceiling: {ceiling['mean']:.3f} of the best solo path)" if ceiling else ""))
    if "coordination_potential_points" in st:
        print(f"coordination potential (centralised - independent): {st['coordination_potential_points']['mean']:.1f} points")
    print(f"wrote {out}/results.json, results.md, reward.png, paths.png; TensorBoard: tensorboard --logdir {out}/tb")
    return 0


if __name__ == "__main__":
    sys.exit(main())
