"""Old home of the chain game's sweep adapter, kept as an alias for this session: the code is
in :mod:`torchcomm.experiment.chain_game.merge` and ``.registration``."""

from torchcomm.experiment.chain_game.merge import chain_name, merge_chain_game  # noqa: F401
from torchcomm.experiment.chain_game.registration import EXPERIMENT, run, summary_rows  # noqa: F401

__all__ = ["merge_chain_game", "chain_name", "EXPERIMENT"]
