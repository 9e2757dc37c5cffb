"""Reading and writing information-gathering worlds (``torch.save`` of the tensors, the config
as JSON; the networkx graph is rebuilt on load).

Example:
    >>> import os, tempfile
    >>> from sims.info_world import WorldConfig, make_world
    >>> w = make_world(WorldConfig(width=30.0, height=30.0, num_obstacles=0, num_vertices=60, num_disks=4,
    ...                            num_robots=2, budget=20.0, min_reachable=5), seed=0)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     save_world(w, os.path.join(d, "w.pt"))
    ...     back = load_world(os.path.join(d, "w.pt"))
    >>> bool((back.succ == w.succ).all()), back.config == w.config
    (True, True)
"""

from __future__ import annotations

import dataclasses
import json

import torch

from sims.prm import successor_graph
from sims.world_types import World, WorldConfig

__all__ = ["save_world", "load_world", "WORLD_TENSORS"]

#: The tensor fields of a :class:`~sims.world_types.World` that a world file holds.
WORLD_TENSORS = ("vertices", "obstacles", "succ", "edge_len", "vertex_cover", "disk_xy", "weights", "starts")


def save_world(world: World, path) -> None:
    """Write a world to ``path`` (``torch.save`` of its tensors plus its config as JSON)."""
    if not isinstance(world, World):
        raise ValueError(f"world: expected a World, got {type(world).__name__}")
    data = {k: getattr(world, k) for k in WORLD_TENSORS}
    data["config_json"] = json.dumps(dataclasses.asdict(world.config), sort_keys=True)
    data["seed"] = world.seed
    data["disk_radius"] = world.disk_radius
    data["budget"] = world.budget
    torch.save(data, path)


def load_world(path) -> World:
    """Read a world written by ``save_world``; the networkx graph is rebuilt from ``succ``."""
    data = torch.load(path, weights_only=True)
    cfg = WorldConfig(**json.loads(data["config_json"]))
    tensors = {k: data[k] for k in WORLD_TENSORS}
    graph = successor_graph(tensors["vertices"].shape[0], tensors["succ"], tensors["edge_len"])
    return World(config=cfg, seed=int(data["seed"]), graph=graph, disk_radius=float(data["disk_radius"]),
                 budget=float(data["budget"]), **tensors)
