"""Checks that a torch device string names a device usable here (one check for every CLI
and for the sweep backends).

Example:
    >>> check_device("cpu")
    'cpu'
    >>> check_device("meta")
    Traceback (most recent call last):
    ...
    torchcomm.experiment.config.ConfigError: device: 'meta' is not supported (expected cpu, cuda or cuda:N)
"""

from __future__ import annotations

from torchcomm.experiment.config import ConfigError

__all__ = ["check_device"]


def check_device(device: str) -> str:
    """Raise :class:`ConfigError` unless ``device`` names a torch device usable here.

    Args:
        device: ``"cpu"``, ``"cuda"`` or ``"cuda:N"``.

    Returns:
        ``device`` unchanged.

    Raises:
        ConfigError: not a torch device, a device type experiments do not run on (``meta``,
            ``mps``, ...), CUDA without a GPU, or a CUDA index past the last GPU.

    Example:
        >>> check_device("gpu")
        Traceback (most recent call last):
        ...
        torchcomm.experiment.config.ConfigError: device: 'gpu' is not a torch device (expected cpu, cuda or cuda:N)
    """
    import torch

    if not isinstance(device, str):
        raise ConfigError(f"device: expected a device string (cpu, cuda or cuda:N), got {device!r}")
    try:
        d = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"device: {device!r} is not a torch device (expected cpu, cuda or cuda:N)") from None
    if d.type == "cpu":
        return device
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device: {device!r} requested but CUDA is not available here (torch "
                              f"{torch.__version__}, CUDA build {torch.version.cuda or 'none'}, "
                              f"{torch.cuda.device_count()} GPUs); use --device cpu")
        if d.index is not None and d.index >= torch.cuda.device_count():
            raise ConfigError(f"device: {device!r} requested but only {torch.cuda.device_count()} CUDA devices exist")
        return device
    raise ConfigError(f"device: {device!r} is not supported (expected cpu, cuda or cuda:N)")
