"""Backup: :func:`backup` adds a simulation's reward to the edges of its path with the
D-UCT decay and recomputes the path nodes' cached choices.

B trees, N nodes, A max actions, H max sequence length.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm.functional.mcts.context import Scratch, SearchContext, SimOptions
from torchcomm.functional.mcts.indexing import flat_put, flat_take
from torchcomm.functional.mcts.selection import best_children
from torchcomm.functional.mcts.tree import Tree

__all__ = ["backup"]


def backup(tree: Tree, ctx: SearchContext, scratch: Scratch, path: Tensor, node: Tensor, reward: Tensor,
           opts: SimOptions, slots: int | None = None, all_edges: bool = False, compact: bool = False) -> None:
    """Add ``reward [B]`` to every edge of ``path [B, H]`` down to ``node [B]`` (D-UCT decay).

    Fixed trip over ``slots`` edge slots (default ``H - 1``; any bound on the path length
    is exact): slots past the path's end repeat its last edge
    with the same values (duplicate writes of equal values), and a path without edges writes
    back the old values. The D-UCT choices of the path's nodes are then recomputed.
    ``all_edges`` is a static promise that every path has an edge (plain writes, no masks).
    ``compact`` (eager only): list the paths' edges with one ``nonzero`` (a host sync) and
    update only those, no padding slots (the pre-#8 search's layout).
    """
    B, N, A = tree.children.shape
    H = path.shape[1]
    base = ctx.ar * N
    L = flat_take(tree.depth, base + node)  # edges on the path
    if compact:  # edges (tree, depth) of all paths, tree-major; a path's nodes are distinct
        d = torch.arange(H - 1 if slots is None else slots, device=path.device)[None, :]
        eb, ed = (d < L[:, None]).nonzero(as_tuple=True)
        ebN = eb * N
        at = eb * H + ed
        pf = ebN + flat_take(path, at)
        kf = ebN + flat_take(path, at + 1)
        n_p = flat_take(tree.n_visits, pf) + 1
        flat_put(tree.n_visits, pf, n_p)
        st = flat_take(tree.stamp, kf)
        decay = flat_take(ctx.gamma_pow, n_p - st)
        flat_put(tree.edge_count, kf, flat_take(tree.edge_count, kf) * decay + 1.0)
        flat_put(tree.edge_reward, kf, flat_take(tree.edge_reward, kf) * decay + flat_take(reward, eb))
        flat_put(tree.stamp, kf, n_p)
        flat_put(scratch.best, pf, best_children(tree, ctx, pf[None, :], opts, ebN[None, :])[0])
        return
    inc = L > 0
    d = torch.arange(H - 1 if slots is None else slots, device=path.device)[None, :]
    slot = torch.minimum(d, (L - 1).clamp(min=0)[:, None])
    pf = base[:, None] + path.gather(1, slot)
    kf = base[:, None] + path.gather(1, slot + 1)
    n_p = flat_take(tree.n_visits, pf) + inc[:, None].long()
    flat_put(tree.n_visits, pf, n_p)
    st = flat_take(tree.stamp, kf)
    decay = flat_take(ctx.gamma_pow, (n_p - st).clamp(min=0))
    cnt = flat_take(tree.edge_count, kf)
    rew = flat_take(tree.edge_reward, kf)
    if all_edges:
        flat_put(tree.edge_count, kf, cnt * decay + 1.0)
        flat_put(tree.edge_reward, kf, rew * decay + reward[:, None])
        flat_put(tree.stamp, kf, n_p)
    else:
        m = inc[:, None]
        flat_put(tree.edge_count, kf, torch.where(m, cnt * decay + 1.0, cnt))
        flat_put(tree.edge_reward, kf, torch.where(m, rew * decay + reward[:, None], rew))
        flat_put(tree.stamp, kf, torch.where(m, n_p, st))
    flat_put(scratch.best, pf, best_children(tree, ctx, pf, opts))
