"""Drawing an information-gathering world and the robots' paths (matplotlib, no pyplot; works
under the Agg backend)."""

from __future__ import annotations

import torch
from torch import Tensor

from sims.prm import flat_edges
from sims.world_types import World
from torchcomm import dubins

__all__ = ["plot_world"]


def edge_curves(world: World, src: Tensor, dst: Tensor, num: int) -> Tensor:
    """``[n, num, 2]`` points along the Dubins edges ``src [n] -> dst [n]`` of ``world``."""
    v = world.vertices.double()
    return dubins.sample(v[src], v[dst], world.config.turning_radius, num=num)[..., :2]


def path_lists(paths, R_hint: int) -> list[list[int]]:
    """Per-robot vertex lists (padding dropped) of a list of lists or an int64 ``[R, H]`` tensor."""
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
    src, dst = flat_edges(world.succ)
    if src.numel():
        edges = edge_curves(world, src, dst, 6).numpy()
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
        seqs = path_lists(paths, world.starts.numel())
        for r, seq in enumerate(seqs):
            if len(seq) >= 2:
                s = torch.tensor(seq[:-1])
                d = torch.tensor(seq[1:])
                pts = edge_curves(world, s, d, 40).reshape(-1, 2).numpy()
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
