"""Reduced chain-game and budget runs whose numbers must not change when the experiment code
is reorganised (issue #10: "same config -> same numbers in results.json").

The numbers of each case were recorded with the code before the experiments became packages
(commit c386f4f) into ``tests/data/equality_<experiment>.json``; ``tests/test_chain_game.py``
and ``tests/test_budget_experiment.py`` rerun the cases and compare. Only the wall-time and
machine entries (``timing``, ``environment``, the kernel-gap seconds) are left out.

Re-record (only when a change of the numbers is intended, and say so in the commit):

    .venv/bin/python tests/experiment_equality.py record        # writes tests/data/equality_*.json
    .venv/bin/python tests/experiment_equality.py compare       # reruns and compares, exit 1 on a difference
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
VOLATILE = ("timing", "environment")


def chain_cases() -> dict:
    from torchcomm.experiment.chain_game import ChainGameConfig

    return {
        "plain": ChainGameConfig(trials=6, iterations=15, thetas=(0.0, 1e-3, 1e-2)),
        "calibration": ChainGameConfig(trials=6, iterations=15, thetas=(0.0, 1e-3, 1e-2), calibration=True),
        "calibrated": ChainGameConfig(trials=4, iterations=10, thetas=(1e-3,), references=("none",), calibrated=True),
    }


def budget_cases() -> dict:
    from torchcomm.experiment.budget import BudgetConfig, ChainBudgetConfig, GapConfig

    return {
        "chain": BudgetConfig(experiments=("chain",), budgets=(0.5, 1.0),
                              chain=ChainBudgetConfig(trials=4, iterations=8, channels=("perfect", "broadcast-contention"),
                                                      theta_grid=(1e-4, 1e-3, 1e-2), calibration_trials=2),
                              gap=GapConfig(sizes=((3, 2), (4, 3)), tables=6, dual_iterations=5)),
    }


def numbers(d: dict) -> dict:
    """A results dict without its wall-time and machine entries."""
    out = {k: v for k, v in d.items() if k not in VOLATILE}
    if "kernel_gap" in out:  # the budget's gap rows carry their own seconds
        out["kernel_gap"] = [{k: v for k, v in g.items() if k not in ("lagrangian_s", "exact_s")}
                             for g in out["kernel_gap"]]
    return json.loads(json.dumps(out))


def without_sums(d: dict) -> dict:
    """``d`` without the summed calibration statistics (``"sums"``) that the chain game's
    ``sigma_calibration`` gained after the recording, so that sweeps merge it exactly; every
    number recorded before is still there, unchanged."""
    if isinstance(d, dict):
        return {k: without_sums(v) for k, v in d.items() if k != "sums"}
    if isinstance(d, list):
        return [without_sums(v) for v in d]
    return d


def run_case(experiment: str, name: str, out=None) -> dict:
    """Run one case (single thread, fixed run name) and return its numbers."""
    import torch

    torch.set_num_threads(1)
    run_name = f"equality_{experiment}_{name}"
    if experiment == "chain_game":
        from torchcomm.experiment.chain_game import run_chain_game

        res = run_chain_game(chain_cases()[name], out=out, progress=False, run_name=run_name)
    else:
        from torchcomm.experiment.budget import run_budget

        res = run_budget(budget_cases()[name], out=out, progress=False, run_name=run_name)
    return numbers(res.to_dict())


def recorded(experiment: str) -> dict:
    return json.loads((DATA / f"equality_{experiment}.json").read_text())


def _main(argv) -> int:
    mode = argv[0] if argv else "compare"
    bad = 0
    for experiment, cases in (("chain_game", chain_cases()), ("budget", budget_cases())):
        got = {name: run_case(experiment, name) for name in cases}
        if mode == "record":
            DATA.mkdir(exist_ok=True)
            (DATA / f"equality_{experiment}.json").write_text(json.dumps(got, sort_keys=True) + "\n")
            print(f"recorded {experiment}: {sorted(got)}")
        else:
            want = recorded(experiment)
            for name in cases:
                same = without_sums(got[name]) == want[name]
                bad += not same
                print(f"{experiment}/{name}: {'identical' if same else 'DIFFERENT'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(_main(sys.argv[1:]))
