"""Unchecked kernels of the distribution update ``Q`` (DESIGN.md §1.1, Eq. 2 of Best et al.).

Shape letters: ``K`` candidates per robot; every other leading dim is batch (``...``), e.g.
robots ``R``, particles ``P``, trials ``E``. No validation here: the checked API is
:mod:`torchcomm.update`. Every kernel is pure (no write into an input, no ``.item()``, no
data-dependent Python branch), so it works under autograd, :func:`torch.func.vmap` and
``torch.compile(fullgraph=True)``; :func:`noisy_q_update_nograd` is the one in-place fast path
(in place on its own temporaries only, and only when no gradient is recorded).

Randomness enters as a tensor argument (``noise``, standard normal); :func:`sample_noise` draws
it with an explicit generator on the inputs' device.

Eq. 2, for ``q`` with conditional utilities ``c[k] = E[f | x = k]``, ``E = sum_k q c`` and
``H = -sum_k q ln q``::

    q'[k] = q[k] - alpha * q[k] * ((E - c[k]) / beta + H + ln q[k])

computed in the replicator form ``q' = q (1 + u - <u>_q)`` with
``u = (alpha / beta) c - alpha ln q``, then clamped at ``FLOOR`` and renormalised.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm._checks import broadcast_shapes

__all__ = ["FLOOR", "entropy", "uniform", "q_update", "noisy_q_update", "noisy_q_update_nograd", "sample_noise"]

#: Smallest probability a valid candidate keeps after an update (DESIGN §1.1 choice).
FLOOR = 1e-12


def entropy(q: Tensor) -> Tensor:
    """Entropy ``-sum_k q ln q`` with ``0 ln 0 = 0``.

    Args:
        q: ``[..., K]`` distributions.

    Returns:
        ``[...]`` entropies (nats).

    Example:
        >>> entropy(torch.tensor([0.5, 0.5]))
        tensor(0.6931)
    """
    return -torch.special.xlogy(q, q).sum(-1)


def uniform(mask: Tensor, dtype: torch.dtype | None = None) -> Tensor:
    """Uniform distribution over the valid candidates (on ``mask``'s device).

    Args:
        mask: ``bool [..., K]``, True for valid candidates.
        dtype: float dtype of the result (default: torch's default dtype).

    Returns:
        ``[..., K]`` with ``1 / (number valid)`` on valid entries and exactly 0 elsewhere
        (a row with no valid candidate is all 0).

    Example:
        >>> uniform(torch.tensor([True, False, True]))
        tensor([0.5000, 0.0000, 0.5000])
    """
    m = mask.to(dtype or torch.get_default_dtype())
    return m / m.sum(-1, keepdim=True).clamp_min(1)


def _param(x, like: Tensor) -> Tensor:
    # alpha / beta / noise_scale as a tensor of like's dtype and device, with a trailing
    # candidate dim when it is per row ([...] -> [..., 1]).
    x = torch.as_tensor(x, dtype=like.dtype, device=like.device)
    return x.unsqueeze(-1) if x.dim() else x


def q_update(q: Tensor, cond: Tensor, alpha, beta, mask: Tensor | None = None) -> Tensor:
    """One step of ``Q`` (Eq. 2), unchecked.

    Args:
        q: ``[..., K]`` distributions (rows sum to 1, 0 where masked).
        cond: ``[..., K]`` conditional expected utilities, broadcastable with ``q``.
        alpha: step size: a number or a tensor broadcastable to ``q.shape[:-1]``.
        beta: temperature: a number or a tensor broadcastable to ``q.shape[:-1]``.
        mask: optional ``bool [..., K]``, False for invalid candidates (they stay exactly 0).

    Returns:
        ``[..., K]`` updated distributions (valid entries ``>= FLOOR``, rows sum to 1).
        Differentiable in ``q``, ``cond``, ``alpha`` and ``beta``.

    Example:
        >>> q_update(torch.tensor([0.5, 0.5]), torch.tensor([1.0, 0.0]), 0.1, 1.0)
        tensor([0.5250, 0.4750])
    """
    alpha = _param(alpha, q)
    beta = _param(beta, q)
    logq = torch.log(q.clamp_min(FLOOR))
    u = (alpha / beta) * cond - alpha * logq
    if mask is not None:
        u = u.masked_fill(~mask, 0.0)
    mean_u = (q * u).sum(-1, keepdim=True)
    new = q * (1.0 + u - mean_u)
    new = new.clamp_min(FLOOR)
    if mask is not None:
        new = new.masked_fill(~mask, 0.0)
    return new / new.sum(-1, keepdim=True)


def noisy_q_update(q: Tensor, cond: Tensor, alpha, beta, noise_scale, noise: Tensor,
                   mask: Tensor | None = None) -> Tensor:
    """The noisy update ``Q'`` (DESIGN §1.3): :func:`q_update` with ``cond + noise_scale * noise``.

    The expectation ``E`` is recomputed from the noisy ``cond``, so the update stays mean-zero.

    Args:
        q: ``[..., K]`` distributions (e.g. particles ``[..., P, K]``).
        cond: ``[..., K]`` noiseless conditional utilities, broadcastable with ``q``.
        alpha: step size (number or tensor broadcastable to ``q.shape[:-1]``).
        beta: temperature (number or tensor broadcastable to ``q.shape[:-1]``).
        noise_scale: std ``s >= 0`` of the noise (number or tensor broadcastable to
            ``q.shape[:-1]``).
        noise: ``[..., K]`` standard-normal draws (e.g. from :func:`sample_noise`),
            broadcastable with ``q``.
        mask: optional ``bool [..., K]`` of valid candidates.

    Returns:
        ``[..., K]`` updated distributions; differentiable (for a fixed ``noise``).
    """
    return q_update(q, cond + _param(noise_scale, q) * noise, alpha, beta, mask)


def _rowsum(x: Tensor) -> Tensor:
    # sum over the (small) last dim as a matrix-vector product, keepdim: on the CPU about twice
    # as fast as the reduction kernel for K ~ 10 (rounding may differ from .sum(-1))
    return torch.matmul(x, x.new_ones((x.shape[-1], 1)))


def noisy_q_update_nograd(q: Tensor, cond: Tensor, alpha: float, beta: float, noise_scale: float, noise: Tensor,
                          mask: Tensor | None = None, *, out: Tensor | None = None) -> Tensor:
    """No-grad fast path of the noisy update for large particle sets: fused and in place.

    The same Eq. 2 as :func:`noisy_q_update`, arranged as
    ``u = -alpha ln q + (alpha / beta) cond + (alpha / beta) s noise`` and computed in place
    on its own temporaries (about half the memory traffic; never writes into an input). The
    rounding differs from :func:`noisy_q_update` (``allclose``, not bitwise equal).

    When autograd records (grad mode on and an input requires grad, e.g. under
    :func:`torch.func.grad`), the very same operations run out of place instead, so the result
    is bitwise the same and differentiable: callers need not switch kernels to get a gradient.
    Under :func:`torch.func.vmap` use :func:`noisy_q_update` (an in-place write of a batched
    value into an unbatched temporary is not possible there).

    Args:
        q: ``[..., K]`` distributions (e.g. particles ``[..., P, K]``).
        cond: ``[..., K]`` noiseless conditional utilities, broadcastable with ``q``.
        alpha: step size (Python number).
        beta: temperature (Python number).
        noise_scale: std ``s >= 0`` of the noise (Python number).
        noise: ``[..., K]`` standard-normal draws broadcastable with ``q``.
        mask: optional ``bool [..., K]`` of valid candidates.
        out: optional tensor of the result's shape to write the result into (may be ``q``
            itself: it is written last, after ``q`` has been read), saving a copy.

    Returns:
        ``[..., K]`` updated distributions (a new tensor, or ``out``), shape of ``q`` broadcast
        with ``cond`` and ``noise``. The sums over candidates are matrix-vector products with
        a ones vector (faster on the CPU than the reduction kernel; rounding as such).
    """
    k = alpha / beta
    if torch.is_grad_enabled() and (q.requires_grad or cond.requires_grad or noise.requires_grad):
        u = torch.add(torch.add(q.clamp_min(FLOOR).log().mul(-alpha), cond, alpha=k), noise, alpha=k * noise_scale)
        if mask is not None:
            u = u.masked_fill(~mask, 0.0)
        u = u.sub(_rowsum(q * u)).add(1.0).mul(q).clamp_min(FLOOR)
        if mask is not None:
            u = u.masked_fill(~mask, 0.0)
        res = u.div(_rowsum(u))
        return res if out is None else out.copy_(res)
    u = q.clamp_min(FLOOR).log_().mul_(-alpha)
    # in place where the temporary already has the broadcast shape (the particle case)
    u = u.add_(cond, alpha=k) if broadcast_shapes(u.shape, cond.shape) == u.shape else u.add(cond, alpha=k)
    ks = k * noise_scale
    u = u.add_(noise, alpha=ks) if broadcast_shapes(u.shape, noise.shape) == u.shape else u.add(noise, alpha=ks)
    if mask is not None:
        u.masked_fill_(~mask, 0.0)
    u.sub_(_rowsum(q * u)).add_(1.0).mul_(q).clamp_min_(FLOOR)
    if mask is not None:
        u.masked_fill_(~mask, 0.0)
    if out is not None:
        return torch.div(u, _rowsum(u), out=out)
    return u.div_(_rowsum(u))


def sample_noise(shape, like: Tensor, *, generator: torch.Generator | None = None) -> Tensor:
    """Standard-normal draws for :func:`noisy_q_update`, on ``like``'s dtype and device.

    Args:
        shape: the shape to draw, e.g. ``[..., P, K]``.
        like: a tensor whose dtype and device the draws take.
        generator: random generator (on ``like``'s device).

    Returns:
        ``shape`` standard-normal draws.
    """
    return torch.randn(tuple(shape), generator=generator, dtype=like.dtype, device=like.device)
