"""The budget experiment's entry in the experiment registry. Importing the package
(:mod:`torchcomm.experiment.budget`) imports this module, which registers ``budget``.

A budget run is not split into chunks of trials: its paired differences and the θ
calibration of ``planned`` span all trials of a run, so a sweep runs one chunk per point
(``--grid seed=0:4 --grid budgets=1,2``; ``--chunk-trials`` is refused) and the merge of a
point is its run's result.
"""

from __future__ import annotations

from torchcomm.experiment import config as _config
from torchcomm.experiment.budget.config import EXPERIMENT as NAME
from torchcomm.experiment.budget.config import BudgetConfig, total_trials
from torchcomm.experiment.budget.results import summary_rows as _summary_rows
from torchcomm.experiment.budget.run import run_budget
from torchcomm.experiment.errors import SweepError
from torchcomm.experiment.registry import Experiment, register
from torchcomm.experiment.runtime import require_seed_scheme

__all__ = ["EXPERIMENT", "run", "merge", "summary_rows"]


def run(cfg: BudgetConfig):
    """Run one point (no progress bar, a run name without a date)."""
    return run_budget(cfg, progress=False, run_name=f"{NAME}_{cfg.scenario}_{_config.config_hash(cfg)}")


def merge(results: list, trials: list, cfg) -> dict:
    """A point's result: its one run (a budget run is never split)."""
    if len(results) != 1:
        raise SweepError(f"budget merge: expected one chunk per point, got {len(results)}")
    return results[0]


def summary_rows(merged: dict) -> list:
    """The ``results.csv`` rows of a point."""
    return _summary_rows(merged["rows"])


#: the registered :class:`~torchcomm.experiment.registry.Experiment`
EXPERIMENT = register(Experiment(NAME, BudgetConfig, run, merge, summary_rows=summary_rows, trials_of=total_trials,
                                 splittable=False))

#: its numbers moved with the hashed sub-seeds (commit 6e6cc27): run folders and sweeps of the
#: additive seeds are refused, never resumed or merged (torchcomm.experiment.runtime)
require_seed_scheme(NAME)
