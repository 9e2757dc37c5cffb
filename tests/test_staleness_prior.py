"""The never-heard prior from reachable plans (issue #9 deliver 4, ``torchcomm/staleness/prior.py``).

References: the random walks against a plain per-walk loop; the batched prior against a per-pair
loop that evaluates the objective's own ``expected_local`` with the teammate's (and, for
``"reach"``, the observer's) entry replaced by one walk — no closed form in the reference; the
zero / positive pattern on a tiny constructed world with an isolated robot.
"""

from __future__ import annotations

import pytest
import torch

from torchcomm.decmcts import TrialCoverage
from torchcomm.objectives import Chain
from torchcomm.staleness import CalibratedPlanner, random_walk_cover
from torchcomm.staleness.prior import pair_disk_values, reachable_prior_m2, walk_covers
from torchcomm.staleness.variants import CALIBRATED_VARIANTS
from staleness_refs import dijkstra, tiny_world, random_learned_state


def _walk_loop(succ, length, vc, roots, budget, u):
    H, E, R, W, A = u.shape
    out = torch.zeros(E, R, W, vc.shape[1], dtype=torch.bool)
    for e in range(E):
        for r in range(R):
            for w in range(W):
                v, b = int(roots[e, r]), float(budget[e, r])
                cov = vc[v].clone()
                for s in range(H):
                    ok = [a for a in range(A) if succ[v, a] >= 0 and float(length[v, a]) <= b]
                    if ok:
                        a = max(ok, key=lambda a: float(u[s, e, r, w, a]))
                        b -= float(length[v, a])
                        v = int(succ[v, a])
                    cov |= vc[v]
                out[e, r, w] = cov
    return out


def test_walk_covers_match_walk_loop_and_their_mean_is_random_walk_cover():
    g = torch.Generator().manual_seed(3)
    V, A, D, E, R, W, H = 8, 3, 6, 2, 3, 5, 4
    succ = torch.randint(-1, V, (V, A), generator=g)
    length = torch.rand(V, A, generator=g, dtype=torch.float64) * 2 + 0.5
    vc = torch.rand(V, D, generator=g) < 0.3
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.full((E, R), 3.5, dtype=torch.float64)
    u = torch.rand(H, E, R, W, A, generator=g)
    out = walk_covers(succ, length, vc, roots, budget, walks=W, max_depth=H, uniforms=u)
    assert out.dtype == torch.bool and out.shape == (E, R, W, D)
    assert torch.equal(out, _walk_loop(succ, length, vc, roots, budget, u))
    assert torch.equal(out.double().mean(2), random_walk_cover(succ, length, vc, roots, budget, walks=W, max_depth=H,
                                                               uniforms=u))
    # drawn with a generator: the same draws as random_walk_cover from the same seed
    a = walk_covers(succ, length, vc, roots, budget, walks=W, max_depth=H, generator=torch.Generator().manual_seed(5))
    b = random_walk_cover(succ, length, vc, roots, budget, walks=W, max_depth=H, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a.double().mean(2), b)


def _case(E, R=3, K=2, D=5, W=3, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.1
    views = (views / views.sum(-1, keepdim=True)).to(dtype)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
    walks = torch.rand(E, R, W, D, generator=g) < 0.4
    weights = torch.rand(E, D, generator=g, dtype=torch.float64).to(dtype) + 0.05
    return views, cover, walks, weights


def _local(obj, q, cover, i):
    """E_i[f^i] of ``q [R, K]``, ``cover [R, K, D]`` (one trial), via the objective (trial dim 1)."""
    return float(obj.kernel_expected_local(q.unsqueeze(0), cover.unsqueeze(0).to(q.dtype))[0, i])


def _prior_loop(views, cover, walks, weights, kind):
    E, R, _, K = views.shape
    W = walks.shape[2]
    out = torch.zeros(E, R, R, dtype=torch.float64)
    for e in range(E):
        obj = TrialCoverage(weights[e:e + 1].double())
        for i in range(R):
            for j in range(R):
                if i == j:
                    continue
                q = views[e, i].double().clone()
                cv = cover[e, i].double().clone()
                acc, n = 0.0, 0
                mine = [None] if kind == "current" else list(range(W))
                for wi in mine:
                    qi, ci = q.clone(), cv.clone()
                    if wi is not None:  # i at its own walk wi (every candidate that walk)
                        ci[i] = walks[e, i, wi].double().expand(K, -1)
                    base = _local(obj, qi, ci, i)
                    for w in range(W):
                        cj = ci.clone()
                        cj[j] = walks[e, j, w].double().expand(K, -1)  # j at its walk w, any q
                        d = _local(obj, qi, cj, i) - base
                        acc += d * d
                        n += 1
                out[e, i, j] = acc / n
    return out


@pytest.mark.parametrize("kind", ["reach", "current", "current_or_reach"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("E", [1, 3])
def test_reachable_prior_matches_pair_loop(kind, dtype, E):
    views, cover, walks, weights = _case(E, dtype=dtype, seed=E)
    if kind == "current_or_reach":  # observer 1 of trial 0 at its start, a disk nobody else can reach
        cover = cover.clone()
        cover[0, 1, :, :, 0] = False  # nobody covers disk 0 in observer 1's copies ...
        cover[0, 1, 1] = False
        cover[0, 1, 1, :, 0] = True  # ... but observer 1 itself, with every candidate
        walks = walks.clone()
        walks[0, :, :, 0] = False
        walks[0, 1, :, 0] = True
    w = weights / weights.sum(-1, keepdim=True)  # TrialCoverage normalises: compare on the same weights
    got = reachable_prior_m2(views, cover, w, walks, kind=kind)
    if kind == "current_or_reach":
        cur, reach = (_prior_loop(views, cover, walks, w, k) for k in ("current", "reach"))
        blank = (cur == 0).all(-1, keepdim=True)
        assert bool(blank[0, 1]) and not bool(blank.all())
        ref = torch.where(blank, reach, cur)
    else:
        ref = _prior_loop(views, cover, walks, w, kind)
    assert got.dtype == torch.float64 and got.shape == (E, 3, 3) and float(ref.max()) > 0
    tol = 1e-12 if dtype == torch.float64 else 1e-6
    assert torch.allclose(got, ref, rtol=tol * 10, atol=tol * float(ref.max()))
    assert float(got.diagonal(dim1=-2, dim2=-1).abs().max()) == 0.0


def test_pair_disk_values_match_loop():
    views, cover, _, weights = _case(2, R=4, seed=9)
    a, p = pair_disk_values(views, cover, weights)
    for e in range(2):
        for i in range(4):
            pl = [(views[e, i, l].unsqueeze(-1) * cover[e, i, l].double()).sum(0) for l in range(4)]
            for j in range(4):
                ref = weights[e].clone()
                for l in range(4):
                    if l not in (i, j):
                        ref = ref * (1 - pl[l])
                assert torch.allclose(a[e, i, j], ref, rtol=1e-12, atol=1e-15)
                assert torch.allclose(p[e, i, j], pl[j], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_tiny_world_isolated_zero_exactly_overlapping_positive(dtype):
    succ, length, vc, roots, budget = tiny_world()
    walks = walk_covers(succ, length, vc, roots, budget, walks=16, max_depth=2, generator=torch.Generator().manual_seed(0))
    K, D = 2, 6
    own = vc[roots[0]].view(1, 3, 1, D).expand(1, 3, K, D)  # never heard: every copy stays at its start
    cover = own.unsqueeze(1).expand(1, 3, 3, K, D)
    views = torch.full((1, 3, 3, K), 0.5, dtype=dtype)
    w = torch.full((1, D), 1.0 / D, dtype=dtype)
    for kind in ("reach", "current"):
        m2 = reachable_prior_m2(views, cover, w, walks, kind=kind)[0]
        for i, j in ((0, 2), (2, 0), (1, 2), (2, 1)):
            assert float(m2[i, j]) == 0.0, (kind, i, j)  # disjoint reachable sets: exactly 0
    reach = reachable_prior_m2(views, cover, w, walks, kind="reach")[0]
    assert float(reach[0, 1]) > 0 and float(reach[1, 0]) > 0
    # "current": the observer at its current candidates — they cover only its start, which the
    # other can reach (vertex 0 from 3 needs 3 edges: not within budget 2), so 0 here; "reach" sees
    # that both can reach vertices 1 and 2. This is the flaw of evaluating the prior at trivial candidates.
    cur = reachable_prior_m2(views, cover, w, walks, kind="current")[0]
    assert float(cur[0, 1]) == 0.0 and float(cur[1, 0]) == 0.0
    both = reachable_prior_m2(views, cover, w, walks, kind="current_or_reach")[0]
    assert torch.equal(both, reach)  # every observer is still at its start: its reachable plans


def test_planner_asks_overlapping_never_heard_first_and_never_the_isolated():
    """Budget of one request per requester and step; every copy never heard and identical candidates
    (σ̃ = 0): robot 0 and 1 ask each other, robot 2 (disjoint) asks nobody and is never asked."""
    succ, length, vc, roots, budget = tiny_world()
    walks = walk_covers(succ, length, vc, roots, budget, walks=16, max_depth=2, generator=torch.Generator().manual_seed(0))
    K, D = 2, 6
    obj = TrialCoverage(torch.ones(1, D, dtype=torch.float64))
    own = vc[roots[0]].view(1, 3, 1, D).expand(1, 3, K, D)
    copies = own.unsqueeze(1).expand(1, 3, 3, K, D).clone()
    views = torch.full((1, 3, 3, K), 0.5, dtype=torch.float64)
    row = dict(CALIBRATED_VARIANTS["calibrated_budget_reach"], budget_share=0.5)
    pol = CalibratedPlanner(obj, 2, float("inf"), 4, 0.5, 0.01, prior_ctx=(walks.double().mean(2, keepdim=True)
                                                                          .expand(1, 3, K, D),),
                            prior_walks=walks, **row)
    st = pol.init(views)
    d = pol.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(0))
    req = d.requests[0]
    assert bool(req[0, 1]) and bool(req[1, 0])
    assert not bool(req[:, 2].any()) and not bool(req[2].any())
    assert float(d.sigma[0, 0, 2].abs().max()) == 0.0 and float(d.sigma[0, 2].abs().max()) == 0.0
    # the never-heard no-reply node: σ² = κ² σ̃² + c_i σ⁰² with κ = c = 1 and σ̃ = 0 here
    ref = reachable_prior_m2(views, copies, obj.weights, walks, kind="reach")[0]
    for t in range(2):
        assert torch.allclose(d.sigma[0, 0, 1, t, t + 1].double() ** 2, ref[0, 1], rtol=1e-9)


@pytest.mark.parametrize("row", [r for r, kw in CALIBRATED_VARIANTS.items()
                                 if {"prior_kind", "unheard_model", "prior_fit"} & set(kw) and "unheard_sigma" not in kw])
def test_new_rows_without_walks_are_the_calibrated_budget_row(row):
    """The chain game passes no plans and has no never-heard teammate: every new row then decides and
    learns exactly as calibrated_budget over a few steps of a chain team (with the row's noise fit, the
    one option of these rows that acts on heard pairs too)."""
    g = torch.Generator().manual_seed(2)
    views = torch.rand(2, 3, 3, 3, generator=g, dtype=torch.float64)
    views = views / views.sum(-1, keepdim=True)
    ref = dict(CALIBRATED_VARIANTS["calibrated_budget"], **{k: v for k, v in CALIBRATED_VARIANTS[row].items()
                                                            if k == "noise_fit"})
    a = CalibratedPlanner(Chain(3, 3), 2, float("inf"), 4, **ref)
    b = CalibratedPlanner(Chain(3, 3), 2, float("inf"), 4, **CALIBRATED_VARIANTS[row])
    sa, sb = a.init(views), b.init(views)
    for n in range(4):
        da = a.decide(sa, views, generator=torch.Generator().manual_seed(n))
        db = b.decide(sb, views, generator=torch.Generator().manual_seed(n))
        assert torch.equal(da.requests, db.requests) and torch.equal(da.sigma, db.sigma), n
        views = torch.roll(views, 1, -1)  # the teammates move: replies show real moves
        sa, sb = a.observe(sa, da, da.requests, views), b.observe(sb, db, db.requests, views)


def test_bad_input():
    views, cover, walks, weights = _case(1)
    with pytest.raises(ValueError, match="kind"):
        reachable_prior_m2(views, cover, weights, walks, kind="mean")
    obj = TrialCoverage(weights)
    with pytest.raises(ValueError, match="prior_kind"):
        CalibratedPlanner(obj, 2, 1.0, prior_kind="mean")
    with pytest.raises(ValueError, match="prior_walks"):
        CalibratedPlanner(obj, 2, 1.0, prior_walks=walks[0])
    with pytest.raises(ValueError, match="prior_walks"):
        CalibratedPlanner(Chain(3, 3), 2, 1.0, prior_walks=walks)
    with pytest.raises(ValueError, match="prior_walks"):
        CalibratedPlanner(obj, 2, 1.0, prior_walks=walks[..., :2])
    with pytest.raises(ValueError, match="walks"):
        walk_covers(torch.zeros(2, 1, dtype=torch.int64), torch.ones(2, 1), torch.ones(2, 1, dtype=torch.bool),
                    torch.zeros(1, 1, dtype=torch.int64), torch.ones(1, 1), walks=0, max_depth=1)


def _learned(pol, views, seed=4):
    """A state with random learned counts and sums, and two never-heard pairs."""
    return random_learned_state(pol, views, seed, unheard=((0, 2), (1, 0)), n_prior_low=1)


@pytest.mark.parametrize("model", ["prior", "stale"])
def test_never_heard_node_matches_loop(model):
    """σ² of every node with the reachable prior: heard pairs κ² σ̃² + s_ij g_i(τ_eff); the never-heard
    no-reply node κ² σ̃² + c_i σ⁰² ("prior") or + max(c_i σ⁰², s_ij g_i(age + t)) ("stale")."""
    from torchcomm.comm import BeliefPlanner

    E, R, K, D, T, B = 1, 3, 2, 5, 3, 4
    views, cover, walks, weights = _case(E, R=R, K=K, D=D, W=4, seed=11)
    obj = TrialCoverage(weights)
    kw = dict(staleness="curve", noise_fit="moment", prior_scale=True, bins=B, prior_kind="reach")
    pol = CalibratedPlanner(obj, T, 1e-3, 5, 0.5, 0.01, prior_walks=walks, unheard_model=model, **kw)
    st = _learned(pol, views)
    d = pol.decide(st, views, cover, betas=0.1, generator=torch.Generator().manual_seed(0))
    base = BeliefPlanner(obj, T, 1e-3, 5, 0.5, 0.01).decide(st.particles, views, cover, betas=0.1,
                                                          generator=torch.Generator().manual_seed(0))
    v = reachable_prior_m2(views, cover, obj.weights, walks, kind="reach")
    assert float(v[0, 0, 2]) > 0 and float(v[0, 1, 0]) > 0
    k2, _, _ = pol.estimates(st, v)
    g, sf = pol.curve(st, v)
    cf = pol.prior_factor(st)
    checked = 0
    for i in range(R):
        for j in range(R):
            for t in range(1, T + 1):
                for tau in range(0, t + 1):
                    s2 = float(k2[0, i, j]) * float(base.sigma[0, i, j, t - 1, tau]) ** 2
                    if i == j:
                        ref = 0.0
                    elif tau == 0:
                        ref = s2 ** 0.5
                    else:
                        eff = int(st.age[0, i, j]) + t if tau == t else tau
                        stale = float(sf[0, i, j]) * float(g[0, i, j, min(eff, B) - 1])
                        if tau == t and not bool(st.heard[0, i, j]):
                            p0 = float(cf[0, i, j]) * float(v[0, i, j])
                            stale = max(p0, stale) if model == "stale" else p0
                            checked += 1
                        ref = (s2 + stale) ** 0.5
                    got = float(d.sigma[0, i, j, t - 1, tau])
                    assert got == pytest.approx(ref, rel=1e-5, abs=1e-12), (model, i, j, t, tau)
    assert checked == 2 * T


def test_target_paths_are_shortest_paths_to_reachable_targets():
    """One disk per vertex: every returned cover is the vertex set of a shortest path from the start to
    its farthest vertex, which lies within the budget (a plain Dijkstra as the reference)."""
    from torchcomm.staleness.prior import target_path_covers

    g = torch.Generator().manual_seed(4)
    V, A, E, R, W = 12, 3, 2, 2, 6
    succ = torch.randint(-1, V, (V, A), generator=g)
    length = torch.rand(V, A, generator=g, dtype=torch.float64) + 0.5
    vc = torch.eye(V, dtype=torch.bool)
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.full((E, R), 2.5, dtype=torch.float64)
    out = target_path_covers(succ, length, vc, roots, budget, walks=W, generator=torch.Generator().manual_seed(1))
    assert out.shape == (E, R, W, V)
    assert len({tuple(out[e, r, w].tolist()) for e in range(E) for r in range(R) for w in range(W)}) > E * R  # spread
    for e in range(E):
        for r in range(R):
            root = int(roots[e, r])
            dist = dijkstra(succ, length, root)
            for w in range(W):
                S = [v for v in range(V) if bool(out[e, r, w, v])]
                assert root in S and all(dist.get(v, float("inf")) <= 2.5 for v in S)
                t = max(S, key=lambda v: dist[v])
                sub = succ.clone()
                sub[~torch.isin(sub, torch.tensor(S))] = -1  # the subgraph the path's vertices induce
                sub[[v for v in range(V) if v not in S]] = -1
                assert dijkstra(sub, length, root).get(t) == pytest.approx(dist[t], rel=1e-12)


def test_tiny_world_paths_isolated_zero_overlapping_positive():
    from torchcomm.staleness.prior import target_path_covers

    succ, length, vc, roots, budget = tiny_world()
    paths = target_path_covers(succ, length, vc, roots, budget, walks=16, generator=torch.Generator().manual_seed(0))
    K, D = 2, 6
    cover = vc[roots[0]].view(1, 1, 3, 1, D).expand(1, 3, 3, K, D)
    views = torch.full((1, 3, 3, K), 0.5, dtype=torch.float64)
    m2 = reachable_prior_m2(views, cover, torch.full((1, D), 1.0 / D, dtype=torch.float64), paths)[0]
    assert all(float(m2[i, j]) == 0.0 for i, j in ((0, 2), (2, 0), (1, 2), (2, 1)))
    assert float(m2[0, 1]) > 0 and float(m2[1, 0]) > 0


def test_prior_fit_first_learns_c_from_first_replies_only():
    """``prior_fit="first"``: the prior sums take the first replies of never-heard pairs only (e² and the
    prior at their decision), every other learned sum takes exactly the other replies (as if the first
    ones were not measured), and the calibration statistics take every reply."""
    from torchcomm.staleness import learn as L
    from torchcomm.staleness.measure import Measured

    E, R = 2, 3
    views, cover, walks, weights = _case(E, R=R, seed=5)
    pol = CalibratedPlanner(TrialCoverage(weights), 2, 1e-3, 4, prior_walks=walks, staleness="curve",
                            noise_fit="moment", prior_scale=True, bins=4)
    st = _learned(pol, views)
    g = torch.Generator().manual_seed(8)
    mask = torch.rand(E, R, R, generator=g) < 0.7
    mask &= ~torch.eye(R, dtype=torch.bool)
    unheard = torch.rand(E, R, R, generator=g) < 0.5
    pm = torch.rand(E, R, R, generator=g, dtype=torch.float64) * 1e-3
    from torchcomm.staleness.measure import Pending

    z = torch.zeros(E, R, R, dtype=torch.float64)
    pend = Pending(views, (cover,), z[..., 0], z + 0.01, z + 0.005, st.age, mask, pm, unheard=unheard)
    st = st._replace(pending=pend)
    m = Measured(torch.randn(E, R, R, generator=g, dtype=torch.float64) * 1e-2, z + 1e-12,
                 torch.randint(1, 5, (E, R, R), generator=g), torch.rand(E, R, R, generator=g) < 0.5, mask)
    got = L.learn(st, m, 4, prior_fit="first")
    first = mask & unheard
    rest = L.learn(st, m._replace(mask=mask & ~first), 4)
    for k in L.LEARNED:
        if k in ("sum_e2_prior", "sum_m02_prior", "n_prior"):
            continue
        assert torch.equal(getattr(got, k), getattr(rest, k)), k
    e2 = m.e ** 2
    wp = first & (pm > 0)
    assert torch.allclose(got.sum_e2_prior - st.sum_e2_prior, torch.where(wp, e2, 0.0))
    assert torch.allclose(got.sum_m02_prior - st.sum_m02_prior, torch.where(wp, pm, 0.0))
    assert torch.equal(got.n_prior - st.n_prior, wp.double())
    allm = L.learn(st, m, 4)
    assert all(torch.equal(a, b) for a, b in zip(got.stats, allm.stats))
    with pytest.raises(ValueError, match="prior_fit"):
        CalibratedPlanner(TrialCoverage(weights), 2, 1.0, prior_fit="all")


def _all_paths(succ, length, root, budget, depth):
    out = []

    def go(v, b, seq):
        out.append(list(seq))
        if len(seq) > depth:
            return
        for a in range(succ.shape[1]):
            u = int(succ[v, a])
            if u >= 0 and float(length[v, a]) <= b + 1e-12:
                go(u, b - float(length[v, a]), seq + [u])

    go(root, budget, [root])
    return out


def test_solo_plans_are_best_paths_under_their_random_views():
    """Tiny world (beam wider than its states: exact): every plan's value under its coin-masked weights
    equals the brute-force best over all paths within the budget; isolated pairs get σ⁰ = 0 exactly."""
    from torchcomm.mcts import Graph
    from torchcomm.staleness.prior import solo_plan_covers

    succ, length, vc, roots, budget = tiny_world()
    D, W = vc.shape[1], 6
    weights = torch.tensor([[1.0, 2.0, 3.0, 1.5, 0.5, 2.5]], dtype=torch.float64)
    out = solo_plan_covers(Graph(succ, length, vc), roots, budget, weights, walks=W, beam_width=64, max_depth=2,
                           generator=torch.Generator().manual_seed(3))
    coins = torch.rand(1, 3, W, D, generator=torch.Generator().manual_seed(3)) < 0.5  # the same draws
    for r in range(3):
        paths = _all_paths(succ, length, int(roots[0, r]), 2.0, 2)
        for w in range(W):
            vw = weights[0] * coins[0, r, w]
            best = max(float((vw * vc[p].any(0)).sum()) for p in paths)
            assert float((vw * out[0, r, w]).sum()) == pytest.approx(best, rel=1e-12)
            assert any(torch.equal(out[0, r, w], vc[p].any(0)) for p in paths)  # the cover of a feasible path
    # the paper protocol's trials share one draw: E copies of a trial give E copies of its plans
    many = solo_plan_covers(Graph(succ, length, vc), roots.expand(3, 3), budget.expand(3, 3), weights.expand(3, D),
                            walks=W, beam_width=64, max_depth=2, generator=torch.Generator().manual_seed(3))
    assert torch.equal(many, out.expand(3, 3, W, D))
    K = 2
    cover = vc[roots[0]].view(1, 1, 3, 1, D).expand(1, 3, 3, K, D)
    views = torch.full((1, 3, 3, K), 0.5, dtype=torch.float64)
    m2 = reachable_prior_m2(views, cover, weights / weights.sum(), out, kind="current_or_reach")[0]
    assert all(float(m2[i, j]) == 0.0 for i, j in ((0, 2), (2, 0), (1, 2), (2, 1)))


def test_experiment_paths_per_world_equal_the_stacked_graph():
    """Generated worlds: the experiment computes the direct paths on each world's own graph (the stacked
    graph's Bellman-Ford would run over every world); on the tiny worlds that gives exactly the covers of
    the stacked computation (same draws), and the paper protocol's one world is the stacked call itself."""
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig
    from torchcomm.experiment.info_gathering.policies import prior_walks
    from torchcomm.experiment.info_gathering.worlds import TrialBatch, load_worlds
    from torchcomm.staleness.prior import target_path_covers

    for proto, trials in (("worlds", 3), ("paper", 2)):
        cfg = InfoGatheringConfig(protocol=proto, trials=trials, world=TINY_WORLD)
        b = TrialBatch(load_worlds(cfg, cfg.world_seeds(), None), 1, torch.float32, torch.device("cpu"),
                       trials=cfg.trials if proto == "paper" else None)
        g = b.graph
        ref = target_path_covers(g.succ, g.edge_len, g.vertex_cover, b.roots, b.budget, walks=cfg.prior_walks,
                                 generator=torch.Generator().manual_seed(cfg.prior_seed()))
        assert torch.equal(prior_walks(cfg, b, "paths"), ref), proto
