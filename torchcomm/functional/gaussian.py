"""Unchecked Gaussian-belief kernels: Eq. 2 linearised along the noiseless prediction.

DESIGN.md §6 ("A Gaussian belief beside the particles"); the equations are written out in
``docs/gaussian_belief.md``. Shape letters: ``R`` robots, ``K`` candidates, ``T`` horizon;
``...`` is any batch. Robot ``i``'s belief about ``q^j`` is a Gaussian whose mean is the
noiseless prediction and whose state is the covariance ``C: [..., R, R, K, K]`` (0 right
after a reply). No particles, no sampling: deterministic and differentiable, pure (safe
under autograd, :func:`torch.func.vmap` and ``torch.compile``).

Eq. 2 (replicator form, :mod:`torchcomm.update`): ``u = (alpha/beta) c - alpha ln q``
(0 where masked), ``m = <q, u>``, ``n = q (1 + u - m)``, ``n~ = max(n, FLOOR)`` (0 where
masked), ``q' = n~ / S`` with ``S = sum n~``. Its Jacobians at ``(q, c)``, exact wherever the
floors are not hit exactly (the same one-sided derivative autograd takes):

    A = diag(1 + u - m - alpha h) - q (u - alpha h)^T     dn/dq   (h = valid & q >= FLOOR)
    B = (alpha/beta) (diag(q) - q q^T)                    dn/dc
    N = (I - q' 1^T) diag(a) / S                          dq'/dn  (a = valid & n >= FLOOR)
    J = N A,   G = N B

A floored entry (``n < FLOOR``) is held at the floor, so its row of ``J`` and ``G`` is 0:
the linearisation treats the floor as inactive (identity) where it does not bind and as a
constant where it does.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm._checks import broadcast_shapes
from torchcomm.functional.belief import UncertaintyTable, predict_influence, safe_sqrt, zero_diagonal
from torchcomm.functional.update import FLOOR

__all__ = ["Linearisation", "linearise", "jt_vec", "gt_vec", "adjoint_vecs", "jacobians", "advance_covariance",
           "gaussian_sigma", "predict_linearise", "gaussian_table"]


class Linearisation(NamedTuple):
    """The factors of Eq. 2's Jacobians at one point (see the module docstring)."""

    q: Tensor  # [..., K]  the point q
    new: Tensor  # [..., K]  q' = Q(q, c)
    diag: Tensor  # [..., K]  1 + u - m - alpha h (the diagonal of A)
    b: Tensor  # [..., K]  u - alpha h (A = diag(diag) - q b^T)
    act: Tensor  # [..., K]  a / S: the active entries of the floor, over the normaliser
    k: Tensor  # [...] or 0-dim: alpha / beta


def linearise(q: Tensor, cond: Tensor, alpha, beta, mask: Tensor | None = None) -> Linearisation:
    """Eq. 2 at ``(q, cond)`` and the factors of its Jacobians.

    Args:
        q: ``[..., K]`` distributions (the linearisation point).
        cond: ``[..., K]`` conditional utilities (broadcastable with ``q``).
        alpha: step size (number or tensor broadcastable to ``q.shape[:-1]``).
        beta: temperature (number or tensor broadcastable to ``q.shape[:-1]``).
        mask: optional ``bool [..., K]`` valid-candidate mask.

    Returns:
        :class:`Linearisation`; ``new`` equals ``torchcomm.update.q_update(q, cond, alpha, beta, mask)``.
    """
    alpha = torch.as_tensor(alpha, dtype=q.dtype, device=q.device)
    beta = torch.as_tensor(beta, dtype=q.dtype, device=q.device)
    a_ = alpha.unsqueeze(-1) if alpha.dim() else alpha
    b_ = beta.unsqueeze(-1) if beta.dim() else beta
    k = a_ / b_
    u = k * cond - a_ * torch.log(q.clamp_min(FLOOR))
    valid = torch.ones_like(q, dtype=torch.bool) if mask is None else mask.expand(q.shape)
    u = torch.where(valid, u, 0.0)
    m = (q * u).sum(-1, keepdim=True)
    n = q * (1.0 + u - m)
    nf = torch.where(valid, n.clamp_min(FLOOR), 0.0)
    S = nf.sum(-1, keepdim=True)
    new = nf / S
    h = (valid & (q >= FLOOR)).to(q.dtype)
    act = (valid & (n >= FLOOR)).to(q.dtype) / S
    return Linearisation(q, new, 1.0 + u - m - a_ * h, u - a_ * h, act, k)


def _nt(lin: Linearisation, w: Tensor) -> Tensor:
    # diag(a) N^T w / ... : N^T w = diag(a/S) (w - 1 (q'^T w))
    return lin.act * (w - (lin.new * w).sum(-1, keepdim=True))


def jt_vec(lin: Linearisation, w: Tensor) -> Tensor:
    """``J^T w`` in ``O(K)``: ``w [..., K] -> [..., K]``."""
    x = _nt(lin, w)
    return lin.diag * x - lin.b * (lin.q * x).sum(-1, keepdim=True)


def gt_vec(lin: Linearisation, w: Tensor) -> Tensor:
    """``G^T w`` in ``O(K)``: ``w [..., K] -> [..., K]``."""
    x = _nt(lin, w)
    return lin.k * lin.q * (x - (lin.q * x).sum(-1, keepdim=True))


def adjoint_vecs(lin: Linearisation, w: Tensor) -> tuple[Tensor, Tensor]:
    """``(J^T w, G^T w)`` together (they share ``N^T w`` and ``q^T N^T w``), ``O(K)`` each."""
    x = _nt(lin, w)
    qx = (lin.q * x).sum(-1, keepdim=True)
    return lin.diag * x - lin.b * qx, lin.k * lin.q * (x - qx)


def jacobians(lin: Linearisation) -> tuple[Tensor, Tensor]:
    """The full Jacobians ``(J, G)``, each ``[..., K, K]`` (``J[..., k, l] = dq'_k / dq_l``)."""
    K = lin.q.shape[-1]
    eye = torch.eye(K, dtype=lin.q.dtype, device=lin.q.device)
    N = lin.act.unsqueeze(-2) * (eye - lin.new.unsqueeze(-1))  # [..., K, K]: (I - q' 1^T) diag(a/S)
    A = torch.diag_embed(lin.diag) - lin.q.unsqueeze(-1) * lin.b.unsqueeze(-2)
    k = lin.k.unsqueeze(-1) if lin.k.dim() else lin.k
    B = k * (torch.diag_embed(lin.q) - lin.q.unsqueeze(-1) * lin.q.unsqueeze(-2))
    return N @ A, N @ B


def _advance(cov: Tensor, lin: Linearisation, noise_scale) -> Tensor:
    J, G = jacobians(lin)
    new = J @ cov @ J.transpose(-1, -2) + (noise_scale ** 2) * (G @ G.transpose(-1, -2))
    new = 0.5 * (new + new.transpose(-1, -2))  # exactly symmetric (float32 rounding is not)
    # A distribution on the simplex with mean q has covariance trace <= 1 - |q|^2. The linear
    # model does not know the simplex: where Eq. 2 is unstable at q (|eig J| > 1) and no reply
    # comes, J C J^T grows geometrically (to inf in the information-gathering run). Scale the
    # covariance back onto that bound (inactive for small noise).
    tr = new.diagonal(dim1=-2, dim2=-1).sum(-1)
    bound = (1.0 - (lin.q * lin.q).sum(-1)).clamp_min(0.0)
    scale = torch.where(tr > bound, bound / torch.where(tr > bound, tr, 1.0), 1.0)
    return new * scale[..., None, None]


def advance_covariance(cov: Tensor, lin: Linearisation, noise_scale, *, chunk: int | None = None) -> Tensor:
    """One step of the covariance: ``C' = J C J^T + s^2 G G^T``, kept within the simplex's bound.

    ``C'`` is scaled down where its trace exceeds ``1 - |q|^2`` (the largest covariance trace of
    a distribution on the simplex with mean ``q``); inactive for small noise. Batched ``K x K``
    matrix products, in chunks of rows so that the ``[rows, K, K]`` temporaries stay small
    (fresh large allocations cost a page fault per 4 KiB on the CPU: at R = 256 the unchunked
    step was dominated by them). (An elementwise ``O(K^2)`` form from the factors of ``J, G``
    was measured 1.5x slower on the CPU at R = 64, K = 10 and is not used.)

    Args:
        cov: ``[..., K, K]`` covariance of ``q`` about the linearisation point.
        lin: :class:`Linearisation` at the point (fields broadcastable to ``cov.shape[:-1]``).
        noise_scale: ``s >= 0``.
        chunk: rows (covariances) per chunk (default: temporaries of ``2^18`` entries); the
            same numbers for any chunk.

    Returns:
        ``[..., K, K]``.
    """
    K = cov.shape[-1]
    batch = broadcast_shapes(cov.shape[:-2], lin.q.shape[:-1])
    M = 1
    for n in batch:
        M *= n
    step = chunk if chunk is not None else max(1, (1 << 18) // (K * K))
    if step >= M:
        return _advance(cov, lin, noise_scale)
    covf = cov.expand(*batch, K, K).reshape(M, K, K)
    flat = [f.expand(*batch, K).reshape(M, K) for f in (lin.q, lin.new, lin.diag, lin.b, lin.act)]
    k = lin.k
    kf = k.expand(*batch, 1).reshape(M, 1) if k.dim() else k
    outs = []
    for r0 in range(0, M, step):
        n = min(step, M - r0)
        part = Linearisation(*(f.narrow(0, r0, n) for f in flat), kf.narrow(0, r0, n) if k.dim() else kf)
        outs.append(_advance(covf.narrow(0, r0, n), part, noise_scale))
    return torch.cat(outs, 0).view(*batch, K, K)


def _flat_lin(lin: Linearisation, batch, M: int) -> Linearisation:
    K = lin.q.shape[-1]
    f = [x.expand(*batch, K).reshape(M, K) for x in (lin.q, lin.new, lin.diag, lin.b, lin.act)]
    k = lin.k.expand(*batch, 1).reshape(M, 1) if lin.k.dim() else lin.k
    return Linearisation(*f, k)


def _narrow_lin(lin: Linearisation, r0: int, n: int) -> Linearisation:
    k = lin.k.narrow(0, r0, n) if lin.k.dim() else lin.k
    return Linearisation(*(x.narrow(0, r0, n) for x in lin[:5]), k)


def gaussian_sigma(cov: Tensor, lins: list[Linearisation], infl: Tensor, noise_scale, *,
                   chunk: int | None = None) -> Tensor:
    """The Gaussian σ table from the linearisations along the prediction.

    Node ``(t, tau)``: the belief is a point (``C = 0``) at step ``r = t - tau`` and takes
    ``tau`` linearised noisy steps, so ``sigma^2 = sum_{s=r}^{t-1} s^2 |G_s^T w_{t,s+1}|^2`` with
    the adjoint ``w_{t,t} = infl_t``, ``w_{t,s} = J_s^T w_{t,s+1}``; ``tau = t`` adds the
    current belief's ``w_{t,0}^T C w_{t,0}``. Equal to ``infl_t^T Sigma_t infl_t`` with
    ``Sigma`` propagated forward, in ``O(T^2 K)`` per pair instead of ``O(T^2 K^3)``.

    Args:
        cov: ``[..., R, R, K, K]`` current belief covariance.
        lins: ``T`` linearisations along the prediction, fields ``[..., R, R, K]``.
        infl: ``[T, ..., R, R, K]`` influence vectors at steps ``t = 1..T``.
        noise_scale: ``s >= 0``.
        chunk: pairs per chunk (every pair is independent; default: temporaries of ``2^18``
            entries, so that they stay small at large R). The same numbers for any chunk.

    Returns:
        ``sigma [..., R, R, T, T+1]`` (``tau = 0`` and ``tau > t`` are 0; diagonal not zeroed).
    """
    T, K = infl.shape[0], infl.shape[-1]
    batch = infl.shape[1:-1]
    M = 1
    for n in batch:
        M *= n
    step = chunk if chunk is not None else max(1, (1 << 18) // (T * K))
    if step < M:
        infl_f = infl.reshape(T, M, K)
        cov_f = cov.expand(*batch, K, K).reshape(M, K, K)
        lins_f = [_flat_lin(lin, batch, M) for lin in lins]
        outs = [_gaussian_sigma(cov_f.narrow(0, r0, min(step, M - r0)),
                                [_narrow_lin(lin, r0, min(step, M - r0)) for lin in lins_f],
                                infl_f.narrow(1, r0, min(step, M - r0)), noise_scale)
                for r0 in range(0, M, step)]
        return torch.cat(outs, 0).view(*batch, T, T + 1)
    return _gaussian_sigma(cov, lins, infl, noise_scale)


def _gaussian_sigma(cov: Tensor, lins: list[Linearisation], infl: Tensor, noise_scale) -> Tensor:
    T = infl.shape[0]
    s2 = noise_scale ** 2
    rest = infl.shape[1:-1]
    # Going down s = T-1..0, W holds the started rows t = s+1..T (row 0 is t = s+1) as
    # w_{t, s+1}; acc[u] = sum_{s' >= s} contrib of row t = s+1+u, i.e. sigma^2(t, tau = t - s)
    # without the state term.
    W = None
    acc = None
    Z = []  # Z[T-1-s]: acc after step s, padded to T rows
    for s in range(T - 1, -1, -1):
        W = infl[s:s + 1] if W is None else torch.cat([infl[s:s + 1], W], 0)
        jw, gw = adjoint_vecs(lins[s], W)
        c = s2 * (gw * gw).sum(-1)  # [T - s, ...]
        acc = c if acc is None else torch.cat([c[:1], acc + c[1:]], 0)
        Z.append(acc if s == 0 else torch.cat([acc, acc.new_zeros((s, *rest))], 0))
        W = jw  # w_{t, s}
    Zs = torch.stack(Z[::-1], -1).movedim(0, -1)  # [..., T(s), T(u)]: acc of step s, row u
    # w_{t,0}^T C w_{t,0}: rows t as the matrix rows of one batched product with C
    Wt = W.movedim(0, -2)  # [..., T, K]
    state = ((Wt @ cov) * Wt).sum(-1)  # [..., T]
    # sigma^2(t, tau) = Z[s = t - tau, u = tau - 1] for 1 <= tau <= t, + the state at tau = t
    t_idx = torch.arange(1, T + 1, device=infl.device).view(T, 1)
    tau = torch.arange(T + 1, device=infl.device).view(1, T + 1)
    usable = (tau >= 1) & (tau <= t_idx)  # [T, T+1]
    flat = torch.where(usable, (t_idx - tau).clamp(0, T - 1) * T + (tau - 1).clamp(0, T - 1), 0).reshape(-1)
    var = Zs.reshape(*rest, T * T).index_select(-1, flat).view(*rest, T, T + 1)
    at_t = (tau == t_idx).to(var.dtype)  # [T, T+1]
    var = torch.where(usable, var + at_t * state.unsqueeze(-1), 0.0)
    return safe_sqrt(var)  # [..., R, R, T, T+1]


def predict_linearise(views: Tensor, objective, ctx: tuple, alpha, betas: Tensor, T: int,
                      mask: Tensor | None = None) -> tuple[list[Linearisation], Tensor]:
    """The noiseless prediction with Eq. 2 linearised at every step, and the influence vectors.

    :func:`~torchcomm.functional.belief.predict_influence` with each step's update done by
    :func:`linearise` (whose ``new`` is the update), so the Jacobian factors come with the
    prediction instead of a second pass over it.

    Args:
        as :func:`~torchcomm.functional.belief.predict`.

    Returns:
        ``(lins, infl)``: ``T`` :class:`Linearisation` at the predictions of steps ``0..T-1``
        (fields ``[..., R, R, K]``) and the centred influence ``[T, ..., R, R, K]`` at ``1..T``.
    """
    joint = getattr(objective, "kernel_conditional_influence", None)
    if joint is None:
        pred, infl = predict_influence(views, objective, ctx, alpha, betas, T, mask)
        return [linearise(pred.views[s], pred.cond[s], alpha, betas[s], mask) for s in range(T)], infl
    lins = []
    infls = []
    v = views
    for s in range(T + 1):
        c, f = joint(v, *ctx, influence=s >= 1)
        if s >= 1:
            infls.append(f)
        if s == T:
            break
        lin = linearise(v, c, alpha, betas[s], mask)
        lins.append(lin)
        v = lin.new
    infl = torch.stack(infls)
    return lins, infl - infl[..., :1]


def gaussian_table(views: Tensor, cov: Tensor, objective, ctx: tuple, alpha: float, betas: Tensor, noise_scale,
                   T: int, mask: Tensor | None = None) -> UncertaintyTable:
    """The Gaussian uncertainty table of every pair and the covariance advanced one step.

    Args:
        views: ``[..., R, R, K]`` team views (the belief means).
        cov: ``[..., R, R, K, K]`` belief covariances (0 right after a reply).
        objective: a deterministic objective; ctx: its (prepared) context tuple.
        alpha: step size; betas: ``[>= T]`` temperatures; noise_scale: ``s >= 0``; T: horizon.
        mask: optional ``bool`` valid-candidate mask broadcastable to ``views``.

    Returns:
        :class:`~torchcomm.functional.belief.UncertaintyTable` with ``sigma [..., R, R, T, T+1]``
        (diagonal pairs 0) and ``advanced [..., R, R, K, K]`` (the covariance one step on).
    """
    lins, infl = predict_linearise(views, objective, ctx, alpha, betas, T, mask)
    sigma = gaussian_sigma(cov, lins, infl, noise_scale)
    return UncertaintyTable(zero_diagonal(sigma), advance_covariance(cov, lins[0], noise_scale))
