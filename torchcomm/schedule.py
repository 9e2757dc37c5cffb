"""Request scheduling: the lookahead DAG and its dynamic program (DESIGN.md §1.4, Alg. 2).

Robot ``i`` plans, for every peer ``j``, when to request ``j``'s plan over the next ``T``
iterations. The uncertainty at future step ``t`` only depends on how many steps ago the last
reply arrived, so the lookahead is a DAG of nodes ``(t, tau)`` with a table
``sigma[..., t - 1, tau]`` (``tau = 0..t``; ``tau = t``: no reply within the horizon).

Shapes use the letters of DESIGN.md §4: ``E`` trials, ``R`` robots, ``T`` horizon; the
leading dims ``...`` are typically ``[E, R, R]`` (trials x robots x peers) but can be any.

Public functions:
    plan: cheapest feasible schedule (ties by least accumulated sigma), batched.
    evaluate: walk given schedules through the table (accumulated and maximal sigma).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._checks import broadcast_shapes, as_tensor, check_finite, check_tensor

__all__ = ["plan", "evaluate"]


# --------------------------------------------------------------------------- validation


def _used_mask(T: int, device: torch.device) -> Tensor:
    """``[T, T+1]`` bool: True where ``tau <= t`` (row ``t - 1``), the entries the DP reads."""
    return torch.ones(T, T + 1, dtype=torch.bool, device=device).tril(1)


def _check_sigma(sigma) -> Tensor:
    sigma = check_tensor("sigma", sigma, min_dim=2, floating=True)
    T, W = sigma.shape[-2], sigma.shape[-1]
    if T < 1:
        raise ValueError(f"sigma: expected a horizon T >= 1 (shape [..., T, T+1]), got shape {tuple(sigma.shape)}")
    if W != T + 1:
        raise ValueError(
            f"sigma: expected shape [..., T, T+1] = [..., {T}, {T + 1}], got {tuple(sigma.shape)}"
        )
    used = sigma[..., _used_mask(T, sigma.device)]  # entries tau > t are ignored, not checked
    check_finite("sigma", used)
    if used.numel() and bool((used < 0).any()):
        raise ValueError(
            f"sigma: expected non-negative uncertainties (entries tau <= t), got min {float(used.min()):.3g}"
        )
    return sigma


def _check_theta(theta, sigma: Tensor) -> Tensor:
    if isinstance(theta, bool) or (isinstance(theta, Tensor) and theta.dtype == torch.bool):
        raise ValueError("theta: expected a number or a real tensor, got a bool")
    theta = as_tensor("theta", theta, like=sigma)
    if theta.is_complex():
        raise ValueError(f"theta: expected a real number or tensor, got dtype {theta.dtype}")
    batch = sigma.shape[:-2]
    try:
        ok = broadcast_shapes(theta.shape, batch) == batch
    except RuntimeError:
        ok = False
    if not ok:
        raise ValueError(
            f"theta: expected a shape broadcastable to sigma.shape[:-2] = {tuple(batch)}, got {tuple(theta.shape)}"
        )
    if theta.is_floating_point() and theta.numel() and bool(torch.isnan(theta).any()):
        raise ValueError("theta: expected thresholds >= 0 (inf allowed), got NaN")
    if theta.numel() and bool((theta < 0).any()):
        raise ValueError(f"theta: expected thresholds >= 0 (inf allowed), got min {float(theta.min()):.3g}")
    return theta


# --------------------------------------------------------------------------- kernel


def _lexmin(cost: Tensor, acc: Tensor, usable: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Lexicographic ``(cost, acc)`` argmin over the last dim among ``usable`` entries.

    Unusable entries must already hold a cost larger than any usable one. Exact ties in both
    keys go to the smallest index (smallest ``tau``).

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


def _plan(sigma: Tensor, theta: Tensor) -> tuple[Tensor, Tensor]:
    """DP core of :func:`plan`, without validation (shapes and values are trusted).

    Args:
        sigma: ``[..., T, T+1]`` floating table.
        theta: tensor broadcastable to ``sigma.shape[:-2]``.

    Returns:
        ``(requests [..., T] bool, cost [...] int64)``; infeasible rows get cost ``-1`` and
        all requests True.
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
        p_idx, p_cost, p_acc = _lexmin(cost, acc, usable)
        parents.append(p_idx)
        # tau = 0: request at step t-1 from the best node at t-1; tau >= 1: shift, no request.
        new_usable = torch.cat([usable.any(-1, keepdim=True), usable[..., :-1]], -1)
        new_cost = torch.cat([(p_cost + 1).unsqueeze(-1), cost[..., :-1]], -1)
        new_acc = torch.cat([p_acc.unsqueeze(-1), acc[..., :-1]], -1) + row
        usable = new_usable & (row <= thr)
        cost = torch.where(usable, new_cost, bigs)
        acc = torch.where(usable, new_acc, inf)

    tau, best_cost, _ = _lexmin(cost, acc, usable)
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


# --------------------------------------------------------------------------- public


def plan(sigma: Tensor, theta) -> tuple[Tensor, Tensor]:
    """Plan the cheapest request schedule keeping the uncertainty within ``theta``.

    Dynamic program over the lookahead DAG of DESIGN.md §1.4: node ``(t, tau)`` (last reply
    ``tau`` steps before future step ``t``) is usable iff ``sigma[..., t-1, tau] <= theta``
    and its predecessor is usable. The schedule minimises the number of requests, ties
    broken by the least accumulated uncertainty ``sum_t sigma`` over ``t = 1..T``, then by
    the smallest ``tau`` at each choice (deterministic). Loops only over ``t``; everything
    else is batched over the leading dims.

    Args:
        sigma: ``[..., T, T+1]`` floating tensor, e.g. ``[E, R, R, T, T+1]``;
            ``sigma[..., t-1, tau]`` is the uncertainty at future step ``t = 1..T`` when the
            last reply arrived ``tau`` steps earlier (``tau = t``: no reply in the horizon).
            Entries ``tau > t`` are ignored (may hold anything, NaN included). Used
            entries must be finite and ``>= 0``; column 0 is used as given.
        theta: threshold, a number or a tensor broadcastable to ``sigma.shape[:-2]``;
            ``>= 0``, ``inf`` allowed (never request).

    Returns:
        ``(requests, cost)``:
            requests: ``[..., T]`` bool, ``requests[..., s]`` = request at step ``s``
                (the reply is in use at step ``s + 1``). Execute ``requests[..., 0]``.
            cost: ``[...]`` int64, the number of requests. A row with no feasible schedule
                (only possible when some ``sigma[..., t-1, 0] > theta``) gets cost ``-1``
                and requests all True (request every step, the safest fallback).

    Raises:
        ValueError: on a malformed ``sigma`` or ``theta`` (named in the message).

    Example:
        >>> import torch
        >>> nan = float("nan")
        >>> sigma = torch.tensor([[0.0, 0.3, nan],
        ...                       [0.0, 0.5, 0.9]])
        >>> requests, cost = plan(sigma, 0.6)  # waiting twice would reach 0.9 > 0.6
        >>> requests, cost
        (tensor([False,  True]), tensor(1))
        >>> plan(sigma, float("inf"))[1], plan(sigma, 0.0)[1]
        (tensor(0), tensor(2))
    """
    sigma = _check_sigma(sigma)
    theta = _check_theta(theta, sigma)
    return _plan(sigma, theta)


def _evaluate(sigma: Tensor, requests: Tensor) -> tuple[Tensor, Tensor]:
    T = sigma.shape[-2]
    batch = broadcast_shapes(sigma.shape[:-2], requests.shape[:-1])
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


def evaluate(sigma: Tensor, requests: Tensor) -> tuple[Tensor, Tensor]:
    """Walk given request schedules through the uncertainty table.

    A schedule is feasible for threshold ``theta`` iff ``max_sigma <= theta``.

    Args:
        sigma: ``[..., T, T+1]`` floating table, as in :func:`plan`.
        requests: ``[..., T]`` bool schedules; leading dims broadcast against
            ``sigma.shape[:-2]`` (e.g. ``[E, R, R, 2**T, T]`` against ``[E, R, R, 1, T, T+1]``).

    Returns:
        ``(acc_sigma, max_sigma)``, each ``[...]`` (the broadcast leading dims), dtype of
        ``sigma``: the sum and the max of ``sigma`` over the nodes ``t = 1..T`` of the path.

    Raises:
        ValueError: on a malformed ``sigma`` or ``requests`` (named in the message).

    Example:
        >>> sigma = torch.tensor([[0.0, 0.3, 0.0], [0.0, 0.5, 0.9]])
        >>> evaluate(sigma, torch.tensor([False, True]))
        (tensor(0.3000), tensor(0.3000))
    """
    sigma = _check_sigma(sigma)
    requests = check_tensor("requests", requests, min_dim=1)
    if requests.dtype != torch.bool:
        raise ValueError(f"requests: expected a bool tensor, got dtype {requests.dtype}")
    T = sigma.shape[-2]
    if requests.shape[-1] != T:
        raise ValueError(f"requests: expected shape [..., T] = [..., {T}], got {tuple(requests.shape)}")
    if requests.device != sigma.device:
        raise ValueError(f"requests: expected device {sigma.device} (that of sigma), got {requests.device}")
    try:
        broadcast_shapes(sigma.shape[:-2], requests.shape[:-1])
    except RuntimeError:
        raise ValueError(
            f"requests: expected leading dims broadcastable with sigma.shape[:-2] = "
            f"{tuple(sigma.shape[:-2])}, got {tuple(requests.shape[:-1])}"
        ) from None
    return _evaluate(sigma, requests)
