"""The information-gathering experiment's entry in the experiment registry: how the generic
sweep runs a chunk, sets a chunk's trials, merges the chunks of a point and writes its summary
rows. Importing the package (:mod:`torchcomm.experiment.info_gathering`) imports this module,
which registers ``info_gathering``.
"""

from __future__ import annotations

import dataclasses

from torchcomm.experiment.info_gathering.config import EXPERIMENT as NAME
from torchcomm.experiment.info_gathering.config import InfoGatheringConfig
from torchcomm.experiment.info_gathering.merge import ig_name, merge_info_gathering
from torchcomm.experiment.info_gathering.run import run_info_gathering
from torchcomm.experiment.registry import Experiment, register
from torchcomm.experiment.runtime import require_seed_scheme

__all__ = ["EXPERIMENT", "run", "chunk_config", "summary_rows", "merge_info_gathering", "ig_name",
           "make_experiment"]


def run(cfg):
    """Run one chunk (no progress bar, deterministic run name)."""
    return run_info_gathering(cfg, progress=False, run_name=ig_name(cfg))


def chunk_config(point_cfg, trials: int, seed: int, start: int):
    """A chunk's config: its trials, its first trial as ``trial_offset`` (the seed is the
    point's: world ``t`` is the whole run's), and ``example_trial`` moved into its range (or 0)."""
    ex = point_cfg.example_trial - start
    return dataclasses.replace(point_cfg, trials=trials, seed=seed, trial_offset=point_cfg.trial_offset + start,
                               example_trial=ex if 0 <= ex < trials else 0)


def summary_rows(merged: dict) -> list:
    """The ``results.csv`` rows of a merged point (one per scenario)."""
    return [{"scenario": k, "theta": v["theta"], "comm_rate": v["comm_rate"],
             "reward_percent_final": v["reward_percent_mean"][-1], "reward_percent_final_std": v["reward_percent_std"][-1]}
            for k, v in merged["scenarios"].items()]


def make_experiment() -> Experiment:
    return Experiment(NAME, InfoGatheringConfig, run, merge_info_gathering, chunk_config=chunk_config,
                      summary_rows=summary_rows)


#: the registered :class:`~torchcomm.experiment.registry.Experiment`
EXPERIMENT = register(make_experiment())


#: its numbers moved with the hashed sub-seeds (commit 6e6cc27): run folders and sweeps of the
#: additive seeds are refused, never resumed or merged (torchcomm.experiment.runtime)
require_seed_scheme(NAME)
