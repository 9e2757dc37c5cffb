"""Rollout: :func:`rollout`, a batched fixed-trip walk within budget over the
length-sorted action rows, one policy step per column of ``u``.

B trees, M walk steps, A max actions, V graph vertices (``V`` = the sink), D reward disks.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from torchcomm.functional.mcts.context import SearchContext
from torchcomm.functional.mcts.indexing import compare_count, flat_take, searchsorted_count

__all__ = ["rollout"]


def rollout(ctx: SearchContext, vertex: Tensor, cost: Tensor, budget: Tensor, u: Tensor,
            covered: Tensor | None, policy: Callable | None = None, steps: int | None = None,
            check_every: int = 0) -> Tensor:
    """A batched walk of ``M`` steps from ``vertex`` within ``budget``.

    Each vertex's actions are pre-sorted by length, so the feasible ones (``cost + len <=
    budget``) are a prefix of ``n`` actions; the policy picks a column. When ``n = 0`` any
    column is infeasible: the walk goes on past the budget and those steps are dropped at the
    end (a walk's cost only grows), so no per-step masking is needed.

    Args:
        vertex, cost: ``[B]`` start vertex and path length.
        budget: ``[B]``.
        u: float ``[B, M]`` one uniform number per step.
        covered: bool ``[B, D + 1]`` disks covered by the path so far (updated in place), or
            None when the policy does not use it.
        policy: step rule (default :func:`uniform_policy`).
        steps: static bound on the steps that are used (default ``M``); later columns are
            the sink ``V``. Any bound ``>= max_depth - depth`` of every start is exact.
        check_every: eager only: every this many steps, one host read stops the loop once
            every walk is over budget (a walk's cost only grows: exact). 0 = never.

    Returns:
        int64 ``[B, M]`` vertices of the walk, ``V`` (the sink) after it stopped.
    """
    A = ctx.walk_inf.shape[1]
    V = ctx.walk_inf.shape[0] - 1
    M = u.shape[1]
    K = M if steps is None else max(0, min(int(steps), M))
    # Compare with a finite budget: for finite x, x <= inf and x <= float-max agree, and a
    # missing edge (inf in walk_inf) is then never within budget, even for budget = inf.
    bud = budget.clamp(max=torch.finfo(budget.dtype).max)[:, None]
    # eager: one binary search per row counts the feasible prefix (cheaper than compare + sum
    # on CPU); compiled: compare + sum, which Inductor fuses into the step
    count = searchsorted_count if not torch.compiler.is_compiling() else compare_count
    rv, rc = vertex, cost[:, None]  # rc [B, 1]: broadcasts against the [B, A] rows, no reshapes
    us = u.split(1, dim=1)  # M views [B, 1]
    verts, costs = [], []
    for k in range(K):
        cand = ctx.walk_inf.index_select(0, rv) + rc  # [B, A], each row sorted
        n = count(cand, bud)  # [B, 1]
        if policy is None:
            col = (us[k] * n).long()  # u < 1: col < n when n >= 1
        else:
            col = policy(ctx, rv, rc[:, 0], n[:, 0], us[k][:, 0], covered)[:, None]
        fa = torch.add(col, rv.view(-1, 1), alpha=A)  # flat index rv * A + col, [B, 1]
        rc = rc + flat_take(ctx.walk_inf_flat, fa)
        rv = flat_take(ctx.walk_succ_flat, fa).view(-1)
        if covered is not None:
            d = ctx.prep.vertex_disks.index_select(0, torch.where(rc[:, 0] <= bud[:, 0], rv, V))
            covered.scatter_(1, d, True)
        verts.append(rv)
        costs.append(rc)
        if check_every and k % check_every == check_every - 1 and k + 1 < K and bool((rc > bud).all()):
            break
    B = vertex.shape[0]
    K = len(verts)
    if not verts:
        return torch.full((B, M), V, dtype=torch.int64, device=vertex.device)
    roll = torch.where(torch.cat(costs, 1) <= bud, torch.stack(verts, 1), V)
    if K < M:
        roll = torch.cat([roll, roll.new_full((B, M - K), V)], 1)
    return roll
