"""One simulation: :func:`simulate` composes select, expand, rollout, reward and backup;
:func:`walk_and_score` is its rollout-and-reward step (the part ``torch.compile`` compiles).

B trees, N nodes, A max actions, H max sequence length, V graph vertices, D reward disks.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from torchcomm.functional.mcts.backprop import backup
from torchcomm.functional.mcts.context import Scratch, SearchContext, SimOptions
from torchcomm.functional.mcts.expansion import expand
from torchcomm.functional.mcts.indexing import flat_take
from torchcomm.functional.mcts.reward import assemble_sequence, coverage_reward
from torchcomm.functional.mcts.rollouts import rollout
from torchcomm.functional.mcts.selection import select
from torchcomm.functional.mcts.tree import NO_VERTEX, Tree

__all__ = ["simulate", "walk_and_score"]


def simulate(tree: Tree, ctx: SearchContext, scratch: Scratch, u: Tensor, opts: SimOptions,
             levels: int | None = None, *, sync: bool = False, walk: Callable | None = None) -> Tensor:
    """One simulation in every tree (select, expand, rollout, reward, backup), in place.

    Args:
        tree, ctx, scratch: from :func:`torchcomm.mcts.init_tree`, :func:`make_context`,
            :func:`make_scratch`.
        u: float ``[B, H]`` uniform numbers (column 0: expansion, ``1 + k``: rollout step ``k``).
        opts: static options.
        levels: static bound on the depth of the deepest node before the simulation (default
            ``max_depth``: no host read needed; an eager caller may pass
            ``int(scratch.max_depth)`` to do only the work the trees need).
        sync: eager only: one host read after the selection (do all trees expand? the
            shallowest rollout start) sizes the expansion and the walk (same results).
        walk: the rollout-and-reward function (default :func:`walk_and_score`; the search
            passes a ``torch.compile`` of it with ``compile=True``).

    Returns:
        float ``[B]`` the rewards of the simulation.
    """
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    base = ctx.ar * N
    md = H - 1
    leaf, path, do_exp = select(tree, ctx, scratch, opts, levels)
    all_exp, steps, low = False, None, 0
    if sync:  # one host read: [all trees expand, shallowest rollout start]
        start0 = flat_take(tree.depth, base + leaf) + do_exp.long()
        all_exp, low = torch.stack([do_exp.all().long(), start0.min()]).tolist()
        all_exp, steps = bool(all_exp), md - low
    node, path = expand(tree, ctx, scratch, leaf, path, do_exp, u[:, 0], opts, all_exp)
    nf = base + node
    start = flat_take(tree.depth, nf)
    seq, r = (walk or walk_and_score)(tree, ctx, path, start, nf, u[:, 1:], opts, steps)
    # store the sequence on the new node
    rows = tree.rollout.view(B * N, H)
    seq = torch.where(seq == ctx.prep.walk_len.shape[0] - 1, NO_VERTEX, seq)
    if all_exp:
        rows.index_copy_(0, nf, seq)
    else:
        tgt = base + tree.num_nodes.clamp(max=N) - 1  # the new node where expanded
        rows.index_copy_(0, tgt, torch.where(do_exp[:, None], seq, rows.index_select(0, tgt)))
    backup(tree, ctx, scratch, path, node, r, opts, None if levels is None else min(levels + 1, md), low > 0,
           compact=sync)
    return r


def walk_and_score(tree: Tree, ctx: SearchContext, path: Tensor, start: Tensor, nf: Tensor, u: Tensor,
                   opts: SimOptions, steps: int | None = None) -> tuple[Tensor, Tensor]:
    """Roll out from the path's last node and score the full sequence (no writes to the tree).

    Args:
        path: int64 ``[B, H]`` nodes of the path by depth (padded).
        start: int64 ``[B]`` depth of the node the walk starts from.
        nf: int64 ``[B]`` its flat index ``b * N + node``.
        u: float ``[B, H - 1]`` one uniform number per rollout step.
        opts: the policy and reward.
        steps: static bound on the rollout steps (see :func:`rollout`).

    Returns:
        ``(seq, reward)``: int64 ``[B, H]`` full sequence (``V`` = sink padding), float ``[B]``.
    """
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    base = ctx.ar * N
    V = ctx.prep.walk_len.shape[0] - 1
    ar_h = torch.arange(H, device=u.device)[None, :]
    pv = torch.where(ar_h <= start[:, None], flat_take(tree.vertex, base[:, None] + path), V)
    policy = opts.policy
    covered = None
    if getattr(policy, "uses_cover", False):
        D1 = ctx.value_weights.shape[1]
        covered = torch.zeros(B, D1, dtype=torch.bool, device=u.device)
        covered.scatter_(1, ctx.prep.vertex_disks.index_select(0, pv.reshape(-1)).view(B, -1), True)
    roll = rollout(ctx, flat_take(tree.vertex, nf), flat_take(tree.cost, nf), tree.budget, u, covered, policy, steps,
                   0 if steps is None else 4)
    seq = assemble_sequence(pv, start, roll)
    if opts.reward is None:
        r = coverage_reward(ctx, seq)
    else:
        r = opts.reward(torch.where(seq == V, NO_VERTEX, seq)).to(tree.cost.dtype)
    return seq, r
