"""The first-contact communication-policy wrapper :class:`FirstContact` (a Dec-MCTS need:
copies never refreshed have ``K`` identical candidates and ``σ = 0``).

Shape letters (DESIGN.md §4): ``E`` trials, ``R`` robots, ``K`` candidates.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm.comm import CommPolicy

__all__ = ["FirstContact"]


class _ContactState(NamedTuple):
    inner: object  # the wrapped policy's state
    heard: Tensor  # bool [E, R, R]  i has received at least one reply from j


class FirstContact(CommPolicy):
    """Wrap a policy so that robot ``i`` also requests every teammate it never heard from.

    Why: Dec-MCTS robots start with trivial candidate sets ("stay at the start"), so a copy
    that was never refreshed has ``K`` identical candidates; the influence of such a copy on
    ``E[f^i]`` is constant over ``k``, its uncertainty ``σ`` is exactly 0 forever and the
    belief planner would never ask (the σ model measures the drift of ``q^j`` over a *known*
    candidate set, not a set it has never seen). The extra first requests are counted in
    the communication rate like any other.

    Args:
        policy: the wrapped policy (e.g. a :class:`~torchcomm.comm.BeliefPlanner`).
    """

    def __init__(self, policy: CommPolicy):
        self.policy = policy
        self.name = policy.name

    def __repr__(self) -> str:
        return f"FirstContact({self.policy!r})"

    @property
    def horizon(self):
        """The wrapped policy's horizon ``T`` (``None`` if it has none), so that
        :func:`~torchcomm.team.run_team` gives the wrapper as many temperatures as the policy."""
        return getattr(self.policy, "horizon", None)

    def init(self, views):
        R = views.shape[-2]
        heard = torch.eye(R, dtype=torch.bool, device=views.device).expand(views.shape[:-1]).clone()
        return _ContactState(self.policy.init(views), heard)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        d = self.policy.decide(state.inner, views, *ctx, betas=betas, generator=generator)
        return d._replace(requests=d.requests | ~state.heard)

    def observe(self, state, decision, delivered, views):
        return _ContactState(self.policy.observe(state.inner, decision, delivered, views), state.heard | delivered)
