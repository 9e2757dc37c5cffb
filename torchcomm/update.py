"""The distribution update ``Q`` of DESIGN.md §1.1 (Eq. 2 of Best et al., ICRA 2018).

Shapes: ``K`` candidates per robot; every other leading dim is batch.

Eq. 2, for a distribution ``q`` over candidates with conditional expected utilities
``c[k] = E[f | x = k]``, expectation ``E = sum_k q c`` and entropy ``H = -sum_k q ln q``::

    q'[k] = q[k] - alpha * q[k] * ((E - c[k]) / beta + H + ln q[k])

With ``u = (alpha / beta) c - alpha ln q`` this is the replicator form
``q' = q (1 + u - <u>_q)``, which is how it is computed (one log, two reductions).
The bracket has zero mean under ``q``, so ``sum q' = 1`` before clamping.

This module is the checked layer: each public function validates its input once and calls
the unchecked kernel of :mod:`torchcomm.functional.update`, which loops (planners, the team
runner) call directly.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm._checks import (
    broadcast_shapes,
    check_distribution,
    check_finite,
    check_generator,
    check_positive,
    check_same_device,
    check_shape,
    check_tensor,
)
from torchcomm.functional import update as _F
from torchcomm.functional.update import FLOOR

__all__ = ["FLOOR", "entropy", "q_update", "noisy_q_update", "uniform"]


def entropy(q: Tensor) -> Tensor:
    """Entropy ``-sum_k q ln q`` with ``0 ln 0 = 0``.

    Args:
        q: ``[..., K]`` distributions.

    Returns:
        ``[...]`` entropies (nats).
    """
    check_tensor("q", q, min_dim=1, floating=True)
    return _F.entropy(q)


def uniform(mask: Tensor, dtype: torch.dtype | None = None) -> Tensor:
    """Uniform distribution over the valid candidates.

    Args:
        mask: ``bool [..., K]``, True for valid candidates (at least one per row).
        dtype: float dtype of the result (default: torch's default dtype).

    Returns:
        ``[..., K]`` with ``1 / (number valid)`` on valid entries and exactly 0 elsewhere.
    """
    if not isinstance(mask, Tensor) or mask.dtype != torch.bool or mask.dim() < 1:
        raise ValueError(f"mask: expected a bool tensor [..., K], got {getattr(mask, 'dtype', type(mask).__name__)}")
    check_tensor("mask", mask)
    if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise ValueError(f"dtype: expected a floating-point torch.dtype, got {dtype!r}")
    return _F.uniform(mask, dtype)


def _check_update_args(q, cond, alpha, beta, mask, noise_scale=None):
    check_tensor("q", q, min_dim=1, floating=True)
    check_tensor("cond", cond, min_dim=1, floating=True)
    check_same_device(q=q, cond=cond, mask=mask)
    if cond.dtype != q.dtype:
        raise ValueError(f"cond: expected dtype {q.dtype} (that of q), got {cond.dtype}")
    if cond.shape[-1] != q.shape[-1]:
        raise ValueError(f"cond: expected last dim K={q.shape[-1]} (that of q), got shape {tuple(cond.shape)}")
    try:
        broadcast_shapes(q.shape, cond.shape)
    except RuntimeError:
        raise ValueError(f"cond: expected a shape broadcastable with q {tuple(q.shape)}, got {tuple(cond.shape)}") from None
    check_finite("cond", cond)
    if mask is not None:
        if not isinstance(mask, Tensor) or mask.dtype != torch.bool:
            raise ValueError(f"mask: expected a bool tensor, got {getattr(mask, 'dtype', type(mask).__name__)}")
        check_shape("mask", mask, [q.shape[-1]])
        if not bool(mask.any(-1).all()):
            raise ValueError("mask: expected at least one valid candidate per row, got a row with none")
    check_distribution("q", q, mask=mask)
    check_positive("alpha", alpha)
    check_positive("beta", beta)
    for name, v in (("alpha", alpha), ("beta", beta)):
        if isinstance(v, Tensor):
            check_same_device(q=q, **{name: v})
            try:
                broadcast_shapes(q.shape[:-1], v.shape)
            except RuntimeError:
                raise ValueError(f"{name}: expected a shape broadcastable to {tuple(q.shape[:-1])}, got {tuple(v.shape)}") from None
    if noise_scale is not None:
        check_positive("noise_scale", noise_scale, allow_zero=True)


def q_update(q: Tensor, cond: Tensor, alpha, beta, mask: Tensor | None = None) -> Tensor:
    """One step of the distribution update ``Q`` (DESIGN §1.1, Eq. 2).

    Args:
        q: ``[..., K]`` current distributions (non-negative, rows sum to 1, 0 where masked).
        cond: ``[..., K]`` conditional expected utilities ``E[f | x = k]`` (broadcastable
            with ``q``), scaled to roughly ``[0, 1]``.
        alpha: step size, a positive number or a tensor broadcastable to ``q.shape[:-1]``.
        beta: temperature, a positive number or a tensor broadcastable to ``q.shape[:-1]``.
        mask: optional ``bool [..., K]``, False for padded/invalid candidates, which stay
            exactly 0.

    Returns:
        ``[..., K]`` updated distributions: valid entries at least ``FLOOR``, rows sum to 1,
        never NaN.

    Example:
        >>> import torch
        >>> q = torch.tensor([0.5, 0.5])
        >>> q_update(q, torch.tensor([1.0, 0.0]), alpha=0.1, beta=1.0)
        tensor([0.5250, 0.4750])
    """
    _check_update_args(q, cond, alpha, beta, mask)
    return _F.q_update(q, cond, alpha, beta, mask)


def noisy_q_update(
    q: Tensor,
    cond: Tensor,
    alpha,
    beta,
    noise_scale,
    mask: Tensor | None = None,
    *,
    noise: Tensor | None = None,
    generator: torch.Generator | None = None,
) -> Tensor:
    """The noisy update ``Q'`` (DESIGN §1.3): Eq. 2 with Gaussian noise on ``cond``.

    Each row of ``q`` (e.g. each particle) gets its own draw ``eps ~ N(0, noise_scale^2)``
    per candidate, added to ``cond``; the expectation ``E`` is recomputed from the noisy
    ``cond`` so the update stays mean-zero.

    Args:
        q: ``[..., K]`` distributions (e.g. particles ``[..., P, K]``).
        cond: ``[..., K]`` noiseless conditional utilities, broadcastable with ``q``.
        alpha: step size (number or tensor broadcastable to ``q.shape[:-1]``).
        beta: temperature (number or tensor broadcastable to ``q.shape[:-1]``).
        noise_scale: standard deviation ``s >= 0`` of the noise (number or tensor
            broadcastable to ``q.shape[:-1]``).
        mask: optional ``bool [..., K]`` of valid candidates.
        noise: optional standard-normal draws of the broadcast shape of ``q`` and
            ``cond``; drawn with ``generator`` when omitted.
        generator: random generator for the draws (a ``torch.Generator`` on ``q``'s device).

    Returns:
        ``[..., K]`` updated distributions.
    """
    _check_update_args(q, cond, alpha, beta, mask, noise_scale)
    check_generator("generator", generator, device=q.device)
    shape = broadcast_shapes(q.shape, cond.shape)
    if noise is None:
        noise = _F.sample_noise(shape, q, generator=generator)
    else:
        check_tensor("noise", noise, floating=True)
        check_same_device(q=q, noise=noise)
        if noise.dtype != q.dtype:
            raise ValueError(f"noise: expected dtype {q.dtype} (that of q), got {noise.dtype}")
        if tuple(noise.shape) != tuple(shape):
            raise ValueError(f"noise: expected shape {tuple(shape)}, got {tuple(noise.shape)}")
        check_finite("noise", noise)
    if isinstance(noise_scale, Tensor):
        check_same_device(q=q, noise_scale=noise_scale)
        try:
            broadcast_shapes(q.shape[:-1], noise_scale.shape)
        except RuntimeError:
            raise ValueError(f"noise_scale: expected a shape broadcastable to {tuple(q.shape[:-1])}, "
                             f"got {tuple(noise_scale.shape)}") from None
    return _F.noisy_q_update(q, cond, alpha, beta, noise_scale, noise, mask)
