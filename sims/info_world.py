"""Information-gathering world generation: a Dubins PRM with obstacles and weighted reward disks.

DESIGN.md §3 B. ``R`` robots drive forward-only Dubins cars of a fixed turning radius over a
probabilistic roadmap of ``V`` configurations ``(x, y, heading)`` in a rectangular workspace
with axis-aligned rectangular obstacles. A directed edge ``u -> v`` is the shortest Dubins
path from ``u`` to ``v`` (directed: it depends on both headings), kept when it is short and
collision-free. ``D`` reward disks with weights lie in the workspace; a robot collects disk
``d`` by visiting a vertex that lies inside the disk (sensing radius = disk radius). Each
robot has a path-length budget; the team objective is the total weight of collected disks.

Shape letters: ``V`` vertices, ``A`` max out-degree (actions), ``D`` disks, ``R`` robots,
``O`` obstacles, ``H`` max sequence length, ``S`` samples along a path.

This module generates worlds (:func:`make_world`) and holds the paper protocol's environment;
the parts live beside it, each re-exported here as the same object: the config and data types
in :mod:`sims.world_types`, the roadmap steps in :mod:`sims.prm`, world files in
:mod:`sims.world_io`, drawing in :mod:`sims.world_plot`.

Example:
    >>> cfg = WorldConfig(width=40.0, height=40.0, num_obstacles=2, num_vertices=150,
    ...                   num_disks=10, num_robots=3, budget=30.0, min_reachable=10)
    >>> world = make_world(cfg, seed=0)
    >>> world.vertices.shape, world.vertex_cover.shape, world.starts.shape
    (torch.Size([150, 3]), torch.Size([150, 10]), torch.Size([3]))
    >>> bool((world.succ[:, 0] >= 0).all())  # every vertex has an outgoing edge
    True
"""

from __future__ import annotations

import math

import networkx as nx
import torch

from sims.prm import (dead_ends, disk_cover, dubins_edges, flat_edges, free_points, pad_successors, sample_free,
                      successor_graph)
from sims.world_io import WORLD_TENSORS, load_world, save_world
from sims.world_plot import edge_curves, path_lists, plot_world
from sims.world_types import World, WorldConfig, check_int, check_number

__all__ = ["WorldConfig", "World", "make_world", "save_world", "load_world", "plot_world", "free_points",
           "PAPER_WORLD", "PAPER_SEED", "paper_world"]


def make_world(cfg: WorldConfig, seed: int) -> World:
    """Generate a world, deterministically from ``seed`` (local generator, no global RNG).

    Steps: obstacles; ``V`` free configurations; candidate pairs closer than
    ``connection_radius``; their shortest Dubins paths in one batch; keep those shorter than
    ``max_edge_length`` whose samples (spacing <= ``collision_step``) stay at least
    ``collision_step / 2`` from obstacles and walls, so the whole curve is collision-free;
    vertices from which every walk dead-ends are re-drawn until every vertex has an
    out-edge; disks are re-drawn until each contains a vertex; starts are distinct vertices
    near random points of the start square (side ``start_spread`` of the map, centred at
    ``(start_x, start_y)``; the last ``isolated_robots`` robots anywhere at least
    ``isolation_distance`` from its centre) that reach ``min_reachable`` vertices within the
    budget.

    Args:
        cfg: the world's choices.
        seed: integer seed.

    Returns:
        The World.

    Raises:
        ValueError: when the config cannot produce a valid world (e.g. too dense obstacles).
    """
    if not isinstance(cfg, WorldConfig):
        raise ValueError(f"cfg: expected a WorldConfig, got {type(cfg).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed: expected an int, got {seed!r}")
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64

    # Obstacles: centres uniform in the workspace, sides uniform in [min, max].
    o = cfg.num_obstacles
    centre = torch.rand(o, 2, generator=g, dtype=f64) * torch.tensor([cfg.width, cfg.height], dtype=f64)
    side = cfg.obstacle_min + torch.rand(o, 2, generator=g, dtype=f64) * (cfg.obstacle_max - cfg.obstacle_min)
    obstacles = torch.cat([centre - side / 2, centre + side / 2], -1).float().double()

    # Vertices and edges; re-draw dead ends (edges touching them are rebuilt).
    V = cfg.num_vertices
    vertices = sample_free(V, cfg, obstacles, g)
    src, dst, length = dubins_edges(vertices, cfg, obstacles)
    for _ in range(200):
        dead = dead_ends(V, src, dst)
        if not bool(dead.any()):
            break
        keep = ~(dead[src] | dead[dst])
        vertices[dead] = sample_free(int(dead.sum()), cfg, obstacles, g)
        s2, d2, l2 = dubins_edges(vertices, cfg, obstacles, changed=dead)
        src, dst, length = torch.cat([src[keep], s2]), torch.cat([dst[keep], d2]), torch.cat([length[keep], l2])
    else:
        raise ValueError(
            "num_vertices: could not give every vertex an outgoing edge; use more vertices, "
            "a larger connection_radius or fewer obstacles"
        )
    succ, edge_len = pad_successors(V, src, dst, length, cfg.max_degree)
    if cfg.max_degree is not None and bool(dead_ends(V, *flat_edges(succ)).any()):
        raise ValueError(f"max_degree: {cfg.max_degree} leaves vertices without a way on; use a larger one")
    graph = successor_graph(V, succ, edge_len)

    # Reward disks: uniform centres, re-drawn until each contains at least one vertex.
    D = cfg.num_disks
    disk_xy = torch.empty(D, 2, dtype=f64)
    todo = torch.ones(D, dtype=torch.bool)
    scale = torch.tensor([cfg.width, cfg.height], dtype=f64)
    for _ in range(1000):
        n = int(todo.sum())
        if n == 0:
            break
        disk_xy[todo] = (torch.rand(n, 2, generator=g, dtype=f64) * scale).float().double()
        todo = ~disk_cover(vertices, disk_xy, cfg.disk_radius).any(0)
    else:
        raise ValueError("disk_radius: could not place disks visible from a vertex; use a larger radius")
    weights = cfg.weight_min + torch.rand(D, generator=g, dtype=f64) * (cfg.weight_max - cfg.weight_min)

    # Starts: nearest unused vertex to a random point of the start square, if it reaches
    # enough of the graph within the budget. The last `isolated_robots` robots draw their
    # point anywhere on the map, at least `isolation_distance` from the square's centre.
    # (The centred square keeps today's arithmetic, so default worlds stay bit-identical.)
    def corner(c):
        return (1 - cfg.start_spread) / 2 if c == 0.5 else c - cfg.start_spread / 2

    lo = torch.tensor([corner(cfg.start_x), corner(cfg.start_y)], dtype=f64)
    centre = torch.tensor([cfg.start_x, cfg.start_y], dtype=f64) * scale
    starts: list[int] = []
    used = torch.zeros(V, dtype=torch.bool)
    for _ in range(100 * cfg.num_robots):
        if len(starts) == cfg.num_robots:
            break
        if len(starts) >= cfg.num_robots - cfg.isolated_robots:
            p = torch.rand(2, generator=g, dtype=f64) * scale
            if float((p - centre).norm()) < cfg.isolation_distance:
                continue
        else:
            p = (lo + cfg.start_spread * torch.rand(2, generator=g, dtype=f64)) * scale
        dist = (vertices[:, :2] - p).norm(dim=-1)
        dist[used] = math.inf
        v = int(dist.argmin())
        used[v] = True
        reach = nx.single_source_dijkstra_path_length(graph, v, cutoff=cfg.budget, weight="length")
        if len(reach) >= cfg.min_reachable:
            starts.append(v)
    else:
        if len(starts) < cfg.num_robots:
            raise ValueError(
                f"min_reachable: found only {len(starts)} of {cfg.num_robots} starts reaching "
                f"{cfg.min_reachable} vertices within the budget; lower it or raise budget"
                + (f" (or lower isolation_distance, {cfg.isolation_distance})" if cfg.isolated_robots else "")
            )

    return World(
        config=cfg,
        seed=seed,
        vertices=vertices.float(),
        obstacles=obstacles.float(),
        graph=graph,
        succ=succ,
        edge_len=edge_len,
        vertex_cover=disk_cover(vertices, disk_xy, cfg.disk_radius),
        disk_xy=disk_xy.float(),
        disk_radius=float(cfg.disk_radius),
        weights=weights.float(),
        starts=torch.tensor(starts, dtype=torch.int64),
        budget=float(cfg.budget),
    )


#: The one environment of the paper protocol (issue #8; in the spirit of the paper's Fig. 3):
#: the default world (1000-vertex PRM, 8 obstacles, 100 weighted disks, budget 60) with 7
#: robots starting in a square of 8% of the map side around the centre and robot 7 anywhere
#: at least 45 from the centre. Chosen by ``scripts/select_paper_world.py scan`` as the first
#: seed meeting thresholds fixed before the scan (docs/paper_world.md): every disk visible,
#: strongest pair overlap >= 0.9 (robots 2, 4: 0.975), most isolated robot's mean overlap
#: <= 0.5 (robot 7: 0.35), independent / centralised <= 0.5 at beam width 8192
#: (33.5% / 69.1% = 0.49).
PAPER_WORLD = WorldConfig(start_spread=0.08, isolated_robots=1, isolation_distance=45.0)
#: Seed of :data:`PAPER_WORLD` (seeds 0-3 fail the coupling threshold at width 8192).
PAPER_SEED = 4


def paper_world() -> World:
    """The paper protocol's one environment: ``make_world(PAPER_WORLD, PAPER_SEED)``."""
    return make_world(PAPER_WORLD, PAPER_SEED)
