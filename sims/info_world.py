"""Information-gathering world: a Dubins PRM with obstacles and weighted reward disks.

DESIGN.md §3 B. ``R`` robots drive forward-only Dubins cars of a fixed turning radius over a
probabilistic roadmap of ``V`` configurations ``(x, y, heading)`` in a rectangular workspace
with axis-aligned rectangular obstacles. A directed edge ``u -> v`` is the shortest Dubins
path from ``u`` to ``v`` (directed: it depends on both headings), kept when it is short and
collision-free. ``D`` reward disks with weights lie in the workspace; a robot collects disk
``d`` by visiting a vertex that lies inside the disk (sensing radius = disk radius). Each
robot has a path-length budget; the team objective is the total weight of collected disks.

Shape letters: ``V`` vertices, ``A`` max out-degree (actions), ``D`` disks, ``R`` robots,
``O`` obstacles, ``H`` max sequence length, ``S`` samples along a path.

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

import dataclasses
import json
import math
from dataclasses import dataclass

import networkx as nx
import torch
from torch import Tensor

from torchcomm import dubins

__all__ = ["WorldConfig", "World", "make_world", "save_world", "load_world", "plot_world", "free_points",
           "PAPER_WORLD", "PAPER_SEED", "paper_world"]


@dataclass(frozen=True)
class WorldConfig:
    """Choices of the information-gathering world (DESIGN.md §3 B leaves them open).

    The defaults make coordination matter: starts are drawn in the central part of the map,
    a few edges apart, and the budget lets each robot reach far past its neighbours' starts,
    so neighbouring robots' reachable regions overlap and, planning alone, they head for the
    same heavy disks.
    """

    width: float = 100.0  # workspace extent in x (distance units)
    height: float = 100.0  # workspace extent in y
    num_obstacles: int = 8  # axis-aligned rectangles, placed uniformly (may overlap each other)
    obstacle_min: float = 6.0  # smallest rectangle side
    obstacle_max: float = 16.0  # largest rectangle side
    num_vertices: int = 1000  # PRM configurations (x, y, heading), collision-free
    connection_radius: float = 10.0  # candidate edge if the Euclidean distance is below this
    max_edge_factor: float = 1.5  # ... and the Dubins length below factor * connection_radius
    turning_radius: float = 2.0  # Dubins minimum turning radius of every robot
    collision_step: float = 0.5  # max spacing of collision samples; obstacles inflated by half of it
    max_degree: int | None = None  # keep only the shortest out-edges per vertex (None: keep all)
    num_disks: int = 100  # reward disks, each visible from at least one vertex
    disk_radius: float = 5.0  # a vertex inside a disk collects it (sensing radius = disk radius)
    weight_min: float = 1.0  # disk weights are uniform in [weight_min, weight_max] ...
    weight_max: float = 10.0  # ... so a few heavy disks attract every nearby robot
    num_robots: int = 8  # team size R
    budget: float = 60.0  # path length per robot: about 5 edges, far past a neighbour's start
    start_spread: float = 0.6  # starts drawn in the central square of this fraction of the map
    min_reachable: int = 50  # a start must reach at least this many vertices within the budget
    start_x: float = 0.5  # centre of the start square, as a fraction of the width ...
    start_y: float = 0.5  # ... and of the height (0.5, 0.5: the map centre)
    isolated_robots: int = 0  # the last this-many robots start anywhere on the map ...
    isolation_distance: float = 0.0  # ... at least this far from the start square's centre

    def __post_init__(self) -> None:
        for name in ("width", "height", "obstacle_min", "obstacle_max", "connection_radius",
                     "max_edge_factor", "turning_radius", "collision_step", "disk_radius",
                     "weight_max", "budget", "start_spread"):
            _positive(name, getattr(self, name))
        _positive("weight_min", self.weight_min, allow_zero=True)
        for name, minimum in (("num_obstacles", 0), ("num_vertices", 2), ("num_disks", 1),
                              ("num_robots", 1), ("min_reachable", 1)):
            _int(name, getattr(self, name), minimum)
        if self.max_degree is not None:
            _int("max_degree", self.max_degree, 1)
        if self.obstacle_min > self.obstacle_max:
            raise ValueError(f"obstacle_min: expected <= obstacle_max ({self.obstacle_max}), got {self.obstacle_min}")
        if self.weight_min > self.weight_max:
            raise ValueError(f"weight_min: expected <= weight_max ({self.weight_max}), got {self.weight_min}")
        if self.start_spread > 1:
            raise ValueError(f"start_spread: expected a fraction in (0, 1], got {self.start_spread}")
        for name in ("start_x", "start_y"):
            v = getattr(self, name)
            _positive(name, v, allow_zero=True)
            if v > 1:
                raise ValueError(f"{name}: expected a fraction in [0, 1], got {v}")
        _int("isolated_robots", self.isolated_robots, 0)
        if self.isolated_robots > self.num_robots:
            raise ValueError(f"isolated_robots: expected <= num_robots ({self.num_robots}), got {self.isolated_robots}")
        _positive("isolation_distance", self.isolation_distance, allow_zero=True)
        cx, cy = self.start_x * self.width, self.start_y * self.height
        far = max(math.hypot(x - cx, y - cy) for x in (0, self.width) for y in (0, self.height))
        if self.isolated_robots and self.isolation_distance >= far:
            raise ValueError(f"isolation_distance: expected < {far:.4g} (the farthest corner from the start "
                             f"square's centre), got {self.isolation_distance}")
        if self.num_robots > self.num_vertices:
            raise ValueError(f"num_robots: expected <= num_vertices ({self.num_vertices}), got {self.num_robots}")
        if self.min_reachable > self.num_vertices:
            raise ValueError(f"min_reachable: expected <= num_vertices ({self.num_vertices}), got {self.min_reachable}")
        if self.max_edge_factor < 1:
            raise ValueError(f"max_edge_factor: expected >= 1 (a Dubins path is never shorter than the distance), got {self.max_edge_factor}")

    @property
    def max_edge_length(self) -> float:
        """Longest Dubins edge kept."""
        return self.max_edge_factor * self.connection_radius


def _positive(name, v, allow_zero=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or math.isinf(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name}: expected a finite number {'>= 0' if allow_zero else '> 0'}, got {v!r}")


def _int(name, v, minimum):
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise ValueError(f"{name}: expected an int >= {minimum}, got {v!r}")


@dataclass
class World:
    """One generated world. Tensors are float32 / int64 on the CPU.

    Attributes:
        config: the WorldConfig it was made from.
        seed: the seed it was made from.
        vertices: ``[V, 3]`` PRM configurations ``(x, y, heading)``.
        obstacles: ``[O, 4]`` rectangles ``(x_min, y_min, x_max, y_max)``.
        graph: networkx DiGraph on ``0..V-1``, edge attribute ``length`` (Dubins length).
        succ: ``int64 [V, A]`` successors of each vertex sorted by edge length, -1 = none.
        edge_len: ``[V, A]`` length of the edge to ``succ``, inf where none.
        vertex_cover: ``bool [V, D]`` disks collected by visiting each vertex.
        disk_xy: ``[D, 2]`` disk centres.
        disk_radius: radius of every disk (also the sensing radius).
        weights: ``[D]`` disk weights.
        starts: ``int64 [R]`` start vertex of each robot (distinct).
        budget: path-length budget of each robot.
    """

    config: WorldConfig
    seed: int
    vertices: Tensor
    obstacles: Tensor
    graph: nx.DiGraph
    succ: Tensor
    edge_len: Tensor
    vertex_cover: Tensor
    disk_xy: Tensor
    disk_radius: float
    weights: Tensor
    starts: Tensor
    budget: float

    @property
    def num_vertices(self) -> int:
        return self.vertices.shape[0]

    @property
    def out_degree(self) -> Tensor:
        """``int64 [V]`` number of outgoing edges."""
        return (self.succ >= 0).sum(-1)


# ---------------------------------------------------------------------------- geometry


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


def _sample_free(n: int, cfg: WorldConfig, obstacles: Tensor, g: torch.Generator) -> Tensor:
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


def _edges(vertices: Tensor, cfg: WorldConfig, obstacles: Tensor, changed: Tensor | None = None, chunk: int = 40000):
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


def _dead_ends(num: int, src: Tensor, dst: Tensor) -> Tensor:
    """``bool [V]``: vertices from which every walk ends in a vertex without out-edges."""
    alive = torch.ones(num, dtype=torch.bool)
    while True:
        live = alive[src] & alive[dst]
        outdeg = torch.zeros(num, dtype=torch.int64).index_add_(0, src[live], torch.ones_like(src[live]))
        dead = alive & (outdeg == 0)
        if not bool(dead.any()):
            return ~alive
        alive &= ~dead


def _pad(num: int, src: Tensor, dst: Tensor, length: Tensor, max_degree: int | None):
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


def _graph(num: int, succ: Tensor, edge_len: Tensor) -> nx.DiGraph:
    g = nx.DiGraph()
    g.add_nodes_from(range(num))
    src, col = (succ >= 0).nonzero(as_tuple=True)
    g.add_weighted_edges_from(
        zip(src.tolist(), succ[src, col].tolist(), edge_len[src, col].tolist()), weight="length"
    )
    return g


def _cover(vertices: Tensor, disk_xy: Tensor, radius: float) -> Tensor:
    return torch.cdist(vertices[:, :2].double(), disk_xy.double()) <= radius


# ---------------------------------------------------------------------------- world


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
    vertices = _sample_free(V, cfg, obstacles, g)
    src, dst, length = _edges(vertices, cfg, obstacles)
    for _ in range(200):
        dead = _dead_ends(V, src, dst)
        if not bool(dead.any()):
            break
        keep = ~(dead[src] | dead[dst])
        vertices[dead] = _sample_free(int(dead.sum()), cfg, obstacles, g)
        s2, d2, l2 = _edges(vertices, cfg, obstacles, changed=dead)
        src, dst, length = torch.cat([src[keep], s2]), torch.cat([dst[keep], d2]), torch.cat([length[keep], l2])
    else:
        raise ValueError(
            "num_vertices: could not give every vertex an outgoing edge; use more vertices, "
            "a larger connection_radius or fewer obstacles"
        )
    succ, edge_len = _pad(V, src, dst, length, cfg.max_degree)
    if cfg.max_degree is not None and bool(_dead_ends(V, *_flat(succ)).any()):
        raise ValueError(f"max_degree: {cfg.max_degree} leaves vertices without a way on; use a larger one")
    graph = _graph(V, succ, edge_len)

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
        todo = ~_cover(vertices, disk_xy, cfg.disk_radius).any(0)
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
        vertex_cover=_cover(vertices, disk_xy, cfg.disk_radius),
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


def _flat(succ: Tensor) -> tuple[Tensor, Tensor]:
    src, col = (succ >= 0).nonzero(as_tuple=True)
    return src, succ[src, col]


_TENSORS = ("vertices", "obstacles", "succ", "edge_len", "vertex_cover", "disk_xy", "weights", "starts")


def save_world(world: World, path) -> None:
    """Write a world to ``path`` (``torch.save`` of its tensors plus its config as JSON)."""
    if not isinstance(world, World):
        raise ValueError(f"world: expected a World, got {type(world).__name__}")
    data = {k: getattr(world, k) for k in _TENSORS}
    data["config_json"] = json.dumps(dataclasses.asdict(world.config), sort_keys=True)
    data["seed"] = world.seed
    data["disk_radius"] = world.disk_radius
    data["budget"] = world.budget
    torch.save(data, path)


def load_world(path) -> World:
    """Read a world written by ``save_world``; the networkx graph is rebuilt from ``succ``."""
    data = torch.load(path, weights_only=True)
    cfg = WorldConfig(**json.loads(data["config_json"]))
    tensors = {k: data[k] for k in _TENSORS}
    graph = _graph(tensors["vertices"].shape[0], tensors["succ"], tensors["edge_len"])
    return World(config=cfg, seed=int(data["seed"]), graph=graph, disk_radius=float(data["disk_radius"]),
                 budget=float(data["budget"]), **tensors)


# ---------------------------------------------------------------------------- plotting


def _curves(world: World, src: Tensor, dst: Tensor, num: int) -> Tensor:
    v = world.vertices.double()
    return dubins.sample(v[src], v[dst], world.config.turning_radius, num=num)[..., :2]


def _path_list(paths, R_hint: int) -> list[list[int]]:
    if isinstance(paths, Tensor):
        if paths.dim() != 2:
            raise ValueError(f"paths: expected a [R, H] tensor of vertex indices, got shape {tuple(paths.shape)}")
        paths = paths.tolist()
    out = []
    for p in paths:
        seq = [int(v) for v in (p.tolist() if isinstance(p, Tensor) else p)]
        out.append([v for v in seq if v >= 0])
    return out


def plot_world(world: World, paths=None, ax=None, title: str | None = None):
    """Draw the world and optionally the robots' paths (works under the Agg backend).

    Args:
        world: the World.
        paths: per-robot vertex sequences, a list of lists or an ``int64 [R, H]`` tensor
            padded with -1; each drawn as its actual Dubins curves, one colour per robot.
        ax: matplotlib Axes to draw on (a new Figure when None; pyplot is not used).
        title: axes title.

    Returns:
        The matplotlib Figure.
    """
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle
    import matplotlib as mpl

    if ax is None:
        fig = Figure(figsize=(7, 7))
        ax = fig.add_subplot()
    else:
        fig = ax.figure
    cfg = world.config
    src, dst = _flat(world.succ)
    if src.numel():
        edges = _curves(world, src, dst, 6).numpy()
        ax.add_collection(LineCollection(edges, colors="0.6", linewidths=0.3, alpha=0.25, zorder=1))
    for x0, y0, x1, y1 in world.obstacles.tolist():
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="0.25", edgecolor="none", zorder=2))
    cmap = mpl.colormaps["YlOrRd"]
    w = world.weights
    wn = ((w - w.min()) / (w.max() - w.min()).clamp_min(1e-12)).tolist()
    for (x, y), c in zip(world.disk_xy.tolist(), wn):
        ax.add_patch(Circle((x, y), world.disk_radius, facecolor=cmap(0.2 + 0.8 * c), edgecolor="none",
                            alpha=0.55, zorder=3))
    v = world.vertices
    ax.scatter(v[:, 0], v[:, 1], s=1.5, c="0.4", zorder=4)
    colours = mpl.colormaps["tab10"]
    if paths is not None:
        seqs = _path_list(paths, world.starts.numel())
        for r, seq in enumerate(seqs):
            if len(seq) >= 2:
                s = torch.tensor(seq[:-1])
                d = torch.tensor(seq[1:])
                pts = _curves(world, s, d, 40).reshape(-1, 2).numpy()
                ax.plot(pts[:, 0], pts[:, 1], color=colours(r % 10), linewidth=1.8, zorder=6, label=f"robot {r}")
            if seq:
                ax.scatter(v[seq, 0], v[seq, 1], s=10, color=colours(r % 10), zorder=7)
    st = v[world.starts]
    arrow = 0.04 * max(cfg.width, cfg.height)
    ax.quiver(st[:, 0], st[:, 1], arrow * torch.cos(st[:, 2]), arrow * torch.sin(st[:, 2]),
              color=[colours(r % 10) for r in range(st.shape[0])], angles="xy", scale_units="xy", scale=1,
              width=0.006, zorder=8)
    ax.set_xlim(0, cfg.width)
    ax.set_ylim(0, cfg.height)
    ax.set_aspect("equal")
    if title:
        ax.set_title(title)
    if paths is not None:
        ax.legend(loc="upper right", fontsize=7)
    return fig
