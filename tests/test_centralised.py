"""Reference planners: beam search against exhaustive enumeration of all paths."""

import itertools
import math

import numpy as np
import pytest
import torch

from torchcomm.centralised import ReferencePlan, best_paths, centralised, independent, path_value
from torchcomm.functional.centralised import sparse_cover
from torchcomm.mcts import Graph


# ----------------------------------------------------------------------------- references


def all_paths(graph: Graph, root: int, budget: float, max_depth: int):
    """Every path from ``root`` (plain-Python DFS); lengths accumulated like the kernel (in
    the dtype of ``budget``'s promotion with the edge lengths, one addition per edge)."""
    succ = graph.succ.tolist()
    dt = np.float64 if graph.edge_len.dtype == torch.float64 else np.float32
    lens = graph.edge_len.numpy().astype(dt)
    budget = dt(budget)
    out = []

    def rec(path, cost):
        out.append(list(path))
        if len(path) - 1 == max_depth:
            return
        v = path[-1]
        for a, u in enumerate(succ[v]):
            if u < 0:
                continue
            c = dt(cost + lens[v, a])
            if c <= budget:
                path.append(u)
                rec(path, c)
                path.pop()

    rec([root], dt(0))
    return out


def value_of(graph: Graph, path, vw) -> float:
    covered = set()
    for v in path:
        if v < 0:
            continue
        covered |= set(torch.nonzero(graph.vertex_cover[v]).flatten().tolist())
    return float(sum(float(vw[d]) for d in covered))


def exhaustive_best(graph, root, budget, vw, max_depth):
    """Best value over all paths and the set of paths reaching it."""
    paths = all_paths(graph, root, budget, max_depth)
    vals = [value_of(graph, p, vw) for p in paths]
    best = max(vals)
    return best, [p for p, v in zip(paths, vals) if math.isclose(v, best, rel_tol=1e-6, abs_tol=1e-9)], len(paths)


def check_path(graph, path, root, budget, max_depth):
    """A returned path is a path: starts at root, edges exist, within budget and depth."""
    seq = [v for v in path if v >= 0]
    assert path[: len(seq)] == seq and all(v == -1 for v in path[len(seq):])
    assert seq[0] == root and len(seq) - 1 <= max_depth
    cost = 0.0
    for u, v in zip(seq, seq[1:]):
        row = graph.succ[u].tolist()
        assert v in row, (u, v)
        cost += min(float(graph.edge_len[u, a]) for a, x in enumerate(row) if x == v)
    assert cost <= budget + 1e-5


def random_graph(seed, V=7, A=3, D=5, dtype=torch.float64, p_edge=0.8, p_cover=0.3):
    g = torch.Generator().manual_seed(seed)
    succ = torch.randint(0, V, (V, A), generator=g)
    succ = torch.where(torch.rand(V, A, generator=g) < p_edge, succ, torch.full_like(succ, -1))
    lens = (0.2 + torch.rand(V, A, generator=g, dtype=torch.float64)).to(dtype)
    lens = torch.where(succ >= 0, lens, torch.full_like(lens, math.inf))
    cover = torch.rand(V, D, generator=g) < p_cover
    return Graph(succ, lens, cover)


def python_sequential_greedy(graph, roots, budget, weights, max_depth):
    """Sequential greedy over exhaustive best paths; returns the per-robot best values."""
    covered = set()
    vals = []
    for r in roots:
        vw = [0.0 if d in covered else float(weights[d]) for d in range(len(weights))]
        best, paths, _ = exhaustive_best(graph, r, budget, vw, max_depth)
        vals.append(best)
        # every optimal path collects the same marginal value; their covered sets may
        # differ, so the caller compares values only
        covered |= set(torch.nonzero(graph.vertex_cover[paths[0]].any(0)).flatten().tolist())
    return vals


@pytest.fixture(scope="module")
def tiny_world():
    from sims.info_world import make_world
    from torchcomm.experiment.info_gathering import TINY_WORLD

    return make_world(TINY_WORLD, seed=0)


# ----------------------------------------------------------------------------- best_paths


@pytest.mark.parametrize("rank", ["projected", "value"])
@pytest.mark.parametrize("dedupe", [True, False])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_wide_beam_equals_exhaustive_on_random_graphs(dtype, dedupe, rank):
    for seed in range(12):
        graph = random_graph(seed, dtype=dtype)
        V, D = graph.vertex_cover.shape
        g = torch.Generator().manual_seed(100 + seed)
        roots = torch.arange(V)
        budget = 0.5 + 2.5 * torch.rand(V, generator=g, dtype=torch.float64)
        vw = torch.rand(V, D, generator=g, dtype=dtype)
        max_depth = 4
        paths, value = best_paths(graph, roots, budget.to(dtype), vw, beam_width=3 ** max_depth,
                                  max_depth=max_depth, dedupe=dedupe, rank=rank)
        assert paths.shape == (V, max_depth + 1) and value.dtype == dtype
        for b in range(V):
            best, winners, _ = exhaustive_best(graph, b, float(budget[b].to(dtype)), vw[b], max_depth)
            assert float(value[b]) == pytest.approx(best, rel=1e-5, abs=1e-6)
            check_path(graph, paths[b].tolist(), b, float(budget[b]), max_depth)
            assert value_of(graph, paths[b].tolist(), vw[b]) == pytest.approx(best, rel=1e-5)


@pytest.mark.parametrize("rank", ["projected", "value"])
def test_wide_beam_equals_exhaustive_on_tiny_world(tiny_world, rank):
    w = tiny_world
    graph = Graph(w.succ, w.edge_len, w.vertex_cover)
    max_depth, budget = 5, 25.0
    roots = torch.cat([w.starts, torch.tensor([5, 60])])
    vw = w.weights.expand(roots.numel(), -1).clone()
    vw[-1] = torch.linspace(0, 1, vw.shape[1])  # a different weighting for one tree
    exact = [exhaustive_best(graph, r, budget, vw[b], max_depth) for b, r in enumerate(roots.tolist())]
    wide = max(n for _, _, n in exact)  # at least the number of paths of any one depth
    paths, value = best_paths(graph, roots, budget, vw, beam_width=wide, max_depth=max_depth, rank=rank)
    narrow_paths, narrow = best_paths(graph, roots, budget, vw, beam_width=4, max_depth=max_depth, rank=rank)
    for b, r in enumerate(roots.tolist()):
        best, _, n = exact[b]
        assert n > 100  # a real search, not a trivial one
        assert float(value[b]) == pytest.approx(best, rel=1e-5)
        check_path(graph, paths[b].tolist(), r, budget, max_depth)
        check_path(graph, narrow_paths[b].tolist(), r, budget, max_depth)
        assert float(narrow[b]) <= best + 1e-4
        assert value_of(graph, narrow_paths[b].tolist(), vw[b]) == pytest.approx(float(narrow[b]), rel=1e-5)


def test_narrow_beam_is_monotone_enough_and_exact_when_wide():
    graph = random_graph(3, V=9, A=4, D=8)
    roots = torch.arange(9)
    vw = torch.rand(9, 8, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    exact = [exhaustive_best(graph, r, 2.0, vw[r], 5)[0] for r in range(9)]
    for W in (1, 2, 8, 64, 4 ** 5):
        _, v = best_paths(graph, roots, 2.0, vw, beam_width=W, max_depth=5)
        assert bool((v <= torch.tensor(exact, dtype=v.dtype) + 1e-9).all())
    assert torch.allclose(v, torch.tensor(exact, dtype=v.dtype))


def test_dedupe_keeps_the_cheapest_duplicate():
    # 0 -> 1 -> 3 and 0 -> 2 -> 3 cover the same disks at different costs; only the cheap
    # one leaves budget for the edge 3 -> 4 that collects disk 1.
    succ = torch.tensor([[1, 2], [3, -1], [3, -1], [4, -1], [-1, -1]])
    lens = torch.tensor([[1.0, 1.0], [2.0, math.inf], [1.0, math.inf], [1.0, math.inf], [math.inf, math.inf]])
    cover = torch.zeros(5, 2, dtype=torch.bool)
    cover[3, 0] = True
    cover[4, 1] = True
    graph = Graph(succ, lens, cover)
    for dedupe in (True, False):
        # beam width 1 at depth 1 keeps the first (lower index) of the tied 0->1 / 0->2 ... so
        # use width 2: depth 2 then holds both routes to 3 with equal value and the stable
        # tie-break by cost keeps the cheaper first.
        p, v = best_paths(graph, torch.tensor([0]), 3.0, torch.tensor([[1.0, 1.0]]), beam_width=2,
                          max_depth=3, dedupe=dedupe)
        assert p.tolist() == [[0, 2, 3, 4]] and v.tolist() == [2.0]


def test_root_only_and_no_edges():
    succ = torch.tensor([[-1], [0]])
    graph = Graph(succ, torch.tensor([[math.inf], [1.0]]), torch.tensor([[True], [False]]))
    p, v = best_paths(graph, torch.tensor([0, 1]), 0.5, torch.ones(2, 1), beam_width=4, max_depth=3)
    assert p.tolist() == [[0, -1, -1, -1], [1, -1, -1, -1]] and v.tolist() == [1.0, 0.0]


def test_batch_independence():
    graph = random_graph(5, V=10, A=3, D=6)
    g = torch.Generator().manual_seed(1)
    roots = torch.randint(0, 10, (6,), generator=g)
    budget = 1 + 2 * torch.rand(6, generator=g, dtype=torch.float64)
    vw = torch.rand(6, 6, generator=g, dtype=torch.float64)
    p, v = best_paths(graph, roots, budget, vw, beam_width=5, max_depth=4)
    for b in range(6):
        pb, vb = best_paths(graph, roots[b : b + 1], budget[b : b + 1], vw[b : b + 1], beam_width=5, max_depth=4)
        assert torch.equal(pb[0], p[b]) and torch.equal(vb[0], v[b])
    # changing one tree's weights does not move another tree's answer
    vw2 = vw.clone()
    vw2[0] = vw2[0].flip(0)
    p2, v2 = best_paths(graph, roots, budget, vw2, beam_width=5, max_depth=4)
    assert torch.equal(p2[1:], p[1:]) and torch.equal(v2[1:], v[1:])


def test_sparse_cover_round_trip():
    cover = torch.rand(30, 9, generator=torch.Generator().manual_seed(0)) < 0.3
    idx = sparse_cover(cover)
    back = torch.zeros(30, 10, dtype=torch.bool).scatter(1, idx, True)[:, :9]
    assert torch.equal(back, cover)


# ----------------------------------------------------------------------------- references


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_centralised_equals_python_sequential_greedy(dtype):
    for seed in range(6):
        graph = random_graph(seed, V=8, A=3, D=7, dtype=dtype)
        g = torch.Generator().manual_seed(seed)
        E, R = 2, 3
        roots = torch.randint(0, 8, (E, R), generator=g)
        weights = (0.1 + torch.rand(E, 7, generator=g, dtype=torch.float64)).to(dtype)
        plan = centralised(graph, roots, 2.0, weights, beam_width=3 ** 4, max_depth=4)
        assert isinstance(plan, ReferencePlan)
        assert plan.paths.shape == (E, R, 5) and plan.reward.shape == (E,) and plan.solo.shape == (E, R)
        for e in range(E):
            vals = python_sequential_greedy(graph, roots[e].tolist(), 2.0, weights[e], 4)
            total = float(weights[e].sum())
            # the union of the greedy team = the sum of the marginal values
            assert float(plan.reward[e]) == pytest.approx(sum(vals) / total, rel=1e-5)
            for r in range(R):
                check_path(graph, plan.paths[e, r].tolist(), int(roots[e, r]), 2.0, 4)
                solo = value_of(graph, plan.paths[e, r].tolist(), weights[e]) / total
                assert float(plan.solo[e, r]) == pytest.approx(solo, rel=1e-5)
            # robot 0's path is its exhaustive solo optimum
            best0, _, _ = exhaustive_best(graph, int(roots[e, 0]), 2.0, weights[e], 4)
            assert float(plan.solo[e, 0]) == pytest.approx(best0 / total, rel=1e-5)


def test_independent_is_every_robots_solo_optimum():
    graph = random_graph(2, V=8, A=3, D=7)
    g = torch.Generator().manual_seed(2)
    roots = torch.randint(0, 8, (3, 2), generator=g)
    weights = torch.rand(3, 7, generator=g, dtype=torch.float64) + 0.1
    plan = independent(graph, roots, 2.0, weights, beam_width=81, max_depth=4)
    for e in range(3):
        total = float(weights[e].sum())
        for r in range(2):
            best, _, _ = exhaustive_best(graph, int(roots[e, r]), 2.0, weights[e], 4)
            assert float(plan.solo[e, r]) == pytest.approx(best / total, rel=1e-6)
        union = path_value(graph.vertex_cover, plan.paths[e : e + 1], weights[e : e + 1])
        assert float(plan.reward[e]) == pytest.approx(float(union[0]))
    cen = centralised(graph, roots, 2.0, weights, beam_width=81, max_depth=4)
    # robot 0 plans the same in both; the greedy team is never worse than its first robot
    assert torch.allclose(cen.solo[:, 0], plan.solo[:, 0])
    assert bool((cen.reward >= cen.solo[:, 0] - 1e-12).all())


def test_same_robot_twice_centralised_second_gets_the_rest():
    graph = random_graph(4, V=8, A=3, D=7)
    roots = torch.tensor([[0, 0]])
    w = torch.rand(1, 7, generator=torch.Generator().manual_seed(0), dtype=torch.float64) + 0.1
    ind = independent(graph, roots, 2.0, w, beam_width=81, max_depth=4)
    assert torch.equal(ind.paths[0, 0], ind.paths[0, 1])
    assert float(ind.reward[0]) == pytest.approx(float(ind.solo[0, 0]))
    cen = centralised(graph, roots, 2.0, w, beam_width=81, max_depth=4)
    assert float(cen.reward[0]) >= float(ind.reward[0])


def test_stacked_graph_equals_per_trial_runs(tiny_world):
    from sims.info_world import make_world
    from torchcomm.decmcts import stack_graphs
    from torchcomm.experiment.info_gathering import TINY_WORLD

    worlds = [tiny_world, make_world(TINY_WORLD, seed=1)]
    graph, V = stack_graphs([w.succ for w in worlds], [w.edge_len for w in worlds], [w.vertex_cover for w in worlds])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(worlds)])
    weights = torch.stack([w.weights for w in worlds])
    for fn in (centralised, independent):
        both = fn(graph, roots, 25.0, weights, beam_width=16, max_depth=5)
        for e, w in enumerate(worlds):
            one = fn(Graph(w.succ, w.edge_len, w.vertex_cover), w.starts[None], 25.0, w.weights[None],
                     beam_width=16, max_depth=5)
            assert torch.equal(torch.where(both.paths[e] >= 0, both.paths[e] - e * V, -1), one.paths[0])
            assert torch.allclose(both.reward[e], one.reward[0]) and torch.allclose(both.solo[e], one.solo[0])


# ----------------------------------------------------------------------------- bad input


def test_bad_input_names_the_argument():
    graph = random_graph(0)
    V, D = graph.vertex_cover.shape
    ok = dict(beam_width=4, max_depth=3)
    roots = torch.tensor([0, 1])
    vw = torch.ones(2, D)
    cases = [
        ("graph", lambda: best_paths((graph.succ,), roots, 1.0, vw, **ok)),
        ("graph.succ", lambda: best_paths(Graph(graph.succ.int(), graph.edge_len, graph.vertex_cover), roots, 1.0, vw, **ok)),
        ("graph.succ", lambda: best_paths(Graph(graph.succ.clamp(max=V - 1) + 1, graph.edge_len, graph.vertex_cover), roots, 1.0, vw, **ok)),
        ("graph.edge_len", lambda: best_paths(Graph(graph.succ, -graph.edge_len.clamp(max=1), graph.vertex_cover), roots, 1.0, vw, **ok)),
        ("graph.vertex_cover", lambda: best_paths(Graph(graph.succ, graph.edge_len, graph.vertex_cover.float()), roots, 1.0, vw, **ok)),
        ("roots", lambda: best_paths(graph, roots.float(), 1.0, vw, **ok)),
        ("roots", lambda: best_paths(graph, torch.tensor([0, V]), 1.0, vw, **ok)),
        ("budget", lambda: best_paths(graph, roots, -1.0, vw, **ok)),
        ("budget", lambda: best_paths(graph, roots, torch.ones(3), vw, **ok)),
        ("budget", lambda: best_paths(graph, roots, "1", vw, **ok)),
        ("value_weights", lambda: best_paths(graph, roots, 1.0, torch.ones(2, D + 1), **ok)),
        ("value_weights", lambda: best_paths(graph, roots, 1.0, -vw, **ok)),
        ("value_weights", lambda: best_paths(graph, roots, 1.0, vw * math.nan, **ok)),
        ("beam_width", lambda: best_paths(graph, roots, 1.0, vw, beam_width=0, max_depth=3)),
        ("max_depth", lambda: best_paths(graph, roots, 1.0, vw, beam_width=2, max_depth=0)),
        ("rank", lambda: best_paths(graph, roots, 1.0, vw, rank="cost", **ok)),
        ("rank", lambda: centralised(graph, roots[None], 1.0, torch.ones(1, D), rank=None, **ok)),
        ("roots", lambda: centralised(graph, roots, 1.0, vw, **ok)),
        ("weights", lambda: centralised(graph, roots[None], 1.0, torch.ones(1, D + 2), **ok)),
        ("weights", lambda: independent(graph, roots[None], 1.0, torch.zeros(1, D), **ok)),
        ("budget", lambda: independent(graph, roots[None], torch.ones(2, 2), torch.ones(1, D), **ok)),
    ]
    for name, call in cases:
        with pytest.raises(ValueError, match=f"^{name}:"):
            call()


def test_dedupe_table_collisions_never_drop_a_distinct_state():
    from torchcomm.functional.centralised import _dedupe

    n = 6
    M = 1 << (2 * n - 1).bit_length()
    # states 0, 1, 2 share a bucket (same low bits), 3 == 0 (a true duplicate, dearer), 4 == 1
    # (cheaper than 1), 5 dead
    base = 5
    state = torch.tensor([[base, base + M, base + 2 * M, base, base + M, base]])
    cost = torch.tensor([[1.0, 2.0, 3.0, 1.5, 0.5, 0.1]])
    live = torch.tensor([[True, True, True, True, True, False]])
    keep = _dedupe(state, cost, live)
    # 4 wins the shared bucket, so 1 (its dearer duplicate) is dropped; 0, 2 and 3 share the
    # bucket but not 4's state: all kept (3 duplicates 0, a wasted slot, never a lost state)
    assert keep.tolist() == [[True, False, True, True, True, True]]
    # without the collision the dearer duplicate goes
    keep = _dedupe(torch.tensor([[base, base, base + 1]]), torch.tensor([[1.0, 0.5, 0.1]]),
                   torch.tensor([[True, True, True]]))
    assert keep.tolist() == [[False, True, True]]
    # equal cost: the lower index wins
    keep = _dedupe(torch.tensor([[7, 7]]), torch.tensor([[1.0, 1.0]]), torch.tensor([[True, True]]))
    assert keep.tolist() == [[True, False]]


def test_deterministic_repeat_and_dtype_of_lengths(tiny_world):
    w = tiny_world
    graph = Graph(w.succ, w.edge_len, w.vertex_cover)
    roots = w.starts
    vw = w.weights.expand(3, -1).contiguous()
    a = best_paths(graph, roots, 25.0, vw, beam_width=8, max_depth=6)
    b = best_paths(graph, roots, 25.0, vw, beam_width=8, max_depth=6)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    g64 = Graph(w.succ, w.edge_len.double(), w.vertex_cover)
    c = best_paths(g64, roots, 25.0, vw.double(), beam_width=8, max_depth=6)
    assert c[1].dtype == torch.float64
    for b_ in range(3):
        check_path(graph, c[0][b_].tolist(), int(roots[b_]), 25.0, 6)


def test_projected_never_worse_than_its_pilot(tiny_world):
    from torchcomm.functional.centralised import PILOT_WIDTH

    w = tiny_world
    graph = Graph(w.succ, w.edge_len, w.vertex_cover)
    roots = torch.arange(0, 120, 7)
    vw = w.weights.expand(roots.numel(), -1).contiguous()
    for W in (4, 32):
        _, pilot = best_paths(graph, roots, 25.0, vw, beam_width=min(W, PILOT_WIDTH), max_depth=8, rank="value")
        p, v = best_paths(graph, roots, 25.0, vw, beam_width=W, max_depth=8, rank="projected")
        assert bool((v >= pilot).all())
        for b in range(roots.numel()):
            check_path(graph, p[b].tolist(), int(roots[b]), 25.0, 8)
            assert value_of(graph, p[b].tolist(), vw[b]) == pytest.approx(float(v[b]), rel=1e-5)


def test_chunked_trees_equal_one_call(monkeypatch):
    import torchcomm.centralised as C

    graph = random_graph(6, V=10, A=3, D=6)
    g = torch.Generator().manual_seed(3)
    roots = torch.randint(0, 10, (5, 3), generator=g)
    weights = torch.rand(5, 6, generator=g, dtype=torch.float64) + 0.1
    full = [fn(graph, roots, 2.0, weights, beam_width=8, max_depth=4) for fn in (centralised, independent)]
    monkeypatch.setattr(C, "CHUNK_CANDIDATES", 8 * 3 * 2)  # two trees per chunk
    for fn, ref in zip((centralised, independent), full):
        got = fn(graph, roots, 2.0, weights, beam_width=8, max_depth=4)
        assert all(torch.equal(a, b) for a, b in zip(got, ref))


# ----------------------------------------------------------------------------- device
# (issue #10 point 2) With ``torch.device("meta")`` as the default device, every factory call
# that names no device makes a meta tensor; the inputs are on the CPU, so such a tensor raises
# when mixed with them or turns the outputs into meta tensors. The searches must give CPU outputs
# identical to the plain run: every tensor they create follows the inputs' device (the hash codes
# of the dedupe included, torchcomm.functional.centralised.hash_codes).


def test_the_meta_device_check_can_fail():
    import torchcomm.functional.centralised as F

    def old_hash_codes(n, *, salt, device=None):  # the pre-fix version: a generator and a draw on no device
        g = torch.Generator().manual_seed(0x5EED + salt)
        z = torch.randint(-(2**62), 2**62, (n + 1,), generator=g, dtype=torch.int64) * 2 + 1
        z[n] = 0
        return z.to(device)

    assert torch.equal(old_hash_codes(7, salt=1), F.hash_codes(7, salt=1))  # same table on the CPU
    with torch.device("meta"):
        with pytest.raises((RuntimeError, NotImplementedError)):
            int(old_hash_codes(7, salt=1, device=torch.device("cpu")).sum())


@pytest.mark.parametrize("rank", ["projected", "value"])
def test_every_created_tensor_follows_the_inputs_device(tiny_world, rank):
    w = tiny_world
    g = Graph(w.succ, w.edge_len, w.vertex_cover)
    R = w.starts.numel()
    vw = torch.rand(R, w.weights.numel(), generator=torch.Generator().manual_seed(0)) * w.weights
    args = (g, w.starts[None], float(w.budget), w.weights[None])
    kw = dict(beam_width=8, max_depth=6, rank=rank)
    ref = (best_paths(g, w.starts, float(w.budget), vw, **kw), centralised(*args, **kw), independent(*args, **kw))
    with torch.device("meta"):
        got = (best_paths(g, w.starts, float(w.budget), vw, **kw), centralised(*args, **kw), independent(*args, **kw))
        val = path_value(w.vertex_cover, got[1].paths, w.weights[None])
    outs = [*got[0], *got[1], *got[2], val]
    assert all(x.device.type == "cpu" for x in outs)
    for a, b in zip(ref, got):
        assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert torch.equal(val, ref[1].reward)


def test_decmcts_beam_candidates_follow_the_inputs_device():
    # DecMCTS's candidates="beam" calls best_paths every beam_every iterations (the rule the
    # planner's own device test, tests/test_decmcts_functional.py, leaves out)
    from sims.info_world import make_world
    from torchcomm.comm import make_policy
    from torchcomm.decmcts import DecMCTS, TrialCoverage, stack_graphs
    from torchcomm.experiment.info_gathering import TINY_WORLD
    from torchcomm.team import BetaSchedule, run_team

    ws = [make_world(TINY_WORLD, s) for s in range(2)]
    g, V = stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
    W = torch.stack([w.weights for w in ws])

    def run():
        obj = TrialCoverage(W)
        pl = DecMCTS(g, roots, TINY_WORLD.budget, obj, iterations=4, sims_per_iteration=4, max_depth=6,
                     num_candidates=4, candidates="beam", reinit="carry", rollout="ratio", beam_width=4, beam_every=2,
                     generator=torch.Generator().manual_seed(3))
        q0, ctx = pl.initial()
        res = run_team(obj, q0, make_policy("all-to-all"), iterations=4, local_step=pl.local_step,
                       beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx,
                       generator=torch.Generator().manual_seed(1))
        return pl, res

    pl_ref, ref = run()
    with torch.device("meta"):
        pl, res = run()
    assert int(pl.champion_changes.sum()) > 0  # the beam champion took part
    for x in (res.final.q, res.utility, pl.paths, pl.state.champion_paths, pl.state.champion_cover):
        assert x.device.type == "cpu"
    assert torch.equal(res.final.q, ref.final.q) and torch.equal(pl.paths, pl_ref.paths)
    assert torch.equal(pl.state.champion_paths, pl_ref.state.champion_paths)


# ----------------------------------------------------------------------------- prepared tables


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("B", [1, 3])
def test_prepared_tables_give_the_same_paths(dtype, B):
    # best_paths(prepared=prepare_beam(...)) == best_paths() bit for bit; the graph in float32,
    # a float64 budget tensor promotes the path lengths (prepare_beam is given that dtype)
    from torchcomm.centralised import prepare_beam

    for seed in range(3):
        graph = random_graph(seed, V=9, A=3, D=6, dtype=torch.float32)
        g = torch.Generator().manual_seed(seed)
        roots = torch.randint(0, 9, (B,), generator=g)
        vw = torch.rand(B, 6, generator=g, dtype=dtype)
        budget = (1.0 + 2.0 * torch.rand(B, generator=g, dtype=torch.float64)).to(dtype)
        cost_dt = torch.promote_types(torch.float32, dtype)
        bg = prepare_beam(graph, cost_dt)
        for rank in ("projected", "value"):
            for W in (1, 4):
                ref = best_paths(graph, roots, budget, vw, beam_width=W, max_depth=4, rank=rank)
                got = best_paths(graph, roots, budget, vw, beam_width=W, max_depth=4, rank=rank, prepared=bg)
                assert torch.equal(ref[0], got[0]) and torch.equal(ref[1], got[1]) and ref[1].dtype == got[1].dtype


def test_prepared_tables_bad_input_names_the_argument():
    from torchcomm.centralised import prepare_beam

    graph = random_graph(0)  # float64 lengths
    other = random_graph(1, V=8)
    V, D = graph.vertex_cover.shape
    roots, vw, ok = torch.tensor([0, 1]), torch.ones(2, D), dict(beam_width=4, max_depth=3)
    cases = [
        ("prepared", lambda: best_paths(graph, roots, 1.0, vw, prepared=(graph.succ,), **ok)),
        ("prepared", lambda: best_paths(graph, roots, 1.0, vw, prepared=prepare_beam(other), **ok)),
        ("prepared", lambda: best_paths(graph, roots, 1.0, vw, prepared=prepare_beam(graph, torch.float32), **ok)),
        ("graph", lambda: best_paths((graph.succ,), roots, 1.0, vw, prepared=prepare_beam(graph), **ok)),
        ("cost_dtype", lambda: prepare_beam(graph, torch.int64)),
        ("graph.succ", lambda: prepare_beam(Graph(graph.succ.int(), graph.edge_len, graph.vertex_cover))),
    ]
    for name, call in cases:
        with pytest.raises(ValueError, match=f"^{name}:"):
            call()


def test_decmcts_beam_rule_builds_the_tables_once_with_the_same_result(monkeypatch):
    # the beam rule builds the tables at its first call of a params object and reuses them
    # (candidates.beam_tables, through the functional beam_graph: one build and one
    # check_beam_inputs per params); building them on every call gives the same champion
    # paths, covers and q. The rule runs the functional kernels only, never the checked
    # best_paths / prepare_beam (issue #10: no per-iteration validation, no planner-to-planner call)
    import torchcomm.centralised as CE
    import torchcomm.functional.centralised as FC
    from sims.info_world import make_world
    from torchcomm.comm import make_policy
    from torchcomm.decmcts import TrialCoverage, stack_graphs
    from torchcomm.decmcts import candidates as CA
    from torchcomm.decmcts import planner as P
    from torchcomm.experiment.info_gathering import TINY_WORLD
    from torchcomm.team import BetaSchedule, run_team

    ws = [make_world(TINY_WORLD, s) for s in range(2)]
    g, V = stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
    obj = TrialCoverage(torch.stack([w.weights for w in ws]))
    calls = {"beam_graph": 0, "search": 0, "check": 0}
    beam_graph, search, check = FC.beam_graph, FC.chunked_beam_search, CA.check_beam_inputs

    def counting(name, fn):
        def spy(*a, **k):
            calls[name] += 1
            return fn(*a, **k)

        return spy

    def refuse(*a, **k):
        raise AssertionError("DecMCTS called the checked beam search")

    monkeypatch.setattr(FC, "beam_graph", counting("beam_graph", beam_graph))
    monkeypatch.setattr(FC, "chunked_beam_search", counting("search", search))
    monkeypatch.setattr(CA, "check_beam_inputs", counting("check", check))
    monkeypatch.setattr(CE, "best_paths", refuse)
    monkeypatch.setattr(CE, "prepare_beam", refuse)
    outs = []
    for cached in (True, False):
        p = P.make_params(g, roots, TINY_WORLD.budget, obj, iterations=3, sims_per_iteration=4, max_depth=6,
                          num_candidates=4, candidates="beam", reinit="carry", rollout="ratio", beam_width=4,
                          beam_every=1)
        s0 = P.init(p)
        q0, ctx0 = P.initial(p, s0)
        for k in calls:
            calls[k] = 0
        with monkeypatch.context() as m:
            if not cached:
                m.setattr(CA, "beam_tables", CA.build_beam_tables)  # a build (and a check) per beam call
            res = run_team(obj, q0, make_policy("all-to-all"), iterations=3, own_ctx=ctx0,
                           local_step=P.team_step(p, generator=torch.Generator().manual_seed(3)),
                           local_state=s0, beta_schedule=BetaSchedule(0.05, 0.9, 0.002),
                           generator=torch.Generator().manual_seed(1))
        if cached:
            bg = CA.beam_tables(p)
            assert bg is CA.beam_tables(p) and bg.step.dtype == p.budget.dtype
        outs.append((res.final.local.champion_paths, res.final.local.champion_cover, res.final.q, dict(calls)))
        assert int(res.final.local.champion_changes.sum()) > 0  # the beam champion took part
    (cp, cc, q, n_cached), (cp0, cc0, q0, n_per_call) = outs
    # beam calls at iterations 0, 1, 2
    assert n_cached == {"beam_graph": 1, "search": 3, "check": 1}, n_cached
    assert n_per_call == {"beam_graph": 3, "search": 3, "check": 3}, n_per_call
    assert torch.equal(cp, cp0) and torch.equal(cc, cc0) and torch.equal(q, q0)


def test_decmcts_beam_inputs_checked_once_name_the_argument():
    # check_beam_inputs: what best_paths checked per beam call beyond make_params / init
    from torchcomm.decmcts.candidates import check_beam_inputs

    graph = random_graph(0)
    V, D = graph.vertex_cover.shape
    roots, bud, w = torch.tensor([[0, 1]]), torch.tensor([1.0, 2.0]), torch.ones(1, D)
    check_beam_inputs(graph, roots, bud, w)  # fine
    check_beam_inputs(graph, roots, torch.tensor([math.inf, 0.0]), w)  # inf and 0 allowed
    empty = Graph(graph.succ[:, :0], graph.edge_len[:, :0], graph.vertex_cover)
    cases = [
        ("graph.succ", lambda: check_beam_inputs(empty, roots, bud, w)),
        ("roots", lambda: check_beam_inputs(graph, roots[:, :0], bud[:0], w)),
        ("budget", lambda: check_beam_inputs(graph, roots, torch.tensor([1.0, -1.0]), w)),
        ("budget", lambda: check_beam_inputs(graph, roots, torch.tensor([1.0, math.nan]), w)),
        ("budget", lambda: check_beam_inputs(graph, roots, torch.tensor([1, 2]), w)),
        ("budget", lambda: check_beam_inputs(graph, roots, torch.ones(3), w)),
    ]
    for name, call in cases:
        with pytest.raises(ValueError, match=f"^{name}:"):
            call()
