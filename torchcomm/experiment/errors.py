"""The error types of the experiment runtime, in one place.

Every one is a ``ValueError`` (bad input or a run folder that is not the caller's), so the
CLI layer (:mod:`torchcomm.experiment.cli`) maps all of them, with
:class:`~torchcomm.experiment.config.ConfigError`, to one line on stderr and exit status 2.

Example:
    >>> issubclass(RecordError, RunError) and issubclass(RunError, ValueError)
    True
"""

from __future__ import annotations

__all__ = ["RunError", "RunFolderError", "RecordError", "SweepError"]


class RunError(ValueError):
    """A run cannot start or go on: its folder, a record or its input is not what it needs."""


class RunFolderError(RunError):
    """A run folder is a file, not writable, locked by another process, or holds another
    experiment or another config."""


class RecordError(RunError):
    """A JSON file or checkpoint record of a run is truncated, edited, or belongs to another
    experiment / config (the message names the file)."""


class SweepError(RunError):
    """Bad sweep input, or a run folder / chunk record that does not belong to this sweep."""
