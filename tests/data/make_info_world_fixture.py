"""Record tests/data/info_world_fixture.json: fingerprints of generated worlds (issue #10).

The fixture was written by this script with ``sims/info_world.py`` as one 551-line module
(commit 13fee86), before it was split into ``sims/world_types.py``, ``sims/prm.py``,
``sims/world_io.py`` and ``sims/world_plot.py``; ``tests/test_info_world.py`` regenerates the
same worlds and compares the fingerprints, so the split (and any later change) must leave
every world bit-identical.

    python tests/data/make_info_world_fixture.py        # rewrites the fixture: only on purpose
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

FIXTURE = Path(__file__).with_name("info_world_fixture.json")
TENSORS = ("vertices", "obstacles", "succ", "edge_len", "vertex_cover", "disk_xy", "weights", "starts")


def fingerprint(world) -> dict:
    """sha256 of every tensor (dtype, shape, bytes), of the networkx edges and of the scalars."""
    out = {}
    for k in TENSORS:
        t = getattr(world, k).contiguous()
        h = hashlib.sha256(f"{t.dtype}{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
        out[k] = h.hexdigest()
    edges = sorted(world.graph.edges(data="length"))
    out["graph"] = hashlib.sha256(repr(edges).encode()).hexdigest()
    out["nodes"] = world.graph.number_of_nodes()
    out["seed"], out["budget"], out["disk_radius"] = world.seed, world.budget, world.disk_radius
    out["config"] = dataclasses.asdict(world.config)
    out["starts_list"] = world.starts.tolist()
    return out


def cases():
    """``[(name, WorldConfig, seed)]``: small worlds of every start-placement option, max_degree,
    no obstacles, and the paper protocol's environment (1000 vertices)."""
    from sims.info_world import PAPER_SEED, PAPER_WORLD, WorldConfig

    small = WorldConfig(width=40.0, height=40.0, num_obstacles=3, obstacle_min=4.0, obstacle_max=8.0,
                        num_vertices=150, num_disks=15, disk_radius=4.0, num_robots=3, budget=30.0,
                        min_reachable=10)
    rep = dataclasses.replace
    return [
        ("small", small, 0),
        ("small", small, 3),
        ("small_max_degree5", rep(small, max_degree=5), 3),
        ("small_start_corner", rep(small, start_x=0.2, start_y=0.8, start_spread=0.1), 1),
        ("small_isolated", rep(small, start_spread=0.1, isolated_robots=1, isolation_distance=15.0), 2),
        ("no_obstacles", rep(small, num_obstacles=0, num_vertices=80, num_disks=6, min_reachable=5), 5),
        ("paper", PAPER_WORLD, PAPER_SEED),
    ]


def main() -> int:
    import torch

    from sims.info_world import make_world

    torch.set_num_threads(1)
    rows = [{"name": n, "seed": s, "fingerprint": fingerprint(make_world(c, s))} for n, c, s in cases()]
    FIXTURE.write_text(json.dumps({"written_by": "tests/data/make_info_world_fixture.py", "worlds": rows},
                                  indent=1, sort_keys=True) + "\n")
    print(f"wrote {FIXTURE} ({len(rows)} worlds)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
