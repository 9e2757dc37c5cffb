"""Tree state of the batched search: the sentinels, the padded :class:`Graph` and the
:class:`Tree` of ``[B, N]`` / ``[B, N, A]`` / ``[B, N, H]`` arrays (DESIGN §4, §6).

B trees, N preallocated nodes, A max actions per vertex, H max sequence length, V graph
vertices, D reward disks. The tree is created by :func:`torchcomm.mcts.init_tree`.
"""

from __future__ import annotations

from typing import NamedTuple

from torch import Tensor

__all__ = ["ROOT_INDEX", "NO_NODE", "NO_PARENT", "NO_ACTION", "NO_VERTEX", "UNVISITED", "UNKNOWN", "Graph", "Tree"]

ROOT_INDEX = 0  # node 0 of every tree is its root
NO_NODE = -1  # children[b, n, a]: action a of node n not expanded
NO_PARENT = NO_NODE  # parent of the root and of unused nodes
NO_ACTION = -1  # action_from_parent of the root and of unused nodes; graph.succ: no edge
NO_VERTEX = -1  # vertex of an unused node; padding of stored sequences and paths
UNVISITED = 0  # visit count / edge count of a node nobody has passed through yet
UNKNOWN = -1  # n_untried of a node whose feasible actions were not counted yet (a fresh root)


class Graph(NamedTuple):
    """A directed graph as padded tensors.

    Attributes:
        succ: int64 ``[V, A]`` successor vertex of each action, ``NO_ACTION`` (-1) = no action.
        edge_len: float ``[V, A]`` edge length, ``inf`` where there is no action.
        vertex_cover: bool ``[V, D]`` reward disks collected by visiting the vertex.
    """

    succ: Tensor  # [V, A] int64, NO_ACTION = none
    edge_len: Tensor  # [V, A] float, inf = none
    vertex_cover: Tensor  # [V, D] bool


class Tree(NamedTuple):
    """A batch of ``B`` search trees with ``N`` preallocated nodes each.

    Node ``n`` is created at simulation ``n`` (``ROOT_INDEX`` = 0 is the root). Per-edge
    statistics (``edge_count``, ``edge_reward``, ``stamp``) describe the edge from a node's
    parent into it and are stored on the child node.
    """

    vertex: Tensor  # [B, N] int64 graph vertex of the node, NO_VERTEX = unused
    parent: Tensor  # [B, N] int64 parent node, NO_PARENT for the root / unused
    action_from_parent: Tensor  # [B, N] int64 action taken at the parent, NO_ACTION root/unused
    depth: Tensor  # [B, N] int64 number of edges from the root
    cost: Tensor  # [B, N] float path length from the root
    children: Tensor  # [B, N, A] int64 child node per action, NO_NODE = not expanded
    edge_count: Tensor  # [B, N] float discounted visit count, valid as of `stamp`
    edge_reward: Tensor  # [B, N] float discounted reward sum, valid as of `stamp`
    n_visits: Tensor  # [B, N] int64 visits of the node as a parent (its n_p)
    stamp: Tensor  # [B, N] int64 parent's n_p when the edge stats were last updated
    rollout: Tensor  # [B, N, H] int64 full vertex sequence (root first) made at expansion, NO_VERTEX pad
    num_nodes: Tensor  # [B] int64 nodes in use
    budget: Tensor  # [B] float path-length budget
    n_untried: Tensor  # [B, N] int64 feasible actions not expanded yet (UNKNOWN for a fresh root)
    best: Tensor  # [B, N] int64 cached D-UCT choice of each node, NO_NODE if it has no child
    cache_key: Tensor  # [B, 3] float64 (gamma, 2 c_p, normalise) `best` was computed with; -1 = none
