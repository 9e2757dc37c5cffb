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

__all__ = [
    "exclusive_prod",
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

    Args:
        views: ``[..., R, R, K]``; ``views[..., i, :, :]`` is robot ``i``'s view.
        cover: ``[..., R, R, K, D]`` per view, or ``[..., 1, R, K, D]`` / ``[R, K, D]`` shared.
        weights: ``[..., D]`` broadcastable against ``cover``'s batch.

    Returns:
        ``[..., R, R, K]``.
    """
    R = views.shape[-2]
    idx = torch.arange(R, device=views.device)
    c = cover.to(views.dtype)
    p = torch.einsum("...rk,...rkd->...rd", views, c)  # [..., R(i), R(j), D]
    x = 1 - p
    own_p = p[..., idx, idx, :]  # [..., R, D]: p^i under view i
    # y: view i's miss probabilities with robot i's own entry set to 1, so that the
    # exclusive product at j gives prod_{l not in {i, j}} (1 - p^l).
    eye = torch.eye(R, dtype=torch.bool, device=views.device).unsqueeze(-1)  # [R, R, 1]
    y = torch.where(eye, torch.ones_like(x), x)
    m2 = exclusive_prod(y, -2)  # [..., R(i), R(j), D]
    w = weights.unsqueeze(-2)  # [..., 1(j), D]
    a = w * own_p.unsqueeze(-2) * m2  # [..., R, R, D]
    off = a.sum(-1, keepdim=True) - torch.einsum("...jkd,...jd->...jk", c, a)
    # diagonal: E[f^i | x^i = k] = sum_d w_d cover[i, k, d] prod_{l != i} (1 - p^l_d)
    c4 = c if c.dim() >= 4 else c.unsqueeze(-4)
    c4 = c4.expand(*c4.shape[:-4], R, R, *c4.shape[-2:])
    diag = torch.einsum("...kd,...d->...k", c4[..., idx, idx, :, :], (w * m2)[..., idx, idx, :])  # [..., R, K]
    return torch.where(eye, diag.unsqueeze(-2), off)
