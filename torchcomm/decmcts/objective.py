"""The trial-aware objective of Dec-MCTS: per-trial coverage weights, stacked worlds, plan reward.

Shape letters (DESIGN.md §4): ``E`` trials, ``R`` robots, ``K`` candidates, ``D`` reward
disks, ``V`` graph vertices, ``A`` max actions.

Worlds that differ per trial are stacked as **one disjoint graph** (:func:`stack_graphs`):
trial ``e``'s vertex ``v`` is ``e*V + v`` (``V`` padded to the largest world, ``A`` to the
largest out-degree); disks keep their per-trial index ``d < D``, and the per-tree
``value_weights [B, D]`` say what disk ``d`` is worth in that tree's trial.
:class:`TrialCoverage` is the coverage objective with per-trial weights ``[E, D]`` (the
library's :class:`Coverage` broadcasts its weights against the batch of each call, which for
per-trial weights lines ``E`` up with the view dim; this subclass aligns them with the trial
dim of ``cover``).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

from torchcomm._checks import check_tensor
from torchcomm.mcts import Graph
from torchcomm.objectives import Coverage

__all__ = ["TrialCoverage", "stack_graphs", "plan_reward"]


class TrialCoverage(Coverage):
    """:class:`~torchcomm.objectives.Coverage` that insists on per-trial disk weights ``[E, D]``
    (``Coverage`` aligns them with the trial dim of ``cover``).

    The context ``cover`` of every call must have the trial dim ``E`` first:
    ``[E, R, K, D]`` (one robot's own candidates) or ``[E, R, R, K, D]`` (copies, observer
    dim second). ``q``'s batch right-aligns with ``cover``'s batch as usual, so extra
    leading dims of ``q`` (e.g. the horizon of the planner's predictions) are fine.

    Args:
        weights: ``[E, D]`` non-negative disk weights per trial (``[D]`` is one trial).
        normalize: divide each trial's weights by its total (utilities in ``[0, 1]``).

    Example:
        >>> cov = TrialCoverage(torch.tensor([[1.0, 3.0], [1.0, 1.0]]))
        >>> q = torch.ones(2, 1, 1)                      # 2 trials, 1 robot, 1 candidate
        >>> cover = torch.tensor([True, False]).expand(2, 1, 1, 2)
        >>> cov.expected_global(q, cover)
        tensor([0.2500, 0.5000])
    """

    def __init__(self, weights: Tensor, normalize: bool = True):
        check_tensor("weights", weights, min_dim=1, floating=True)
        if weights.dim() == 1:
            weights = weights.unsqueeze(0)
        if weights.dim() != 2:
            raise ValueError(f"weights: expected shape [E, D], got {tuple(weights.shape)}")
        super().__init__(weights, normalize=normalize)

    def __repr__(self) -> str:
        E, D = self.weights.shape
        return f"TrialCoverage(E={E}, D={D}, normalize={self.normalize})"


def stack_graphs(succs: Sequence[Tensor], edge_lens: Sequence[Tensor], covers: Sequence[Tensor]) -> tuple[Graph, int]:
    """Stack per-trial graphs into one disjoint :class:`~torchcomm.mcts.Graph`.

    Trial ``e``'s vertex ``v`` becomes ``e * V + v`` with ``V`` the largest vertex count
    (smaller worlds get isolated padding vertices); actions are padded to the largest
    out-degree ``A``; disks keep their per-trial index (``D`` = the largest disk count).

    Args:
        succs: ``E`` int64 ``[V_e, A_e]`` successor tables (``-1`` = no action).
        edge_lens: ``E`` float ``[V_e, A_e]`` edge lengths (``inf`` where none).
        covers: ``E`` bool ``[V_e, D_e]`` vertex covers.

    Returns:
        ``(graph, V)``: the stacked graph (``[E*V, A]``, ``[E*V, D]``) and the vertex offset
        per trial.
    """
    E = len(succs)
    if not (E == len(edge_lens) == len(covers)) or E == 0:
        raise ValueError(f"succs/edge_lens/covers: expected the same number >= 1 of trials, got {len(succs)}, {len(edge_lens)}, {len(covers)}")
    V = max(s.shape[0] for s in succs)
    A = max(s.shape[1] for s in succs)
    D = max(c.shape[1] for c in covers)
    dt, dev = edge_lens[0].dtype, succs[0].device
    succ = torch.full((E, V, A), -1, dtype=torch.int64, device=dev)
    elen = torch.full((E, V, A), math.inf, dtype=dt, device=dev)
    cov = torch.zeros((E, V, D), dtype=torch.bool, device=dev)
    for e, (s, ln, c) in enumerate(zip(succs, edge_lens, covers)):
        v, a = s.shape
        succ[e, :v, :a] = torch.where(s >= 0, s + e * V, s)
        elen[e, :v, :a] = ln
        cov[e, :v, : c.shape[1]] = c
    return Graph(succ.view(E * V, A), elen.view(E * V, A), cov.view(E * V, D)), V


def plan_reward(q: Tensor, cover: Tensor, weights: Tensor) -> Tensor:
    """Total weight covered by the union of every robot's argmax plan, as a fraction.

    Args:
        q: ``[E, R, K]``.
        cover: bool ``[E, R, K, D]``.
        weights: ``[E, D]`` raw disk weights.

    Returns:
        ``[E]`` fraction of the total weight covered by ``argmax_k q^i[k]`` of all robots.
    """
    k = q.argmax(-1)  # [E, R]
    c = cover.gather(2, k[..., None, None].expand(*k.shape, 1, cover.shape[-1])).squeeze(2)  # [E, R, D]
    covered = c.any(1).to(weights.dtype)
    return (covered * weights).sum(-1) / weights.sum(-1)
