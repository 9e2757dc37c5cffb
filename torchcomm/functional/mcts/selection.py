"""Selection: the D-UCT choice :func:`best_children` and the descent :func:`select`.

B trees, N nodes, A max actions, M nodes scored per tree, H max sequence length.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchcomm.functional.mcts.context import Scratch, SearchContext, SimOptions
from torchcomm.functional.mcts.indexing import flat_take
from torchcomm.functional.mcts.tree import NO_NODE, ROOT_INDEX, Tree

__all__ = ["best_children", "select"]


def best_children(tree: Tree, ctx: SearchContext, flat: Tensor, opts: SimOptions, base: Tensor | None = None) -> Tensor:
    """D-UCT choice at the nodes ``flat [B, M]`` (flat indices ``b * N + n``), as of their
    current visit counts. ``base`` (int64, ``flat``'s shape) is each node's tree offset
    ``b * N`` when ``flat`` is not laid out ``[B, M]`` (default: row ``b`` is tree ``b``).

    Score of child ``j``: ``F_j + 2 c_p sqrt(ln(sum_j t_j) / t_j)`` (``F_j`` min-max rescaled
    over the siblings with ``opts.normalise``); ties go to the lowest action.

    Returns:
        int64 ``[B, M]`` the chosen child, ``NO_NODE`` where the node has no child.
    """
    B, N, A = tree.children.shape
    ch = tree.children.view(B * N, A).index_select(0, flat.reshape(-1)).view(*flat.shape, A)
    unexpanded = ch < 0  # NO_NODE
    # unexpanded -> the root, whose edge count is 0 (adds nothing to sum_j t_j); masked below
    chf = ch.clamp(min=0) + ((ctx.ar * N).view(B, 1, 1) if base is None else base[..., None])
    cnt = flat_take(tree.edge_count, chf)
    k = flat_take(tree.n_visits, flat)[..., None] - flat_take(tree.stamp, chf)
    tj = cnt * flat_take(ctx.gamma_pow, k.clamp(min=0))
    score = flat_take(tree.edge_reward, chf) / cnt
    if opts.normalise:
        lo = score.masked_fill(unexpanded, math.inf).amin(-1, keepdim=True)
        hi = score.masked_fill(unexpanded, -math.inf).amax(-1, keepdim=True)
        rng = hi - lo
        ok = rng > 0
        score = torch.where(ok, (score - torch.where(ok, lo, 0.0)) / torch.where(ok, rng, 1.0), torch.zeros_like(score))
    if opts.two_cp != 0.0:
        tot = tj.sum(-1, keepdim=True).clamp(min=1.0)
        score = score + opts.two_cp * torch.sqrt(torch.log(tot) / tj)
    # max(dim) returns the first maximal index, as argmax (ties: lowest action), and is faster
    best = score.masked_fill(unexpanded, -math.inf).max(-1, keepdim=True).indices
    return ch.gather(2, best).squeeze(2)


def select(tree: Tree, ctx: SearchContext, scratch: Scratch, opts: SimOptions,
           levels: int | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Descend from the root with D-UCT until a node that can be expanded or has no children.

    Fixed trip of ``levels`` moves (default ``max_depth``; any bound on the depth of the
    deepest node is exact), trees that stopped keep their node.

    Returns:
        ``(leaf, path, do_expand)``: int64 ``[B]`` node reached; int64 ``[B, H]`` nodes of the
        path by depth, padded by repeating the leaf; bool ``[B]`` whether the leaf is
        expanded (it has untried feasible actions and the tree is not full).
    """
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    base = ctx.ar * N
    not_full = tree.num_nodes < N
    cur = torch.full((B,), ROOT_INDEX, dtype=torch.int64, device=base.device)
    cols = [cur]
    active = torch.ones(B, dtype=torch.bool, device=base.device)
    do_exp = torch.zeros_like(active)
    # one check per depth down to the deepest node; one at max_depth is never needed (no
    # feasible action, no child)
    for _ in range(H - 1 if levels is None else min(levels + 1, H - 1)):
        flat = base + cur
        can_exp = active & not_full & (flat_take(scratch.n_untried, flat) > 0)
        do_exp = do_exp | can_exp
        best = flat_take(scratch.best, flat)  # NO_NODE if no child
        go = active & ~can_exp & (best != NO_NODE)
        cur = torch.where(go, best, cur)
        cols.append(cur)
        active = go
    cols += [cur] * (H - len(cols))
    return cur, torch.stack(cols, 1), do_exp
