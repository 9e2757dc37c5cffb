"""The chain game's entry in the experiment registry: how the generic sweep runs a chunk,
merges the chunks of a point and writes its summary rows. Importing the package
(:mod:`torchcomm.experiment.chain_game`) imports this module, which registers ``chain_game``.
"""

from __future__ import annotations

from torchcomm.experiment.chain_game.config import EXPERIMENT as NAME
from torchcomm.experiment.chain_game.config import ChainGameConfig
from torchcomm.experiment.chain_game.merge import chain_name, merge_chain_game
from torchcomm.experiment.chain_game.results import ChainGameResults
from torchcomm.experiment.chain_game.run import run_chain_game
from torchcomm.experiment.registry import Experiment, register

__all__ = ["EXPERIMENT", "run", "summary_rows", "merge_chain_game", "chain_name"]


def run(cfg):
    """Run one chunk (no progress bar, deterministic run name)."""
    return run_chain_game(cfg, progress=False, run_name=chain_name(cfg))


def summary_rows(merged: dict) -> list:
    """The ``results.csv`` rows of a merged point."""
    return ChainGameResults.from_dict(merged).summary_rows()


#: the registered :class:`~torchcomm.experiment.registry.Experiment`
EXPERIMENT = register(Experiment(NAME, ChainGameConfig, run, merge_chain_game, aliases={"theta": "thetas"},
                                 summary_rows=summary_rows))
