"""Per-step request budgets for the staleness-aware planner (DESIGN §6 "budgets swap objective and constraint").

Instead of "ask whenever ``σ > θ``" (a threshold to calibrate to a traffic target), requester
``i`` spends a fixed number of requests ``b_n`` at every iteration ``n`` on the teammates whose
uncertainty it reduces most: it minimises its accumulated uncertainty over the horizon,
``Σ_j Σ_t σ_ij[t-1, τ_j(t)]``, subject to ``Σ_j a_j[s] <= b_{n+s}`` at every step ``s``
(:func:`torchcomm.functional.budget.plan_budget`; receding horizon: only ``s = 0`` is executed). With
``b = share · (R - 1)`` requests per requester per iteration (fractional budgets alternate,
:func:`torchcomm.budgeted.step_budgets`) the traffic is ``share`` by construction — no θ
calibration — and no requester can starve: every one of them asks ``b_n`` teammates at every
iteration as long as some of its teammates' σ is positive.

Shape letters (DESIGN §4): ``E`` trials (any leading batch ``...``), ``R`` robots, ``T`` horizon.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm.functional.budget import off_diagonal_index, plan_budget, step_budgets

__all__ = ["share_budgets", "front_loaded_budgets", "team_budget_plan", "unheard_fill", "unheard_floor",
           "first_action_differs"]

_EPS = 1e-6  # as torchcomm.budgeted.step_budgets: absorbs the rounding of the cumulative budget


def share_budgets(share: float, n: Tensor, shape, steps: int, *, device=None) -> Tensor:
    """Integer request budgets of iterations ``n .. n + steps - 1`` for every requester.

    ``b = share · (R - 1)`` requests per requester per iteration, made integer by
    :func:`~torchcomm.budgeted.step_budgets` (the first ``N`` iterations allow ``ceil(N b)``).

    Args:
        share: the share of a requester's ``R - 1`` teammates asked per iteration, in ``[0, 1]``.
        n: int64 ``[]`` the current iteration.
        shape: ``(..., R)`` the requesters.
        steps: ``>= 1`` iterations.

    Returns:
        int64 ``[..., R, steps]``.

    Example:
        >>> share_budgets(0.2, torch.tensor(0), (1, 8), 5)[0, 0].tolist()  # 1.4 requests per iteration
        [2, 1, 2, 1, 1]
    """
    R = shape[-1]
    b = torch.full(tuple(shape), float(share) * (R - 1), dtype=torch.float64, device=device)
    return step_budgets(b, n, steps)


def front_loaded_budgets(share: float, n: Tensor, shape, steps: int, iterations: int, *, front: float = 1.0,
                         device=None) -> Tensor:
    """Integer request budgets of iterations ``n .. n + steps - 1``, decaying linearly over a run of ``iterations``.

    The same total as :func:`share_budgets` over the run (``share · (R - 1) · N`` requests per
    requester, ``N = iterations``), spent more early than late: the fractional budget of iteration
    ``m`` is ``b w_m`` with ``b = share · (R - 1)`` and ``w_m = 1 + f (2 (N - m) / (N + 1) - 1)``
    for ``m < N`` (``f = front``; ``f = 1``: from ``w_0 ≈ 2`` to ``w_{N-1} ≈ 0``; ``f = 0``: flat;
    ``Σ_m w_m = N`` for every ``f``; 0 from ``N`` on). Made integer as
    :func:`~torchcomm.budgeted.step_budgets` does: ``b_m = c(m + 1) - c(m)`` with
    ``c(m) = ceil(C(m) - eps max(1, C(m)))`` and ``C(m) = b Σ_{k<m} w_k =
    b ((1 - f) m + f · 2 (m N - m (m - 1) / 2) / (N + 1))`` (``C(m) = b N`` for ``m >= N``), so the first ``m``
    iterations allow ``ceil(C(m))`` requests and the run ``ceil(b N)``.

    Args:
        share: the mean share of a requester's ``R - 1`` teammates asked per iteration, in ``[0, 1]``.
        n: int64 ``[]`` the current iteration.
        shape: ``(..., R)`` the requesters.
        steps: ``>= 1`` iterations.
        iterations: ``N >= 1`` the run's iterations.
        front: ``f`` in ``[0, 1]``, how front-loaded (default 1: linear to 0).

    Returns:
        int64 ``[..., R, steps]``.

    Example:
        >>> front_loaded_budgets(0.2, torch.tensor(0), (1, 8), 5, 50)[0, 0].tolist()  # 2.75, 2.69, ... requests
        [3, 3, 3, 2, 3]
        >>> int(front_loaded_budgets(0.2, torch.tensor(0), (1, 8), 60, 50).sum(-1)[0, 0])  # ceil(1.4 * 50)
        70
    """
    R = shape[-1]
    b = float(share) * (R - 1)
    N = float(iterations)
    m = n.to(torch.float64) + torch.arange(steps + 1, dtype=torch.float64, device=device)  # [steps + 1]
    mc = m.clamp(max=N)
    f = float(front)
    cum = b * ((1.0 - f) * mc + f * 2.0 * (mc * N - mc * (mc - 1.0) / 2.0) / (N + 1.0))
    tot = torch.ceil(cum - _EPS * cum.clamp_min(1.0)).clamp_min(0.0)
    per = (tot[1:] - tot[:-1]).to(torch.int64)  # [steps]
    return per.expand(*tuple(shape), steps).clone()


def team_budget_plan(sigma: Tensor, budgets: Tensor, *, method: str = "auto", iterations: int = 40) -> Tensor:
    """Every requester's least-uncertainty schedule within its per-step budgets.

    Requester ``i``'s ``R - 1`` teammates' tables go into :func:`torchcomm.functional.budget.plan_budget`
    (unchecked: the planner validates once at its construction; least ``Σ_j Σ_t σ_ij[t-1, τ_j(t)]`` with ``Σ_j a_ij[s] <= budgets[i, s]``, ties to fewer
    requests); the diagonal is never asked.

    Args:
        sigma: ``[..., R, R, T, T+1]`` the uncertainty tables (requester x teammate; entries
            ``τ > t`` and the diagonal are ignored).
        budgets: int64 ``[..., R, T]`` requests per requester and step.
        method, iterations: as :func:`torchcomm.schedule.plan_budget`.

    Returns:
        bool ``[..., R, R, T]``: ``schedule[..., i, j, s]`` = ``i`` asks ``j`` at step ``s``.

    Example:
        >>> nan = float("nan")
        >>> s = torch.zeros(1, 3, 3, 1, 2)
        >>> s[0, 0, 2, 0, 1] = 0.5; s[0, 0, 1, 0, 1] = 0.1  # robot 0: teammate 2 drifts most
        >>> team_budget_plan(s, torch.ones(1, 3, 1, dtype=torch.int64))[0, 0, :, 0].tolist()
        [False, False, True]
    """
    R, T = sigma.shape[-4], sigma.shape[-2]
    idx = off_diagonal_index(R, sigma.device)  # [R, R-1]
    off = sigma.gather(-3, idx[..., None, None].expand(*sigma.shape[:-3], R - 1, T, T + 1))  # [..., R, R-1, T, T+1]
    # entries tau > t are unused: zero them so that no NaN of an unused node reaches the kernel
    used = torch.ones(T, T + 1, dtype=torch.bool, device=sigma.device).tril(1)  # [t-1, tau]: tau <= t
    off = torch.where(used, off, torch.zeros((), dtype=off.dtype, device=off.device))
    out = plan_budget(off, budgets, method=method, iterations=iterations)  # requests [..., R, R-1, T]
    sched = torch.zeros((*sigma.shape[:-2], T), dtype=torch.bool, device=sigma.device)
    return sched.scatter(-2, idx[..., None].expand(*out.requests.shape), out.requests)


def unheard_fill(sigma: Tensor, heard: Tensor, value: float) -> Tensor:
    """``sigma`` with every "no reply since the start" node of a never-heard pair set to ``value``.

    The node ``τ = t`` (no reply within the horizon) of pair ``(i, j)`` with ``heard[i, j]``
    False gets ``value``, so that a budget planner asks never-heard teammates first, within the
    budget (the first-contact rule of :class:`torchcomm.decmcts.FirstContact`, but without
    extra requests).

    Args:
        sigma: ``[..., R, R, T, T+1]``.
        heard: bool ``[..., R, R]``.
        value: the uncertainty of a never-heard copy.

    Returns:
        ``[..., R, R, T, T+1]`` (a new tensor).
    """
    T = sigma.shape[-2]
    t = torch.arange(1, T + 1, device=sigma.device).unsqueeze(-1)
    tau = torch.arange(T + 1, device=sigma.device)
    fill = (~heard)[..., None, None] & (tau == t)
    return torch.where(fill, torch.full_like(sigma, float(value)), sigma)


def unheard_floor(sig2: Tensor, heard: Tensor, q: float = 0.5) -> Tensor:
    """``sig2`` with every "no reply since the start" node of a never-heard pair raised to the observer's ``q``-quantile.

    For pair ``(i, j)`` with ``heard[i, j]`` False (``i != j``), node ``(t-1, τ = t)`` becomes
    ``max(sig2[i, j, t-1, t], Q_q({sig2[i, j', t-1, t] : j' != i}))``: a never-heard teammate's
    prior variance is at least the ``q``-quantile (linear interpolation) of what observer ``i``
    assigns to all its teammates — heard or not — at the same node, so a first reply cannot arrive
    with a σ far below every other copy of the observer (a prior ``m⁰ ≈ 0`` of a teammate that
    really moves). Heard pairs, the diagonal and the nodes ``τ < t`` are unchanged.

    Args:
        sig2: ``[..., R, R, T, T+1]`` variances (entries ``τ > t`` are ignored: they are kept).
        heard: bool ``[..., R, R]``.
        q: the quantile, in ``[0, 1]``.

    Returns:
        ``[..., R, R, T, T+1]`` (a new tensor).

    Example:
        >>> s = torch.zeros(1, 3, 3, 1, 2); s[0, 0, 1, 0, 1] = 4.0; s[0, 0, 2, 0, 1] = 1e-18
        >>> heard = torch.eye(3, dtype=torch.bool)[None]
        >>> unheard_floor(s, heard)[0, 0, :, 0, 1].tolist()  # median of {4, 1e-18} = 2
        [0.0, 4.0, 2.0]
    """
    R, T = sig2.shape[-4], sig2.shape[-2]
    idx = off_diagonal_index(R, sig2.device)  # [R, R-1]
    t = torch.arange(1, T + 1, device=sig2.device)
    node = sig2[..., t - 1, t]  # [..., R, R, T] the no-reply nodes
    off = node.gather(-2, idx[..., None].expand(*node.shape[:-2], R - 1, T))  # [..., R, R-1, T]
    floor = torch.quantile(off.double(), float(q), dim=-2, keepdim=True).to(sig2.dtype)  # [..., R, 1, T]
    eye = torch.eye(R, dtype=torch.bool, device=sig2.device)
    never = (~heard & ~eye).unsqueeze(-1)  # [..., R, R, 1]
    new = torch.where(never, torch.maximum(node, floor), node)  # [..., R, R, T]
    col = torch.zeros(T, T + 1, dtype=torch.bool, device=sig2.device)
    col[t - 1, t] = True
    full = torch.zeros_like(sig2)
    full[..., t - 1, t] = new
    return torch.where(col, full, sig2)


def first_action_differs(sigma: Tensor, budgets: Tensor, requests: Tensor, *, method: str = "auto",
                         iterations: int = 40) -> Tensor:
    """Per trial, the off-diagonal pairs whose first action differs from the one-step (greedy) budget plan.

    Greedy = :func:`team_budget_plan` on the first row of the same tables (``sigma[..., :1, :2]``)
    with the first step's budget: the ``b_n`` teammates of largest one-step σ.

    Args:
        sigma: ``[..., R, R, T, T+1]``.
        budgets: int64 ``[..., R, T]``.
        requests: bool ``[..., R, R]`` the horizon-``T`` plan's first action.

    Returns:
        int64 ``[...]``.
    """
    greedy = team_budget_plan(sigma[..., :1, :2], budgets[..., :1], method=method, iterations=iterations)[..., 0]
    R = sigma.shape[-4]
    off = ~torch.eye(R, dtype=torch.bool, device=sigma.device)
    return ((greedy != requests) & off).sum((-1, -2))
