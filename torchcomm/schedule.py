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
    plan_budget: the least total accumulated sigma of one requester's ``J`` schedules with
        at most ``budget`` requests per step (issue #12; exact or Lagrangian with a bound).
"""

from __future__ import annotations

import torch
from torch import Tensor

from ._checks import broadcast_shapes, as_tensor, check_finite, check_tensor
from .functional import budget as _FB
from .functional import schedule as _F
from .functional.budget import BudgetPlan

__all__ = ["plan", "evaluate", "plan_budget", "BudgetPlan", "BUDGET_METHODS"]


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
    return _F.plan(sigma, theta)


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
    return _F.evaluate(sigma, requests)


# --------------------------------------------------------------------------- budgets

BUDGET_METHODS = _FB.BUDGET_METHODS  # the same objects as torchcomm.functional.budget's
EXACT_LIMIT = _FB.EXACT_LIMIT


def _check_budget(budget, batch, T: int, device) -> Tensor:
    """``budget`` as int64 ``[*batch, T]``: an int, or an integer tensor ``[...]`` / ``[..., T]``."""
    if isinstance(budget, bool) or (isinstance(budget, Tensor) and budget.dtype == torch.bool):
        raise ValueError("budget: expected an int or an integer tensor, got a bool")
    if isinstance(budget, int):
        b = torch.tensor(budget, dtype=torch.int64, device=device)
    elif isinstance(budget, Tensor):
        if budget.is_floating_point() or budget.is_complex():
            raise ValueError(f"budget: expected an integer tensor (requests per step), got dtype {budget.dtype}")
        if budget.device != device:
            raise ValueError(f"budget: expected device {device} (that of sigma), got {budget.device}")
        b = budget.to(torch.int64)
    else:
        raise ValueError(f"budget: expected an int or an integer tensor, got {type(budget).__name__}")
    if b.numel() and bool((b < 0).any()):
        raise ValueError(f"budget: expected requests per step >= 0, got min {int(b.min())}")
    if b.dim() >= 1 and b.shape == batch:  # per requester [...]: the same every step
        b = b.unsqueeze(-1)
    try:
        ok = broadcast_shapes(b.shape, (*batch, T)) == (*batch, T)
    except RuntimeError:
        ok = False
    if not ok:
        raise ValueError(f"budget: expected an int, a tensor of shape sigma.shape[:-3] = {tuple(batch)} or one "
                         f"broadcastable to [..., T] = {(*batch, T)}, got shape {tuple(b.shape)}")
    return b.expand(*batch, T)


def plan_budget(sigma: Tensor, budget, *, method: str = "auto", iterations: int = 40) -> BudgetPlan:
    """Plan one requester's requests to its ``J`` teammates under a per-step budget.

    Minimises the total accumulated uncertainty ``sum_j sum_{t=1..T} sigma_j[t-1, tau_j(t)]``
    (the ``acc_sigma`` of :func:`evaluate`, node semantics of :func:`plan`: a request at
    step ``s`` is in use at ``s + 1``) subject to ``sum_j a_j[s] <= budget[s]`` at every
    step; ties go to fewer requests. Batched over the leading dims (trials x requesters).

    Methods:
        ``"exact"``: DP over the joint state ``(tau_1..tau_J)``, ``(2T+1)^J`` transitions
        per step (:func:`torchcomm.functional.budget.plan_budget_exact`).
        ``"lagrangian"``: prices ``lambda_s >= 0`` on the budgets decouple the pairs into the
        priced per-pair DP; subgradient ascent gives the dual lower bound, a column-wise
        repair gives a feasible schedule every round (the best is kept).
        ``"auto"``: exact while ``(2T+1)^J <= EXACT_LIMIT``, else Lagrangian.

    Args:
        sigma: ``[..., J, T, T+1]`` floating, the tables of :func:`plan` for one requester's
            teammates (e.g. ``[E, R, R-1, T, T+1]``); entries ``tau > t`` ignored; used
            entries finite and ``>= 0``.
        budget: requests per step, ``>= 0``: an int, an integer tensor of shape
            ``sigma.shape[:-3]`` (per requester) or one broadcastable to ``[..., T]``
            (per requester and step).
        method: one of :data:`BUDGET_METHODS`.
        iterations: dual rounds of the Lagrangian method (``>= 1``).

    Returns:
        :class:`~torchcomm.functional.budget.BudgetPlan` ``(requests, total_sigma,
        lower_bound)``: ``requests`` bool ``[..., J, T]`` (always within the budget),
        ``total_sigma [...]`` its objective, ``lower_bound [...]`` a bound ``<=`` the
        optimum (equal to ``total_sigma`` for the exact method; the gap is
        ``total_sigma - lower_bound``).

    Raises:
        ValueError: on a malformed ``sigma``, ``budget``, ``method`` or ``iterations``.

    Example:
        >>> nan = float("nan")
        >>> sigma = torch.tensor([[[0.0, 0.5, nan], [0.0, 0.5, 1.0]],   # teammate 0 drifts fast
        ...                       [[0.0, 0.1, nan], [0.0, 0.1, 0.2]]])  # teammate 1 slowly
        >>> out = plan_budget(sigma, 1)
        >>> out.requests
        tensor([[ True,  True],
                [False, False]])
        >>> round(float(out.total_sigma), 4), round(float(plan_budget(sigma, 0).total_sigma), 4)
        (0.3, 1.8)
    """
    sigma = check_tensor("sigma", sigma, min_dim=3, floating=True)
    sigma = _check_sigma(sigma)
    if method not in BUDGET_METHODS:
        raise ValueError(f"method: expected one of {BUDGET_METHODS}, got {method!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations: expected an int >= 1, got {iterations!r}")
    J, T = sigma.shape[-3], sigma.shape[-2]
    budget = _check_budget(budget, sigma.shape[:-3], T, sigma.device)
    return _FB.plan_budget(sigma, budget, method=method, iterations=iterations)
