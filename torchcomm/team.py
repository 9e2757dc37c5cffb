"""The lock-step team loop: plan, decide requests, deliver, update copies.

DESIGN.md §4 layer 3, batched over trials. Shape letters: ``E`` trials, ``R`` robots,
``K`` candidates, ``T`` horizon. One iteration ``n``:

1. the policy decides ``requests [E, R, R]`` from the views at the start of ``n`` (and its
   beliefs, which model every teammate's current distribution);
2. every robot runs its local planning step (``local_step``) against its copies:
   ``q^i(n) -> q^i(n+1)`` (and possibly new candidates);
3. the channel delivers a subset; a delivered request ``(i, j)`` replaces ``i``'s copy of
   ``q^j`` (and of ``j``'s context, e.g. its candidates' coverage) with ``j``'s new one,
   which is in use from iteration ``n + 1`` — the DAG's "reply in use at ``s + 1``";
4. the policy observes the deliveries (beliefs reset to points or advanced one step).

Metrics per iteration: ``E_q[g]`` under the robots' actual distributions, requests and
deliveries.

A functional planner keeps its state in the team state: with ``local_state`` (e.g.
``torchcomm.decmcts.init(params)``) :func:`run_team` carries it in ``TeamState.local`` and
``local_step`` returns the next one (``torchcomm.decmcts.team_step``); without it the planner
keeps its own state (``DecMCTS.local_step``, :func:`gradient_step`), as before.

:func:`run_team` validates its arguments once, before the loop; inside the loop it calls the
objective's unchecked ``kernel_*`` methods and the kernels of :mod:`torchcomm.functional`.
Every tensor it creates is on ``q0``'s device.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, NamedTuple, Sequence

import torch
from torch import Tensor

from torchcomm._checks import check_callable, check_distribution, check_generator, check_int, check_positive, check_tensor
from torchcomm.comm import Channel, CommPolicy, PerfectChannel
from torchcomm.functional.update import q_update

__all__ = ["BetaSchedule", "TeamState", "TeamResult", "init_team", "apply_delivery", "gradient_step", "run_team"]


@dataclasses.dataclass(frozen=True)
class BetaSchedule:
    """Cooling of the temperature: ``beta_n = max(beta_min, beta0 * gamma**n)`` (DESIGN §1.1).

    Args:
        beta0: initial temperature (``> 0``).
        gamma: cooling factor in ``(0, 1]``.
        beta_min: floor (``> 0``).
    """

    beta0: float = 1.0
    gamma: float = 0.95
    beta_min: float = 0.01

    def __post_init__(self):
        check_positive("beta0", self.beta0)
        check_positive("beta_min", self.beta_min)
        check_positive("gamma", self.gamma)
        if self.gamma > 1:
            raise ValueError(f"gamma: expected a cooling factor in (0, 1], got {self.gamma}")

    def __call__(self, n: int, steps: int = 1, *, dtype=None, device=None) -> Tensor:
        """Temperatures of iterations ``n .. n + steps - 1``: ``[steps]`` (computed in float64
        on ``device``, then cast to ``dtype``)."""
        k = torch.arange(n, n + steps, dtype=torch.float64, device=device)
        b = (self.beta0 * self.gamma ** k).clamp_min(self.beta_min)
        return b.to(dtype=dtype or torch.get_default_dtype())


class TeamState(NamedTuple):
    """State of the lock-step team, batched over trials."""

    q: Tensor  # [E, R, K]  every robot's own distribution
    views: Tensor  # [E, R, R, K]  views[e, i, j] = i's copy of q^j (diagonal: own)
    own_ctx: tuple  # objective context of each robot's own candidates, each [E, R, ...]
    copies: tuple  # i's copies of that context, each [E, R, R, ...] (diagonal: own)
    comm: object  # the policy's state
    local: object = None  # the local planner's state (e.g. a DecMCTSState), when run_team carries it


class TeamResult(NamedTuple):
    """Per-iteration record of a run (``I`` iterations)."""

    utility: Tensor  # [I, E]  expected global utility E_q[g] after each iteration
    requests: Tensor  # bool [I, E, R, R]  requests decided (requester x replier)
    delivered: Tensor  # bool [I, E, R, R]  replies that arrived
    final: TeamState  # the state after the last iteration

    @property
    def comm_rate(self) -> float:
        """Delivered replies / (R (R - 1) iterations), averaged over trials.

        ``0.0`` when no message was possible (no iteration, no trial, or a single robot
        ``R = 1``): nothing was sent.
        """
        I, E, R, _ = self.delivered.shape
        possible = E * R * (R - 1) * I
        return float(self.delivered.sum()) / possible if possible else 0.0


def _copy_ctx(c: Tensor) -> Tensor:
    R = c.shape[1]
    return c.unsqueeze(1).expand(c.shape[0], R, *c.shape[1:]).clone()


def init_team(q0: Tensor, policy: CommPolicy, own_ctx: Sequence[Tensor] = (), local=None) -> TeamState:
    """A team whose copies are exact at the start (everyone knows everyone's ``q0``).

    Args:
        q0: ``[E, R, K]`` initial distributions.
        policy: the communication policy.
        own_ctx: objective context of each robot's candidates, each ``[E, R, ...]``.
        local: the local planner's initial state (``TeamState.local``), if any.

    Returns:
        :class:`TeamState`.
    """
    check_tensor("q0", q0, min_dim=3, floating=True)
    if q0.dim() != 3:
        raise ValueError(f"q0: expected shape [E, R, K], got {tuple(q0.shape)}")
    check_distribution("q0", q0)
    for k, c in enumerate(own_ctx):
        check_tensor(f"own_ctx[{k}]", c, min_dim=2)
        if c.device != q0.device:
            raise ValueError(f"own_ctx[{k}]: expected device {q0.device} (that of q0), got {c.device}")
        if c.shape[:2] != q0.shape[:2]:
            raise ValueError(f"own_ctx[{k}]: expected leading dims [E, R] = {tuple(q0.shape[:2])}, got {tuple(c.shape)}")
    views = _copy_ctx(q0)
    copies = tuple(_copy_ctx(c) for c in own_ctx)
    return TeamState(q0, views, tuple(own_ctx), copies, policy.init(views), local)


def apply_delivery(copies: Tensor, own: Tensor, delivered: Tensor) -> Tensor:
    """Replace delivered copies with the repliers' own values; the diagonal becomes own.

    Args:
        copies: ``[E, R, R, ...]``; own: ``[E, R, ...]``; delivered: ``bool [E, R, R]``.

    Returns:
        ``[E, R, R, ...]`` new copies.
    """
    R = own.shape[1]
    fresh = own.unsqueeze(1).expand_as(copies)  # fresh[e, i, j] = own[e, j]
    eye = torch.eye(R, dtype=torch.bool, device=own.device)
    take = (delivered | eye).reshape(*delivered.shape, *([1] * (copies.dim() - 3)))
    return torch.where(take, fresh, copies)


def _kernel(objective, name: str):
    # The objective's unchecked kernel method (``kernel_<name>``; ``_<name>`` for objectives
    # written against the older interface).
    f = getattr(objective, f"kernel_{name}", None) or getattr(objective, f"_{name}", None)
    if not callable(f):
        raise ValueError(f"objective: expected an Objective (with kernel_{name}), got {type(objective).__name__}")
    return f


def gradient_step(objective, alpha: float) -> Callable:
    """The chain game's local planning step: ``q^i <- Q(q^i, E_i[f^i | x^i])`` under own view.

    Args:
        objective: the team objective (an :class:`~torchcomm.objectives.Objective`).
        alpha: step size of ``Q`` (``> 0``).

    Returns:
        ``local_step(n, state, beta) -> (q [E, R, K], own_ctx)`` for :func:`run_team`
        (unchecked: :func:`run_team` validated the state it is given).
    """
    check_positive("alpha", alpha)
    conditional = _kernel(objective, "conditional")

    def local_step(n: int, state: TeamState, beta: Tensor):
        R = state.q.shape[1]
        idx = torch.arange(R, device=state.q.device)
        cond = conditional(state.views, *state.copies)[:, idx, idx, :]  # [E, R, K]
        return q_update(state.q, cond, alpha, beta, None), state.own_ctx

    return local_step


def run_team(
    objective,
    q0: Tensor,
    policy: CommPolicy,
    *,
    iterations: int,
    local_step: Callable,
    beta_schedule: BetaSchedule,
    horizon: int | None = None,
    channel: Channel | None = None,
    own_ctx: Sequence[Tensor] = (),
    generator: torch.Generator | None = None,
    callback: Callable[[int, TeamState, Tensor, Tensor, Tensor], None] | None = None,
    progress=None,
    local_state=None,
) -> TeamResult:
    """Run the lock-step loop for ``iterations`` iterations.

    Args:
        objective: the team objective (for ``E_q[g]``).
        q0: ``[E, R, K]`` initial distributions.
        policy: the communication policy.
        iterations: number of iterations ``I >= 1``.
        local_step: ``(n, state, beta) -> (q, own_ctx)``: every robot's planning step
            (e.g. :func:`gradient_step`, or ``DecMCTS.local_step``). With ``local_state``
            it is functional: ``(n, state, beta) -> (q, own_ctx, local)``, reading its
            planner state from ``state.local`` and returning the next one (e.g.
            :func:`torchcomm.decmcts.team_step`).
        beta_schedule: ``beta_schedule(n, steps, dtype=, device=) -> [steps]`` temperatures
            (e.g. :class:`BetaSchedule`).
        horizon: how many future temperatures the policy is given (its ``T``, ``>= 1``);
            default: ``policy.horizon`` when the policy has one, else 1. An explicit value
            must be at least ``policy.horizon``.
        channel: delivery model, a :class:`~torchcomm.comm.Channel` (default perfect; for a
            channel by name use :func:`~torchcomm.comm.make_channel`).
        own_ctx: each robot's objective context (e.g. coverage ``[E, R, K, D]``).
        generator: random generator for the policy and channel (on ``q0``'s device).
        callback: called as ``callback(n, state, utility [E], requests, delivered)`` after
            each iteration (logging).
        progress: optional tqdm-like object with ``update(1)``.
        local_state: the local planner's initial state, carried in ``TeamState.local`` from
            iteration to iteration (and in ``result.final.local``); ``None`` (default): the
            planner keeps its own state and ``local_step`` returns ``(q, own_ctx)``.

    Returns:
        :class:`TeamResult`.

    Raises:
        ValueError: naming the argument, for any invalid input (checked once, before the
            first iteration).
    """
    check_int("iterations", iterations, minimum=1)
    check_callable("local_step", local_step)
    check_callable("beta_schedule", beta_schedule)
    for name in ("init", "decide", "observe"):
        if not callable(getattr(policy, name, None)):
            raise ValueError(f"policy: expected a CommPolicy (with init/decide/observe), got {type(policy).__name__}")
    policy_horizon = getattr(policy, "horizon", None)
    if horizon is None:
        horizon = 1 if policy_horizon is None else check_int("policy.horizon", policy_horizon, minimum=1)
    else:
        check_int("horizon", horizon, minimum=1)
        if policy_horizon is not None and horizon < policy_horizon:
            raise ValueError(f"horizon: expected at least the policy's horizon {policy_horizon}, got {horizon}")
    if channel is None:
        channel = PerfectChannel()
    elif isinstance(channel, str):
        raise ValueError(f"channel: expected a Channel, got the string {channel!r} "
                         f"(build one by name with torchcomm.make_channel({channel!r}, ...))")
    elif not callable(getattr(channel, "deliver", None)):
        raise ValueError(f"channel: expected a Channel (with deliver), got {type(channel).__name__}")
    if callback is not None:
        check_callable("callback", callback)
    if progress is not None and not callable(getattr(progress, "update", None)):
        raise ValueError(f"progress: expected an object with update(n) (e.g. tqdm), got {type(progress).__name__}")
    check_tensor("q0", q0, min_dim=3, floating=True)
    check_generator("generator", generator, device=q0.device)
    if not callable(getattr(objective, "check", None)):
        raise ValueError(f"objective: expected an Objective, got {type(objective).__name__}")
    expected_global = _kernel(objective, "expected_global")
    state = init_team(q0, policy, own_ctx, local_state)
    functional = local_state is not None
    objective.check(q0, *own_ctx)
    if callable(getattr(objective, "check_views", None)):
        objective.check_views(state.views, *state.copies)
    utils, reqs, dels = [], [], []
    for n in range(iterations):
        betas = beta_schedule(n, horizon, dtype=q0.dtype, device=q0.device)
        decision = policy.decide(state.comm, state.views, *state.copies, betas=betas, generator=generator)
        if functional:
            q, ctx, local = local_step(n, state, betas[0])
        else:
            (q, ctx), local = local_step(n, state, betas[0]), None
        delivered = channel.deliver(decision.requests, generator=generator)
        views = apply_delivery(state.views, q, delivered)
        copies = tuple(apply_delivery(c, o, delivered) for c, o in zip(state.copies, ctx))
        comm = policy.observe(state.comm, decision, delivered, views)
        state = TeamState(q, views, tuple(ctx), copies, comm, local)
        u = expected_global(q, *ctx)
        utils.append(u)
        reqs.append(decision.requests)
        dels.append(delivered)
        if callback is not None:
            callback(n, state, u, decision.requests, delivered)
        if progress is not None:
            progress.update(1)
    return TeamResult(torch.stack(utils), torch.stack(reqs), torch.stack(dels), state)
