"""The per-call :class:`~torchcomm.functional.mcts.context.Scratch`: :func:`make_scratch`
(untried-action counts and D-UCT choices of every node) and :func:`tree_scratch` (the copy
cached in the tree, recomputed when the D-UCT key changes).

B trees, N nodes, M nodes in use, A max actions.
"""

from __future__ import annotations

import torch

from torchcomm.functional.mcts.context import Scratch, SearchContext, SimOptions
from torchcomm.functional.mcts.graph import PreparedGraph
from torchcomm.functional.mcts.selection import best_children
from torchcomm.functional.mcts.tree import NO_NODE, ROOT_INDEX, UNKNOWN, Tree

__all__ = ["make_scratch", "tree_scratch"]


def make_scratch(tree: Tree, prep: PreparedGraph, ctx: SearchContext, opts: SimOptions,
                 upto: int | None = None) -> Scratch:
    """Untried-action counts and D-UCT choices of every node (``O(B N A)``, once per call).

    Args:
        tree: the trees.
        prep: the prepared graph.
        ctx: the call's constants.
        opts: the static options (the D-UCT variant).
        upto: static bound on the nodes in use (``>= num_nodes`` of every tree): only the
            first ``upto`` nodes are computed (``[B, upto]`` results); default ``N``.
    """
    B, N, A = tree.children.shape
    M = N if upto is None else upto
    md = tree.rollout.shape[-1] - 1
    used = torch.arange(M, device=tree.vertex.device)[None, :] < tree.num_nodes[:, None]
    v = tree.vertex[:, :M].clamp(min=0)
    feas = (tree.cost[:, :M, None] + prep.len_nan[v]) <= tree.budget[:, None, None]  # [B, M, A]
    feas &= (tree.depth[:, :M] < md)[..., None] & used[..., None]
    n_untried = (feas & (tree.children[:, :M] == NO_NODE)).sum(-1)
    nodes = (ctx.ar * N)[:, None] + torch.arange(M, device=v.device)[None, :]
    return Scratch(n_untried, best_children(tree, ctx, nodes, opts), tree.depth.max())


def tree_scratch(tree: Tree, prep: PreparedGraph, ctx: SearchContext, opts: SimOptions, gamma: float) -> Scratch:
    """The :class:`Scratch` stored in the tree (its ``n_untried`` and ``best``, updated in place).

    The cached D-UCT choices stay valid between calls (they depend on the tree's statistics
    only); they are recomputed (``O(B M A)``, ``M`` nodes in use) when ``gamma``, ``c_p`` or the normalisation
    differ from the tree's ``cache_key`` (one host comparison). A fresh root's untried count
    is filled in (``O(B A)``).
    """
    key = torch.tensor([float(gamma), float(opts.two_cp), float(opts.normalise)], dtype=torch.float64,
                       device=tree.cache_key.device).expand_as(tree.cache_key)
    if not torch.equal(tree.cache_key, key):
        # nodes not in use yet keep their values: expand sets both when it creates a node
        M = int(tree.num_nodes.max())
        fresh = make_scratch(tree, prep, ctx, opts, M)
        tree.n_untried[:, :M] = fresh.n_untried
        tree.best[:, :M] = fresh.best
        tree.cache_key.copy_(key)
    else:
        B, N, A = tree.children.shape
        md = tree.rollout.shape[-1] - 1
        root = tree.vertex[:, ROOT_INDEX]
        feas = (prep.len_nan.index_select(0, root) <= tree.budget[:, None]) & (md > 0)
        count = (feas & (tree.children[:, ROOT_INDEX] == NO_NODE)).sum(-1)
        nu = tree.n_untried[:, ROOT_INDEX]
        tree.n_untried[:, ROOT_INDEX] = torch.where(nu == UNKNOWN, count, nu)
    return Scratch(tree.n_untried, tree.best, tree.depth.max())
