"""The prepared graph: :class:`PreparedGraph` (length-sorted walk tables, nibble and bitset
cover tables, a sink row ``V``) and :func:`build_prepared_graph`, computed once per graph.

V graph vertices, A max actions, D reward disks, W / W2 int64 words of packed disks, C max
disks per vertex.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm.functional.mcts.tree import Graph

__all__ = ["NIB_SHIFT", "PreparedGraph", "build_prepared_graph"]


class PreparedGraph(NamedTuple):
    """A :class:`Graph` with the tables the search derives from it, computed once
    (:func:`torchcomm.mcts.prepare_graph`). Row ``V`` of the walk and cover tables is a
    *sink* vertex: no actions, no disks."""

    graph: Graph
    succ0: Tensor  # [V, A] successors with NO_ACTION -> 0 (only read where feasible)
    len_nan: Tensor  # [V, A] edge lengths in the tree dtype, NaN where no edge
    walk_len: Tensor  # [V + 1, A] len_nan with each row sorted (stable, missing last); row V = sink
    walk_succ: Tensor  # [V + 1, A] successors in the same order; row V = sink
    cover_nib: Tensor  # [V + 1, W] int64 words of 8 nibble bytes (4 disks a byte); row V = sink
    vertex_disks: Tensor  # [V + 1, C] int64 disks of each vertex, padded with D (a dummy disk)
    cover_bits: Tensor  # [V + 1, W2] int64 plain bitset (bit d = disk d; half the words of cover_nib); row V = sink
    walk_inf: Tensor  # [V + 1, A] walk_len with inf (not NaN) where no edge: rows stay sorted (binary search)


NIB_SHIFT = (0, 1, 2, 3)  # bit k of a nibble <-> disk 4j + k


def build_prepared_graph(graph: Graph, dt: torch.dtype) -> PreparedGraph:
    """Tables of :class:`PreparedGraph` for ``graph`` (unchecked; one host sync for ``C``).

    Args:
        graph: ``succ [V, A]``, ``edge_len [V, A]``, ``vertex_cover [V, D]``.
        dt: float dtype of the trees.
    """
    dev = graph.succ.device
    V, D = graph.vertex_cover.shape
    D4 = max(1, -(-D // 32)) * 8  # nibble bytes, padded to whole int64 words
    # Rewards from nibble codes: covered disks are OR-ed as packed nibbles along the path,
    # then one table lookup per nibble replaces a [B, H, D] gather.
    cov = torch.zeros(V + 1, D4, 4, dtype=torch.uint8, device=dev)
    cov.view(V + 1, D4 * 4)[:V, :D] = graph.vertex_cover
    cover_nib = (cov[..., 0] | (cov[..., 1] << 1) | (cov[..., 2] << 2) | (cov[..., 3] << 3)).view(torch.int64)
    A = graph.succ.shape[1]
    has = graph.succ >= 0
    succ0 = graph.succ.clamp(min=0)
    len_nan = torch.where(has, graph.edge_len.to(dt), torch.full((), math.nan, dtype=dt, device=dev))
    key = torch.where(has, graph.edge_len.to(dt), torch.full((), math.inf, dtype=dt, device=dev))
    order = torch.sort(key, dim=1, stable=True).indices
    walk_succ = torch.full((V + 1, A), V, dtype=torch.int64, device=dev)
    walk_succ[:V] = succ0.gather(1, order)
    walk_len = torch.full((V + 1, A), math.nan, dtype=dt, device=dev)
    walk_len[:V] = len_nan.gather(1, order)
    # disks per vertex as padded index lists (for the informed rollout policies)
    C = max(1, int(graph.vertex_cover.sum(1).max())) if V and D else 1
    ar_d = torch.arange(D, device=dev)
    key_d = torch.where(graph.vertex_cover, ar_d, torch.full((), D, device=dev))
    vertex_disks = torch.full((V + 1, C), D, dtype=torch.int64, device=dev)
    if D:
        vertex_disks[:V] = torch.sort(key_d, dim=1).values[:, :C]
    # the same disks as a plain bitset: ORed along paths, then split into the nibbles of cover_nib
    W2 = -(-D4 // 16)
    bits = torch.zeros(V + 1, W2 * 64, dtype=torch.uint8, device=dev)
    bits[:V, :D] = graph.vertex_cover
    weights8 = (1 << torch.arange(8, device=dev, dtype=torch.int32)).to(torch.uint8)
    cover_bits = (bits.view(V + 1, W2 * 8, 8) * weights8).sum(-1, dtype=torch.uint8).view(torch.int64)
    walk_inf = torch.nan_to_num(walk_len, nan=math.inf)
    return PreparedGraph(graph, succ0, len_nan, walk_len, walk_succ, cover_nib, vertex_disks, cover_bits, walk_inf)
