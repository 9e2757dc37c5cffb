"""The native (numba) search backend against the torch eager kernels: bit-identical trees.

B trees, N nodes, A actions, D disks, H max sequence length, S simulations.
"""

from __future__ import annotations

import math

import pytest
import torch

from torchcomm.decmcts.rollouts import lookahead_policy, ratio_policy
from torchcomm.functional.mcts import native
from torchcomm.mcts import Graph, init_tree, prepare_graph, search

pytestmark = pytest.mark.skipif(native.native_available(torch.float64) is not None,
                                reason=f"native backend unavailable: {native.native_available(torch.float64)}")

FIELDS_MSG = "fields differing between backend='numba' and backend='torch'"


def float_graph(V, A, D, seed, dtype, p_none=0.25):
    """Random directed graph with non-dyadic float lengths (rounding matters) and random disks."""
    g = torch.Generator().manual_seed(seed)
    succ = torch.randint(0, V, (V, A), generator=g)
    succ[torch.rand(V, A, generator=g) < p_none] = -1
    lens = (0.05 + torch.rand(V, A, generator=g, dtype=torch.float64)).to(dtype)
    lens[succ < 0] = math.inf
    cover = torch.rand(V, D, generator=g) < 3.0 / V
    return Graph(succ, lens, cover)


def grow(backend, g, roots, bud, w, calls, *, N, md, seed=5, given=False, inplace=False, **kw):
    """``calls`` searches of S simulations each on one tree (the DecMCTS pattern when > 1)."""
    A = g.succ.shape[1]
    t = init_tree(roots, bud, num_nodes=N, max_depth=md, num_actions=A)
    gen = torch.Generator().manual_seed(seed)
    for S in calls:
        if given:
            u = torch.rand(S, roots.shape[0], md + 1, generator=gen, dtype=torch.float64)  # cast by search
            t = search(t, g, w, S, uniforms=u, inplace=inplace, backend=backend, **kw)
        else:
            t = search(t, g, w, S, generator=gen, inplace=inplace, backend=backend, **kw)
    return t


def assert_same(a, b):
    bad = [f for f, x, y in zip(a._fields, a, b) if not (x.dtype == y.dtype and torch.equal(x, y))]
    assert not bad, f"{FIELDS_MSG}: {bad}"


def test_torch_sum_matches_tensor_sum_for_every_length():
    k = native._kernels()
    g = torch.Generator().manual_seed(0)
    for dt in (torch.float32, torch.float64):
        W = native.lanes(dt)
        for n in range(1, 140):
            x = ((torch.rand(6, n, generator=g) - 0.3) * 10 ** (torch.rand(6, n, generator=g) * 7)).to(dt)
            got = torch.tensor([float(k.torch_sum(r, n, W)) for r in x.numpy()], dtype=dt)
            assert torch.equal(got, x.sum(-1)), (dt, n)


ROLLOUTS = [dict(), dict(rollout="greedy", rollout_epsilon=0.0), dict(rollout="greedy", rollout_epsilon=0.3),
            dict(rollout=ratio_policy(0.0)), dict(rollout=ratio_policy(0.2))]


@pytest.mark.parametrize("dt", [torch.float32, torch.float64])
@pytest.mark.parametrize("B", [1, 3, 6])
def test_native_equals_torch_every_rollout_and_option(dt, B):
    g = float_graph(25, 5, 12, seed=B, dtype=dt)
    gen = torch.Generator().manual_seed(B)
    roots = torch.randint(0, 25, (B,), generator=gen)
    bud = (0.5 + 3 * torch.rand(B, generator=gen, dtype=torch.float64)).to(dt)
    if B == 6:
        bud[0] = math.inf  # every walk ends at max_depth
    w = torch.rand(B, 12, generator=gen, dtype=dt) - 0.2  # some negative values
    variants = [dict(kw, **opt) for kw in ROLLOUTS for opt in (dict(), dict(expand="first"))]
    variants += [dict(normalise_uct=True, c_p=0.3), dict(c_p=0.0), dict(gamma=1.0), dict(normalise_uct=True, c_p=0.0,
                 rollout="greedy")]
    for kw in variants:
        for given in (False, True):
            ref = grow("torch", g, roots, bud, w, [9, 7], N=30, md=6, given=given, **kw)
            got = grow("numba", g, roots, bud, w, [9, 7], N=30, md=6, given=given, **kw)
            assert_same(ref, got)


@pytest.mark.parametrize("dt", [torch.float32, torch.float64])
def test_native_equals_torch_full_tree_inplace_and_many_calls(dt):
    # a tree that fills up (N < simulations + 1), grown in place over several calls
    g = float_graph(40, 6, 20, seed=7, dtype=dt)
    gen = torch.Generator().manual_seed(2)
    roots = torch.randint(0, 40, (5,), generator=gen)
    bud = torch.full((5,), 2.5, dtype=dt)
    w = torch.rand(5, 20, generator=gen, dtype=dt)
    for kw in (dict(), dict(rollout=ratio_policy(0.0), c_p=0.1)):
        ref = grow("torch", g, roots, bud, w, [8] * 6, N=35, md=8, inplace=True, **kw)
        got = grow("numba", g, roots, bud, w, [8] * 6, N=35, md=8, inplace=True, **kw)
        assert_same(ref, got)
        assert int(got.num_nodes.min()) == 35  # full


def test_native_pending_choices_go_through_exact_torch_log():
    # every log-dependent D-UCT choice sent to the pause / torch.log / resolve path: same trees
    g = float_graph(30, 5, 12, seed=3, dtype=torch.float32)
    roots = torch.arange(4)
    bud = torch.full((4,), 2.0)
    w = torch.rand(4, 12, generator=torch.Generator().manual_seed(0))
    ref = grow("torch", g, roots, bud, w, [20, 20], N=50, md=6)
    before = native._STATE.get("resolved", 0)
    native._STATE["force_pending"] = 1
    try:
        got = grow("numba", g, roots, bud, w, [20, 20], N=50, md=6)
    finally:
        native._STATE["force_pending"] = 0
    assert native._STATE.get("resolved", 0) - before > 100
    assert_same(ref, got)


def test_native_is_batch_independent_and_leaves_the_input_alone():
    g = float_graph(25, 5, 12, seed=1, dtype=torch.float64)
    roots, bud = torch.tensor([3, 8, 11]), torch.full((3,), 2.0, dtype=torch.float64)
    w = torch.rand(3, 12, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    u = torch.rand(12, 3, 7, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    t0 = init_tree(roots, bud, num_nodes=13, max_depth=6, num_actions=5)
    copy = [x.clone() for x in t0]
    both = search(t0, g, w, 12, uniforms=u, backend="numba")
    assert all(torch.equal(x, y) for x, y in zip(t0, copy))  # inplace=False: a copy is grown
    one = search(init_tree(roots[1:2], bud[1:2], num_nodes=13, max_depth=6, num_actions=5), g, w[1:2], 12,
                 uniforms=u[:, 1:2], backend="numba")
    assert all(torch.equal(x[1:2], y) for x, y in zip(both, one))


def test_auto_picks_numba_where_supported_and_torch_elsewhere():
    from torchcomm.functional import mcts as F
    from torchcomm.mcts import resolve_backend

    g = float_graph(10, 3, 4, seed=0, dtype=torch.float32)
    t = init_tree(torch.tensor([0]), torch.tensor([2.0]), num_nodes=5, max_depth=3, num_actions=3)
    ctx = F.make_context(prepare_graph(g, torch.float32), torch.ones(1, 4), 0.9, 8)
    opts = F.SimOptions()
    assert resolve_backend("auto", t, ctx, opts) == "numba"
    assert resolve_backend("torch", t, ctx, opts) == "torch"
    assert resolve_backend("auto", t, ctx, opts, compile=True) == "torch"
    for bad in (opts._replace(reward=lambda p: p.sum(-1).float()), opts._replace(policy=F.softmax_policy(1.0)),
                opts._replace(policy=lookahead_policy(torch.tensor([2.0])))):
        assert resolve_backend("auto", t, ctx, bad) == "torch"
    assert resolve_backend("auto", t, ctx, opts._replace(policy=F.epsilon_greedy_policy(0.1))) == "numba"
    assert resolve_backend("auto", t, ctx, opts._replace(policy=ratio_policy(0.1))) == "numba"


def test_backend_numba_names_the_unsupported_option():
    g = float_graph(10, 3, 4, seed=0, dtype=torch.float32)
    t = init_tree(torch.tensor([0]), torch.tensor([2.0]), num_nodes=5, max_depth=3, num_actions=3)
    w = torch.ones(1, 4)
    gen = torch.Generator().manual_seed(0)
    cases = [(dict(compile=True), "compile"), (dict(reward=lambda p: (p >= 0).sum(-1).float()), "reward"),
             (dict(rollout="softmax"), "rollout"), (dict(rollout=lookahead_policy(torch.tensor([2.0]))), "rollout")]
    for kw, name in cases:
        with pytest.raises(ValueError, match=f"backend='numba': {name}"):
            search(t, g, w, 2, generator=gen, backend="numba", **kw)
    with pytest.raises(ValueError, match="backend='numba': value_weights"):
        search(t, g, w.clone().requires_grad_(), 2, generator=gen, backend="numba")
    with pytest.raises(ValueError, match="backend: expected 'auto', 'torch' or 'numba'"):
        search(t, g, w, 2, generator=gen, backend="cuda")
    # auto with the same options runs the torch kernels (no error)
    search(t, g, w, 2, generator=gen, rollout="softmax")


def test_without_numba_auto_falls_back_and_numba_raises(monkeypatch):
    g = float_graph(12, 3, 4, seed=2, dtype=torch.float32)
    roots, bud, w = torch.tensor([0, 5]), torch.full((2,), 2.0), torch.ones(2, 4)
    ref = grow("torch", g, roots, bud, w, [6], N=7, md=4)
    monkeypatch.setitem(native._STATE, "kernels", None)
    monkeypatch.setitem(native._STATE, "error", "numba is not importable (test); install it with `pip install numba`")
    assert_same(ref, grow("auto", g, roots, bud, w, [6], N=7, md=4))
    with pytest.raises(ValueError, match="numba is not importable"):
        grow("numba", g, roots, bud, w, [6], N=7, md=4)


def test_failed_self_check_makes_auto_run_torch(monkeypatch):
    # a machine where torch's sum order or log differs from the emulation: auto -> torch, numba -> error
    g = float_graph(12, 3, 4, seed=2, dtype=torch.float32)
    roots, bud, w = torch.tensor([0, 5]), torch.full((2,), 2.0), torch.ones(2, 4)
    calls = []
    monkeypatch.setattr("torchcomm.mcts.native_simulations", lambda *a, **k: calls.append(1))
    monkeypatch.setitem(native._STATE, ("check", torch.float32), "torch.sum order differs (test)")
    grow("auto", g, roots, bud, w, [6], N=7, md=4)
    assert not calls
    with pytest.raises(ValueError, match="torch.sum order differs"):
        grow("numba", g, roots, bud, w, [6], N=7, md=4)
    assert native.native_available(torch.float64) is None  # per dtype


def test_native_equals_torch_when_the_duct_constants_change_between_calls():
    # the cached D-UCT choices are recomputed (torch, tree_scratch) when gamma / c_p change
    g = float_graph(30, 5, 12, seed=11, dtype=torch.float32)
    roots, bud = torch.arange(4), torch.full((4,), 2.0)
    w = torch.rand(4, 12, generator=torch.Generator().manual_seed(1))
    out = []
    for backend in ("torch", "numba"):
        t = init_tree(roots, bud, num_nodes=40, max_depth=6, num_actions=5)
        gen = torch.Generator().manual_seed(0)
        for kw in (dict(c_p=0.3), dict(c_p=0.1, gamma=0.8), dict(c_p=0.1, gamma=0.8, normalise_uct=True)):
            t = search(t, g, w, 10, generator=gen, inplace=True, backend=backend, **kw)
        out.append(t)
    assert_same(*out)


def test_environment_variable_overrides_auto(monkeypatch):
    g = float_graph(10, 3, 4, seed=0, dtype=torch.float32)
    t = init_tree(torch.tensor([0]), torch.tensor([2.0]), num_nodes=5, max_depth=3, num_actions=3)
    calls = []
    monkeypatch.setattr("torchcomm.mcts.native_simulations", lambda *a, **k: calls.append(1))
    monkeypatch.setenv("TORCHCOMM_MCTS_BACKEND", "torch")
    search(t, g, torch.ones(1, 4), 2, generator=torch.Generator().manual_seed(0))
    assert not calls
    monkeypatch.setenv("TORCHCOMM_MCTS_BACKEND", "auto")
    search(t, g, torch.ones(1, 4), 2, generator=torch.Generator().manual_seed(0))
    assert calls


@pytest.mark.parametrize("rule", [dict(), dict(candidates="beam", reinit="carry", rollout="ratio", rollout_epsilon=0.0),
                                  dict(rollout="greedy", normalise_uct=True, share_draws=2)])
def test_decmcts_native_equals_torch(rule):
    from sims.info_world import make_world
    from torchcomm.comm import make_policy
    from torchcomm.decmcts import DecMCTS, TrialCoverage, stack_graphs
    from torchcomm.experiment.info_gathering import TINY_WORLD
    from torchcomm.team import BetaSchedule, run_team

    ws = [make_world(TINY_WORLD, s) for s in range(2)]
    g, V = stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
    obj = TrialCoverage(torch.stack([w.weights for w in ws]))
    out = []
    for backend in ("torch", "numba"):
        pl = DecMCTS(g, roots, TINY_WORLD.budget, obj, iterations=6, sims_per_iteration=8, max_depth=8,
                     num_candidates=4, generator=torch.Generator().manual_seed(3), backend=backend, **rule)
        q0, ctx = pl.initial()
        res = run_team(obj, q0, make_policy("all-to-all"), iterations=6, local_step=pl.local_step,
                       beta_schedule=BetaSchedule(), own_ctx=ctx, generator=torch.Generator().manual_seed(1))
        out.append((res.final.q, pl.paths, pl.state.tree))
    (qa, pa, ta), (qb, pb, tb) = out
    assert torch.equal(qa, qb) and torch.equal(pa, pb)
    assert_same(ta, tb)


def test_decmcts_backend_numba_with_ratio2_is_an_error():
    from torchcomm.decmcts import DecMCTS, TrialCoverage

    g = float_graph(10, 3, 4, seed=0, dtype=torch.float32)
    pl = DecMCTS(g, torch.tensor([[0, 1]]), 2.0, TrialCoverage(torch.ones(1, 4)), iterations=2, sims_per_iteration=2,
                 max_depth=3, num_candidates=2, rollout="ratio2", backend="numba")
    q0, ctx = pl.initial()
    with pytest.raises(ValueError, match="backend='numba': rollout"):
        pl.local_step(0, _team(q0, ctx), torch.tensor(0.1))
    with pytest.raises(ValueError, match="backend: expected"):
        DecMCTS(g, torch.tensor([[0, 1]]), 2.0, TrialCoverage(torch.ones(1, 4)), iterations=2, backend="fast")
    with pytest.raises(ValueError, match="DecMCTS's own arguments"):
        DecMCTS(g, torch.tensor([[0, 1]]), 2.0, TrialCoverage(torch.ones(1, 4)), iterations=2,
                search_options={"backend": "numba"})


def _team(q, ctx):
    from torchcomm.team import TeamState

    R = q.shape[1]
    return TeamState(q, q[:, None].expand(-1, R, -1, -1), ctx, (ctx[0][:, None].expand(-1, R, -1, -1, -1),), None)


@pytest.mark.parametrize("dt", [torch.float32, torch.float64])
def test_native_equals_torch_on_degenerate_shapes(dt):
    # one action, no disks, max_depth 1, zero budget (no move at all), infinite budget
    for V, A, D, md, b in [(8, 1, 3, 4, 3.0), (10, 3, 0, 4, 2.0), (10, 3, 4, 1, 2.0), (10, 3, 4, 4, 0.0),
                           (10, 3, 4, 5, math.inf)]:
        g = float_graph(V, A, D, seed=A + D, dtype=dt)
        roots, bud = torch.tensor([0, 3, 7]), torch.full((3,), b, dtype=dt)
        w = torch.rand(3, D, generator=torch.Generator().manual_seed(0), dtype=dt)
        for kw in (dict(), dict(rollout="greedy", rollout_epsilon=0.0), dict(normalise_uct=True)):
            ref = grow("torch", g, roots, bud, w, [7, 5], N=10, md=md, **kw)
            assert_same(ref, grow("numba", g, roots, bud, w, [7, 5], N=10, md=md, **kw))
