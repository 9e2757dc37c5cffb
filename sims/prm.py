"""The Dubins probabilistic roadmap of an information-gathering world: free space, collision-free
Dubins edges, dead-end pruning, the padded successor tables and the disks each vertex sees.

The steps :func:`sims.info_world.make_world` composes (DESIGN.md §3 B). Every function is
deterministic given its inputs (randomness only through an explicit ``torch.Generator``) and
works on the CPU tensors of world generation.

Shape letters: ``V`` vertices, ``A`` max out-degree (actions), ``D`` disks, ``O`` obstacles,
``S`` samples along a path.

Example:
    >>> import torch
    >>> obstacles = torch.tensor([[4.0, 4.0, 6.0, 6.0]])
    >>> free_points(torch.tensor([[5.0, 5.0], [1.0, 1.0], [11.0, 1.0]]), obstacles, 10.0, 10.0).tolist()
    [False, True, False]
    >>> succ, edge_len = pad_successors(3, torch.tensor([0, 0, 1]), torch.tensor([2, 1, 2]),
    ...                                 torch.tensor([2.0, 1.0, 3.0]), None)
    >>> succ.tolist(), flat_edges(succ)[1].tolist()
    ([[1, 2], [2, -1], [-1, -1]], [1, 2, 2])
    >>> dead_ends(3, *flat_edges(succ)).tolist()   # every walk ends at vertex 2
    [True, True, True]
"""

from __future__ import annotations

import math

import networkx as nx
import torch
from torch import Tensor

from sims.world_types import WorldConfig
from torchcomm import dubins

__all__ = ["free_points", "sample_free", "dubins_edges", "dead_ends", "pad_successors", "successor_graph",
           "disk_cover", "flat_edges"]


def free_points(xy: Tensor, obstacles: Tensor, width: float, height: float, margin: float = 0.0) -> Tensor:
    """Whether points are inside the workspace and outside every (inflated) obstacle.

    Args:
        xy: ``[..., 2]`` points.
        obstacles: ``[O, 4]`` rectangles ``(x_min, y_min, x_max, y_max)``.
        width: workspace extent in x (the workspace is ``[0, width] x [0, height]``).
        height: workspace extent in y.
        margin: obstacles grow and the workspace shrinks by this much.

    Returns:
        ``bool [...]``, True where the point is free.
    """
    x, y = xy[..., 0], xy[..., 1]
    ok = (x >= margin) & (x <= width - margin) & (y >= margin) & (y <= height - margin)
    if obstacles.shape[0]:
        o = obstacles.to(xy.dtype)
        xs, ys = x.unsqueeze(-1), y.unsqueeze(-1)
        inside = (xs > o[:, 0] - margin) & (xs < o[:, 2] + margin) & (ys > o[:, 1] - margin) & (ys < o[:, 3] + margin)
        ok = ok & ~inside.any(-1)
    return ok


def sample_free(n: int, cfg: WorldConfig, obstacles: Tensor, g: torch.Generator) -> Tensor:
    """``[n, 3]`` random free configurations (float64, values exactly representable in float32)."""
    margin = cfg.collision_step / 2
    out = []
    have = 0
    for _ in range(1000):
        m = max(2 * (n - have), 16)
        c = torch.rand(m, 3, generator=g, dtype=torch.float64)
        c = c * torch.tensor([cfg.width, cfg.height, 2 * math.pi], dtype=torch.float64)
        c[:, 2] -= math.pi
        c = c.float().double()  # so the float32 world re-derives exactly the checked edges
        c = c[free_points(c[:, :2], obstacles, cfg.width, cfg.height, margin)]
        out.append(c)
        have += c.shape[0]
        if have >= n:
            return torch.cat(out)[:n]
    raise ValueError("obstacles: the free space is too small to sample configurations in; use fewer/smaller obstacles")


def dubins_edges(vertices: Tensor, cfg: WorldConfig, obstacles: Tensor, changed: Tensor | None = None, chunk: int = 40000):
    """Collision-free short Dubins edges ``(src, dst, length)`` among ``vertices [V, 3]``.

    With ``changed`` (``bool [V]``), only pairs with an endpoint in it are considered.
    """
    xy = vertices[:, :2]
    close = torch.cdist(xy, xy) < cfg.connection_radius
    close.fill_diagonal_(False)
    if changed is not None:
        close &= changed.unsqueeze(0) | changed.unsqueeze(1)
    src, dst = close.nonzero(as_tuple=True)
    cap = cfg.max_edge_length
    num = int(math.ceil(cap / cfg.collision_step)) + 1  # spacing <= collision_step for every kept edge
    margin = cfg.collision_step / 2  # a curve point is within spacing/2 of a sample
    keep_s, keep_d, keep_l = [], [], []
    for i in range(0, src.numel(), chunk):
        s, d = src[i : i + chunk], dst[i : i + chunk]
        path = dubins.shortest_path(vertices[s], vertices[d], cfg.turning_radius)
        short = path.length < cap
        s, d = s[short], d[short]
        path = dubins.DubinsPath(path.length[short], path.word[short], path.segments[short])
        pts = dubins.sample(vertices[s], vertices[d], cfg.turning_radius, path, num=num)
        ok = free_points(pts[..., :2], obstacles, cfg.width, cfg.height, margin).all(-1)
        keep_s.append(s[ok]), keep_d.append(d[ok]), keep_l.append(path.length[ok])
    if not keep_s:
        e = torch.zeros(0, dtype=torch.int64)
        return e, e.clone(), torch.zeros(0, dtype=vertices.dtype)
    return torch.cat(keep_s), torch.cat(keep_d), torch.cat(keep_l)


def dead_ends(num: int, src: Tensor, dst: Tensor) -> Tensor:
    """``bool [V]``: vertices from which every walk ends in a vertex without out-edges."""
    alive = torch.ones(num, dtype=torch.bool)
    while True:
        live = alive[src] & alive[dst]
        outdeg = torch.zeros(num, dtype=torch.int64).index_add_(0, src[live], torch.ones_like(src[live]))
        dead = alive & (outdeg == 0)
        if not bool(dead.any()):
            return ~alive
        alive &= ~dead


def pad_successors(num: int, src: Tensor, dst: Tensor, length: Tensor, max_degree: int | None):
    """Padded ``succ [V, A]`` and ``edge_len [V, A]``, each row sorted by length."""
    order = torch.argsort(length, stable=True)
    order = order[torch.argsort(src[order], stable=True)]  # by src, then by length
    src, dst, length = src[order], dst[order], length[order]
    deg = torch.bincount(src, minlength=num)
    first = torch.cumsum(deg, 0) - deg
    rank = torch.arange(src.numel()) - first[src]
    if max_degree is not None:
        keep = rank < max_degree
        src, dst, length, rank = src[keep], dst[keep], length[keep], rank[keep]
    width = int(rank.max()) + 1 if rank.numel() else 1
    succ = torch.full((num, width), -1, dtype=torch.int64)
    edge_len = torch.full((num, width), math.inf, dtype=torch.float32)
    succ[src, rank] = dst
    edge_len[src, rank] = length.float()
    return succ, edge_len


def successor_graph(num: int, succ: Tensor, edge_len: Tensor) -> nx.DiGraph:
    """networkx DiGraph on ``0..num-1`` of the padded ``succ [V, A]`` / ``edge_len [V, A]``
    (edge attribute ``length``)."""
    g = nx.DiGraph()
    g.add_nodes_from(range(num))
    src, col = (succ >= 0).nonzero(as_tuple=True)
    g.add_weighted_edges_from(
        zip(src.tolist(), succ[src, col].tolist(), edge_len[src, col].tolist()), weight="length"
    )
    return g


def disk_cover(vertices: Tensor, disk_xy: Tensor, radius: float) -> Tensor:
    """``bool [V, D]``: vertex ``v`` (``vertices [V, 3]``) lies in disk ``d`` (``disk_xy [D, 2]``,
    the common ``radius``), compared in float64."""
    return torch.cdist(vertices[:, :2].double(), disk_xy.double()) <= radius


def flat_edges(succ: Tensor) -> tuple[Tensor, Tensor]:
    """``(src, dst)`` int64 ``[n]``: the edges of the padded ``succ [V, A]``, row by row."""
    src, col = (succ >= 0).nonzero(as_tuple=True)
    return src, succ[src, col]
