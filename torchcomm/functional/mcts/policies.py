"""Rollout policies: one step rule ``policy(ctx, vertex, cost, n, u, covered) -> column``
(:func:`uniform_policy`, :func:`softmax_policy`, :func:`epsilon_greedy_policy`), the
marginal uncovered values :func:`marginal_values` the informed ones rank by, and
:func:`epsilon_mix`, the uniform step an informed rule takes with probability ``epsilon``
(the greedy rule here, Dec-MCTS's ratio rules in :mod:`torchcomm.decmcts.rollouts`).

B trees, A max actions, C max disks per vertex, D reward disks.
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor

from torchcomm.functional.mcts.context import SearchContext

__all__ = ["uniform_policy", "marginal_values", "softmax_policy", "epsilon_greedy_policy", "epsilon_mix"]


def uniform_policy(ctx: SearchContext, vertex: Tensor, cost: Tensor, n: Tensor, u: Tensor,
                   covered: Tensor | None) -> Tensor:
    """Uniform rollout step: the ``floor(u * n)``-th of the ``n`` feasible (shortest) actions.

    Args:
        vertex, cost: ``[B]`` the walk's vertex and path length so far.
        n: int64 ``[B]`` feasible actions (a prefix of the length-sorted row).
        u: float ``[B]`` uniform numbers in ``[0, 1)``.
        covered: unused.

    Returns:
        int64 ``[B]`` column of the chosen action in the sorted row (any column when ``n = 0``).
    """
    return (u * n).long()  # u < 1: index < n when n >= 1


def marginal_values(ctx: SearchContext, vertex: Tensor, covered: Tensor) -> Tensor:
    """Value of the not-yet-covered disks of every successor of ``vertex``.

    Args:
        vertex: int64 ``[B]`` (``V`` = sink allowed).
        covered: bool ``[B, D + 1]`` disks covered so far (column ``D``: dummy, ignored).

    Returns:
        float ``[B, A]``, columns in the walk's (length-sorted) order.
    """
    B = vertex.shape[0]
    A = ctx.prep.walk_succ.shape[1]
    C = ctx.prep.vertex_disks.shape[1]
    nxt = ctx.prep.walk_succ.index_select(0, vertex)  # [B, A]
    disks = ctx.prep.vertex_disks.index_select(0, nxt.reshape(-1)).view(B, A * C)
    w = ctx.value_weights.gather(1, disks) * ~covered.gather(1, disks)
    return w.view(B, A, C).sum(-1)


def softmax_policy(temperature: float) -> Callable:
    """Rollout step with probability ``∝ exp(m / (temperature * w_max))`` over the feasible
    actions: ``m`` the marginal uncovered value (:func:`marginal_values`), ``w_max`` the tree's
    largest ``|value_weights|`` (``ctx.weight_scale``); inverse-CDF of ``u``."""
    T = float(temperature)

    def policy(ctx, vertex, cost, n, u, covered):
        mv = marginal_values(ctx, vertex, covered)
        A = mv.shape[1]
        ok = torch.arange(A, device=n.device)[None, :] < n[:, None]
        mx = torch.where(ok, mv, torch.full_like(mv, -math.inf)).amax(-1, keepdim=True)
        x = (mv - torch.where(ok, mx, torch.zeros_like(mx))) / (T * ctx.weight_scale[:, None])
        p = torch.where(ok, torch.exp(x), torch.zeros_like(mv))
        cs = p.cumsum(-1)
        return (cs[:, :-1] <= (u * cs[:, -1])[:, None]).sum(-1)

    policy.uses_cover = True
    return policy


def epsilon_mix(informed: Tensor, u: Tensor, n: Tensor, epsilon: float) -> Tensor:
    """The epsilon-uniform step of an informed rollout rule: where ``u < epsilon`` the
    ``floor(u / epsilon * n)``-th of the ``n`` feasible actions (``u / epsilon`` is uniform
    on ``[0, 1)`` there; clamped to ``n - 1`` against rounding), elsewhere ``informed``.

    One uniform number per step decides both (the search reads one ``u`` per rollout step),
    so the mix costs no extra draw. ``epsilon <= 0`` returns ``informed`` as is. ``epsilon``
    is a Python number (a static branch: no data-dependent Python control flow).

    Args:
        informed: int64 ``[B]`` the rule's own column.
        u: float ``[B]`` the step's uniform numbers in ``[0, 1)``.
        n: int64 ``[B]`` feasible actions (a prefix of the length-sorted row).
        epsilon: probability of the uniform step, in ``[0, 1]``.

    Returns:
        int64 ``[B]`` column of the chosen action.

    Example:
        >>> u = torch.tensor([0.05, 0.5, 0.099])
        >>> epsilon_mix(torch.tensor([2, 2, 2]), u, torch.tensor([4, 4, 3]), 0.1)  # 0.5 >= 0.1: informed
        tensor([2, 2, 2])
        >>> epsilon_mix(torch.tensor([0, 0, 0]), u, torch.tensor([4, 4, 3]), 0.1)
        tensor([2, 0, 2])
    """
    if epsilon <= 0.0:
        return informed
    uni = torch.minimum((u / epsilon * n).long(), (n - 1).clamp(min=0))
    return torch.where(u < epsilon, uni, informed)


def epsilon_greedy_policy(epsilon: float) -> Callable:
    """Rollout step: with probability ``epsilon`` (``u < epsilon``) uniform (``u / epsilon``
    rescaled), otherwise the feasible action of largest marginal uncovered value (ties: the
    shorter edge)."""
    eps = float(epsilon)

    def policy(ctx, vertex, cost, n, u, covered):
        mv = marginal_values(ctx, vertex, covered)
        A = mv.shape[1]
        ok = torch.arange(A, device=n.device)[None, :] < n[:, None]
        greedy = torch.where(ok, mv, torch.full_like(mv, -math.inf)).argmax(-1)
        return epsilon_mix(greedy, u, n, eps)

    policy.uses_cover = True
    policy.native = ("greedy", eps)  # the native backend's twin (torchcomm.functional.mcts.native)
    return policy
