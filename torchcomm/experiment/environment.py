"""The machine record of a run (``results.json["environment"]``), one for every experiment.

Wall times are only comparable between runs on the same machine, threads and load; every
experiment writes this record beside its numbers (a volatile entry: left out of the numbers
that the equality fixtures and the sweep merge compare).

Example:
    >>> rec = environment_info("cpu", processor="x86_64")
    >>> list(rec)
    ['torch', 'device', 'threads', 'cpu_count', 'platform', 'python', 'processor']
    >>> list(environment_info())[:2]
    ['torch', 'threads']
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch

__all__ = ["environment_info", "load_average"]


def environment_info(device: str | None = None, **extra) -> dict:
    """``{"torch", "device" (when given), "threads", "cpu_count", "platform", "python", **extra}``.

    Args:
        device: the run's device (the config's string), or ``None`` to leave the entry out.
        **extra: entries an experiment adds (``processor``, ``loadavg_start``), in order.
    """
    out = {"torch": torch.__version__}
    if device is not None:
        out["device"] = device
    out.update({"threads": torch.get_num_threads(), "cpu_count": os.cpu_count(), "platform": platform.platform(),
                "python": platform.python_version()})
    out.update(extra)
    return out


def load_average():
    """The 1, 5 and 15 minute load averages as ``/proc/loadavg`` writes them (strings), or
    ``None`` where there is no such file."""
    try:
        return Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        return None
