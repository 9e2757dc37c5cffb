"""Communication under a hard bandwidth budget: budget policies and broadcast channels.

Issue #12, DESIGN.md §6. Every robot may send at most ``b_n`` requests at iteration ``n``.
Shape letters (§4): ``E`` trials (any leading batch ``...``), ``R`` robots, ``K``
candidates, ``P`` particles, ``T`` horizon.

**Fractional budgets.** A budget ``b >= 0`` per robot per iteration (a number, or a tensor
broadcastable to ``[..., R]``, e.g. one value per trial ``[E, 1]``) becomes integer
budgets by alternating: ``b_n = ceil((n + 1) b) - ceil(n b)`` (:func:`step_budgets`), so
after ``N`` iterations exactly ``ceil(N b)`` requests were allowed: ``b = 1.5`` gives
``2, 1, 2, 1, ...``, ``b = 0.5`` gives ``1, 0, 1, 0, ...``, an integer ``b`` gives ``b``
every iteration. Every policy here keeps its iteration counter ``n`` in its state.

Policies (``init / decide / observe`` as :class:`torchcomm.comm.CommPolicy`), all at the
same budget:

- :class:`BudgetedPlanner` — ``budgeted(T, b)``: the particle beliefs and uncertainty
  tables of :class:`~torchcomm.comm.BeliefPlanner`, then :func:`torchcomm.schedule.plan_budget`
  (least total accumulated σ over the horizon with ``b_n .. b_{n+T-1}`` requests per step);
  the first step is executed (receding horizon).
- :class:`TopSigma` — ``top-b``: the ``b_n`` teammates with the largest one-step σ (a
  SchedNet-like top-k rule on a one-step score); teammates with σ = 0 are not asked.
- :class:`RandomBudget` — ``random-b``: ``b_n`` teammates uniformly without replacement.
- :class:`RoundRobin` — ``round-robin``: the next ``b_n`` teammates in the cyclic order
  ``i+1, i+2, ...`` (a per-robot pointer in the state).

``first_contact=True`` (for Dec-MCTS, whose copies start as trivial candidate sets with
σ exactly 0, see :class:`torchcomm.decmcts.FirstContact`): a teammate never heard from
gets the uncertainty ``unheard_sigma`` at every node without a reply since the start, so
the σ-based policies ask unheard teammates first — **within** the budget (unlike
``FirstContact``, which adds requests).

Channels: :class:`BroadcastChannel` — a replier answers every request of an iteration with
one message (counted once, :func:`messages`); with ``capacity`` it is a shared medium on
which each message gets through with probability ``min(1, capacity / n)``, ``n`` the
messages sent in the trial (lost for all its requesters at once).
:class:`torchcomm.comm.ContentionChannel` is the unicast counterpart (``n`` = replies).

Example:
    >>> import torch
    >>> step_budgets(torch.tensor(1.5), torch.tensor(0), 4).tolist()
    [2, 1, 2, 1]
    >>> policy = RoundRobin(1.0)
    >>> views = torch.full((1, 3, 3, 2), 0.5)  # 1 trial, 3 robots, 2 candidates
    >>> state = policy.init(views)
    >>> d = policy.decide(state, views)
    >>> d.requests[0].int().tolist()  # each robot asks its next teammate
    [[0, 1, 0], [0, 0, 1], [1, 0, 0]]
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_positive, check_tensor
from torchcomm.comm import BeliefPlanner, Channel, CommPolicy, ContentionChannel, NoChannel, PerfectChannel
from torchcomm.functional.budget import BUDGET_METHODS, off_diagonal_index, plan_budget, step_budgets  # re-exported (same objects)

__all__ = [
    "step_budgets",
    "off_diagonal_index",
    "BudgetState",
    "BudgetDecision",
    "BudgetedPlanner",
    "TopSigma",
    "RandomBudget",
    "RoundRobin",
    "BroadcastChannel",
    "messages",
    "BUDGET_POLICIES",
    "BUDGET_CHANNELS",
    "make_budget_policy",
    "make_budget_channel",
]

def _as_budget(budget):
    """Validate a budget: a number >= 0 or a floating tensor >= 0 (finite)."""
    if isinstance(budget, Tensor):
        check_tensor("budget", budget)
        if not budget.is_floating_point():
            budget = budget.to(torch.float64)
        if budget.numel() and not bool(torch.isfinite(budget).all()):
            raise ValueError("budget: expected finite values, got NaN/inf")
        if budget.numel() and bool((budget < 0).any()):
            raise ValueError(f"budget: expected >= 0 requests per iteration, got min {float(budget.min()):.3g}")
        return budget
    check_positive("budget", budget, allow_zero=True)
    if not math.isfinite(budget):
        raise ValueError(f"budget: expected a finite number, got {budget}")
    return float(budget)


def _robot_budget(budget, views: Tensor) -> Tensor:
    """The fractional budget per requester, ``[..., R]`` (float64)."""
    batch = views.shape[:-2]
    b = torch.as_tensor(budget, dtype=torch.float64, device=views.device)
    try:
        return b.expand(batch)
    except RuntimeError:
        raise ValueError(f"budget: expected a number or a tensor broadcastable to [..., R] = {tuple(batch)}, "
                         f"got shape {tuple(b.shape)}") from None


def _topk_mask(score: Tensor, k: Tensor, allowed: Tensor) -> Tensor:
    """``bool [..., R, R]``: per row, the ``k[..., R]`` allowed entries with the largest score.

    Ties go to the smaller column index (stable sort); entries not ``allowed`` are never taken.
    """
    neg = torch.tensor(float("-inf"), dtype=score.dtype, device=score.device)
    s = torch.where(allowed, score, neg)
    order = torch.sort(s, dim=-1, descending=True, stable=True).indices
    rank = order.argsort(-1)
    return (rank < k.unsqueeze(-1)) & allowed


class BudgetState(NamedTuple):
    """State of a budget policy."""

    inner: object  # the belief planner's state (particles [..., R, R, P, K]) or None
    n: Tensor  # int64 []  iteration counter (decides the fractional budgets)
    heard: Tensor  # bool [..., R, R]  i has had a reply from j (diagonal True)
    pointer: Tensor  # int64 [..., R]  round-robin position (0 for the other policies)


class BudgetDecision(NamedTuple):
    """What a budget policy decided (its ``inner`` is the belief planner's decision)."""

    requests: Tensor  # bool [..., R, R]  requester x replier, at most b_n per row
    budget: Tensor  # int64 [..., R, T]  the per-step budgets used (T = 1 for one-step rules)
    inner: object = None  # the BeliefPlanner Decision (sigma [..., R, R, T, T+1], advanced, ...)
    schedule: Tensor | None = None  # bool [..., R, R, T]  the planned schedule (budgeted only)
    total_sigma: Tensor | None = None  # [..., R]  its total accumulated sigma
    lower_bound: Tensor | None = None  # [..., R]  the kernel's lower bound on the optimum


class _BudgetPolicy(CommPolicy):
    """Shared parts: budget, iteration counter, heard mask, optional first contact."""

    def __init__(self, budget, first_contact: bool = False, unheard_sigma: float = 1.0):
        self.budget = _as_budget(budget)
        if not isinstance(first_contact, bool):
            raise ValueError(f"first_contact: expected a bool, got {first_contact!r}")
        check_positive("unheard_sigma", unheard_sigma)
        self.first_contact = first_contact
        self.unheard_sigma = float(unheard_sigma)

    def _init_inner(self, views):
        return None

    def init(self, views):
        """Counter 0, heard = diagonal, pointer 0, and the inner planner's state."""
        check_tensor("views", views, min_dim=3, floating=True)
        if views.shape[-3] != views.shape[-2]:
            raise ValueError(f"views: expected shape [..., R, R, K], got {tuple(views.shape)}")
        R = views.shape[-2]
        heard = torch.eye(R, dtype=torch.bool, device=views.device).expand(views.shape[:-1]).clone()
        n = torch.zeros((), dtype=torch.int64, device=views.device)
        ptr = torch.zeros(views.shape[:-2], dtype=torch.int64, device=views.device)
        _robot_budget(self.budget, views)  # shape check once
        return BudgetState(self._init_inner(views), n, heard, ptr)

    def _budgets(self, state, views, steps):
        return step_budgets(_robot_budget(self.budget, views), state.n, steps)  # [..., R, steps]

    def _unheard_sigma(self, state, sigma):
        """Nodes without any reply since the start of a never-heard pair get ``unheard_sigma``."""
        if not self.first_contact:
            return sigma
        T = sigma.shape[-2]
        t = torch.arange(1, T + 1, device=sigma.device).unsqueeze(-1)
        tau = torch.arange(T + 1, device=sigma.device)
        no_reply = (tau == t)  # [T, T+1]: the node tau = t (no reply within the horizon)
        fill = (~state.heard)[..., None, None] & no_reply
        return torch.where(fill, torch.full_like(sigma, self.unheard_sigma), sigma)

    def _inner_observe(self, state, decision, delivered, views):
        return state.inner

    def observe(self, state, decision, delivered, views):
        if delivered.shape != views.shape[:-1]:
            raise ValueError(f"delivered: expected shape {tuple(views.shape[:-1])}, got {tuple(delivered.shape)}")
        inner = self._inner_observe(state, decision, delivered, views)
        ptr = state.pointer
        if isinstance(self, RoundRobin):
            R = views.shape[-2]
            ptr = (ptr + decision.requests.sum(-1)) % max(R - 1, 1)
        return BudgetState(inner, state.n + 1, state.heard | delivered, ptr)


class _BeliefBased(_BudgetPolicy):
    """A budget policy that reads the uncertainty tables of a composed BeliefPlanner."""

    def __init__(self, objective, horizon: int, budget, *, num_particles: int = 10, alpha: float = 0.5,
                 noise_scale: float = 0.1, mask: Tensor | None = None, first_contact: bool = False,
                 unheard_sigma: float = 1.0, **belief_kwargs):
        super().__init__(budget, first_contact, unheard_sigma)
        # theta = inf: the planner's own DP never requests; only its tables and beliefs are used.
        self.planner = BeliefPlanner(objective, horizon, math.inf, num_particles=num_particles, alpha=alpha,
                                     noise_scale=noise_scale, mask=mask, **belief_kwargs)
        self.horizon = self.planner.horizon

    def _init_inner(self, views):
        return self.planner.init(views)

    def _inner_observe(self, state, decision, delivered, views):
        return self.planner.observe(state.inner, decision.inner, delivered, views)


class BudgetedPlanner(_BeliefBased):
    """``budgeted(T, b)``: least total accumulated σ over the horizon within ``b_n`` requests per step.

    Each iteration: the :class:`~torchcomm.comm.BeliefPlanner` tables ``sigma [..., R, R, T, T+1]``,
    each requester's ``R - 1`` teammates' tables into :func:`torchcomm.functional.budget.plan_budget`
    with the budgets ``b_n .. b_{n+T-1}`` of :func:`step_budgets`; the schedule's first step
    is executed (receding horizon).

    Args:
        objective: the team objective.
        horizon: ``T >= 1``.
        budget: requests per robot per iteration (number or tensor broadcastable to ``[..., R]``).
        num_particles, alpha, noise_scale, mask: as :class:`~torchcomm.comm.BeliefPlanner`.
        method: :data:`torchcomm.schedule.BUDGET_METHODS` (``"auto"``: exact on small problems).
        iterations: dual rounds of the Lagrangian method.
        first_contact: never-heard teammates get ``unheard_sigma`` (see the module docstring).
        **belief_kwargs: further :class:`~torchcomm.comm.BeliefPlanner` options.
    """

    name = "budgeted"

    def __init__(self, objective, horizon: int, budget, *, method: str = "auto", iterations: int = 40, **kw):
        super().__init__(objective, horizon, budget, **kw)
        if method not in BUDGET_METHODS:
            raise ValueError(f"method: expected one of {BUDGET_METHODS}, got {method!r}")
        self.method = method
        self.iterations = check_int("iterations", iterations, minimum=1)

    def __repr__(self) -> str:
        return f"BudgetedPlanner(horizon={self.horizon}, budget={self.budget}, method={self.method!r})"

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        d = self.planner.decide(state.inner, views, *ctx, betas=betas, generator=generator)
        R, T = views.shape[-2], self.horizon
        sigma = self._unheard_sigma(state, d.sigma)  # [..., R, R, T, T+1]
        idx = off_diagonal_index(R, views.device)  # [R, R-1]
        off = sigma.gather(-3, idx[..., None, None].expand(*sigma.shape[:-3], R - 1, T, T + 1))
        bud = self._budgets(state, views, T)  # [..., R, T]
        out = plan_budget(off, bud, method=self.method, iterations=self.iterations)
        sched = torch.zeros((*views.shape[:-1], T), dtype=torch.bool, device=views.device)
        sched = sched.scatter(-2, idx[..., None].expand(*out.requests.shape), out.requests)
        return BudgetDecision(sched[..., 0], bud, d, sched, out.total_sigma, out.lower_bound)


class TopSigma(_BeliefBased):
    """``top-b``: the ``b_n`` teammates with the largest one-step σ (``sigma[..., 0, 1]``).

    A SchedNet-like top-k rule: one score per teammate, the top ``b_n`` ask; teammates whose
    σ is 0 are not asked (a request that cannot reduce σ). Horizon 1 beliefs.

    Args:
        objective, budget, num_particles, alpha, noise_scale, mask, first_contact,
        unheard_sigma, **belief_kwargs: as :class:`BudgetedPlanner`.
    """

    name = "top-b"

    def __init__(self, objective, budget, **kw):
        super().__init__(objective, 1, budget, **kw)

    def __repr__(self) -> str:
        return f"TopSigma(budget={self.budget})"

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        d = self.planner.decide(state.inner, views, *ctx, betas=betas, generator=generator)
        score = self._unheard_sigma(state, d.sigma)[..., 0, 1]  # [..., R, R]
        bud = self._budgets(state, views, 1)  # [..., R, 1]
        R = views.shape[-2]
        allowed = (score > 0) & ~torch.eye(R, dtype=torch.bool, device=views.device)
        return BudgetDecision(_topk_mask(score, bud[..., 0], allowed), bud, d)


class RandomBudget(_BudgetPolicy):
    """``random-b``: ``b_n`` distinct teammates drawn uniformly at random (per robot).

    Args:
        budget: requests per robot per iteration.
    """

    name = "random-b"

    def __repr__(self) -> str:
        return f"RandomBudget(budget={self.budget})"

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        shape = views.shape[:-1]
        R = shape[-1]
        u = torch.rand(shape, generator=generator, device=views.device, dtype=torch.float64)
        bud = self._budgets(state, views, 1)
        allowed = ~torch.eye(R, dtype=torch.bool, device=views.device).expand(shape)
        return BudgetDecision(_topk_mask(u, bud[..., 0], allowed), bud)


class RoundRobin(_BudgetPolicy):
    """``round-robin``: the next ``b_n`` teammates in the cyclic order ``i+1, i+2, ...``.

    Robot ``i``'s pointer ``p`` (in its state) advances by the requests made; the ``k``-th
    teammate in ``i``'s order is ``(i + 1 + k) mod R``; it asks ``k = p .. p + b_n - 1``
    (mod ``R - 1``, at most ``R - 1`` distinct teammates).

    Args:
        budget: requests per robot per iteration.
    """

    name = "round-robin"

    def __repr__(self) -> str:
        return f"RoundRobin(budget={self.budget})"

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        R = views.shape[-2]
        bud = self._budgets(state, views, 1)[..., 0].clamp(max=R - 1)  # [..., R]
        i = torch.arange(R, device=views.device)
        j = torch.arange(R, device=views.device)
        k = (j - i.unsqueeze(-1) - 1) % R  # [R, R]: position of j in i's order (R - 1 on the diagonal)
        rel = (k - state.pointer.unsqueeze(-1)) % max(R - 1, 1)  # steps after the pointer
        req = (rel < bud.unsqueeze(-1)) & (k < R - 1)
        return BudgetDecision(req, bud.unsqueeze(-1))


# ----------------------------------------------------------------------------- channels


def messages(delivered: Tensor, broadcast: bool) -> Tensor:
    """Messages sent per trial: delivered replies (unicast) or repliers with ``>= 1`` delivery (broadcast).

    Args:
        delivered: bool ``[..., R, R]`` (requester x replier).
        broadcast: count one message per replier.

    Returns:
        int64 ``[...]``.
    """
    if broadcast:
        return delivered.any(-2).sum(-1)
    return delivered.sum((-1, -2))


class BroadcastChannel(Channel):
    """A replier answers all its requests of an iteration with one broadcast message.

    Args:
        capacity: ``None`` — every message arrives (perfect broadcast); a number ``> 0`` — a
            shared medium: with ``n`` messages in a trial, each arrives (at all its
            requesters) with probability ``min(1, capacity / n)``.
    """

    name = "broadcast"
    broadcast = True

    def __init__(self, capacity: float | None = None):
        if capacity is not None:
            check_positive("capacity", capacity)
            capacity = float(capacity)
        self.capacity = capacity

    def __repr__(self) -> str:
        return f"BroadcastChannel(capacity={self.capacity})"

    def deliver(self, requests, *, generator=None):
        if not isinstance(requests, Tensor) or requests.dtype != torch.bool or requests.dim() < 2 \
                or requests.shape[-1] != requests.shape[-2]:
            raise ValueError(f"requests: expected a bool tensor [..., R, R], got "
                             f"{getattr(requests, 'dtype', type(requests).__name__)} {tuple(getattr(requests, 'shape', ()))}")
        if self.capacity is None:
            return requests.clone()
        sending = requests.any(-2)  # [..., R] repliers with a request
        n = sending.sum(-1, keepdim=True).clamp_min(1)
        p = (self.capacity / n).clamp(max=1.0)
        u = torch.rand(sending.shape, generator=generator, device=requests.device)
        return requests & (u < p).unsqueeze(-2)


BUDGET_POLICIES = ("budgeted", "top-b", "random-b", "round-robin")
BUDGET_CHANNELS = ("perfect", "contention", "broadcast", "broadcast-contention", "none")


def make_budget_policy(name: str, **kwargs) -> CommPolicy:
    """Build a budget policy by name (:data:`BUDGET_POLICIES`).

    ``"budgeted"`` takes :class:`BudgetedPlanner`'s arguments, ``"top-b"`` :class:`TopSigma`'s,
    ``"random-b"`` / ``"round-robin"`` only ``budget``. Unknown arguments raise ``ValueError``.
    """
    classes = {"budgeted": BudgetedPlanner, "top-b": TopSigma, "random-b": RandomBudget, "round-robin": RoundRobin}
    if name not in classes:
        raise ValueError(f"name: expected one of {BUDGET_POLICIES}, got {name!r}")
    try:
        return classes[name](**kwargs)
    except TypeError as e:
        raise ValueError(f"policy {name!r}: {e}") from None


def make_budget_channel(name: str, capacity: float | None = None) -> Channel:
    """Build a channel by name (:data:`BUDGET_CHANNELS`); ``capacity`` for the contention kinds.

    ``"contention"`` is :class:`torchcomm.comm.ContentionChannel` (unicast: ``n`` = replies),
    ``"broadcast"`` a perfect :class:`BroadcastChannel`, ``"broadcast-contention"`` a
    :class:`BroadcastChannel` with ``capacity`` (``n`` = messages).
    """
    if name == "perfect":
        return PerfectChannel()
    if name == "none":
        return NoChannel()
    if name == "broadcast":
        return BroadcastChannel()
    if name in ("contention", "broadcast-contention"):
        if capacity is None:
            raise ValueError(f"capacity: expected a number > 0 for channel {name!r}, got None")
        return ContentionChannel(capacity) if name == "contention" else BroadcastChannel(capacity)
    raise ValueError(f"name: expected one of {BUDGET_CHANNELS}, got {name!r}")
