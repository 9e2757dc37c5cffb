"""Unchecked kernels of budgeted request scheduling (DESIGN.md §6, issue #12).

Robot ``i`` plans requests to its ``J`` teammates over the next ``T`` steps with at most
``b[s]`` requests at step ``s``, minimising the total accumulated uncertainty

    sum_j sum_{t=1..T} sigma_j[t-1, tau_j(t)]      subject to   sum_j a_j[s] <= b[s],

same node semantics as :func:`torchcomm.functional.schedule.plan` (a request at step ``s``
is in use at ``s + 1``); ties go to fewer requests. Shape letters (§4): ``T`` horizon,
``J`` teammates of one requester (``R - 1`` or ``R``); ``...`` any leading batch
(e.g. ``[E, R]``: trials x requesters). The checked API is
:func:`torchcomm.schedule.plan_budget`.

Kernels:
    plan_priced: per-pair DP with a price ``lambda_s`` per request (the Lagrangian subproblem).
    improve_columns: exact best response of one step's column of requests given the others
        (repairs an over-budget schedule; never makes a feasible one worse).
    plan_budget_exact: DP over the joint state ``(tau_1 .. tau_J)`` — exact, ``(2T+1)^J``
        transitions per step (small problems).
    plan_budget_lagrangian: projected-subgradient ascent on ``lambda >= 0`` with the priced
        per-pair DP, a repair to feasibility each round, the best feasible schedule and the
        best dual bound.
    plan_budget: either of the two by ``method`` (``"auto"``: exact while the joint DP is
        small); the unchecked twin of :func:`torchcomm.schedule.plan_budget`.

All are pure (no ``.item()``, no data-dependent Python branches, no in-place writes on
inputs); loops run over ``t`` / rounds only.
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm._checks import broadcast_shapes
from torchcomm.functional.schedule import evaluate

__all__ = [
    "BudgetPlan",
    "used_mask",
    "plan_priced",
    "schedule_totals",
    "improve_columns",
    "plan_budget_exact",
    "plan_budget_lagrangian",
    "exact_size",
    "plan_budget",
    "BUDGET_METHODS",
    "EXACT_LIMIT",
    "step_budgets",
    "off_diagonal_index",
]


_broadcast = broadcast_shapes  # plain Python, traced by torch.compile


class BudgetPlan(NamedTuple):
    """Result of a budgeted plan for every requester of the batch."""

    requests: Tensor  # bool [..., J, T]  requests[..., j, s]: ask teammate j at step s
    total_sigma: Tensor  # [...]  sum_j accumulated sigma of the schedule
    lower_bound: Tensor  # [...]  a lower bound on the optimum (= total_sigma when exact)


def used_mask(T: int, device=None) -> Tensor:
    """``[T, T+1]`` bool: True where ``tau <= t`` (row ``t - 1``), the entries a walk reads."""
    return torch.ones(T, T + 1, dtype=torch.bool, device=device).tril(1)


def _clean(sigma: Tensor) -> Tensor:
    """Entries ``tau > t`` (never read by a walk, may be NaN) set to 0."""
    T = sigma.shape[-2]
    return torch.where(used_mask(T, sigma.device), sigma, torch.zeros((), dtype=sigma.dtype, device=sigma.device))


def schedule_totals(sigma: Tensor, requests: Tensor) -> tuple[Tensor, Tensor]:
    """Total accumulated sigma and number of requests of joint schedules.

    Args:
        sigma: ``[..., J, T, T+1]``.
        requests: bool ``[..., J, T]``.

    Returns:
        ``(total [...], count [...] int64)``.
    """
    acc, _ = evaluate(sigma, requests)
    return acc.sum(-1), requests.sum((-1, -2))


def plan_priced(sigma: Tensor, price: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Per-pair schedule minimising ``sum_t sigma[t-1, tau(t)] + sum_s price[s] a[s]``.

    The min-cost path over the DAG of :func:`~torchcomm.functional.schedule.plan` with node
    cost ``sigma`` and request cost ``price``; no threshold. Ties in the priced value go to
    fewer requests, then to the smallest ``tau`` at each choice.

    Args:
        sigma: ``[..., T, T+1]`` floating (entries ``tau > t`` ignored).
        price: ``[..., T]`` (broadcastable), the price of a request at step ``s``.

    Returns:
        ``(requests [..., T] bool, value [...], count [...] int64)``: the schedule, its
        priced value and its number of requests.

    Example:
        >>> sigma = torch.tensor([[0.0, 0.3, 0.0], [0.0, 0.5, 0.9]])
        >>> plan_priced(sigma, torch.tensor([0.0, 0.0]))[0]  # free requests: ask at once
        tensor([True, True])
        >>> plan_priced(sigma, torch.tensor([0.35, 0.35]))  # a second request would save only 0.3
        (tensor([False,  True]), tensor(0.6500), tensor(1))
    """
    T = sigma.shape[-2]
    batch = _broadcast(sigma.shape[:-2], price.shape[:-1])
    sigma = _clean(sigma).expand(*batch, T, T + 1)
    price = price.to(sigma.dtype).expand(*batch, T)
    dev = sigma.device
    inf = torch.full((*batch, T + 1), float("inf"), dtype=sigma.dtype, device=dev)
    usable = torch.zeros((*batch, T + 1), dtype=torch.bool, device=dev)
    usable[..., 0] = True
    val = torch.where(usable, torch.zeros_like(inf), inf)
    cnt = torch.zeros((*batch, T + 1), dtype=torch.int64, device=dev)
    big = torch.full_like(cnt, T + 1)
    parents = []
    for t in range(1, T + 1):
        # lexicographic (value, count) over the predecessors of node (t, 0)
        vmin = val.min(-1, keepdim=True).values
        cand = (val == vmin) & usable
        c = torch.where(cand, cnt, big)
        p_idx = c.argmin(-1)  # smallest count among the value ties, then smallest tau
        parents.append(p_idx)
        p_val = val.gather(-1, p_idx.unsqueeze(-1)).squeeze(-1)
        p_cnt = cnt.gather(-1, p_idx.unsqueeze(-1)).squeeze(-1)
        row = sigma[..., t - 1, :]
        usable = torch.cat([usable.any(-1, keepdim=True), usable[..., :-1]], -1)
        val = torch.cat([(p_val + price[..., t - 1]).unsqueeze(-1), val[..., :-1]], -1) + row
        val = torch.where(usable, val, inf)
        cnt = torch.cat([(p_cnt + 1).unsqueeze(-1), cnt[..., :-1]], -1)
    vmin = val.min(-1, keepdim=True).values
    cand = (val == vmin) & usable
    tau = torch.where(cand, cnt, big).argmin(-1)
    value = val.gather(-1, tau.unsqueeze(-1)).squeeze(-1)
    count = cnt.gather(-1, tau.unsqueeze(-1)).squeeze(-1)
    steps = []
    for t in range(T, 0, -1):
        req = tau == 0
        steps.append(req)
        tau = torch.where(req, parents[t - 1], tau - 1)
    return torch.stack(steps[::-1], -1), value, count


def improve_columns(sigma: Tensor, requests: Tensor, budget: Tensor, passes: int = 1) -> Tensor:
    """Make a joint schedule feasible and locally optimal, one step's column at a time.

    For ``s = 0..T-1`` (``passes`` times): given every other step's requests, the total
    accumulated sigma is a sum over pairs, so the best column ``a[:, s]`` with at most
    ``b[s]`` requests asks the ``b[s]`` pairs with the largest positive gain
    ``acc(a_j[s] = 0) - acc(a_j[s] = 1)`` (ties: smaller ``j``; gain 0: no request). Each
    column update is an exact best response, so a feasible schedule never gets worse and an
    over-budget one is repaired by its first pass.

    Args:
        sigma: ``[..., J, T, T+1]``.
        requests: bool ``[..., J, T]`` (may exceed the budget).
        budget: int64 ``[..., T]`` (``>= 0``).
        passes: sweeps over the steps (``>= 1``).

    Returns:
        bool ``[..., J, T]`` feasible schedule (``sum_j <= budget[s]`` at every ``s``).
    """
    J, T = sigma.shape[-3], sigma.shape[-2]
    batch = _broadcast(sigma.shape[:-3], requests.shape[:-2], budget.shape[:-1])
    req = requests.expand(*batch, J, T)
    bud = budget.expand(*batch, T)
    steps = torch.arange(T, device=sigma.device)
    for _ in range(passes):
        for s in range(T):
            col = steps == s  # [T]
            on = req | col  # a_j[s] = 1
            off = req & ~col  # a_j[s] = 0
            acc_on, _ = evaluate(sigma, on)  # [..., J]
            acc_off, _ = evaluate(sigma, off)
            gain = acc_off - acc_on
            order = torch.sort(gain, dim=-1, descending=True, stable=True).indices
            rank = order.argsort(-1)  # the inverse permutation: each pair's rank by gain
            take = (rank < bud[..., s : s + 1]) & (gain > 0)  # [..., J]
            req = torch.where(col, take.unsqueeze(-1), req)
    return req


def exact_size(J: int, T: int) -> int:
    """Transitions per step of :func:`plan_budget_exact`: ``(2T + 1)^J``."""
    return (2 * T + 1) ** J


def _joint_tables(J: int, T: int, device) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Joint-state DP tables: states ``tau in {0..T}^J`` as base-``(T+1)`` numbers.

    Returns:
        ``(taus [S, J], src [M], dst [M], nreq [M], fresh [M, J])``: every state's
        coordinates and every transition ``src -> dst`` (``M = (2T+1)^J``) with its number
        of requests and which pairs it requests (``dst`` coordinate 0).
    """
    # per coordinate: (prev, next) = (any, 0) [a request] or (k - 1, k) [no request]
    pairs = [(p, 0) for p in range(T + 1)] + [(k - 1, k) for k in range(1, T + 1)]
    combos = list(itertools.product(range(len(pairs)), repeat=J))
    idx = torch.tensor(combos, dtype=torch.int64, device=device).view(-1, J)
    pt = torch.tensor(pairs, dtype=torch.int64, device=device)  # [2T+1, 2]
    prev, nxt = pt[idx, 0], pt[idx, 1]  # [M, J]
    base = (T + 1) ** torch.arange(J, device=device)
    S = (T + 1) ** J
    taus = (torch.arange(S, device=device).unsqueeze(-1) // base) % (T + 1)  # [S, J]
    fresh = nxt == 0
    return taus, (prev * base).sum(-1), (nxt * base).sum(-1), fresh.sum(-1), fresh


def plan_budget_exact(sigma: Tensor, budget: Tensor) -> BudgetPlan:
    """Exact budgeted plan: DP over the joint state ``(tau_1 .. tau_J)``.

    The total is additive over steps and the future depends only on the joint ``tau``, so a
    DP over ``(T+1)^J`` states with ``(2T+1)^J`` transitions per step is exact. Ties: least
    total, then fewest requests, then the smallest transition index (deterministic).
    Memory ``O(batch (2T+1)^J)`` per step: meant for small ``J``, ``T``.

    Args:
        sigma: ``[..., J, T, T+1]`` floating, entries ``tau <= t`` finite and ``>= 0``.
        budget: int64 ``[..., T]`` (``>= 0``).

    Returns:
        :class:`BudgetPlan` (``lower_bound == total_sigma``).

    Example:
        >>> nan = float("nan")
        >>> row = [[0.0, 0.5, nan], [0.0, 0.5, 1.0]]
        >>> sigma = torch.tensor([row, [[0.0, 0.1, nan], [0.0, 0.1, 0.2]]])  # J = 2, T = 2
        >>> plan_budget_exact(sigma, torch.tensor([1, 1])).requests  # one request a step: the first pair
        tensor([[ True,  True],
                [False, False]])
    """
    J, T = sigma.shape[-3], sigma.shape[-2]
    batch = _broadcast(sigma.shape[:-3], budget.shape[:-1])
    sig = _clean(sigma).expand(*batch, J, T, T + 1)
    bud = budget.expand(*batch, T)
    dev = sig.device
    taus, src, dst, nreq, fresh = _joint_tables(J, T, dev)
    S, M = taus.shape[0], src.shape[0]
    inf = torch.tensor(float("inf"), dtype=sig.dtype, device=dev)
    val = torch.full((*batch, S), float("inf"), dtype=sig.dtype, device=dev)
    val[..., 0] = 0.0
    cnt = torch.zeros((*batch, S), dtype=torch.int64, device=dev)
    bigc = torch.tensor(J * T + 1, dtype=torch.int64, device=dev)
    tidx = torch.arange(M, device=dev).expand(*batch, M)
    gidx = taus.t().expand(*batch, J, S)  # [..., J, S]
    dsts = dst.expand(*batch, M)
    parents = []
    for t in range(1, T + 1):
        node = sig[..., :, t - 1, :].gather(-1, gidx).sum(-2)  # [..., S]
        ok = nreq <= bud[..., t - 1 : t]  # [..., M]
        cv = torch.where(ok, val[..., src], inf)
        cc = cnt[..., src] + nreq
        vmin = torch.full((*batch, S), float("inf"), dtype=sig.dtype, device=dev).scatter_reduce(
            -1, dsts, cv, "amin", include_self=True)
        eq = (cv == vmin.gather(-1, dsts)) & torch.isfinite(cv)
        cmin = torch.full((*batch, S), J * T + 1, dtype=torch.int64, device=dev).scatter_reduce(
            -1, dsts, torch.where(eq, cc, bigc), "amin", include_self=True)
        eq = eq & (cc == cmin.gather(-1, dsts))
        par = torch.full((*batch, S), M - 1, dtype=torch.int64, device=dev).scatter_reduce(
            -1, dsts, torch.where(eq, tidx, torch.full_like(tidx, M - 1)), "amin", include_self=True)
        parents.append(par)
        val = vmin + node
        cnt = cmin
    vmin = val.min(-1, keepdim=True).values
    cand = val == vmin
    state = torch.where(cand, cnt, torch.full_like(cnt, J * T + 1)).argmin(-1)  # [...]
    steps = []
    for t in range(T, 0, -1):
        m = parents[t - 1].gather(-1, state.unsqueeze(-1)).squeeze(-1)  # transition index
        steps.append(fresh[m])  # [..., J]
        state = src[m]
    requests = torch.stack(steps[::-1], -1)
    total, _ = schedule_totals(sigma, requests)
    return BudgetPlan(requests, total, total)


def plan_budget_lagrangian(sigma: Tensor, budget: Tensor, iterations: int = 40, step: float = 1.0,
                           passes: int = 2) -> BudgetPlan:
    """Lagrangian relaxation of the per-step budgets, with a primal repair.

    Pricing step ``s`` with ``lambda_s >= 0`` decouples the pairs: the dual function
    ``L(lambda) = sum_j min_{a_j} [acc_j(a_j) + sum_s lambda_s a_j[s]] - sum_s lambda_s b_s``
    is a lower bound on the optimum for every ``lambda >= 0``; each pair's minimum is the
    priced DP :func:`plan_priced`. Projected subgradient ascent with the Polyak step
    ``mu_k (UB - L) / |g|^2``, ``g = sum_j a_j - b`` (components with ``lambda_s = 0``,
    ``g_s < 0`` projected to 0), ``mu_k = step * 0.1^(k / iterations)``, ``UB`` the best
    feasible total so far. Every round's per-pair solution is made feasible by
    :func:`improve_columns`; the best (total, then fewer requests) is returned with the
    best dual value, clamped to ``<= total`` (exact when the gap closes).

    Args:
        sigma: ``[..., J, T, T+1]`` floating.
        budget: int64 ``[..., T]`` (``>= 0``).
        iterations: dual rounds (``>= 1``).
        step: Polyak factor ``mu_0`` (in ``(0, 2]``).
        passes: column sweeps of each repair.

    Returns:
        :class:`BudgetPlan`.

    Example:
        >>> nan = float("nan")
        >>> sigma = torch.tensor([[[0.0, 0.5, nan], [0.0, 0.5, 1.0]],
        ...                       [[0.0, 0.1, nan], [0.0, 0.1, 0.2]]])
        >>> out = plan_budget_lagrangian(sigma, torch.tensor([1, 1]))
        >>> out.requests.tolist(), round(float(out.total_sigma), 4), round(float(out.lower_bound), 4)
        ([[True, True], [False, False]], 0.3, 0.3)
    """
    J, T = sigma.shape[-3], sigma.shape[-2]
    batch = _broadcast(sigma.shape[:-3], budget.shape[:-1])
    sig = _clean(sigma).expand(*batch, J, T, T + 1)
    bud = budget.expand(*batch, T)
    budf = bud.to(sig.dtype)
    lam = torch.zeros((*batch, T), dtype=sig.dtype, device=sig.device)
    best = improve_columns(sig, torch.zeros((*batch, J, T), dtype=torch.bool, device=sig.device), bud, passes)
    best_val, best_cnt = schedule_totals(sig, best)
    lb = torch.full(batch, float("-inf"), dtype=sig.dtype, device=sig.device)
    zero = torch.zeros((), dtype=sig.dtype, device=sig.device)
    for k in range(iterations):
        req, val, _ = plan_priced(sig, lam.unsqueeze(-2))  # [..., J, T], [..., J]
        dual = val.sum(-1) - (lam * budf).sum(-1)
        lb = torch.maximum(lb, dual)
        cand = improve_columns(sig, req, bud, passes)
        cv, cc = schedule_totals(sig, cand)
        better = (cv < best_val) | ((cv == best_val) & (cc < best_cnt))
        best = torch.where(better[..., None, None], cand, best)
        best_val = torch.where(better, cv, best_val)
        best_cnt = torch.where(better, cc, best_cnt)
        g = req.sum(-2).to(sig.dtype) - budf
        g = torch.where((lam <= 0) & (g < 0), zero, g)
        nrm = (g * g).sum(-1)
        mu = step * 0.1 ** (k / iterations)
        t_k = torch.where(nrm > 0, mu * (best_val - dual).clamp_min(0) / nrm.clamp_min(1e-30), zero)
        lam = (lam + t_k.unsqueeze(-1) * g).clamp_min(0)
    return BudgetPlan(best, best_val, torch.minimum(lb, best_val))


#: Relative tolerance on ``m * b`` before the ceiling: ``b = 1.1`` (even rounded to float32)
#: must give ``ceil(40 * 1.1) = 44``, not 45.
_EPS = 1e-6


def step_budgets(budget: Tensor, n: Tensor, steps: int) -> Tensor:
    """Integer budgets of iterations ``n .. n + steps - 1`` from a fractional budget.

    ``b_m = c(m + 1) - c(m)`` with ``c(m) = ceil(m b - eps max(1, m b))`` (``eps = 1e-6``
    absorbs the rounding of ``b`` and ``m b``), so the first ``N`` iterations allow
    ``ceil(N b)`` requests in total.

    Args:
        budget: ``[...]`` floating, ``>= 0`` (requests per robot per iteration).
        n: int64 ``[]`` (or broadcastable to ``budget``): the current iteration.
        steps: ``>= 1`` iterations.

    Returns:
        int64 ``[..., steps]``.

    Example:
        >>> step_budgets(torch.tensor([0.5, 2.0]), torch.tensor(1), 3).tolist()
        [[0, 1, 0], [2, 2, 2]]
    """
    b = budget.to(torch.float64).unsqueeze(-1)
    m = (n.to(torch.float64).unsqueeze(-1) + torch.arange(steps + 1, dtype=torch.float64, device=budget.device))
    x = m * b
    tot = torch.ceil(x - _EPS * x.clamp_min(1)).clamp_min(0)
    return (tot[..., 1:] - tot[..., :-1]).to(torch.int64)


def off_diagonal_index(R: int, device=None) -> Tensor:
    """``[R, R-1]`` int64: ``idx[i, k]`` = the ``k``-th teammate of ``i`` (``k`` if ``k < i`` else ``k + 1``)."""
    k = torch.arange(R - 1, device=device)
    i = torch.arange(R, device=device).unsqueeze(-1)
    return k + (k >= i).to(torch.int64)


BUDGET_METHODS = ("auto", "exact", "lagrangian")
#: ``method="auto"`` solves exactly while the joint DP has at most this many transitions per
#: step (``(2T+1)^J``: J = 3, T = 3 -> 343; J = 4, T = 4 -> 6561; J = 7, T = 4 -> 4.8e6).
EXACT_LIMIT = 20000


def plan_budget(sigma: Tensor, budget: Tensor, *, method: str = "auto", iterations: int = 40) -> BudgetPlan:
    """Least-uncertainty requests within per-step budgets: the exact or the Lagrangian kernel.

    The unchecked twin of :func:`torchcomm.schedule.plan_budget` (which validates and then calls
    this): ``method`` picks :func:`plan_budget_exact` or :func:`plan_budget_lagrangian`;
    ``"auto"`` is exact while ``(2T+1)^J <= EXACT_LIMIT`` (a static choice on shapes, so it traces
    under ``torch.compile``).

    Args:
        sigma: ``[..., J, T, T+1]`` floating, finite ``>= 0`` on the used entries ``tau <= t``
            (unused entries must not be NaN: zero them).
        budget: int64 broadcastable to ``[..., T]``: requests per step.
        method: one of :data:`BUDGET_METHODS`.
        iterations: dual rounds of the Lagrangian method (``>= 1``).

    Returns:
        :class:`BudgetPlan` ``(requests bool [..., J, T], total_sigma [...], lower_bound [...])``.

    Example:
        >>> sigma = torch.tensor([[[0.0, 0.5]], [[0.0, 0.1]]])  # J = 2, T = 1
        >>> plan_budget(sigma, torch.tensor([1])).requests[:, 0].tolist()
        [True, False]
    """
    if method == "auto":
        method = "exact" if exact_size(sigma.shape[-3], sigma.shape[-2]) <= EXACT_LIMIT else "lagrangian"
    if method == "exact":
        return plan_budget_exact(sigma, budget)
    if method == "lagrangian":
        return plan_budget_lagrangian(sigma, budget, iterations=iterations)
    raise ValueError(f"method: expected one of {BUDGET_METHODS}, got {method!r}")
