"""Unchecked objective kernels: exact expectations of the chain game and of coverage.

DESIGN.md §1.2. Shape letters: ``R`` robots, ``K`` candidates per robot, ``D`` reward disks;
every other leading dim (``...``) is batch (trials, views, horizon steps, particles). No
validation here: the checked API is :class:`torchcomm.objectives.Chain` /
:class:`~torchcomm.objectives.Coverage`. Every kernel is pure (no write into an input, no
``.item()``, no data-dependent Python branch), so it works under autograd,
:func:`torch.func.vmap` and ``torch.compile(fullgraph=True)``.

For distributions ``q: [..., R, K]`` (robots independent), ``f^i`` the difference reward:

- ``*_conditional(q, ...)`` — ``E[f^i | x^i = k]``, ``[..., R, K]``;
- ``*_expected_local(q, ...)`` — ``E[f^i]``, ``[..., R]``;
- ``*_expected_global(q, ...)`` — ``E[g]``, ``[...]``;
- ``*_influence(views, ...)`` — ``views[..., i, :, :]`` is robot ``i``'s view;
  ``out[..., i, j, k] = E_i[f^i | x^j = k]`` under view ``i``, ``[..., R, R, K]``.

Coverage takes ``cover: [..., R, K, D]`` (bool or float in ``[0, 1]``) and ``weights: [..., D]``
(already normalised if wanted), broadcastable against the batch of ``cover`` (right-aligned:
``[D]`` for shared weights, ``[E, 1, D]`` for per-trial weights with team copies
``cover [E, R, R, K, D]``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm._checks import broadcast_shapes

__all__ = [
    "exclusive_prod",
    "exclusive_prod_slabs",
    "chain_conditional",
    "chain_expected_local",
    "chain_expected_global",
    "chain_influence",
    "coverage_probabilities",
    "coverage_miss_others",
    "coverage_value_weights",
    "coverage_conditional",
    "coverage_expected_local",
    "coverage_expected_global",
    "coverage_influence",
    "coverage_conditional_influence",
]


def exclusive_prod(x: Tensor, dim: int) -> Tensor:
    """Product of all entries but one along ``dim``, without division (stable at 0).

    Args:
        x: any tensor.
        dim: the dimension to take the products over.

    Returns:
        Tensor of ``x``'s shape: ``out[..., i, ...] = prod_{j != i} x[..., j, ...]``.

    Example:
        >>> exclusive_prod(torch.tensor([2.0, 0.0, 3.0]), 0)
        tensor([0., 6., 0.])
    """
    ones = torch.ones_like(x.narrow(dim, 0, 1))
    prefix = torch.cat([ones, x.narrow(dim, 0, x.shape[dim] - 1)], dim).cumprod(dim)
    rev = x.flip(dim)
    suffix = torch.cat([ones, rev.narrow(dim, 0, x.shape[dim] - 1)], dim).cumprod(dim).flip(dim)
    return prefix * suffix


def exclusive_prod_slabs(x: Tensor, dim: int) -> Tensor:
    """:func:`exclusive_prod` as prefix and suffix products taken slab by slab (no division).

    ``3 n`` elementwise multiplications of the ``n = x.shape[dim]`` slabs (a Python loop over
    ``dim``, unrolled under ``torch.compile``) instead of ``cumprod`` along ``dim``, which
    torch runs scalar on the CPU: 4-6x faster there for the robot dim of coverage
    (``n`` = 64-256, slabs of ``R x D``). The rounding differs from :func:`exclusive_prod`
    (same products, another order).

    Args:
        x: any tensor.
        dim: the dimension to take the products over.

    Returns:
        Tensor of ``x``'s shape: ``out[..., i, ...] = prod_{j != i} x[..., j, ...]``.

    Example:
        >>> exclusive_prod_slabs(torch.tensor([2.0, 0.0, 3.0]), 0)
        tensor([0., 6., 0.])
    """
    n = x.shape[dim]
    dim = dim % x.dim()
    if n == 1:
        return torch.ones_like(x)
    sl = x.unbind(dim)
    pre = [sl[0]]  # pre[j] = prod_{l <= j}, j = 0..n-2
    for j in range(1, n - 1):
        pre.append(pre[-1] * sl[j])
    suf = [sl[n - 1]]  # built backwards: prod_{l >= j}, j = n-1..1
    for j in range(n - 2, 0, -1):
        suf.append(suf[-1] * sl[j])
    suf = suf[::-1]  # suf[j - 1] = prod_{l >= j}, j = 1..n-1
    out = [suf[0]] + [pre[j - 1] * suf[j] for j in range(1, n - 1)] + [pre[n - 2]]
    return torch.stack(out, dim)


# ----------------------------------------------------------------------------- chain game


def _shift_up(x: Tensor) -> Tensor:
    # out[..., a] = x[..., a + 1] (0 off the end)
    return torch.nn.functional.pad(x[..., 1:], (0, 1))


def _shift_down(x: Tensor) -> Tensor:
    # out[..., a] = x[..., a - 1] (0 off the start)
    return torch.nn.functional.pad(x[..., :-1], (1, 0))


def chain_conditional(q: Tensor) -> Tensor:
    """Chain game ``E[f^i | x^i = a] = q^{i-1}[a-1] + q^{i+1}[a+1]`` (0 off the ends).

    Args:
        q: ``[..., R, K]`` distributions (``K = A`` actions).

    Returns:
        ``[..., R, K]``.

    Example:
        >>> chain_conditional(torch.eye(3))  # robot i surely picks action i: i is best for i
        tensor([[1., 0., 0.],
                [0., 2., 0.],
                [0., 0., 1.]])
    """
    # down[..., i, a] = q[..., i-1, a-1]; up[..., i, a] = q[..., i+1, a+1]
    down = torch.nn.functional.pad(q[..., :-1, :-1], (1, 0, 1, 0))
    up = torch.nn.functional.pad(q[..., 1:, 1:], (0, 1, 0, 1))
    return down + up


def chain_expected_local(q: Tensor) -> Tensor:
    """Chain game ``E[f^i] = sum_a q^i[a] E[f^i | x^i = a]``: ``[..., R, K] -> [..., R]``."""
    return (q * chain_conditional(q)).sum(-1)


def chain_expected_global(q: Tensor) -> Tensor:
    """Chain game ``E[g] = sum_{i<R-1} P(x^{i+1} = x^i + 1)``: ``[..., R, K] -> [...]``.

    Example:
        >>> chain_expected_global(torch.eye(3))
        tensor(2.)
    """
    return (q[..., :-1, :-1] * q[..., 1:, 1:]).sum((-1, -2))


def chain_influence(views: Tensor) -> Tensor:
    """Chain game ``E_i[f^i | x^j = k]`` under each robot's own view.

    ``f^i`` depends on robots ``i - 1`` and ``i + 1`` only: for any other ``j``,
    ``E[f^i | x^j = k] = E[f^i]``.

    Args:
        views: ``[..., R, R, K]``; ``views[..., i, :, :]`` is robot ``i``'s view.

    Returns:
        ``[..., R, R, K]``.
    """
    R = views.shape[-2]
    # own[..., i] = views[..., i, i]; nxt[..., i] = views[..., i, i+1] (0 for the last robot);
    # prv[..., i] = views[..., i, i-1] (0 for the first); contiguous [..., R, K] each.
    own = views.diagonal(0, -3, -2).movedim(-1, -2).contiguous()
    nxt = torch.nn.functional.pad(views.diagonal(1, -3, -2).movedim(-1, -2), (0, 0, 0, 1))
    prv = torch.nn.functional.pad(views.diagonal(-1, -3, -2).movedim(-1, -2), (0, 0, 1, 0))
    cond = _shift_down(prv) + _shift_up(nxt)  # [..., R, K]: E[f^i | x^i = k]
    base = (own * cond).sum(-1)  # [..., R]: E[f^i], the value for non-neighbours
    # E[f^i | x^{i-1} = b] = q^i[b+1] + E[1(x^{i+1} = x^i + 1)]
    given_prev = _shift_up(own) + (own * _shift_up(nxt)).sum(-1, keepdim=True)
    # E[f^i | x^{i+1} = b] = q^i[b-1] + E[1(x^i = x^{i-1} + 1)]
    given_next = _shift_down(own) + (own * _shift_down(prv)).sum(-1, keepdim=True)
    i = torch.arange(R, device=views.device)
    rel = (i.view(1, -1) - i.view(-1, 1)).unsqueeze(-1)  # [R(i), R(j), 1]: j - i
    out = torch.where(rel == -1, given_prev.unsqueeze(-2), base[..., None, None])
    out = torch.where(rel == 1, given_next.unsqueeze(-2), out)
    return torch.where(rel == 0, cond.unsqueeze(-2), out)


# ----------------------------------------------------------------------------- coverage


def coverage_probabilities(q: Tensor, cover: Tensor) -> Tensor:
    """``p^j_d = sum_k q^j[k] cover[j, k, d]``: probability robot ``j`` covers disk ``d``.

    Args:
        q: ``[..., R, K]``.
        cover: ``[..., R, K, D]`` (converted to ``q``'s dtype).

    Returns:
        ``[..., R, D]``.
    """
    return torch.einsum("...rk,...rkd->...rd", q, cover.to(q.dtype))


def coverage_miss_others(q: Tensor, cover: Tensor) -> Tensor:
    """``prod_{j != i} (1 - p^j_d)``: probability that no other robot covers disk ``d``.

    Args:
        q: ``[..., R, K]``.
        cover: ``[..., R, K, D]``.

    Returns:
        ``[..., R, D]``.
    """
    return exclusive_prod(1 - coverage_probabilities(q, cover), -2)


def coverage_value_weights(q: Tensor, cover: Tensor, weights: Tensor) -> Tensor:
    """Per-disk value of covering it, for robot ``i``: ``w_d prod_{j != i} (1 - p^j_d)``.

    ``E[f^i | x^i = path] = sum_d value_weights[i, d] covered(path)[d]`` for any path (the
    rollout reward of Dec-MCTS).

    Args:
        q: ``[..., R, K]``.
        cover: ``[..., R, K, D]``.
        weights: ``[..., D]`` broadcastable against ``cover``'s batch.

    Returns:
        ``[..., R, D]``.
    """
    return weights.unsqueeze(-2) * coverage_miss_others(q, cover)


def coverage_conditional(q: Tensor, cover: Tensor, weights: Tensor) -> Tensor:
    """Coverage ``E[f^i | x^i = k] = sum_d w_d cover[i, k, d] prod_{j != i} (1 - p^j_d)``.

    Args:
        q: ``[..., R, K]``.
        cover: ``[..., R, K, D]``.
        weights: ``[..., D]`` broadcastable against ``cover``'s batch.

    Returns:
        ``[..., R, K]``.

    Example:
        >>> q = torch.tensor([[1.0], [1.0]])  # two robots, one candidate each
        >>> cover = torch.tensor([[[True, False]], [[True, True]]])
        >>> coverage_conditional(q, cover, torch.tensor([0.5, 0.5]))  # robot 1 alone on disk 1
        tensor([[0.0000],
                [0.5000]])
    """
    return torch.einsum("...rkd,...rd->...rk", cover.to(q.dtype), coverage_value_weights(q, cover, weights))


def coverage_expected_local(q: Tensor, cover: Tensor, weights: Tensor) -> Tensor:
    """Coverage ``E[f^i] = sum_k q^i[k] E[f^i | x^i = k]``: ``[..., R]``."""
    return (q * coverage_conditional(q, cover, weights)).sum(-1)


def coverage_expected_global(q: Tensor, cover: Tensor, weights: Tensor) -> Tensor:
    """Coverage ``E[g] = sum_d w_d (1 - prod_j (1 - p^j_d))``: ``[...]``.

    Args:
        q: ``[..., R, K]``.
        cover: ``[..., R, K, D]``.
        weights: ``[..., D]`` broadcastable against ``cover``'s batch.
    """
    miss_all = (1 - coverage_probabilities(q, cover)).prod(-2)  # [..., D]
    return (weights * (1 - miss_all)).sum(-1)


def coverage_influence(views: Tensor, cover: Tensor, weights: Tensor) -> Tensor:
    """Coverage ``E_i[f^i | x^j = k]`` under each robot's own view.

    ``E[f^i | x^j = k] = sum_d w_d p^i_d (1 - cover[j, k, d]) prod_{l not in {i, j}} (1 - p^l_d)``
    for ``j != i`` and the conditional utility for ``j = i``; products without division.
    Computed by :func:`coverage_conditional_influence` (one batched matrix product over
    ``j``; no ``[..., R, R, K, D]`` tensor when the cover is shared by the observers).

    Args:
        views: ``[..., R, R, K]``; ``views[..., i, :, :]`` is robot ``i``'s view.
        cover: ``[..., R, R, K, D]`` per view, or ``[..., 1, R, K, D]`` / ``[R, K, D]`` shared.
        weights: ``[..., D]`` broadcastable against ``cover``'s batch.

    Returns:
        ``[..., R, R, K]``.
    """
    return coverage_conditional_influence(views, cover, weights)[1]


def _prod(xs) -> int:
    n = 1
    for x in xs:
        n *= x
    return n


def coverage_conditional_influence(views: Tensor, cover: Tensor, weights: Tensor, *,
                                   influence: bool = True, chunk: int | None = None) -> tuple[Tensor, Tensor | None]:
    """Coverage conditional utilities and influence vectors of team views, in one pass.

    The same numbers as ``(coverage_conditional(views, cover, weights),
    coverage_influence(views, cover, weights))`` to rounding, sharing their common part:
    every observer ``i``'s miss probabilities ``1 - p^l_d`` and the products
    ``m[i, j, d] = prod_{l not in {i, j}} (1 - p^l_d)`` (taken once, by slabs, without
    division) give both

        cond[i, j, k] = sum_d w_d cover[j, k, d] m[i, j, d] (1 - p^i_d)   (j != i; m[i, i] for j = i)
        infl[i, j, k] = sum_d w_d p^i_d m[i, j, d] (1 - cover[j, k, d])   (j != i; cond[i, i] for j = i)

    under view ``i``. Laid out teammate-major (``[.., R(j), rows, D]``, the rows being the
    observers and every batch dim the cover is shared over), both sums and ``p`` itself are one
    batched matrix product over ``j`` each (``[rows, K] @ [K, D]`` and ``[rows, D] @ [D, K]``),
    and no ``[.., R, R, K, D]`` tensor is formed when the cover is shared by the observers.

    Args:
        views: ``[..., R, R, K]``; ``views[..., i, :, :]`` is robot ``i``'s view.
        cover: ``[..., R, R, K, D]`` per view, or ``[..., 1, R, K, D]`` / ``[R, K, D]`` shared
            (its batch dims right-aligned with ``views.shape[:-2]``, the observer dim last).
        weights: ``[..., D]`` right-aligned with ``views.shape[:-2]`` (as for
            :func:`coverage_influence`).
        influence: also compute the influence vectors (else ``None`` is returned for them).
        chunk: rows (observer views) per chunk of the computation (default: temporaries of
            ``2^21`` entries). Same numbers for any chunk.

    Returns:
        ``(cond, infl)``, each ``[..., R, R, K]`` (the broadcast batch): ``cond[..., i, j, k] =
        E_i[f^j | x^j = k]`` and ``infl[..., i, j, k] = E_i[f^i | x^j = k]`` under view ``i``.

    Example:
        >>> views = torch.full((2, 2, 1), 1.0)  # two robots, one candidate each, both views
        >>> cover = torch.tensor([[[True, False]], [[True, True]]])
        >>> cond, infl = coverage_conditional_influence(views, cover, torch.tensor([0.5, 0.5]))
        >>> cond[0]  # robot 1 alone on disk 1
        tensor([[0.0000],
                [0.5000]])
    """
    R, K = views.shape[-2], views.shape[-1]
    D = cover.shape[-1]
    dt = views.dtype
    for d in range(cover.dim() - 3):  # un-expand broadcast (stride-0) batch dims of the cover
        if cover.stride(d) == 0 and cover.shape[d] > 1:
            cover = cover.narrow(d, 0, 1)
    qb = views.shape[:-2]  # [*B, R(i)]: the batch of the views as distributions
    cb = cover.shape[:-3]
    wb = weights.shape[:-1]
    full = broadcast_shapes(qb, cb, wb)
    n = len(full)
    cpad = (1,) * (n - len(cb)) + tuple(cb)
    # group: batch dims with their own cover (bmm batch); rows: dims the cover is shared over
    group = [d for d in range(n) if cpad[d] != 1]
    rows = [d for d in range(n) if cpad[d] == 1]
    G = _prod(full[d] for d in group)
    N = _prod(full[d] for d in rows)
    perm = group + [n] + rows + [n + 1]  # [*group, R(j), *rows, K]
    vg = views.expand(*full, R, K).permute(perm).reshape(G * R, N, K)
    c = cover.to(dt).reshape(*cpad, R, K, D).permute(group + rows + [n, n + 1, n + 2]).reshape(G * R, K, D)
    # the observer i of every (group, row): i == j is the row's own entry
    obs = torch.arange(R, device=views.device).view(*([1] * (n - 1)), R).expand(full)
    obs = obs.permute(group + rows).reshape(G, 1, N, 1)
    wpad = (1,) * (n - len(wb)) + tuple(wb)
    fold = all(wpad[d] == 1 for d in rows)  # weights constant over the rows: into the matrices
    if fold:
        sizes = [full[d] if d in group else 1 for d in range(n)]
        wc = weights.to(dt).reshape(*wpad, D).expand(*sizes, D).permute(group + rows + [n]).reshape(G, 1, 1, D)
        wc = wc.expand(G, R, 1, D).reshape(G * R, 1, D)
        cT = (c * wc).transpose(1, 2)  # [G R, D, K]
        c1T = ((1.0 - c) * wc).transpose(1, 2)
        wrow = None
    else:
        wrow = weights.to(dt).expand(*full, D).permute(group + rows + [n]).reshape(G, 1, N, D)
        cT = c.transpose(1, 2)
        c1T = (1.0 - c).transpose(1, 2)
    # rows in chunks: every row (observer view) is independent, and a chunk's [G, R, rows, D]
    # temporaries stay small (in cache, and under malloc's mmap threshold: fresh mmap-ed
    # pages cost a page fault per 4 KiB, which dominated at R = 256)
    step = N if chunk is None else chunk
    if chunk is None:
        step = max(1, min(N, (1 << 21) // max(1, G * R * D)))
    conds, offs = [], []
    for r0 in range(0, N, step):
        nc = min(step, N - r0)
        idx = obs.narrow(2, r0, nc).expand(G, 1, nc, D)
        p = torch.bmm(vg.narrow(1, r0, nc), c).view(G, R, nc, D)  # p[g, j, row, d] = p^j_d under the row's view
        p_own = torch.gather(p, 1, idx)  # [G, 1, nc, D]: p^i_d
        # prod_{l not in {i, j}} (1 - p^l_d): robot i's own factor set to 1 first
        # (in place on fresh temporaries only: safe under autograd, vmap and compile)
        m = exclusive_prod_slabs((1.0 - p).scatter_(1, idx, 1.0), 1)
        if wrow is not None:
            m = m * wrow.narrow(2, r0, nc)
        # prod_{l != j} (1 - p^l_d): m (1 - p^i_d) off the diagonal, m itself at j = i
        e = (m * (1.0 - p_own)).scatter_(1, idx, torch.gather(m, 1, idx))
        conds.append(torch.bmm(e.view(G * R, nc, D), cT))
        if influence:  # w_d p^i_d m (1 - cover[j, k, d])
            offs.append(torch.bmm((m * p_own).view(G * R, nc, D), c1T))
    out_perm = [0] * (n + 2)
    for pos, d in enumerate(perm):
        out_perm[d] = pos
    shape_c = [full[d] for d in group] + [R] + [full[d] for d in rows] + [K]

    def back(ts: list) -> Tensor:  # chunks [G R, nc, K] -> [*full, R(j), K]
        t = ts[0] if len(ts) == 1 else torch.cat(ts, 1)
        return t.view(shape_c).permute(out_perm).contiguous()  # (strided views slow every later op)

    cond = back(conds)
    if not influence:
        return cond, None
    off = back(offs)
    diag = torch.eye(R, dtype=torch.bool, device=views.device).unsqueeze(-1)  # [R(i), R(j), 1]
    return cond, torch.where(diag, cond, off)
