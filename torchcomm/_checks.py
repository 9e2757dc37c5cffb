"""Boundary checks shared by the public functions (private).

Every public function validates what enters it and raises ``ValueError`` naming the
argument with what was expected and what was got. Kernels trust shapes internally.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor


def as_tensor(name: str, x, *, like: Tensor | None = None) -> Tensor:
    """Return ``x`` as a tensor (dtype/device of ``like`` when ``x`` is a Python number)."""
    if isinstance(x, Tensor):
        if like is not None and x.device != like.device:
            raise ValueError(f"{name}: expected a tensor on {like.device}, got one on {x.device}")
        return x
    if isinstance(x, (int, float, bool)):
        if like is not None:
            return torch.tensor(x, dtype=like.dtype if like.is_floating_point() else torch.get_default_dtype(), device=like.device)
        return torch.tensor(x)
    raise ValueError(f"{name}: expected a tensor or a number, got {type(x).__name__}")


def check_tensor(name: str, x, *, min_dim: int = 0, floating: bool = False) -> Tensor:
    """``x`` must be a tensor with data (not ``meta``), at least ``min_dim`` dims, floating if asked."""
    if not isinstance(x, Tensor):
        raise ValueError(f"{name}: expected a torch.Tensor, got {type(x).__name__}")
    if x.is_meta:
        raise ValueError(f"{name}: expected a tensor with data (cpu, cuda, ...), got a meta tensor")
    if x.dim() < min_dim:
        raise ValueError(f"{name}: expected at least {min_dim} dims, got shape {tuple(x.shape)}")
    if floating and not x.is_floating_point():
        raise ValueError(f"{name}: expected a floating-point tensor, got dtype {x.dtype}")
    return x


def check_finite(name: str, x: Tensor) -> None:
    if x.is_floating_point() and not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name}: expected finite values, got {bad} NaN/inf entries")


def check_same_device(**tensors: Tensor) -> None:
    items = [(k, v) for k, v in tensors.items() if isinstance(v, Tensor)]
    if not items:
        return
    k0, v0 = items[0]
    for k, v in items[1:]:
        if v.device != v0.device:
            raise ValueError(f"{k}: expected device {v0.device} (that of {k0}), got {v.device}")


def check_distribution(name: str, q: Tensor, *, mask: Tensor | None = None, atol: float | None = None) -> None:
    """``q[..., K]`` must be finite, non-negative, sum to 1 (0 where ``mask`` is False)."""
    check_tensor(name, q, min_dim=1, floating=True)
    check_finite(name, q)
    if bool((q < 0).any()):
        raise ValueError(f"{name}: expected non-negative probabilities, got min {float(q.min()):.3g}")
    if atol is None:
        atol = 1e-4 if q.dtype in (torch.float16, torch.bfloat16, torch.float32) else 1e-8
    s = q.detach().sum(-1)  # a boundary check: no graph, no autograd warning
    err = (s - 1).abs().max() if s.numel() else torch.tensor(0.0)
    if float(err) > atol * max(1, q.shape[-1]):
        raise ValueError(f"{name}: expected each [..., K] row to sum to 1, got sums off by up to {float(err):.3g}")
    if mask is not None and bool((q[~mask.expand_as(q)] != 0).any()):
        raise ValueError(f"{name}: expected exactly 0 probability on masked (invalid) candidates")


def check_generator(name: str, generator, *, device: torch.device | None = None) -> None:
    """``generator`` must be ``None`` or a :class:`torch.Generator` (on ``device``'s type if given)."""
    if generator is None:
        return
    if not isinstance(generator, torch.Generator):
        raise ValueError(f"{name}: expected a torch.Generator or None, got {type(generator).__name__}")
    if device is not None and torch.device(generator.device).type != torch.device(device).type:
        raise ValueError(f"{name}: expected a generator on {torch.device(device).type} (that of the inputs), "
                         f"got one on {generator.device}")


def check_callable(name: str, f) -> None:
    """``f`` must be callable."""
    if not callable(f):
        raise ValueError(f"{name}: expected a callable, got {type(f).__name__} {f!r}")


def check_shape(name: str, x: Tensor, expected: Sequence[int | None]) -> None:
    """Trailing dims of ``x`` must equal ``expected`` (``None`` = any)."""
    n = len(expected)
    got = tuple(x.shape[-n:]) if x.dim() >= n else tuple(x.shape)
    ok = x.dim() >= n and all(e is None or e == g for e, g in zip(expected, got))
    if not ok:
        exp = "[..., " + ", ".join("*" if e is None else str(e) for e in expected) + "]"
        raise ValueError(f"{name}: expected shape {exp}, got {tuple(x.shape)}")


def check_positive(name: str, value, *, allow_zero: bool = False, allow_inf: bool = False) -> None:
    vals = value.detach().flatten().tolist() if isinstance(value, Tensor) else [value]
    for v in vals:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{name}: expected a number, got {type(v).__name__}")
        if math.isnan(v) or (math.isinf(v) and not allow_inf) or v < 0 or (v == 0 and not allow_zero):
            rel = ">= 0" if allow_zero else "> 0"
            raise ValueError(f"{name}: expected a finite value {rel}, got {v}")


def check_int(name: str, value, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name}: expected an int >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name}: expected an int >= {minimum}, got {value}")
    return value


def broadcast_shapes(*shapes) -> torch.Size:
    """``torch.broadcast_shapes`` without its first-call import of sympy (~1 s per process).

    Raises ``RuntimeError`` like torch when the shapes do not broadcast. Plain Python that
    ``torch.compile`` traces (no ``max(..., default=)``), so the functional kernels use it too.
    """
    n = 0
    for s in shapes:
        n = n if n >= len(s) else len(s)
    out = [1] * n
    for s in shapes:
        for k, d in enumerate(tuple(s)):
            i = n - len(s) + k
            if d != 1:
                if out[i] != 1 and out[i] != d:
                    raise RuntimeError(f"shapes {[tuple(x) for x in shapes]} are not broadcastable")
                out[i] = d
    return torch.Size(out)
