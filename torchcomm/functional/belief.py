"""Unchecked particle-belief kernels: noiseless predictions and the uncertainty table ``σ``.

DESIGN.md §1.3–1.4, all robot pairs at once. Shape letters: ``R`` robots, ``K`` candidates,
``P`` particles, ``T`` horizon; ``...`` is any batch (trials). No validation here (the
checked API is :func:`torchcomm.belief.uncertainty_table`); every kernel is pure (no in-place
write on an input, no ``.item()``, no data-dependent Python branch), so it is safe under
autograd, :func:`torch.func.vmap` and ``torch.compile(fullgraph=True)``.

- :func:`predict` — every observer's noiseless prediction of the team, ``T`` steps.
- :func:`predict_influence` — the same and the centred influence vectors in one pass (the
  objective's common work shared, ``T + 1`` evaluations instead of ``2 T``).
- :func:`particle_sigma` — the σ table from the predictions and particles (the core: the
  ``T``-step particle loop, the projection on the influence vectors and the std per node).
- :func:`uncertainty_table` — :func:`predict` + influence + :func:`particle_sigma`.
- :func:`uncertainty_table_blocked` — the same numbers computed block by block over the
  observers so that a block's particles stay in cache (issue #11), with the core optionally
  ``torch.compile``-d once per block shape.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm.functional.update import FLOOR, noisy_q_update_nograd, q_update as _q_update

__all__ = [
    "Prediction",
    "UncertaintyTable",
    "predict",
    "predict_influence",
    "particle_sigma",
    "particle_sigma_nograd",
    "uncertainty_table",
    "uncertainty_table_blocked",
    "noisy_step",
    "safe_sqrt",
    "centred_influence",
    "zero_diagonal",
    "block_kernel",
    "compiled_block_kernel",
    "block_size",
]


class Prediction(NamedTuple):
    """Noiseless predictions of the team, per observer."""

    views: Tensor  # [T+1, ..., R, R, K]  views[s]: every robot's predicted view at step s
    cond: Tensor  # [T, ..., R, R, K]  cond[s, ..., i, j]: E[f^j | x^j = k] under view i at step s


class UncertaintyTable(NamedTuple):
    """Output of the uncertainty-table kernels."""

    sigma: Tensor  # [..., R, R, T, T+1]  uncertainty table per pair (tau > t entries are 0)
    advanced: Tensor  # [..., R, R, P, K] beliefs after one noisy step (no reply); Gaussian: [..., R, R, K, K]


def _betas(betas, T: int, like: Tensor) -> Tensor:
    """``betas`` (number or ``[>= T]``) as a ``[T]`` tensor of ``like``'s dtype/device."""
    b = torch.as_tensor(betas, dtype=like.dtype, device=like.device)
    if b.dim() == 0:
        b = b.expand(T)
    return b[:T]


def _kernel(objective, name: str):
    # the objective's unchecked kernel method (kernel_<name>; _<name> on older objectives)
    return getattr(objective, f"kernel_{name}", None) or getattr(objective, f"_{name}")


def predict(views: Tensor, objective, ctx: tuple, alpha, betas: Tensor, T: int, mask: Tensor | None = None) -> Prediction:
    """Noiseless predictions: every observer applies ``Q`` to all robots of its view.

    Args:
        views: ``[..., R, R, K]`` team views.
        objective: an objective (its unchecked ``kernel_conditional`` is called).
        ctx: the objective's context tuple (prepared).
        alpha: step size of ``Q``.
        betas: ``[>= T]`` temperatures.
        T: horizon.
        mask: optional ``bool`` candidate mask broadcastable to ``views``.

    Returns:
        :class:`Prediction` (``views [T+1, ..., R, R, K]``, ``cond [T, ..., R, R, K]``).
    """
    conditional = _kernel(objective, "conditional")
    preds = [views]
    conds = []
    v = views
    for s in range(T):
        c = conditional(v, *ctx)  # [..., R(i), R(j), K]: E[f^j | x^j] under view i
        conds.append(c)
        v = _q_update(v, c, alpha, betas[s], mask)
        preds.append(v)
    return Prediction(torch.stack(preds), torch.stack(conds))


def predict_influence(views: Tensor, objective, ctx: tuple, alpha, betas: Tensor, T: int,
                      mask: Tensor | None = None) -> tuple[Prediction, Tensor]:
    """:func:`predict` and :func:`centred_influence` of its views at once.

    The conditional utilities of step ``s`` (for the prediction) and the influence vectors
    of step ``s`` (for σ) are both functions of the predicted views of step ``s``; an
    objective with ``kernel_conditional_influence`` (coverage) computes them together, from
    one set of miss products, so the ``T``-step prediction and the ``T`` influence vectors
    cost ``T + 1`` evaluations instead of ``2 T``. Other objectives fall back to the two
    kernels. Same numbers as ``predict`` + ``centred_influence`` to rounding.

    Args:
        as :func:`predict`.

    Returns:
        ``(Prediction, infl)``: ``Prediction(views [T+1, ..., R, R, K], cond [T, ..., R, R, K])``
        and the centred influence ``infl [T, ..., R, R, K]`` at steps ``t = 1..T``.
    """
    joint = getattr(objective, "kernel_conditional_influence", None)
    if joint is None:
        pred = predict(views, objective, ctx, alpha, betas, T, mask)
        return pred, centred_influence(objective, pred.views, ctx)
    preds = [views]
    conds = []
    infls = []
    v = views
    for s in range(T + 1):
        c, f = joint(v, *ctx, influence=s >= 1)  # [..., R(i), R(j), K] each, under view i
        if s >= 1:
            infls.append(f)
        if s == T:
            break
        conds.append(c)
        v = _q_update(v, c, alpha, betas[s], mask)
        preds.append(v)
    infl = torch.stack(infls)
    return Prediction(torch.stack(preds), torch.stack(conds)), infl - infl[..., :1]


def noisy_step(x: Tensor, cond: Tensor, noise: Tensor, k: Tensor, ks: Tensor, alpha: float,
               mask: Tensor | None = None) -> Tensor:
    """Eq. 2 with noisy conditional utilities, ``cond + noise_scale * noise``, pure.

    Args:
        x: ``[..., P, K]`` particles.
        cond: ``[..., 1, K]`` noiseless conditional utilities (broadcast over particles).
        noise: standard-normal draws broadcastable to ``x``.
        k: ``alpha / beta`` (0-dim tensor or broadcastable to ``x[..., :1]``).
        ks: ``alpha / beta * noise_scale``.
        alpha: step size.
        mask: optional ``bool`` valid-candidate mask broadcastable to ``x``.

    Returns:
        ``[..., P, K]`` updated particles (valid entries ``>= FLOOR``, rows sum to 1).
    """
    u = k * cond + ks * noise - alpha * torch.log(x.clamp_min(FLOOR))
    if mask is not None:
        u = torch.where(mask, u, 0.0)
    n = x * (1.0 + u - (x * u).sum(-1, keepdim=True))
    n = n.clamp_min(FLOOR)
    if mask is not None:
        n = torch.where(mask, n, 0.0)
    return n / n.sum(-1, keepdim=True)


def safe_sqrt(v: Tensor) -> Tensor:
    """``sqrt(max(v, 0))`` with a zero (not NaN) gradient where ``v <= 0``."""
    pos = v > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, v, 1.0)), 0.0)


def _assemble(rows: list[Tensor], T: int) -> Tensor:
    """``rows[s]: [s+1, ...]`` (slot ``u`` of step ``s``) -> ``sigma [..., T, T+1]``.

    Slot 0 (from the current belief) is ``tau = t = s+1``, slot ``u >= 1`` is ``tau = t - u``;
    ``tau = 0`` and ``tau > t`` are 0.
    """
    out = []
    for s, std in enumerate(rows):
        z = std.new_zeros((1, *std.shape[1:]))
        parts = [z, std.flip(0)]
        if T - s - 1 > 0:
            parts.append(std.new_zeros((T - s - 1, *std.shape[1:])))
        out.append(torch.cat(parts, 0))  # [T+1, ...]
    return torch.stack(out, 0).movedim(0, -1).movedim(0, -1)  # [..., T, T+1]


def particle_sigma(particles: Tensor, pviews: Tensor, cond: Tensor, infl: Tensor, noise: Tensor, alpha: float,
                   betas: Tensor, noise_scale, mask: Tensor | None = None,
                   candidate_major: bool = False) -> UncertaintyTable:
    """The particle σ table from precomputed predictions (the ``T``-step particle loop).

    Args:
        particles: ``[..., R, R, P, K]`` current beliefs (slot 0).
        pviews: ``[T+1, ..., R, R, K]`` noiseless predictions (slot ``u`` starts at ``pviews[u]``).
        cond: ``[T, ..., R, R, K]`` conditional utilities of the predictions.
        infl: ``[T, ..., R, R, K]`` influence vectors at steps ``t = 1..T`` (centred or not:
            σ is shift-invariant).
        noise: standard-normal draws broadcastable to ``[..., R, R, T, P, K]``, or to
            ``[..., R, R, T, K, P]`` (``noise.transpose(-1, -2)``) when ``candidate_major``.
        alpha: step size; betas: ``[>= T]`` temperatures; noise_scale: ``s >= 0``.
        mask: optional ``bool`` valid-candidate mask broadcastable to ``[..., R, R, K]``.
        candidate_major: work on ``[..., K, P]`` internally: the sums over candidates of
            Eq. 2 and the projection become elementwise across particles, which vectorise
            along ``P`` under ``torch.compile``; in eager mode the default particle-major
            layout is faster (reductions over the contiguous last dim). Same numbers.

    Returns:
        :class:`UncertaintyTable` ``(sigma [..., R, R, T, T+1], advanced [..., R, R, P, K])``;
        the diagonal pairs are *not* zeroed here.
    """
    T = cond.shape[0]
    kd = -2 if candidate_major else -1  # the candidate dim of the working layout
    m = None if mask is None else mask.unsqueeze(-kd - 3)  # [..., K, 1] or [..., 1, K]
    xp = particles.transpose(-1, -2) if candidate_major else particles
    x = xp.unsqueeze(0)  # [slots, ..., R, R, P, K] (or K, P)
    rows = []
    advanced = xp
    for s in range(T):
        if s >= 1:
            start = pviews[s].unsqueeze(-kd - 3).expand(xp.shape).unsqueeze(0)
            x = torch.cat([x, start], 0)
        k = alpha / betas[s]
        u = k * cond[s].unsqueeze(-kd - 3) + (k * noise_scale) * noise[..., s, :, :] - alpha * torch.log(x.clamp_min(FLOOR))
        if m is not None:
            u = torch.where(m, u, 0.0)
        n = x * (1.0 + u - (x * u).sum(kd, keepdim=True))
        n = n.clamp_min(FLOOR)
        if m is not None:
            n = torch.where(m, n, 0.0)
        x = n / n.sum(kd, keepdim=True)
        if s == 0:
            advanced = x[0]
        # project the differences from particle 0 (identical particles give exactly 0)
        first = x[..., :1] if candidate_major else x[..., :1, :]
        v = ((x - first) * infl[s].unsqueeze(-kd - 3)).sum(kd)  # [s+1, ..., R, R, P]
        mean = v.mean(-1, keepdim=True)
        rows.append(safe_sqrt(((v - mean) ** 2).mean(-1)))  # population std [s+1, ..., R, R]
    return UncertaintyTable(_assemble(rows, T), advanced.transpose(-1, -2) if candidate_major else advanced)


def particle_sigma_nograd(particles: Tensor, pviews: Tensor, cond: Tensor, infl: Tensor, noise: Tensor, alpha: float,
                          betas: Tensor, noise_scale: float, mask: Tensor | None = None) -> UncertaintyTable:
    """:func:`particle_sigma` for eager no-grad use: slots preallocated, updated in place.

    The same numbers as :func:`particle_sigma` (to rounding) with about half its memory
    traffic: the update is :func:`~torchcomm.functional.update.noisy_q_update_nograd`, in
    place on a ``[T, ..., R, R, P, K]`` slot buffer. Not for autograd, ``vmap`` or
    ``torch.compile`` (in-place writes, ``float(betas[s])``).

    Args: as :func:`particle_sigma` (particle-major ``noise``).

    Returns:
        :class:`UncertaintyTable`; the diagonal pairs are *not* zeroed here.
    """
    T = cond.shape[0]
    x = particles.new_empty((T, *particles.shape))
    x[0] = particles
    sigma = particles.new_zeros((*particles.shape[:-2], T, T + 1))
    m = None if mask is None else mask.unsqueeze(-2)
    advanced = particles
    for s in range(T):
        if s >= 1:
            x[s] = pviews[s].unsqueeze(-2)
        active = x[: s + 1]
        noisy_q_update_nograd(active, cond[s].unsqueeze(-2), alpha, float(betas[s]), noise_scale,
                              noise[..., s, :, :], m, out=active)
        if s == 0:
            advanced = x[0].clone()
        v = torch.matmul(active - active[..., :1, :], infl[s].unsqueeze(-1)).squeeze(-1)  # [s+1, ..., R, R, P]
        std = v.std(-1, correction=0)
        t = s + 1
        sigma[..., s, t] = std[0]  # slot 0 -> tau = t
        if s >= 1:
            sigma[..., s, 1:t] = std[1:].flip(0).movedim(0, -1)  # slot u -> tau = t - u
    return UncertaintyTable(sigma, advanced)


def centred_influence(objective, pviews: Tensor, ctx: tuple) -> Tensor:
    """Influence vectors of the predicted views at steps ``t = 1..T``, centred per pair.

    Args:
        objective: an objective (its unchecked ``kernel_influence`` is called).
        pviews: ``[T+1, ..., R, R, K]`` predictions (step 0 is not used).
        ctx: the objective's (prepared) context.

    Returns:
        ``[T, ..., R, R, K]``: ``E_i[f^i | x^j = k] - E_i[f^i | x^j = 0]`` (σ is shift-invariant
        on the simplex; a constant row becomes exactly 0).
    """
    infl = _kernel(objective, "influence")(pviews[1:], *ctx)  # [T, ..., R, R, K]
    return infl - infl[..., :1]


def zero_diagonal(sigma: Tensor) -> Tensor:
    """``sigma [..., R, R, T, T+1]`` with the pairs ``(i, i)`` set to 0 (out of place)."""
    R = sigma.shape[-3]
    off = ~torch.eye(R, dtype=torch.bool, device=sigma.device)
    return torch.where(off[:, :, None, None], sigma, 0.0)


def uncertainty_table(views: Tensor, particles: Tensor, objective, ctx: tuple, alpha: float, betas: Tensor,
                      noise_scale, T: int, mask: Tensor | None, noise: Tensor) -> UncertaintyTable:
    """The particle uncertainty table of every pair (pure, differentiable).

    Args:
        views: ``[..., R, R, K]``; particles: ``[..., R, R, P, K]``.
        objective: a deterministic objective; ctx: its (prepared) context tuple.
        alpha: step size; betas: ``[>= T]``; noise_scale: ``s >= 0``; T: horizon.
        mask: optional ``bool`` candidate mask; noise: draws broadcastable to
            ``[..., R, R, T, P, K]``.

    Returns:
        :class:`UncertaintyTable` (``sigma [..., R, R, T, T+1]`` with zero diagonal pairs,
        ``advanced [..., R, R, P, K]``).
    """
    pred, infl = predict_influence(views, objective, ctx, alpha, betas, T, mask)
    out = particle_sigma(particles, pred.views, pred.cond, infl, noise, alpha, betas, noise_scale, mask)
    return UncertaintyTable(zero_diagonal(out.sigma), out.advanced)


_COMPILED: dict = {}


def block_kernel(particles, pviews, cond, infl, noise, betas, alpha: float, noise_scale: float, mask,
                 candidate_major: bool = False):
    """:func:`particle_sigma` as a plain tuple ``(sigma, advanced)`` (the block kernel)."""
    out = particle_sigma(particles, pviews, cond, infl, noise, alpha, betas, noise_scale, mask, candidate_major)
    return out.sigma, out.advanced


def _nograd_block(particles, pviews, cond, infl, noise, betas, alpha, noise_scale, mask, candidate_major=False):
    out = particle_sigma_nograd(particles, pviews, cond, infl, noise, alpha, betas, noise_scale, mask)
    return out.sigma, out.advanced


def compiled_block_kernel():
    """:func:`block_kernel` under ``torch.compile(fullgraph=True)``, built once per process
    (graphs cached by torch: static for the first shape, then one dynamic-shape graph)."""
    if "core" not in _COMPILED:
        # dynamic=None: the first shape is compiled static, a later shape triggers one
        # dynamic-shape recompile that serves all further R, P (no recompile limit to hit)
        _COMPILED["core"] = torch.compile(block_kernel, fullgraph=True)
    return _COMPILED["core"]


def block_size(batch: int, R: int, P: int, K: int, T: int, target: int = 1 << 18) -> int:
    """Observers per block: the largest divisor ``b`` of ``R`` whose particle working set
    ``batch * b * R * P * K * T`` stays within ``target`` entries (1 MiB of float32 by default:
    a core's share of L2 here), at least 1."""
    per = max(1, batch * R * P * K * T)
    best = 1
    for b in range(1, R + 1):
        if R % b == 0 and b * per <= target:
            best = b
    return best


def uncertainty_table_blocked(views: Tensor, particles: Tensor, objective, ctx: tuple, alpha: float, betas: Tensor,
                              noise_scale: float, T: int, mask: Tensor | None, noise: Tensor, *,
                              compile: bool = False, block: int | None = None,
                              target: int = 1 << 18) -> UncertaintyTable:
    """:func:`uncertainty_table`, computed in blocks of observers (the issue #11 fast path).

    The predictions and influence vectors are computed once for the whole team; the
    ``T``-step particle loop, the projection and the std then run one block of ``b``
    observers at a time (``[slots, ..., b, R, P, K]``, sized to stay in cache): in eager mode
    with the in-place :func:`particle_sigma_nograd`, or with ``compile=True`` through
    :func:`compiled_block_kernel` (candidate-major, graphs cached by torch). Same numbers as
    :func:`uncertainty_table` to float rounding. No gradients (in-place writes into
    preallocated outputs); the checked API switches to :func:`uncertainty_table` when autograd
    records.

    Args:
        as :func:`uncertainty_table`, plus
        compile: compile the block kernel (first call per shape costs ~10-30 s).
        block: observers per block (default: :func:`block_size` with ``target``).
        target: working-set size in entries for the default block.

    Returns:
        :class:`UncertaintyTable` as :func:`uncertainty_table`.
    """
    pred, infl = predict_influence(views, objective, ctx, alpha, betas, T, mask)
    R = views.shape[-2]
    P, K = particles.shape[-2:]
    lead = particles.shape[:-4]
    nb = 1
    for n in lead:
        nb *= n
    b = block or block_size(nb, R, P, K, T, target)
    betas = betas[:T].contiguous()
    fn = compiled_block_kernel() if compile else _nograd_block
    sigma = particles.new_empty((*particles.shape[:-2], T, T + 1))
    advanced = torch.empty_like(particles)
    dim_i = particles.dim() - 4  # the observer dim
    noise_i = noise.dim() - 5  # noise [..., R|1, R, T, P, K]
    per_observer_noise = noise.shape[noise_i] != 1
    if compile:  # compiled: candidate-major (vectorises along P); eager: particle-major
        noise = noise.transpose(-1, -2).contiguous()
    m = None if mask is None else mask
    per_observer_mask = m is not None and m.dim() >= 3 and m.shape[-3] != 1
    for i0 in range(0, R, b):
        nz = noise.narrow(noise_i, i0, b) if per_observer_noise else noise
        mb = m.narrow(m.dim() - 3, i0, b) if per_observer_mask else m
        s_b, a_b = fn(particles.narrow(dim_i, i0, b), pred.views.narrow(dim_i + 1, i0, b), pred.cond.narrow(dim_i + 1, i0, b),
                      infl.narrow(dim_i + 1, i0, b), nz, betas, alpha, float(noise_scale), mb, compile)
        sigma.narrow(dim_i, i0, b).copy_(s_b)
        advanced.narrow(dim_i, i0, b).copy_(a_b)
    return UncertaintyTable(zero_diagonal(sigma), advanced)
