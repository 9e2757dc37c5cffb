"""Tests of sims.info_world on a small world (150 vertices)."""

import math

import matplotlib

matplotlib.use("Agg")

import networkx as nx
import pytest
import torch

from sims.info_world import World, WorldConfig, free_points, load_world, make_world, plot_world, save_world
from torchcomm import dubins

SMALL = WorldConfig(
    width=40.0, height=40.0, num_obstacles=3, obstacle_min=4.0, obstacle_max=8.0, num_vertices=150,
    num_disks=15, disk_radius=4.0, num_robots=3, budget=30.0, min_reachable=10,
)


@pytest.fixture(scope="module")
def world():
    return make_world(SMALL, seed=3)


def edges(world):
    src, col = (world.succ >= 0).nonzero(as_tuple=True)
    return src, world.succ[src, col], world.edge_len[src, col]


def assert_same_world(a: World, b: World):
    for k in ("vertices", "obstacles", "succ", "edge_len", "vertex_cover", "disk_xy", "weights", "starts"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k
    assert a.config == b.config and a.seed == b.seed
    assert a.budget == b.budget and a.disk_radius == b.disk_radius
    assert sorted(a.graph.edges(data="length")) == sorted(b.graph.edges(data="length"))


def test_shapes_and_dtypes(world):
    V, D, R = SMALL.num_vertices, SMALL.num_disks, SMALL.num_robots
    A = world.succ.shape[1]
    assert world.vertices.shape == (V, 3) and world.vertices.dtype == torch.float32
    assert world.obstacles.shape == (SMALL.num_obstacles, 4)
    assert world.succ.shape == (V, A) and world.succ.dtype == torch.int64
    assert world.edge_len.shape == (V, A) and world.edge_len.dtype == torch.float32
    assert world.vertex_cover.shape == (V, D) and world.vertex_cover.dtype == torch.bool
    assert world.disk_xy.shape == (D, 2) and world.weights.shape == (D,)
    assert world.starts.shape == (R,) and world.starts.dtype == torch.int64
    assert A == int(world.out_degree.max())
    assert bool((world.weights >= SMALL.weight_min).all() and (world.weights <= SMALL.weight_max).all())


def test_deterministic_from_seed(world):
    torch.manual_seed(123)  # the global RNG must not matter
    again = make_world(SMALL, seed=3)
    assert_same_world(world, again)


def test_different_seeds_differ(world):
    other = make_world(SMALL, seed=4)
    assert not torch.equal(world.vertices, other.vertices)
    assert not torch.equal(world.disk_xy, other.disk_xy)


def test_vertices_free(world):
    assert bool(free_points(world.vertices[:, :2], world.obstacles, SMALL.width, SMALL.height).all())


def test_every_disk_visible_and_cover_matches(world):
    d = torch.cdist(world.vertices[:, :2].double(), world.disk_xy.double())
    assert torch.equal(world.vertex_cover, d <= world.disk_radius)
    assert bool(world.vertex_cover.any(0).all())


def test_no_edge_hits_an_obstacle(world):
    src, dst, length = edges(world)
    v = world.vertices.double()
    pts = dubins.sample(v[src], v[dst], SMALL.turning_radius, step=0.05)  # far denser than generation
    xy = pts[..., :2].reshape(-1, 2)
    assert bool(((xy[:, 0] >= 0) & (xy[:, 0] <= SMALL.width) & (xy[:, 1] >= 0) & (xy[:, 1] <= SMALL.height)).all())
    for x0, y0, x1, y1 in world.obstacles.double().tolist():
        inside = (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0) & (xy[:, 1] < y1)
        assert not bool(inside.any())
    # Edges are the shortest Dubins paths, short, between close vertices.
    path = dubins.shortest_path(v[src], v[dst], SMALL.turning_radius)
    torch.testing.assert_close(length.double(), path.length, atol=1e-4, rtol=1e-5)
    assert bool((length < SMALL.max_edge_length).all())
    assert bool(((v[src, :2] - v[dst, :2]).norm(dim=-1) < SMALL.connection_radius).all())
    assert bool((src != dst).all())


def test_padded_tensors_match_graph(world):
    g = world.graph
    V = world.num_vertices
    assert sorted(g.nodes) == list(range(V))
    assert g.number_of_edges() == int((world.succ >= 0).sum())
    for v in range(V):
        row, lens = world.succ[v], world.edge_len[v]
        valid = row >= 0
        k = int(valid.sum())
        assert bool(valid[:k].all()) and not bool(valid[k:].any())  # padding at the end
        assert bool(torch.isinf(lens[~valid]).all()) and bool(torch.isfinite(lens[valid]).all())
        assert bool((lens[1:k] >= lens[: k - 1]).all())  # sorted by length
        got = {int(u): float(l) for u, l in zip(row[:k], lens[:k])}
        want = {u: d["length"] for u, d in g[v].items()}
        assert got == pytest.approx(want)
        assert len(set(row[:k].tolist())) == k


def test_out_degree_at_least_one(world):
    assert bool((world.out_degree >= 1).all())
    assert all(d >= 1 for _, d in world.graph.out_degree())


def test_starts_distinct_and_reach(world):
    starts = world.starts.tolist()
    assert len(set(starts)) == SMALL.num_robots
    for s in starts:
        reach = nx.single_source_dijkstra_path_length(world.graph, s, cutoff=world.budget, weight="length")
        assert len(reach) >= SMALL.min_reachable


def test_save_load_round_trip(world, tmp_path):
    path = tmp_path / "world.pt"
    save_world(world, path)
    assert_same_world(world, load_world(path))


def test_plot_world_writes_png(world, tmp_path):
    # Random walks from the starts, -1 padded.
    g = torch.Generator().manual_seed(0)
    H = 6
    paths = torch.full((SMALL.num_robots, H), -1, dtype=torch.int64)
    for r, s in enumerate(world.starts.tolist()):
        v = s
        steps = int(torch.randint(1, H + 1, (1,), generator=g))
        for h in range(steps):
            paths[r, h] = v
            deg = int(world.out_degree[v])
            v = int(world.succ[v, int(torch.randint(deg, (1,), generator=g))])
    fig = plot_world(world, paths=paths, title="test")
    out = tmp_path / "world.png"
    fig.savefig(out, dpi=60)
    assert out.stat().st_size > 1000
    fig2 = plot_world(world, paths=[p.tolist() for p in paths], ax=fig.axes[0])
    assert fig2 is fig
    plot_world(world).savefig(tmp_path / "bare.png", dpi=40)
    with pytest.raises(ValueError, match="paths"):
        plot_world(world, paths=torch.zeros(3, dtype=torch.int64))


def test_max_degree_caps_actions():
    w = make_world(WorldConfig(**{**SMALL.__dict__, "max_degree": 5}), seed=3)
    assert w.succ.shape[1] <= 5
    assert bool((w.out_degree >= 1).all())


@pytest.mark.parametrize(
    "field, value",
    [
        ("num_vertices", -5), ("num_vertices", 1), ("num_disks", 0), ("num_robots", 0),
        ("num_obstacles", -1), ("width", 0.0), ("height", -1.0), ("budget", float("nan")),
        ("turning_radius", 0.0), ("connection_radius", float("inf")), ("disk_radius", -2.0),
        ("num_robots", 2.5), ("num_vertices", True), ("start_spread", 1.5), ("max_degree", 0),
        ("collision_step", 0.0), ("max_edge_factor", 0.5), ("min_reachable", 0),
    ],
)
def test_config_validation(field, value):
    with pytest.raises(ValueError, match=field):
        WorldConfig(**{field: value})


def test_config_cross_field_validation():
    with pytest.raises(ValueError, match="weight_min"):
        WorldConfig(weight_min=5.0, weight_max=2.0)
    with pytest.raises(ValueError, match="obstacle_min"):
        WorldConfig(obstacle_min=20.0, obstacle_max=10.0)
    with pytest.raises(ValueError, match="num_robots"):
        WorldConfig(num_vertices=5, num_robots=8, min_reachable=2)


def test_make_world_validation():
    with pytest.raises(ValueError, match="cfg"):
        make_world({"num_vertices": 10}, seed=0)
    with pytest.raises(ValueError, match="seed"):
        make_world(SMALL, seed=1.5)
    with pytest.raises(ValueError, match="min_reachable"):
        make_world(WorldConfig(**{**SMALL.__dict__, "budget": 1.0, "min_reachable": 100}), seed=0)


# ----------------------------------------------------------------------------- start placement
# (issue #8: the paper environment's fields; their defaults keep today's worlds)


def _digest(w) -> str:
    import hashlib

    h = hashlib.sha256()
    for k in ("vertices", "obstacles", "succ", "edge_len", "vertex_cover", "disk_xy", "weights", "starts"):
        h.update(getattr(w, k).numpy().tobytes())
    return h.hexdigest()[:16]


@pytest.mark.parametrize("seed, starts, digest", [(3, [31, 123, 14], "aa9c25d0f350cecd"),
                                                  (11, [103, 135, 54], "b90a7e8e94a1aaa7")])
def test_default_start_fields_keep_todays_worlds(seed, starts, digest):
    # fingerprints computed with sims/info_world.py at commit 5e64522, before the fields existed
    w = make_world(SMALL, seed)
    assert w.starts.tolist() == starts and _digest(w) == digest


def test_start_square_centre_moves_the_starts():
    import dataclasses

    cfg = dataclasses.replace(SMALL, start_x=0.2, start_y=0.8, start_spread=0.1)
    for seed in range(3):
        w = make_world(cfg, seed)
        xy = w.vertices[w.starts, :2]
        centre = torch.tensor([0.2 * SMALL.width, 0.8 * SMALL.height])
        # inside the 4 x 4 square up to the distance to the nearest free vertex
        assert bool(((xy - centre).abs() <= 2.0 + 4.0).all()), xy


def test_isolated_robots_start_away_from_the_square():
    import dataclasses

    cfg = dataclasses.replace(SMALL, start_spread=0.1, isolated_robots=1, isolation_distance=15.0)
    centre = torch.tensor([SMALL.width / 2, SMALL.height / 2])
    for seed in range(4):
        w = make_world(cfg, seed)
        dist = (w.vertices[w.starts, :2] - centre).norm(dim=-1)
        assert float(dist[-1]) >= 15.0 - 4.0  # its point is >= 15 away; the start is the nearest vertex
        assert bool((dist[:-1] <= 2.0 * math.sqrt(2) + 4.0).all()), dist
    none = dataclasses.replace(cfg, isolated_robots=0)
    assert not torch.equal(make_world(none, 0).starts, make_world(cfg, 0).starts)


@pytest.mark.parametrize("field, value", [("start_x", 1.5), ("start_y", -0.1), ("isolated_robots", 4),
                                          ("isolated_robots", -1), ("isolation_distance", -1.0),
                                          ("isolation_distance", 100.0)])
def test_start_field_validation(field, value):
    import dataclasses

    kw = {"isolated_robots": 1} if field == "isolation_distance" else {}
    with pytest.raises(ValueError, match=f"^{field}:"):
        dataclasses.replace(SMALL, **kw, **{field: value})


def test_paper_world_constants():
    from sims.info_world import PAPER_SEED, PAPER_WORLD, paper_world

    assert isinstance(PAPER_WORLD, WorldConfig) and isinstance(PAPER_SEED, int)
    assert PAPER_WORLD.num_robots == 8 and PAPER_WORLD.num_vertices == 1000 and PAPER_WORLD.num_obstacles >= 2
    assert callable(paper_world)


def test_paper_world_meets_its_overlap_thresholds():
    # docs/paper_world.md: thresholds fixed before the seed scan (the coupling one needs the
    # beam-search references and is checked by scripts/select_paper_world.py)
    from sims.info_world import paper_world
    from torchcomm.experiment.info_gathering import reachable_overlap

    w = paper_world()
    assert bool(w.vertex_cover.any(0).all())
    J = reachable_overlap([w])[0]
    R = J.shape[0]
    off = J - torch.eye(R, dtype=J.dtype)
    assert float(off.max()) >= 0.9
    assert float((off.sum(1) / (R - 1)).min()) <= 0.5


# ----------------------------------------------------------------------------- bit-identical worlds
# (issue #10: the fixture was recorded from the one-module sims/info_world.py before its split)


def _fixture_module():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).with_name("data") / "make_info_world_fixture.py"
    spec = importlib.util.spec_from_file_location("make_info_world_fixture", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_worlds_match_the_recorded_fixture():
    import json

    fx = _fixture_module()
    rows = json.loads(fx.FIXTURE.read_text())["worlds"]
    cases = fx.cases()
    assert [(r["name"], r["seed"]) for r in rows] == [(n, s) for n, _, s in cases]
    for (name, cfg, seed), row in zip(cases, rows):
        got = fx.fingerprint(make_world(cfg, seed))
        assert got == row["fingerprint"], f"{name} seed {seed}: {[k for k in got if got[k] != row['fingerprint'].get(k)]}"


def test_the_fixture_check_can_fail():
    import dataclasses

    fx = _fixture_module()
    w = make_world(SMALL, seed=3)
    ref = fx.fingerprint(w)
    nudged = dataclasses.replace(w, weights=w.weights.clone())
    nudged.weights[0] = torch.nextafter(nudged.weights[0], torch.tensor(math.inf))
    assert fx.fingerprint(nudged)["weights"] != ref["weights"]
    assert fx.fingerprint(make_world(SMALL, seed=4))["vertices"] != ref["vertices"]


def test_the_split_modules_are_reexported_as_the_same_objects():
    # issue #10: sims/info_world.py (551 lines) was split along its jobs; every old public name stays,
    # the old private aliases are gone (session 17)
    import sims.info_world as iw
    from sims import prm, world_io, world_plot, world_types

    same = {"WorldConfig": world_types.WorldConfig, "World": world_types.World, "free_points": prm.free_points,
            "save_world": world_io.save_world, "load_world": world_io.load_world, "plot_world": world_plot.plot_world}
    for name, obj in same.items():
        assert getattr(iw, name) is obj, name
    gone = ["_sample_free", "_edges", "_dead_ends", "_pad", "_graph", "_cover", "_flat", "_TENSORS", "_curves",
            "_path_list", "_positive", "_int"]
    assert not [n for n in gone if hasattr(iw, n)]
    assert set(iw.__all__) == {"WorldConfig", "World", "make_world", "save_world", "load_world", "plot_world",
                               "free_points", "PAPER_WORLD", "PAPER_SEED", "paper_world"}
    assert all(hasattr(iw, n) for n in iw.__all__)


def test_sims_modules_stay_small():
    from pathlib import Path

    sizes = {p.name: len(p.read_text().splitlines()) for p in (Path(__file__).parents[1] / "sims").glob("*.py")}
    assert sizes and max(sizes.values()) <= 500, sizes
