"""Rollout policies of the Dec-MCTS searches beyond :mod:`torchcomm.mcts`'s own (``"ratio"``,
``"ratio2"``): search ``rollout`` callables ``policy(ctx, vertex, cost, n, u, covered)``.

Shape letters (DESIGN.md §4): ``B`` trees, ``A`` max actions, ``D`` reward disks.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_tensor
from torchcomm.functional.mcts.policies import epsilon_mix, marginal_values

__all__ = ["ROLLOUTS", "ratio_policy", "lookahead_policy"]

#: rollout policies by name (the experiment configs accept exactly these); see :class:`DecMCTS`
ROLLOUTS = ("uniform", "softmax", "greedy", "ratio", "ratio2")

_RATIO_POLICIES: dict = {}


def ratio_policy(epsilon: float = 0.1):
    """Rollout step of largest uncovered value per unit edge length (a search ``rollout`` callable).

    At the walk's vertex, each feasible action ``a`` scores ``m_a / max(len_a, 1e-6)`` with
    ``m_a`` the value of the successor's disks not covered yet
    (:func:`torchcomm.functional.mcts.marginal_values`, the robot's value weights); ties go
    to the shorter edge. With probability ``epsilon`` (``u < epsilon``) the step is uniform
    over the feasible actions instead (``u / epsilon`` rescaled,
    :func:`torchcomm.functional.mcts.epsilon_mix`), as the ``"greedy"`` policy.

    Args:
        epsilon: in ``[0, 1]``.

    Returns:
        ``policy(ctx, vertex, cost, n, u, covered) -> column`` (int64 ``[B]``).
    """
    eps = float(epsilon)
    if not 0.0 <= eps <= 1.0:
        raise ValueError(f"rollout_epsilon: expected a number in [0, 1], got {epsilon!r}")
    if eps in _RATIO_POLICIES:  # one callable per epsilon: a compiled search step is reused
        return _RATIO_POLICIES[eps]

    def policy(ctx, vertex, cost, n, u, covered):
        mv = marginal_values(ctx, vertex, covered)  # [B, A], the walk's length-sorted order
        A = mv.shape[1]
        ln = ctx.prep.walk_len.index_select(0, vertex).clamp(min=1e-6)
        ok = torch.arange(A, device=n.device)[None, :] < n[:, None]
        best = torch.where(ok, mv / ln, torch.full_like(mv, -math.inf)).argmax(-1)
        return epsilon_mix(best, u, n, eps)

    policy.uses_cover = True
    policy.native = ("ratio", eps)  # the native backend's twin (torchcomm.functional.mcts.native)
    _RATIO_POLICIES[eps] = policy
    return policy


def lookahead_policy(budget: Tensor, *, top: int = 8, epsilon: float = 0.0):
    """Ratio rollout step with a two-step lookahead (a search ``rollout`` callable; ``"ratio2"``).

    At the walk's vertex ``v`` (path length ``cost`` so far, disks ``covered``), each feasible
    action ``a`` (edge length ``l_a``, successor ``s_a``, marginal uncovered value ``m_a``,
    :func:`torchcomm.functional.mcts.marginal_values`) scores

    ``score(a) = max(m_a / l_a, max_b (m_a + m_{b|a}) / (l_a + l_b))``

    over the actions ``b`` of ``s_a`` with ``cost + l_a + l_b <= budget``, where ``m_{b|a}`` is
    the value of ``b``'s successor's disks covered neither so far nor by ``s_a`` (lengths
    clamped at ``1e-6``). The step takes the feasible action of largest score (ties: the
    shorter edge). Only the ``top`` actions of largest one-step ratio ``m_a / l_a`` get the
    lookahead (the others score ``-inf``), which bounds the work per step to ``O(B top A C)``.
    With probability ``epsilon`` (``u < epsilon``) the step is uniform over the feasible
    actions instead (``u / epsilon`` rescaled, :func:`torchcomm.functional.mcts.epsilon_mix`),
    as in :func:`ratio_policy`.

    Args:
        budget: float ``[B]`` path-length budget of every tree of the search it is used in
            (the walk's feasibility two steps ahead needs it; the search's ``n`` only says
            which first steps fit).
        top: ``>= 1`` first-step actions looked ahead from.
        epsilon: in ``[0, 1]``.

    Returns:
        ``policy(ctx, vertex, cost, n, u, covered) -> column`` (int64 ``[B]``, a column of the
        walk's length-sorted row).

    Example:
        >>> from torchcomm.functional.mcts import build_prepared_graph, make_context
        >>> from torchcomm.mcts import Graph
        >>> inf = math.inf   # 0 -> 1 (disk 0, worth 1) -> 3 (nothing); 0 -> 2 (nothing) -> 4 (disk 1, worth 3)
        >>> succ = torch.tensor([[1, 2], [3, -1], [4, -1], [-1, -1], [-1, -1]])
        >>> elen = torch.tensor([[1.0, 1.0], [1.0, inf], [1.0, inf], [inf, inf], [inf, inf]])
        >>> cover = torch.tensor([[0, 0], [1, 0], [0, 0], [0, 0], [0, 1]], dtype=torch.bool)
        >>> ctx = make_context(build_prepared_graph(Graph(succ, elen, cover), torch.float32),
        ...                    torch.tensor([[1.0, 3.0]]), 0.9, 1)
        >>> pol = lookahead_policy(torch.tensor([2.0]))   # (0 + 3) / 2 via vertex 2 beats 1 / 1 via vertex 1
        >>> covered = torch.zeros(1, 3, dtype=torch.bool)
        >>> int(pol(ctx, torch.tensor([0]), torch.tensor([0.0]), torch.tensor([2]), torch.tensor([0.5]), covered))
        1
    """
    check_tensor("budget", budget, floating=True)
    if budget.dim() != 1:
        raise ValueError(f"budget: expected a float tensor [B], got shape {tuple(budget.shape)}")
    top = check_int("rollout_top", top, minimum=1)
    eps = float(epsilon)
    if isinstance(epsilon, bool) or not 0.0 <= eps <= 1.0:
        raise ValueError(f"rollout_epsilon: expected a number in [0, 1], got {epsilon!r}")

    def policy(ctx, vertex, cost, n, u, covered):
        prep = ctx.prep
        B, A = vertex.shape[0], prep.walk_succ.shape[1]
        k = min(top, A)
        bud = budget.to(cost.dtype)
        m1 = marginal_values(ctx, vertex, covered)  # [B, A] in the walk's length-sorted order
        l1 = prep.walk_len.index_select(0, vertex)
        ok1 = torch.arange(A, device=n.device)[None, :] < n[:, None]
        ninf = torch.full_like(m1, -math.inf)
        r1 = torch.where(ok1, m1 / l1.clamp(min=1e-6), ninf)
        cols = r1.topk(k, -1).indices if k < A else torch.arange(A, device=n.device).expand(B, A)  # [B, k]
        s1 = prep.walk_succ.index_select(0, vertex).gather(1, cols)  # [B, k]
        L1, M1, R1 = l1.gather(1, cols), m1.gather(1, cols), r1.gather(1, cols)
        D1 = covered.shape[1]
        cov = covered[:, None, :].expand(B, k, D1).clone()
        cov.scatter_(2, prep.vertex_disks.index_select(0, s1.reshape(-1)).view(B, k, -1), True)  # covered + s_a
        s2 = prep.walk_succ.index_select(0, s1.reshape(-1)).view(B, k, A)
        l2 = prep.walk_len.index_select(0, s1.reshape(-1)).view(B, k, A)
        ok2 = (cost[:, None, None] + L1[..., None] + l2) <= bud[:, None, None]  # NaN (no edge): False
        d2 = prep.vertex_disks.index_select(0, s2.reshape(-1)).view(B, k, A * prep.vertex_disks.shape[1])
        m2 = (ctx.value_weights.gather(1, d2.view(B, -1)).view(d2.shape) * ~cov.gather(2, d2))
        m2 = m2.view(B, k, A, -1).sum(-1)  # [B, k, A]
        r2 = torch.where(ok2, (M1[..., None] + m2) / (L1[..., None] + l2).clamp(min=1e-6),
                         torch.full_like(m2, -math.inf)).amax(-1)
        score = torch.where(torch.isfinite(R1), torch.maximum(R1, r2), torch.full_like(R1, -math.inf))
        # ties: the shorter edge, i.e. the lower column (topk may list equal ratios in any order)
        best_score = score.amax(-1, keepdim=True)
        best = torch.where(score == best_score, cols, torch.full_like(cols, A)).amin(-1)
        return epsilon_mix(best, u, n, eps)

    policy.uses_cover = True
    return policy

