"""Who talks: communication policies behind one interface, and channel models.

DESIGN.md §1.5. Shape letters: ``E`` trials (any leading batch ``...``), ``R`` robots,
``K`` candidates, ``P`` particles, ``T`` horizon.

A policy decides, each iteration, the request matrix ``requests: bool [..., R, R]``
(requester ``i`` × replier ``j``; the diagonal is always False). A channel decides which
requests are answered (``delivered``); a delivered request from ``i`` to ``j`` replaces
``i``'s copy of ``q^j`` (and of ``j``'s candidates) with ``j``'s current one.

Policies (all with ``init / decide / observe``, functional on their state):

- :class:`AllToAll` — every pair every iteration (the quality benchmark);
- :class:`RandomRequests` — each pair independently with probability ``p``;
- :class:`BeliefPlanner` — planning-aware: particle beliefs about every teammate, the
  uncertainty table and the DP of :mod:`torchcomm.schedule` (``planned(T, θ)``);
  :func:`greedy` is ``T = 1``;
- :class:`NoComm` — nothing is requested.

Example:
    >>> import torch
    >>> from torchcomm.objectives import Chain
    >>> policy = make_policy("planned", objective=Chain(4, 4), horizon=3, theta=1e-3,
    ...                      num_particles=10, alpha=0.5, noise_scale=0.1)
    >>> views = torch.full((2, 4, 4, 4), 0.25)  # 2 trials, 4 robots, 4 actions
    >>> state = policy.init(views)
    >>> decision = policy.decide(state, views, betas=0.1, generator=torch.Generator().manual_seed(0))
    >>> decision.requests.shape
    torch.Size([2, 4, 4])
    >>> bool(decision.requests[:, 0, 2:].any())  # robot 0's utility ignores robots 2 and 3
    False
    >>> state = policy.observe(state, decision, decision.requests, views)
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm._checks import check_generator, check_int, check_positive, check_tensor
from torchcomm.belief import point_belief, uncertainty_table
from torchcomm.gaussian import gaussian_table, point_covariance
from torchcomm.schedule import plan

__all__ = [
    "Decision",
    "CommPolicy",
    "AllToAll",
    "RandomRequests",
    "NoComm",
    "BeliefPlanner",
    "greedy",
    "make_policy",
    "Channel",
    "PerfectChannel",
    "BernoulliChannel",
    "ContentionChannel",
    "NoChannel",
    "make_channel",
    "POLICIES",
    "CHANNELS",
]


class Decision(NamedTuple):
    """What a policy decided this iteration."""

    requests: Tensor  # bool [..., R, R]  requester x replier, diagonal False
    sigma: Tensor | None = None  # [..., R, R, T, T+1]  uncertainty tables (planned only)
    schedule: Tensor | None = None  # bool [..., R, R, T]  planned request schedules
    cost: Tensor | None = None  # int64 [..., R, R]  planned number of requests in the horizon
    advanced: Tensor | None = None  # [..., R, R, P, K]  beliefs after one noisy step


def _off_diagonal(shape, device) -> Tensor:
    R = shape[-1]
    return ~torch.eye(R, dtype=torch.bool, device=device).expand(shape)


def _probability(name: str, p) -> float:
    check_positive(name, p, allow_zero=True)
    if p > 1:
        raise ValueError(f"{name}: expected a probability in [0, 1], got {p}")
    return float(p)


def _check_views(views, objective=None) -> None:
    # Shapes only (no data read: cheap enough for every iteration); with ``objective``, also
    # its robot / candidate counts when it declares them (Chain: num_robots, num_actions).
    check_tensor("views", views, min_dim=3, floating=True)
    if views.shape[-3] != views.shape[-2]:
        raise ValueError(f"views: expected shape [..., R, R, K], got {tuple(views.shape)}")
    if objective is not None:
        R, K = views.shape[-2], views.shape[-1]
        for attr, n, letter in (("num_robots", R, "R"), ("num_actions", K, "K")):
            want = getattr(objective, attr, None)
            if isinstance(want, int) and want != n:
                raise ValueError(f"views: expected {letter}={want} (the objective's {attr}), got {letter}={n} "
                                 f"in shape {tuple(views.shape)}")


class CommPolicy:
    """Interface of a communication policy (stateless by default)."""

    name = "policy"

    def init(self, views: Tensor):
        """Initial policy state for team views ``[..., R, R, K]`` (``None`` if stateless)."""
        _check_views(views)
        return None

    def decide(self, state, views: Tensor, *ctx, betas=1.0, generator: torch.Generator | None = None) -> Decision:
        """Decide the requests of this iteration.

        Args:
            state: the policy state (from :meth:`init` / :meth:`observe`).
            views: ``[..., R, R, K]`` team views (``views[..., i, j]`` = ``i``'s copy of ``q^j``).
            *ctx: objective context copies (e.g. coverage ``[..., R, R, K, D]``).
            betas: the temperature of the next ``T`` steps (number or ``[>= T]``).
            generator: random generator.

        Returns:
            :class:`Decision` with ``requests: bool [..., R, R]``.
        """
        raise NotImplementedError

    def observe(self, state, decision: Decision, delivered: Tensor, views: Tensor):
        """Advance the policy state after delivery.

        Args:
            state: the state :meth:`decide` was called with.
            decision: its decision.
            delivered: ``bool [..., R, R]`` replies that arrived.
            views: ``[..., R, R, K]`` the views after the delivered replies were applied.

        Returns:
            the new state.
        """
        return state

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class AllToAll(CommPolicy):
    """Request every teammate every iteration."""

    name = "all-to-all"

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        _check_views(views)
        return Decision(_off_diagonal(views.shape[:-1], views.device))


class NoComm(CommPolicy):
    """Never request."""

    name = "none"

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        _check_views(views)
        return Decision(torch.zeros(views.shape[:-1], dtype=torch.bool, device=views.device))


class RandomRequests(CommPolicy):
    """Request each teammate independently with probability ``p``.

    Args:
        p: request probability in ``[0, 1]`` (the paper's random baseline: 0.2).
    """

    name = "random"

    def __init__(self, p: float = 0.2):
        self.p = _probability("p", p)

    def __repr__(self) -> str:
        return f"RandomRequests(p={self.p})"

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        _check_views(views)
        shape = views.shape[:-1]
        u = torch.rand(shape, generator=generator, device=views.device)
        return Decision((u < self.p) & _off_diagonal(shape, views.device))


class BeliefPlanner(CommPolicy):
    """Planning-aware communication, ``planned(T, θ)`` (DESIGN §1.3–1.4).

    Holds robot ``i``'s belief about every teammate ``j``: a point at the copy right after a
    reply, advanced one noisy step per iteration without one. With ``belief="particles"``
    (the default, the paper's method) it is ``P`` particles ``[..., R, R, P, K]``; with
    ``belief="gaussian"`` it is the covariance ``[..., R, R, K, K]`` of Eq. 2 linearised along
    the noiseless prediction (DESIGN §6, :mod:`torchcomm.gaussian`: deterministic, no
    sampling noise). Each iteration it computes the uncertainty table of every pair, plans
    the cheapest request schedule keeping ``σ <= θ`` over the horizon, and requests where the
    schedule's first action is a request (receding horizon).

    Args:
        objective: the team objective (deterministic expectations).
        horizon: ``T >= 1`` (``T = 1`` is Greedy).
        theta: uncertainty bound ``θ >= 0`` (number or tensor broadcastable to ``[..., R, R]``).
        num_particles: ``P >= 1`` particles per belief / noisy node (particles only).
        alpha: step size of the teammates' update ``Q``.
        noise_scale: std ``s >= 0`` of the noise on the conditional utilities.
        mask: optional ``bool`` valid-candidate mask broadcastable to the views.
        belief: ``"particles"`` (default) or ``"gaussian"``.
        compile: ``torch.compile`` the blocked particle kernel (particles only; the first
            call per shape takes tens of seconds).
    """

    name = "planned"
    BELIEFS = ("particles", "gaussian")

    def __init__(self, objective, horizon: int, theta, num_particles: int = 10, alpha: float = 0.5,
                 noise_scale: float = 0.1, mask: Tensor | None = None, belief: str = "particles",
                 compile: bool = False):
        if objective is None or not all(hasattr(objective, f"kernel_{n}") or hasattr(objective, f"_{n}")
                                        for n in ("conditional", "influence")):
            raise ValueError(f"objective: expected an Objective (e.g. torchcomm.objectives.Coverage), got {objective!r}")
        self.objective = objective
        self.horizon = check_int("horizon", horizon, minimum=1)
        check_positive("theta", theta, allow_zero=True, allow_inf=True)
        self.theta = theta
        self.num_particles = check_int("num_particles", num_particles, minimum=1)
        check_positive("alpha", alpha)
        check_positive("noise_scale", noise_scale, allow_zero=True)
        self.alpha = float(alpha)
        self.noise_scale = float(noise_scale)
        self.mask = mask
        if belief not in self.BELIEFS:
            raise ValueError(f"belief: expected one of {self.BELIEFS}, got {belief!r}")
        self.belief = belief
        self.compile = bool(compile)

    def __repr__(self) -> str:
        extra = "" if self.belief == "particles" else f", belief={self.belief!r}"
        return (f"BeliefPlanner(horizon={self.horizon}, theta={self.theta}, num_particles={self.num_particles}, "
                f"alpha={self.alpha}, noise_scale={self.noise_scale}{extra})")

    def init(self, views):
        """Beliefs that are points at the current copies: particles ``[..., R, R, P, K]`` or
        zero covariances ``[..., R, R, K, K]``."""
        _check_views(views)
        if self.belief == "gaussian":
            return point_covariance(views)
        return point_belief(views, self.num_particles)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        if self.belief == "gaussian":
            table = gaussian_table(views, state, self.objective, *ctx, alpha=self.alpha, betas=betas,
                                   noise_scale=self.noise_scale, horizon=self.horizon, mask=self.mask)
        else:
            table = uncertainty_table(views, state, self.objective, *ctx, alpha=self.alpha, betas=betas,
                                      noise_scale=self.noise_scale, horizon=self.horizon, mask=self.mask,
                                      generator=generator, compile=self.compile)
        schedule, cost = plan(table.sigma, self.theta)
        requests = schedule[..., 0] & _off_diagonal(views.shape[:-1], views.device)
        return Decision(requests, table.sigma, schedule, cost, table.advanced)

    def observe(self, state, decision, delivered, views):
        if delivered.shape != views.shape[:-1]:
            raise ValueError(f"delivered: expected shape {tuple(views.shape[:-1])}, got {tuple(delivered.shape)}")
        if self.belief == "gaussian":
            return torch.where(delivered[..., None, None], torch.zeros_like(decision.advanced), decision.advanced)
        point = views.unsqueeze(-2).expand_as(decision.advanced)
        return torch.where(delivered[..., None, None], point, decision.advanced)


def greedy(objective, theta, **kwargs) -> BeliefPlanner:
    """The Greedy variant of the paper: :class:`BeliefPlanner` with horizon ``T = 1``
    (same keyword arguments, ``belief="gaussian"`` included)."""
    p = BeliefPlanner(objective, 1, theta, **kwargs)
    p.name = "greedy"
    return p


#: The budget policies of :mod:`torchcomm.budgeted` (issue #12) are built here too (lazily imported).
BUDGET_POLICY_NAMES = ("budgeted", "top-b", "random-b", "round-robin")
POLICIES = ("all-to-all", "random", "planned", "greedy", "none") + BUDGET_POLICY_NAMES


def make_policy(name: str, **kwargs) -> CommPolicy:
    """Build a policy by name.

    Args:
        name: one of ``"all-to-all"``, ``"random"`` (kwarg ``p``), ``"planned"`` (kwargs of
            :class:`BeliefPlanner`), ``"greedy"`` (same, without ``horizon``), ``"none"``, or a
            budget policy of :mod:`torchcomm.budgeted` (``"budgeted"``, ``"top-b"``,
            ``"random-b"``, ``"round-robin"``; kwargs of :func:`~torchcomm.budgeted.make_budget_policy`).
        **kwargs: the policy's arguments; unknown ones raise ``ValueError``.

    Returns:
        the policy.
    """
    try:
        if name == "all-to-all":
            return AllToAll(**kwargs)
        if name == "none":
            return NoComm(**kwargs)
        if name == "random":
            return RandomRequests(**kwargs)
        if name == "planned":
            return BeliefPlanner(**kwargs)
        if name == "greedy":
            return greedy(**kwargs)
    except TypeError as e:
        raise ValueError(f"policy {name!r}: {e}") from None
    if name in BUDGET_POLICY_NAMES:  # torchcomm.budgeted imports this module: import on use
        from torchcomm.budgeted import make_budget_policy

        return make_budget_policy(name, **kwargs)
    raise ValueError(f"name: expected one of {POLICIES}, got {name!r}")


# ----------------------------------------------------------------------------- channels


class Channel:
    """Interface of a channel: which requests get their reply through."""

    name = "channel"

    def deliver(self, requests: Tensor, *, generator: torch.Generator | None = None) -> Tensor:
        """Args: requests ``bool [..., R, R]``. Returns: delivered ``bool [..., R, R]`` (a subset)."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _check_requests(requests, generator=None):
    # Shapes and types only (no data read): channels run every iteration.
    if not isinstance(requests, Tensor) or requests.dtype != torch.bool or requests.dim() < 2:
        raise ValueError(f"requests: expected a bool tensor [..., R, R], got {getattr(requests, 'dtype', type(requests).__name__)}")
    check_tensor("requests", requests)
    if requests.shape[-1] != requests.shape[-2]:
        raise ValueError(f"requests: expected shape [..., R, R], got {tuple(requests.shape)}")
    check_generator("generator", generator, device=requests.device)


class PerfectChannel(Channel):
    """Every request is answered."""

    name = "perfect"

    def deliver(self, requests, *, generator=None):
        _check_requests(requests, generator)
        return requests.clone()


class NoChannel(Channel):
    """Nothing gets through."""

    name = "none"

    def deliver(self, requests, *, generator=None):
        _check_requests(requests, generator)
        return torch.zeros_like(requests)


class BernoulliChannel(Channel):
    """Each reply is lost independently with probability ``loss``."""

    name = "bernoulli"

    def __init__(self, loss: float):
        self.loss = _probability("loss", loss)

    def __repr__(self) -> str:
        return f"BernoulliChannel(loss={self.loss})"

    def deliver(self, requests, *, generator=None):
        _check_requests(requests, generator)
        u = torch.rand(requests.shape, generator=generator, device=requests.device)
        return requests & (u >= self.loss)


class ContentionChannel(Channel):
    """A shared medium: with ``n`` simultaneous replies in a trial, each gets through with
    probability ``min(1, capacity / n)`` — loss grows with the number of transmissions.

    Args:
        capacity: replies per iteration the medium carries without loss (``> 0``).
    """

    name = "contention"

    def __init__(self, capacity: float):
        check_positive("capacity", capacity)
        self.capacity = float(capacity)

    def __repr__(self) -> str:
        return f"ContentionChannel(capacity={self.capacity})"

    def deliver(self, requests, *, generator=None):
        _check_requests(requests, generator)
        n = requests.sum((-1, -2), keepdim=True).clamp_min(1)
        p = (self.capacity / n).clamp(max=1.0)
        u = torch.rand(requests.shape, generator=generator, device=requests.device)
        return requests & (u < p)


CHANNELS = ("perfect", "bernoulli", "contention", "none", "broadcast")


def make_channel(name: str, **kwargs) -> Channel:
    """Build a channel by name: ``"perfect"``, ``"bernoulli"`` (``loss``), ``"contention"``
    (``capacity``), ``"none"``, ``"broadcast"`` (:class:`torchcomm.budgeted.BroadcastChannel`,
    optional ``capacity``: one message per replier answers all its requests)."""
    if name == "broadcast":  # torchcomm.budgeted imports this module: import on use
        from torchcomm.budgeted import BroadcastChannel

        try:
            return BroadcastChannel(**kwargs)
        except TypeError as e:
            raise ValueError(f"channel {name!r}: {e}") from None
    classes = {"perfect": PerfectChannel, "bernoulli": BernoulliChannel, "contention": ContentionChannel, "none": NoChannel}
    if not isinstance(name, str) or name not in classes:
        raise ValueError(f"name: expected one of {CHANNELS}, got {name!r}")
    try:
        return classes[name](**kwargs)
    except TypeError as e:
        raise ValueError(f"channel {name!r}: {e}") from None
