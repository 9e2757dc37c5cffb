"""Expansion: :func:`expand` creates one child of each selected leaf (masked writes).

B trees, N nodes, A max actions, H max sequence length.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm.functional.mcts.context import Scratch, SearchContext, SimOptions
from torchcomm.functional.mcts.indexing import compare_count, flat_put, flat_take, pick_allowed, searchsorted_count
from torchcomm.functional.mcts.tree import NO_NODE, Tree

__all__ = ["expand"]


def expand(tree: Tree, ctx: SearchContext, scratch: Scratch, leaf: Tensor, path: Tensor, do_expand: Tensor,
           u: Tensor, opts: SimOptions, all_expand: bool = False) -> tuple[Tensor, Tensor]:
    """Create one child of ``leaf`` where ``do_expand`` (masked writes elsewhere).

    Args:
        leaf: int64 ``[B]`` nodes from :func:`select`.
        path: int64 ``[B, H]`` the selection path (leaf-padded).
        do_expand: bool ``[B]``.
        u: float ``[B]`` uniform numbers for the choice among untried actions.
        all_expand: static promise that ``do_expand`` is all True (plain writes, no masks;
            an eager caller knows it from one host read).

    Returns:
        ``(node, path)``: the node the rollout starts from (the new child, or the leaf) and
        the path with the new child appended (leaf-padded).
    """
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    md = H - 1
    base = ctx.ar * N
    pf = base + leaf
    pv = flat_take(tree.vertex, pf)
    pc = flat_take(tree.cost, pf)
    pd = flat_take(tree.depth, pf)
    bud = tree.budget
    ch = tree.children.view(B * N, A).index_select(0, pf)
    feas = (pc[:, None] + ctx.prep.len_nan.index_select(0, pv)) <= bud[:, None]
    untried = feas & (ch == NO_NODE)
    a = untried.long().argmax(-1) if opts.first else pick_allowed(untried, u)
    new = tree.num_nodes.clamp(max=N - 1)  # a harmless in-range target where not expanding
    nf = base + new
    ea = pv * A + a
    nv = flat_take(ctx.prep.succ0, ea)
    nc = pc + flat_take(ctx.prep.len_nan, ea)
    nd = pd + 1
    m = do_expand

    def put(x: Tensor, flat: Tensor, value: Tensor) -> None:
        flat_put(x, flat, value if all_expand else torch.where(m, value.to(x.dtype), flat_take(x, flat)))

    put(tree.vertex, nf, nv)
    put(tree.parent, nf, leaf)
    put(tree.action_from_parent, nf, a)
    put(tree.depth, nf, nd)
    put(tree.cost, nf, nc)
    put(tree.children, pf * A + a, new)
    # feasible actions of the new node: the within-budget prefix of its length-sorted row
    cap = bud.clamp(max=torch.finfo(bud.dtype).max)[:, None]
    count = searchsorted_count if not torch.compiler.is_compiling() else compare_count
    n_new = count(ctx.walk_inf.index_select(0, nv) + nc[:, None], cap)[:, 0] * (nd < md)
    put(scratch.n_untried, nf, n_new)
    put(scratch.n_untried, pf, flat_take(scratch.n_untried, pf) - 1)
    ar_h = torch.arange(H, device=leaf.device)
    if all_expand:
        scratch.max_depth.copy_(torch.maximum(scratch.max_depth, nd.max()))
        tree.num_nodes.add_(1)
        return new, torch.where(ar_h[None, :] > pd[:, None], new[:, None], path)
    scratch.max_depth.copy_(torch.maximum(scratch.max_depth, (nd * m).max()))
    tree.num_nodes.copy_(tree.num_nodes + m.long())
    node = torch.where(m, new, leaf)
    path = torch.where(m[:, None] & (ar_h[None, :] > pd[:, None]), new[:, None], path)
    return node, path
