"""Unchecked request-schedule kernels: the lookahead DAG's DP and the schedule walk.

DESIGN.md §1.4. Shape letters (§4): ``T`` horizon; ``...`` any leading batch (typically
``[E, R, R]``: trials x requesters x peers). The checked public API is
:mod:`torchcomm.schedule` (``plan``, ``evaluate``): it validates once and calls these.

These functions trust their inputs (shapes, dtypes, values) and are pure: no ``.item()``,
no data-dependent Python branches, no in-place writes on inputs — the loops run over ``t``
only (static), so they trace under ``torch.compile(fullgraph=True)`` and ``torch.func.vmap``.

Public kernels:
    lexmin: lexicographic ``(cost, acc)`` argmin over the last dim.
    plan: cheapest schedule keeping ``sigma <= theta`` (ties: least accumulated sigma).
    evaluate: accumulated and maximal sigma of given schedules.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm._checks import broadcast_shapes

__all__ = ["lexmin", "plan", "evaluate"]


_broadcast = broadcast_shapes  # plain Python, traced by torch.compile


def lexmin(cost: Tensor, acc: Tensor, usable: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Lexicographic ``(cost, acc)`` argmin over the last dim among ``usable`` entries.

    Unusable entries must already hold a cost larger than any usable one. Exact ties in both
    keys go to the smallest index (smallest ``tau``).

    Args:
        cost: ``[..., W]`` primary key (any real or integer dtype).
        acc: ``[..., W]`` floating secondary key.
        usable: ``[..., W]`` bool.

    Returns:
        ``(index, cost, acc)`` of the minimum, each ``[...]``.
    """
    cmin = cost.min(-1).values
    cand = (cost == cmin.unsqueeze(-1)) & usable
    key = torch.where(cand, acc, torch.full_like(acc, float("inf")))
    idx = key.argmin(-1)
    # If every candidate's acc is inf (overflow, or no usable entry), argmin may land off
    # the candidate set: fall back to the first candidate (or 0 when there is none).
    first = cand.to(torch.int8).argmax(-1)
    hit = cand.gather(-1, idx.unsqueeze(-1)).squeeze(-1)
    idx = torch.where(hit, idx, first)
    return idx, cost.gather(-1, idx.unsqueeze(-1)).squeeze(-1), acc.gather(-1, idx.unsqueeze(-1)).squeeze(-1)


def plan(sigma: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
    """DP of :func:`torchcomm.schedule.plan`, without validation.

    Args:
        sigma: ``[..., T, T+1]`` floating table (entries ``tau > t`` ignored).
        theta: tensor broadcastable to ``sigma.shape[:-2]``.

    Returns:
        ``(requests [..., T] bool, cost [...] int64)``; infeasible rows get cost ``-1`` and
        all requests True.

    Example:
        >>> sigma = torch.tensor([[0.0, 0.3, 0.0], [0.0, 0.5, 0.9]])
        >>> plan(sigma, torch.tensor(0.6))
        (tensor([False,  True]), tensor(1))
    """
    T = sigma.shape[-2]
    batch = sigma.shape[:-2]
    dev = sigma.device
    thr = theta.unsqueeze(-1)  # [..., 1] against the tau dim
    big = T + 1  # larger than any schedule's cost: marks unusable nodes
    inf = torch.full((*batch, T + 1), float("inf"), dtype=sigma.dtype, device=dev)
    bigs = torch.full((*batch, T + 1), big, dtype=torch.int64, device=dev)

    # State over tau = 0..T at the current t (fixed width for static shapes); t = 0 is the root.
    usable = torch.zeros((*batch, T + 1), dtype=torch.bool, device=dev)
    usable[..., 0] = True
    cost = torch.where(usable, torch.zeros_like(bigs), bigs)
    acc = torch.where(usable, torch.zeros_like(inf), inf)

    parents = []  # parents[t - 1][...]: tau' of the best predecessor of node (t, 0)
    for t in range(1, T + 1):
        row = sigma[..., t - 1, :]  # [..., T+1]; tau > t may be NaN, masked below
        p_idx, p_cost, p_acc = lexmin(cost, acc, usable)
        parents.append(p_idx)
        # tau = 0: request at step t-1 from the best node at t-1; tau >= 1: shift, no request.
        new_usable = torch.cat([usable.any(-1, keepdim=True), usable[..., :-1]], -1)
        new_cost = torch.cat([(p_cost + 1).unsqueeze(-1), cost[..., :-1]], -1)
        new_acc = torch.cat([p_acc.unsqueeze(-1), acc[..., :-1]], -1) + row
        usable = new_usable & (row <= thr)
        cost = torch.where(usable, new_cost, bigs)
        acc = torch.where(usable, new_acc, inf)

    tau, best_cost, _ = lexmin(cost, acc, usable)
    feasible = usable.any(-1)

    steps = []  # a_{t-1} for t = T..1
    for t in range(T, 0, -1):
        req = tau == 0
        steps.append(req)
        tau = torch.where(req, parents[t - 1], tau - 1)
    requests = torch.stack(steps[::-1], -1)
    requests = requests | ~feasible.unsqueeze(-1)
    cost = torch.where(feasible, best_cost, torch.full_like(best_cost, -1))
    return requests, cost


def evaluate(sigma: Tensor, requests: Tensor) -> tuple[Tensor, Tensor]:
    """Walk schedules through the table, without validation.

    Args:
        sigma: ``[..., T, T+1]`` floating table.
        requests: ``[..., T]`` bool, leading dims broadcastable with ``sigma.shape[:-2]``.

    Returns:
        ``(acc_sigma, max_sigma)``, each ``[...]`` (the broadcast leading dims): sum and max
        of ``sigma`` over the path's nodes ``t = 1..T``.

    Example:
        >>> sigma = torch.tensor([[0.0, 0.3, 0.0], [0.0, 0.5, 0.9]])
        >>> evaluate(sigma, torch.tensor([False, False]))
        (tensor(1.2000), tensor(0.9000))
    """
    T = sigma.shape[-2]
    batch = _broadcast(sigma.shape[:-2], requests.shape[:-1])
    sigma = sigma.expand(*batch, T, T + 1)
    requests = requests.expand(*batch, T)
    tau = torch.zeros(batch, dtype=torch.int64, device=sigma.device)
    acc = torch.zeros(batch, dtype=sigma.dtype, device=sigma.device)
    mx = torch.zeros(batch, dtype=sigma.dtype, device=sigma.device)
    for t in range(1, T + 1):
        tau = torch.where(requests[..., t - 1], torch.zeros_like(tau), tau + 1)
        s = sigma[..., t - 1, :].gather(-1, tau.unsqueeze(-1)).squeeze(-1)
        acc = acc + s  # same summation order as the DP, so equal schedules give equal sums
        mx = torch.maximum(mx, s)
    return acc, mx
