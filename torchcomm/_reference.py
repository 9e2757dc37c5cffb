"""Straightforward per-pair reference implementations (private; tests and benchmarks).

Written from the equations of DESIGN.md §1.3–1.4 one robot pair and one DAG node at a time,
with none of the structure the batched kernels exploit: each node's particles are evolved
on their own, each particle's ``E[f^i]`` comes from the objective with the particle
substituted into the view. Same random draws as the batched kernel when given ``noise``.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm.functional.update import q_update as _q_update


def predict_view(view: Tensor, objective, ctx, alpha, betas, T, mask=None):
    """Observer-local noiseless prediction: ``view [R, K] -> ([T+1, R, K], [T, R, K])``."""
    preds, conds = [view], []
    v = view
    for s in range(T):
        c = objective._conditional(v, *ctx)
        conds.append(c)
        v = _q_update(v, c, alpha, betas[s], mask)
        preds.append(v)
    return torch.stack(preds), torch.stack(conds)


def pair_table(i, j, view, belief, objective, ctx, alpha, betas, noise_scale, T, noise, mask=None,
               batch_particles=False):
    """``sigma [T, T+1]`` for robot ``i`` about robot ``j`` (one trial).

    Args:
        view: ``[R, K]`` robot ``i``'s view; belief: ``[P, K]``; noise: ``[T, P, K]``;
        ctx: objective context for this view (e.g. ``cover [R, K, D]``).
        batch_particles: evaluate the objective for all particles of a node in one call
            (``[P, R, K]``) instead of one particle at a time.
    """
    preds, conds = predict_view(view, objective, ctx, alpha, betas, T, mask)
    mj = None if mask is None else mask[j]
    sigma = torch.zeros(T, T + 1, dtype=view.dtype, device=view.device)
    for t in range(1, T + 1):
        for tau in range(0, t + 1):
            if tau == 0:
                continue  # a reply just arrived: a point, sigma exactly 0
            start = 0 if tau == t else t - tau
            parts = belief.clone() if tau == t else preds[start, j].expand_as(belief).clone()
            for s in range(start, t):
                parts = _q_update(parts, conds[s, j] + noise_scale * noise[s], alpha, betas[s], mj)
            if batch_particles:
                v = preds[t].expand(parts.shape[0], *preds[t].shape).clone()
                v[:, j] = parts
                u = objective._expected_local(v, *ctx)[:, i]
            else:
                utils = []
                for p in range(parts.shape[0]):
                    v = preds[t].clone()
                    v[j] = parts[p]
                    utils.append(objective._expected_local(v, *ctx)[i])
                u = torch.stack(utils)
            sigma[t - 1, tau] = (u - u[0]).std(correction=0)
    return sigma


def uncertainty_table_loop(views, particles, objective, ctx, alpha, betas, noise_scale, T, noise, mask=None):
    """Per-pair loop over one trial: ``views [R, R, K]``, ``particles [R, R, P, K]``,
    ``noise`` broadcastable to ``[R, R, T, P, K]``, ``ctx`` per view (``[R, R, ...]``) or shared.
    Returns ``sigma [R, R, T, T+1]``."""
    R = views.shape[0]
    P, K = particles.shape[-2:]
    noise = noise.expand(R, R, T, P, K)
    out = torch.zeros(R, R, T, T + 1, dtype=views.dtype, device=views.device)
    for i in range(R):
        ctx_i = tuple(c[i] if c.dim() >= 4 else c for c in ctx)
        mask_i = None if mask is None else (mask[i] if mask.dim() == 3 else mask.expand(R, views.shape[-1]))
        for j in range(R):
            if i == j:
                continue
            out[i, j] = pair_table(i, j, views[i], particles[i, j], objective, ctx_i, alpha, betas, noise_scale, T, noise[i, j], mask_i)
    return out


# -- frozen copy of the batched particle table as of commit 5e64522 (before the blocked /
# fused rewrite of issue #11): the "same sigma as before on the same noise draws" reference,
# and the "today's code" column of benchmarks/bench_planner.py. Do not optimise it.

def _noisy_q_update_fused_frozen(q, cond, noise, alpha, beta, noise_scale, mask):
    from torchcomm.update import FLOOR

    k = alpha / beta
    u = q.clamp_min(FLOOR).log_().mul_(-alpha)
    u.add_(cond, alpha=k).add_(noise, alpha=k * noise_scale)
    if mask is not None:
        u.masked_fill_(~mask, 0.0)
    u.sub_((q * u).sum(-1, keepdim=True)).add_(1.0).mul_(q).clamp_min_(FLOOR)
    if mask is not None:
        u.masked_fill_(~mask, 0.0)
    return u.div_(u.sum(-1, keepdim=True))


def coverage_influence_frozen(views, cover, weights):
    """``torchcomm.functional.coverage_influence`` as of 5e64522 (before issue #11's joint
    conditional / influence kernel): elementwise over ``[..., R, R, K, D]``-sized products,
    ``exclusive_prod`` by ``cumprod``. The reference of the "today" column; do not optimise."""
    from torchcomm.functional.objectives import exclusive_prod

    R = views.shape[-2]
    idx = torch.arange(R, device=views.device)
    c = cover.to(views.dtype)
    p = torch.einsum("...rk,...rkd->...rd", views, c)  # [..., R(i), R(j), D]
    x = 1 - p
    own_p = p[..., idx, idx, :]
    eye = torch.eye(R, dtype=torch.bool, device=views.device).unsqueeze(-1)
    y = torch.where(eye, torch.ones_like(x), x)
    m2 = exclusive_prod(y, -2)
    w = weights.unsqueeze(-2)
    a = w * own_p.unsqueeze(-2) * m2
    off = a.sum(-1, keepdim=True) - torch.einsum("...jkd,...jd->...jk", c, a)
    c4 = c if c.dim() >= 4 else c.unsqueeze(-4)
    c4 = c4.expand(*c4.shape[:-4], R, R, *c4.shape[-2:])
    diag = torch.einsum("...kd,...d->...k", c4[..., idx, idx, :, :], (w * m2)[..., idx, idx, :])
    return torch.where(eye, diag.unsqueeze(-2), off)


def _influence_frozen(objective, views, *ctx):
    from torchcomm.objectives import Coverage

    if isinstance(objective, Coverage):
        (cover,) = ctx
        return coverage_influence_frozen(views, cover, objective._w(cover))
    return objective._influence(views, *ctx)


def _predict_frozen(views, objective, ctx, alpha, betas, T, mask):
    preds = [views]
    conds = []
    v = views
    for s in range(T):
        c = objective._conditional(v, *ctx)
        conds.append(c)
        v = _q_update(v, c, alpha, betas[s], mask)
        preds.append(v)
    return torch.stack(preds), torch.stack(conds)


def uncertainty_table_frozen(views, particles, objective, ctx, alpha, betas, noise_scale, T, mask, noise):
    """Today's (5e64522) batched ``_uncertainty_table``: ``(sigma [..., R, R, T, T+1],
    advanced [..., R, R, P, K])``. ``betas``: ``[>= T]`` tensor; ``noise`` broadcastable to
    ``[..., R, R, T, P, K]``."""
    ctx = objective.prepare(*ctx, dtype=views.dtype) if hasattr(objective, "prepare") else ctx
    pviews, pcond = _predict_frozen(views, objective, ctx, alpha, betas, T, mask)
    infl = _influence_frozen(objective, pviews[1:], *ctx)
    infl = infl - infl[..., :1]
    P, K = particles.shape[-2:]
    batch = particles.shape[:-2]
    x = particles.new_empty((T, *batch, P, K))
    x[0] = particles
    sigma = particles.new_zeros((*batch, T, T + 1))
    m = None if mask is None else mask.unsqueeze(-2)
    advanced = None
    for s in range(T):
        if s >= 1:
            x[s] = pviews[s].unsqueeze(-2)
        active = x[: s + 1]
        c = pcond[s].unsqueeze(-2)
        eps = noise[..., s, :, :]
        active.copy_(_noisy_q_update_fused_frozen(active, c, eps, alpha, float(betas[s]), noise_scale, m))
        if s == 0:
            advanced = x[0].clone()
        v = torch.matmul(active - active[..., :1, :], infl[s].unsqueeze(-1)).squeeze(-1)
        std = v.std(-1, correction=0)
        t = s + 1
        sigma[..., s, t] = std[0]
        if s >= 1:
            sigma[..., s, 1:t] = std[1:].flip(0).movedim(0, -1)
    idx = torch.arange(views.shape[-2], device=views.device)
    sigma[..., idx, idx, :, :] = 0.0
    return sigma, advanced


# -- the Gaussian belief, one pair and one DAG node at a time (DESIGN §6) -------------------

def gaussian_pair_table(i, j, view, cov, objective, ctx, alpha, betas, noise_scale, T, mask=None):
    """Gaussian ``sigma [T, T+1]`` of robot ``i`` about robot ``j`` (one trial), written from
    DESIGN §6 with nothing of the batched kernel: Jacobians by ``torch.func.jacrev`` of Eq. 2,
    the covariance propagated forward node by node, ``sigma = sqrt(infl^T Sigma infl)``.

    Args:
        view: ``[R, K]`` robot ``i``'s view; cov: ``[K, K]`` its belief covariance about ``j``;
        ctx: objective context for this view.
    """
    preds, conds = predict_view(view, objective, ctx, alpha, betas, T, mask)
    mj = None if mask is None else mask[j]
    Js, Gs = [], []
    for s in range(T):
        q, c = preds[s, j], conds[s, j]
        Js.append(torch.func.jacrev(lambda x: _q_update(x, c, alpha, betas[s], mj))(q))
        Gs.append(torch.func.jacrev(lambda y: _q_update(q, y, alpha, betas[s], mj))(c))
    sigma = torch.zeros(T, T + 1, dtype=view.dtype, device=view.device)
    for t in range(1, T + 1):
        # E[f^i] with q^j free and everyone else at the prediction: its gradient in q^j
        v = preds[t].clone()

        def local(qj):
            w = torch.cat([v[:j], qj.unsqueeze(0), v[j + 1:]], 0)
            return objective._expected_local(w, *ctx)[i]

        infl = torch.func.grad(local)(v[j])
        for tau in range(1, t + 1):
            start = 0 if tau == t else t - tau
            S = cov.clone() if tau == t else torch.zeros_like(cov)
            for s in range(start, t):
                S = Js[s] @ S @ Js[s].T + noise_scale ** 2 * Gs[s] @ Gs[s].T
            sigma[t - 1, tau] = (infl @ S @ infl).clamp_min(0).sqrt()
    return sigma


def gaussian_table_loop(views, cov, objective, ctx, alpha, betas, noise_scale, T, mask=None):
    """Per-pair loop over one trial: ``views [R, R, K]``, ``cov [R, R, K, K]``, ``ctx`` per view
    (``[R, R, ...]``) or shared. Returns ``sigma [R, R, T, T+1]``."""
    R = views.shape[0]
    out = torch.zeros(R, R, T, T + 1, dtype=views.dtype, device=views.device)
    for i in range(R):
        ctx_i = tuple(c[i] if c.dim() >= 4 else c for c in ctx)
        mask_i = None if mask is None else (mask[i] if mask.dim() == 3 else mask.expand(R, views.shape[-1]))
        for j in range(R):
            if i != j:
                out[i, j] = gaussian_pair_table(i, j, views[i], cov[i, j], objective, ctx_i, alpha, betas, noise_scale, T, mask_i)
    return out
