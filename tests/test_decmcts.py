"""Dec-MCTS team planner: per-trial coverage vs the library's Coverage, stacked graphs,
the local step (valid q, candidates within budget, padding), coordination sanity, FirstContact."""

import pytest
import torch

from sims.info_world import WorldConfig, make_world
from torchcomm.comm import make_policy
from torchcomm.decmcts import DecMCTS, FirstContact, TrialCoverage, plan_reward, stack_graphs
from torchcomm.mcts import Graph, path_cost
from torchcomm.objectives import Coverage
from torchcomm.team import BetaSchedule, run_team

TINY = WorldConfig(width=40.0, height=40.0, num_obstacles=2, num_vertices=120, num_disks=15, num_robots=3,
                   budget=25.0, min_reachable=8)


@pytest.fixture(scope="module")
def worlds():
    return [make_world(TINY, s) for s in range(4)]


def _batch(worlds):
    g, V = stack_graphs([w.succ for w in worlds], [w.edge_len for w in worlds], [w.vertex_cover for w in worlds])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(worlds)])
    W = torch.stack([w.weights for w in worlds])
    return g, V, roots, W


def _rand_q(shape, g):
    q = torch.rand(shape, generator=g, dtype=torch.float64) + 0.05
    return q / q.sum(-1, keepdim=True)


@pytest.mark.parametrize("E", [1, 3])
def test_trial_coverage_matches_coverage_per_trial(E):
    g = torch.Generator().manual_seed(0)
    R, K, D = 3, 4, 5
    w = torch.rand(E, D, generator=g, dtype=torch.float64)
    views = _rand_q((E, R, R, K), g)
    copies = torch.rand(E, R, R, K, D, generator=g) < 0.4
    q = views[:, 0]
    cover = copies[:, 0]
    obj = TrialCoverage(w)
    for e in range(E):
        ref = Coverage(w[e])
        torch.testing.assert_close(obj.conditional(views, copies)[e], ref.conditional(views[e], copies[e]))
        torch.testing.assert_close(obj.influence(views, copies)[e], ref.influence(views[e], copies[e]))
        torch.testing.assert_close(obj.value_weights(views, copies)[e], ref.value_weights(views[e], copies[e]))
        torch.testing.assert_close(obj.expected_global(q, cover)[e], ref.expected_global(q[e], cover[e]))
        # extra leading dims (the planner's horizon) right-align with the cover's batch
        T2 = torch.stack([views, views.flip(-1)])
        torch.testing.assert_close(obj.influence(T2, copies)[1, e], ref.influence(views[e].flip(-1), copies[e]))


def test_stack_graphs_offsets_and_padding():
    s1 = torch.tensor([[1, -1], [0, -1]])
    s2 = torch.tensor([[1, 2, -1], [2, -1, -1], [0, -1, -1]])
    l1 = torch.where(s1 >= 0, 1.0, float("inf"))
    l2 = torch.where(s2 >= 0, 2.0, float("inf"))
    c1 = torch.tensor([[True], [False]])
    c2 = torch.tensor([[False, True], [True, False], [False, False]])
    g, V = stack_graphs([s1, s2], [l1, l2], [c1, c2])
    assert V == 3 and g.succ.shape == (6, 3) and g.vertex_cover.shape == (6, 2)
    assert g.succ[0].tolist() == [1, -1, -1] and g.succ[2].tolist() == [-1, -1, -1]  # padding vertex isolated
    assert g.succ[3].tolist() == [4, 5, -1] and g.edge_len[3, 0] == 2.0
    assert g.vertex_cover[3].tolist() == [False, True] and g.vertex_cover[0].tolist() == [True, False]


def test_local_step_keeps_q_valid_and_candidates_within_budget(worlds):
    g, V, roots, W = _batch(worlds)
    obj = TrialCoverage(W)
    for reinit in ("values", "uniform"):
        pl = DecMCTS(g, roots, TINY.budget, obj, iterations=6, sims_per_iteration=5, num_candidates=10,
                     max_depth=6, reinit=reinit, generator=torch.Generator().manual_seed(1))
        q0, ctx = pl.initial()
        seen = []

        def cb(n, state, u, req, dl):
            q = state.q
            assert torch.isfinite(q).all() and (q >= 0).all()
            torch.testing.assert_close(q.sum(-1), torch.ones_like(q.sum(-1)))
            assert (pl.candidate_costs() <= TINY.budget + 1e-4).all()
            paths = pl.paths
            assert (paths[..., 0] == roots[..., None]).all()  # every candidate starts at the robot's start
            # candidates stay inside their own trial's part of the stacked graph
            own = paths // V
            trial = torch.arange(len(worlds))[:, None, None, None]
            assert ((own == trial) | (paths < 0)).all()
            seen.append(pl.plans(q).shape)

        run_team(obj, q0, make_policy("all-to-all"), iterations=6, local_step=pl.local_step,
                 beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx, callback=cb)
        assert seen[-1] == (len(worlds), 3, 7)


def test_fewer_candidates_than_k_padded_without_nan():
    # a 2-vertex line: at most 1 non-root node, K = 5 -> padding with duplicates of the best
    succ = torch.tensor([[1], [-1]])
    g = Graph(succ, torch.tensor([[1.0], [float("inf")]]), torch.tensor([[False], [True]]))
    obj = TrialCoverage(torch.ones(1, 1))
    pl = DecMCTS(g, torch.tensor([[0]]), 5.0, obj, iterations=3, sims_per_iteration=2, num_candidates=5,
                 max_depth=3, generator=torch.Generator().manual_seed(0))
    q0, ctx = pl.initial()
    res = run_team(obj, q0, make_policy("none"), iterations=3, local_step=pl.local_step,
                   beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx)
    q = res.final.q
    assert torch.isfinite(q).all()
    paths = pl.paths[0, 0]
    assert paths[0, :2].tolist() == [0, 1] and paths[1, :2].tolist() == [0, -1]  # best, then the root (ranked last)
    assert (paths[2:] == paths[0]).all()  # the missing slots repeat the best
    assert plan_reward(q, res.final.own_ctx[0], torch.ones(1, 1)).item() == 1.0


def test_coordination_all_to_all_beats_none(worlds):
    g, V, roots, W = _batch(worlds)
    obj = TrialCoverage(W)
    final = {}
    for name in ("all-to-all", "none"):
        pl = DecMCTS(g, roots, TINY.budget, obj, iterations=12, sims_per_iteration=8, max_depth=6,
                     generator=torch.Generator().manual_seed(3))
        q0, ctx = pl.initial()
        res = run_team(obj, q0, make_policy(name), iterations=12, local_step=pl.local_step,
                       beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx)
        final[name] = float(plan_reward(res.final.q, res.final.own_ctx[0], W).mean())
    assert final["all-to-all"] >= final["none"]


def test_first_contact_requests_every_unheard_peer_once(worlds):
    g, V, roots, W = _batch(worlds[:2])
    obj = TrialCoverage(W)
    pl = DecMCTS(g, roots, TINY.budget, obj, iterations=4, sims_per_iteration=4, max_depth=6,
                 generator=torch.Generator().manual_seed(0))
    q0, ctx = pl.initial()
    inner = make_policy("planned", objective=obj, horizon=2, theta=float("inf"), num_particles=4,
                        alpha=0.5, noise_scale=0.01)
    res = run_team(obj, q0, FirstContact(inner), iterations=4, local_step=pl.local_step,
                   beta_schedule=BetaSchedule(0.05, 0.9, 0.002), horizon=2, own_ctx=ctx,
                   generator=torch.Generator().manual_seed(0))
    off = ~torch.eye(3, dtype=torch.bool)
    assert res.requests[0][:, off].all()  # first contact: everyone asks everyone once
    assert not res.requests[1:].any()  # θ = inf: never again


def test_plan_reward_matches_loop():
    g = torch.Generator().manual_seed(5)
    E, R, K, D = 3, 4, 5, 6
    q = _rand_q((E, R, K), g)
    cover = torch.rand(E, R, K, D, generator=g) < 0.3
    w = torch.rand(E, D, generator=g, dtype=torch.float64)
    got = plan_reward(q, cover, w)
    for e in range(E):
        covered = set()
        for i in range(R):
            k = int(q[e, i].argmax())
            covered |= {d for d in range(D) if cover[e, i, k, d]}
        ref = sum(float(w[e, d]) for d in covered) / float(w[e].sum())
        assert abs(float(got[e]) - ref) < 1e-12


def test_shared_draws_copies_identical_and_independent(worlds):
    # the batch [w0, w1, w0, w1] with share_draws=2: copies of a world read the same numbers,
    # so under the same policy they end identical (no leak between trials of the batch)
    ws = worlds[:2] * 2
    g, V, roots, W = _batch(ws)
    obj = TrialCoverage(W)
    pl = DecMCTS(g, roots, TINY.budget, obj, iterations=5, sims_per_iteration=4, max_depth=6, share_draws=2,
                 generator=torch.Generator().manual_seed(2))
    q0, ctx = pl.initial()
    res = run_team(obj, q0, make_policy("all-to-all"), iterations=5, local_step=pl.local_step,
                   beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx)
    q = res.final.q
    torch.testing.assert_close(q[:2], q[2:])
    p = pl.paths
    assert torch.equal(torch.where(p[:2] >= 0, p[:2] + 2 * V, p[:2]), p[2:])
    with pytest.raises(ValueError, match="share_draws"):
        DecMCTS(g, roots, TINY.budget, obj, iterations=2, share_draws=3)


def test_roots_out_of_range_rejected_naming_roots(worlds):
    g, V, roots, W = _batch(worlds[:1])
    obj = TrialCoverage(W)
    for bad in (roots + g.succ.shape[0], roots - roots - 1):
        with pytest.raises(ValueError, match="roots"):
            DecMCTS(g, bad, TINY.budget, obj, iterations=2)
    with pytest.raises(ValueError, match=r"roots: expected int64 \[E, R\] with E, R >= 1"):  # no robot (was a reshape error)
        DecMCTS(g, roots[:, :0], TINY.budget, obj, iterations=2)
    with pytest.raises(ValueError, match="beam_width"):  # the beam champion's inputs, checked when the params are made
        DecMCTS(g, roots, TINY.budget, obj, iterations=2, candidates="beam", beam_width=0)
    with pytest.raises(ValueError, match="candidates"):
        DecMCTS(g, roots, TINY.budget, obj, iterations=2, candidates="best")
    with pytest.raises(ValueError, match="search_options"):
        DecMCTS(g, roots, TINY.budget, obj, iterations=2, search_options={"gamma": 0.8})


def _run_planner(worlds, iterations=5, policy="all-to-all", **kw):
    g, V, roots, W = _batch(worlds)
    obj = TrialCoverage(W)
    pl = DecMCTS(g, roots, TINY.budget, obj, iterations=iterations, sims_per_iteration=6, max_depth=6,
                 generator=torch.Generator().manual_seed(4), **kw)
    q0, ctx = pl.initial()
    res = run_team(obj, q0, make_policy(policy), iterations=iterations, local_step=pl.local_step,
                   beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx)
    return pl, res, g, W


def test_value_candidates_are_the_best_rollouts_under_the_view(worlds):
    # candidates="value": X̂^i = the K node rollouts of highest exact value under i's view,
    # checked against a plain loop over every node of every tree (no-comm: the view of
    # robot i is its own copy only, so its value weights are the raw weights)
    pl, res, g, W = _run_planner(worlds[:2], policy="none", candidates="value", num_candidates=4)
    tree = pl.state.tree
    E, R, K = pl.E, pl.R, pl.K
    vw = pl.own_value_weights(res.final.views, res.final.copies[0])  # [E, R, D]
    for e in range(E):
        for i in range(R):
            b = e * R + i
            vals = []
            for n in range(int(tree.num_nodes[b])):
                seq = [v for v in tree.rollout[b, n].tolist() if v >= 0]
                disks = set()
                for v in seq:
                    disks |= set(g.vertex_cover[v].nonzero().flatten().tolist())
                vals.append(sum(float(vw[e, i, d]) for d in disks))
            ref = sorted(vals, reverse=True)[:K]
            cover = pl.state.cover[b].double()
            got = sorted((cover * vw[e, i]).sum(-1).tolist(), reverse=True)
            assert got == pytest.approx(ref, abs=1e-6)
            # each candidate's cover is the union of its path's vertex covers
            for k in range(K):
                seq = [v for v in pl.state.paths[b, k].tolist() if v >= 0]
                union = g.vertex_cover[seq].any(0)
                assert torch.equal(union, pl.state.cover[b, k])
    assert (pl.candidate_costs() <= TINY.budget + 1e-4).all()


def test_search_options_pass_through_and_defaults_unchanged(worlds):
    # the named options and search_options reach the same search; default = today's search
    a, ra, _, _ = _run_planner(worlds[:2], rollout="greedy", rollout_epsilon=0.2)
    b, rb, _, _ = _run_planner(worlds[:2], search_options={"rollout": "greedy", "rollout_epsilon": 0.2,
                                                           "rollout_temperature": 1.0})
    torch.testing.assert_close(ra.final.q, rb.final.q)
    assert torch.equal(a.paths, b.paths)
    c, rc, _, _ = _run_planner(worlds[:2])
    d, rd, _, _ = _run_planner(worlds[:2], rollout="uniform", normalise_uct=False, candidates="mean")
    assert torch.equal(c.paths, d.paths) and c.search_options == {}


def test_first_contact_forwards_the_wrapped_horizon():
    from torchcomm.comm import make_policy
    from torchcomm.objectives import Chain

    planned = make_policy("planned", objective=Chain(3, 3), horizon=4, theta=1e-3)
    assert FirstContact(planned).horizon == 4
    assert FirstContact(make_policy("all-to-all")).horizon is None


# ----------------------------------------------------------------- strength levers (issue #8)

def _tiny_graph(dtype, seed=0, V=10, A=4, D=6):
    """A random directed graph with length-sorted-or-not actions, some missing edges, random covers."""
    g = torch.Generator().manual_seed(seed)
    succ = torch.randint(0, V, (V, A), generator=g)
    succ[torch.rand(V, A, generator=g) < 0.25] = -1
    elen = torch.where(succ >= 0, 0.5 + 1.5 * torch.rand(V, A, generator=g, dtype=dtype),
                       torch.full((V, A), float("inf"), dtype=dtype))
    elen[0, 0] = 0.0 if succ[0, 0] >= 0 else elen[0, 0]  # a zero-length edge (clamped at 1e-6)
    cover = torch.rand(V, D, generator=g) < 0.3
    w = torch.rand(D, generator=g, dtype=dtype) + 0.1
    return Graph(succ, elen, cover), w


def _loop_lookahead_choice(graph, w, v, cost, budget, covered, top):
    """Plain-loop reference of lookahead_policy: (chosen column of the length-sorted row, scores)."""
    import math

    succ, elen, cover = graph.succ.tolist(), graph.edge_len.tolist(), graph.vertex_cover.tolist()
    A, D = len(succ[0]), len(cover[0])
    order = sorted([a for a in range(A) if succ[v][a] >= 0], key=lambda a: (elen[v][a], a))
    def disks(x):
        return {d for d in range(D) if cover[x][d]}
    feas = [a for a in order if cost + elen[v][a] <= budget]
    r1 = {}
    for c, a in enumerate(order):
        if a in feas:
            s = succ[v][a]
            r1[c] = sum(w[d] for d in disks(s) - covered) / max(elen[v][a], 1e-6)
    if not r1:
        return None, {}
    ranked = sorted(r1.values(), reverse=True)
    kth = ranked[min(top, len(ranked)) - 1]
    ambiguous = top < len(ranked) and ranked[top] == kth
    scores = {}
    for c, a in enumerate(order):
        if c not in r1 or r1[c] < kth:
            continue
        s, la = succ[v][a], elen[v][a]
        m1 = sum(w[d] for d in disks(s) - covered)
        best = r1[c]
        for b in range(A):
            if succ[s][b] >= 0 and cost + la + elen[s][b] <= budget:
                m2 = sum(w[d] for d in disks(succ[s][b]) - covered - disks(s))
                best = max(best, (m1 + m2) / max(la + elen[s][b], 1e-6))
        scores[c] = best
    top_score = max(scores.values())
    return (None if ambiguous else min(c for c, x in scores.items() if x == top_score)), scores


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("top", [1, 2, 4])
def test_lookahead_policy_matches_loop(dtype, top):
    from torchcomm.decmcts import lookahead_policy
    from torchcomm.functional.mcts import build_prepared_graph, make_context

    graph, w = _tiny_graph(dtype, seed=top)
    V, A = graph.succ.shape
    D = w.shape[0]
    g = torch.Generator().manual_seed(7)
    B = 64
    vertex = torch.randint(0, V, (B,), generator=g)
    cost = 2.0 * torch.rand(B, generator=g, dtype=dtype)
    budget = cost + 3.0 * torch.rand(B, generator=g, dtype=dtype)
    covered = torch.zeros(B, D + 1, dtype=torch.bool)
    covered[:, :D] = torch.rand(B, D, generator=g) < 0.3
    prep = build_prepared_graph(graph, dtype)
    ctx = make_context(prep, w.expand(B, D).contiguous(), 0.9, 1)
    n = ((cost[:, None] + prep.walk_len.index_select(0, vertex)) <= budget[:, None]).sum(-1)
    u = torch.rand(B, generator=g, dtype=dtype)
    pol = lookahead_policy(budget, top=top)
    col = pol(ctx, vertex, cost, n, u, covered)
    checked = 0
    for b in range(B):
        cov = set(covered[b, :D].nonzero().flatten().tolist())
        ref, scores = _loop_lookahead_choice(graph, w.tolist(), int(vertex[b]), float(cost[b]), float(budget[b]),
                                             cov, top)
        if not scores:  # no feasible action: any column
            assert int(n[b]) == 0
            continue
        c = int(col[b])
        if ref is None:  # ties at the top-k boundary: any top-k set may be looked ahead from
            assert c in scores
        elif dtype == torch.float32:  # rounding may break exact ties differently: the best score
            assert c in scores and scores[c] == pytest.approx(max(scores.values()), rel=1e-5)
        else:
            assert c == ref
            checked += 1
    assert dtype == torch.float32 or checked > B // 3
    # epsilon: u < epsilon takes the uniform column floor(u / epsilon * n)
    pe = lookahead_policy(budget, top=top, epsilon=0.5)(ctx, vertex, cost, n, u, covered)
    uni = torch.minimum((u / 0.5 * n).long(), (n - 1).clamp(min=0))
    assert torch.equal(pe, torch.where(u < 0.5, uni, col))
    with pytest.raises(ValueError, match="rollout_top"):
        lookahead_policy(budget, top=0)
    with pytest.raises(ValueError, match="rollout_epsilon"):
        lookahead_policy(budget, epsilon=1.5)


def test_ratio2_rollouts_are_loop_walks_within_budget(worlds):
    # the first rollout of every tree (from the root's first child) is the loop walk of the
    # lookahead rule; every stored rollout fits the budget
    pl, res, g, W = _run_planner(worlds[:2], policy="none", rollout="ratio2", rollout_top=64)  # top >= A: all
    tree = pl.state.tree
    vw = pl.own_value_weights(res.final.views, res.final.copies[0]).reshape(pl.E * pl.R, -1)
    H = tree.rollout.shape[-1]
    for b in range(pl.E * pl.R):
        seq = [v for v in tree.rollout[b, 1].tolist() if v >= 0]
        assert seq[:2] == [int(tree.vertex[b, 0]), int(tree.vertex[b, 1])]
        cost = float(tree.cost[b, 1])
        covered = set()
        for v in seq[:2]:
            covered |= set(g.vertex_cover[v].nonzero().flatten().tolist())
        walk, v = seq[:2], seq[1]
        while len(walk) < H:
            c, scores = _loop_lookahead_choice(g, vw[b].tolist(), v, cost, TINY.budget, covered, 64)
            if not scores:
                break
            order = sorted([a for a in range(g.succ.shape[1]) if g.succ[v, a] >= 0],
                           key=lambda a: (float(g.edge_len[v, a]), a))
            a = order[c]
            cost += float(g.edge_len[v, a])
            v = int(g.succ[v, a])
            covered |= set(g.vertex_cover[v].nonzero().flatten().tolist())
            walk.append(v)
        assert seq == walk
    assert (pl.candidate_costs() <= TINY.budget + 1e-4).all()


def test_reinitialise_q_matches_loop():
    from torchcomm.decmcts import REINIT, reinitialise_q

    g = torch.Generator().manual_seed(3)
    B, K, H = 6, 4, 3
    old = torch.randint(0, 3, (B, K, H), generator=g)
    new = torch.randint(0, 3, (B, K, H), generator=g)
    new[0] = old[0].flip(0)  # unchanged set, permuted
    new[1, :3] = old[1, 1:]  # one new candidate
    q = _rand_q((B, K), g)
    cond = torch.rand(B, K, generator=g, dtype=torch.float64)
    for mode in REINIT:
        got, changed = reinitialise_q(q, old, new, cond, 0.05, mode)
        for b in range(B):
            olds = [old[b, k].tolist() for k in range(K)]
            match = [olds.index(new[b, k].tolist()) if new[b, k].tolist() in olds else None for k in range(K)]
            ch = any(m is None for m in match)
            assert bool(changed[b]) == ch
            if not ch:
                ref = torch.tensor([float(q[b, m]) for m in match], dtype=torch.float64)
            elif mode == "values":
                ref = torch.softmax(cond[b] / 0.05, -1)
            elif mode == "uniform":
                ref = torch.full((K,), 1.0 / K, dtype=torch.float64)
            else:
                ref = torch.tensor([1.0 / K if m is None else float(q[b, m]) for m in match], dtype=torch.float64)
            torch.testing.assert_close(got[b], ref / ref.sum())
    assert not bool(changed[0]) and bool(changed[1])
    with pytest.raises(ValueError, match="reinit"):
        reinitialise_q(q, old, new, cond, 0.05, "fresh")


@pytest.mark.parametrize("margin", [0.0, 0.3])
def test_hybrid_candidates_mean_top_plus_champion(worlds, margin):
    # candidates="hybrid": slots 0..K-2 are the discounted-mean top candidates, slot K-1 the
    # champion: a node rollout of the tree whose value under the (fixed, no-comm) view is the
    # tree's best up to the margin (plain loop over every node)
    from torchcomm.mcts import top_candidates

    K = 4
    pl, res, g, W = _run_planner(worlds[:2], iterations=6, policy="none", candidates="hybrid", num_candidates=K,
                                 hybrid_margin=margin)
    tree = pl.state.tree
    vw = pl.own_value_weights(res.final.views, res.final.copies[0])
    mp, mc, mv = top_candidates(tree, g, K)
    for e in range(pl.E):
        for i in range(pl.R):
            b = e * pl.R + i
            vals = {}
            for n in range(int(tree.num_nodes[b])):
                seq = [v for v in tree.rollout[b, n].tolist() if v >= 0]
                disks = set()
                for v in seq:
                    disks |= set(g.vertex_cover[v].nonzero().flatten().tolist())
                vals[tuple(seq)] = sum(float(vw[e, i, d]) for d in disks)
            champ = tuple(v for v in pl.state.paths[b, K - 1].tolist() if v >= 0)
            assert champ in vals  # a rollout of the tree
            best = max(vals.values())
            assert best / (1 + margin) - 1e-6 <= vals[champ] <= best + 1e-6
            if margin == 0.0:
                assert vals[champ] == pytest.approx(best, abs=1e-6)
            for k in range(K - 1):
                ref = mp[b, k] if mv[b, k] else mp[b, 0]
                assert torch.equal(pl.state.paths[b, k], ref)
            union = g.vertex_cover[list(champ)].any(0)
            assert torch.equal(union, pl.state.cover[b, K - 1])
    assert (pl.candidate_costs() <= TINY.budget + 1e-4).all()
    assert int(pl.champion_changes.sum()) >= pl.E * pl.R  # every champion left the start at least once


@pytest.mark.parametrize("champion", [False, True])
@pytest.mark.parametrize("K", [1, 2, 4])
def test_pad_candidates_matches_loop(K, champion):
    # the re-selected set: invalid slots = candidate 0; "carry_keep" also puts the old argmax
    # plan, when absent from the new set, into slot K - 2 (champion rules) or K - 1 (K >= 2 only)
    from torchcomm.decmcts import REINIT
    from torchcomm.decmcts.candidates import pad_candidates

    g = torch.Generator().manual_seed(5)
    B, H, D = 8, 3, 5
    old = torch.randint(0, 3, (B, K, H), generator=g)
    new = torch.randint(0, 3, (B, K, H), generator=g)
    new[0] = old[0].flip(0)  # every old candidate kept, so the plan is too
    oc = torch.rand(B, K, D, generator=g) < 0.5
    nc = torch.rand(B, K, D, generator=g) < 0.5
    valid = torch.rand(B, K, generator=g) < 0.7
    valid[:, 0] = valid[0] = True
    q = _rand_q((B, K), g)
    for mode in REINIT:
        gp, gc = pad_candidates(q, old, oc, new, nc, valid, mode, champion)
        for b in range(B):
            rp = [new[b, k] if valid[b, k] else new[b, 0] for k in range(K)]
            rc = [nc[b, k] if valid[b, k] else nc[b, 0] for k in range(K)]
            k = max(range(K), key=lambda j: float(q[b, j]))
            slot = K - 2 if champion else K - 1
            if mode == "carry_keep" and K >= 2 and not any(torch.equal(old[b, k], x) for x in rp):
                rp[slot], rc[slot] = old[b, k], oc[b, k]
            assert torch.equal(gp[b], torch.stack(rp)) and torch.equal(gc[b], torch.stack(rc))
    gp, _ = pad_candidates(q, old, oc, new, nc, valid, "carry_keep", champion)
    assert torch.equal(gp[0], new[0])


def test_carry_keep_never_drops_the_plan(worlds):
    # reinit="carry_keep" with the beam champion, all-to-all: at every re-selection the robot's
    # plan before the step (argmax of its q) is among its new candidates; "carry" drops plans
    K, iters = 3, 8
    dropped = {}
    for reinit in ("carry", "carry_keep"):
        g, V, roots, W = _batch(worlds[:2])
        obj = TrialCoverage(W)
        pl = DecMCTS(g, roots, TINY.budget, obj, iterations=iters, sims_per_iteration=6, max_depth=6,
                     num_candidates=K, candidates="beam", beam_width=4, beam_every=1, reinit=reinit,
                     generator=torch.Generator().manual_seed(4))
        q0, ctx = pl.initial()
        seen = []

        def step(n, state, beta, pl=pl, seen=seen):
            before = pl.paths.clone()
            q, c = pl.local_step(n, state, beta)
            seen.append((state.q.clone(), before, pl.paths.clone()))
            return q, c

        run_team(obj, q0, make_policy("all-to-all"), iterations=iters, local_step=step,
                 beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx)
        dropped[reinit] = 0
        for qb, before, after in seen:
            for e in range(pl.E):
                for i in range(pl.R):
                    plan = before[e, i, int(qb[e, i].argmax())]
                    dropped[reinit] += not any(torch.equal(plan, x) for x in after[e, i])
    assert dropped["carry_keep"] == 0
    assert dropped["carry"] > 0  # the test world does exercise the rule


def test_new_rules_reject_bad_knobs(worlds):
    g, V, roots, W = _batch(worlds[:1])
    obj = TrialCoverage(W)
    with pytest.raises(ValueError, match="rollout"):
        DecMCTS(g, roots, TINY.budget, obj, iterations=2, rollout="beam")
    with pytest.raises(ValueError, match="rollout_top"):
        DecMCTS(g, roots, TINY.budget, obj, iterations=2, rollout="ratio2", rollout_top=0)
    with pytest.raises(ValueError, match="hybrid_margin"):
        DecMCTS(g, roots, TINY.budget, obj, iterations=2, candidates="hybrid", hybrid_margin=-0.1)
    with pytest.raises(ValueError, match="reinit"):
        DecMCTS(g, roots, TINY.budget, obj, iterations=2, reinit="fresh")


def test_beam_candidates_champion_is_best_of_tree_and_beam(worlds):
    # candidates="beam" (no comm: a fixed view, margin 0): the champion's value is the larger of
    # the tree's best node rollout (plain loop) and the beam path of the same width under the view
    from torchcomm.centralised import best_paths

    K = 3
    pl, res, g, W = _run_planner(worlds[:2], iterations=4, policy="none", candidates="beam", reinit="carry",
                                 num_candidates=K, beam_width=4, beam_every=2)
    tree = pl.state.tree
    vw = pl.own_value_weights(res.final.views, res.final.copies[0]).reshape(pl.E * pl.R, -1)
    _, bv = best_paths(g, pl.roots.reshape(-1), pl.budget, vw.clamp(min=0), beam_width=4, max_depth=pl.max_depth)
    for b in range(pl.E * pl.R):
        best = 0.0
        for n in range(int(tree.num_nodes[b])):
            seq = [v for v in tree.rollout[b, n].tolist() if v >= 0]
            best = max(best, float((g.vertex_cover[seq].any(0).to(vw.dtype) * vw[b]).sum()))
        champ = [v for v in pl.state.paths[b, K - 1].tolist() if v >= 0]
        val = float((pl.state.cover[b, K - 1].to(vw.dtype) * vw[b]).sum())
        assert torch.equal(g.vertex_cover[champ].any(0), pl.state.cover[b, K - 1])
        assert val == pytest.approx(max(best, float(bv[b])), abs=1e-6)
    assert (pl.candidate_costs() <= TINY.budget + 1e-4).all() and pl.timing_beam_s > 0


#: every name importable from the single module torchcomm/decmcts.py before the package split
#: (issue #10; ``dir()`` of that module at commit 5522930, dunders left out)
_OLD_NAMES = [
    "CANDIDATES", "CommPolicy", "Coverage", "DecMCTS", "DecMCTSParams", "DecMCTSState", "F", "FirstContact", "Graph",
    "NamedTuple", "PreparedGraph", "REINIT", "ROLLOUTS", "Sequence", "Tensor", "Tree", "TrialCoverage",
    "_ContactState", "_RATIO_POLICIES", "_UNCHECKED_OPTIONS", "_grow", "annotations", "candidate_costs", "check_int", "check_positive", "check_tensor", "dataclasses",
    "exclusive_prod", "functional_q_update", "init", "init_tree", "initial", "lookahead_policy", "make_params", "math",
    "own_value_weights", "path_cost", "plan_reward", "plans", "prepare_graph", "ratio_policy", "reinitialise_q",
    "rollout_policy", "search", "stack_graphs", "step", "team_step", "time", "top_candidates", "torch"]

#: the old private aliases of the single module, gone in session 17 (issue #10), and their public names
_GONE = {"_State": "DecMCTSState", "_add": "add_seconds", "_with_champion": "with_champion",
         "_best_rollouts": "best_rollouts"}

#: the package's modules, one job each, and where each defined name lives
_LAYOUT = {
    "objective": ["TrialCoverage", "stack_graphs", "plan_reward"],
    "rollouts": ["ROLLOUTS", "_RATIO_POLICIES", "ratio_policy", "lookahead_policy"],
    "candidates": ["REINIT", "CANDIDATES", "reinitialise_q", "add_seconds", "with_champion", "best_rollouts"],
    "planner": ["DecMCTSState", "DecMCTSParams", "make_params", "_UNCHECKED_OPTIONS", "_grow", "init",
                "initial", "own_value_weights", "step", "plans", "candidate_costs", "team_step"],
    "wrapper": ["DecMCTS"],
    "first_contact": ["_ContactState", "FirstContact"],
}


def test_package_layout_one_job_per_module_each_under_400_lines():
    import importlib
    import pathlib

    import torchcomm.decmcts as pkg

    root = pathlib.Path(pkg.__file__).parent
    files = sorted(p.stem for p in root.glob("*.py"))
    assert files == sorted(["__init__", *_LAYOUT])
    for p in root.glob("*.py"):
        n = len(p.read_text().splitlines())
        assert n < 400, f"{p.name}: {n} lines"
    for mod, names in _LAYOUT.items():
        m = importlib.import_module(f"torchcomm.decmcts.{mod}")
        for name in names:
            obj = getattr(m, name)
            assert getattr(pkg, name) is obj, name  # re-exported, the same object (no copy)
            if callable(obj) and hasattr(obj, "__module__"):
                assert obj.__module__ == m.__name__, name  # defined there, once
        assert set(getattr(m, "__all__", [])) <= set(pkg.__all__)


def test_no_module_imports_a_private_name_from_another_module():
    # issue #10: modules use each other's public names (the old private aliases are gone)
    import pathlib
    import re

    import torchcomm.decmcts as pkg

    for p in pathlib.Path(pkg.__file__).parent.glob("*.py"):
        if p.stem == "__init__":
            continue
        for names in re.findall(r"^from torchcomm[\w.]* import \(?([^)\n]*(?:\n[^)\n]*)*?)\)?$", p.read_text(), re.M):
            private = [n.strip() for n in names.replace("\n", ",").split(",") if n.strip().startswith("_")]
            assert not private, (p.name, private)
    from torchcomm.decmcts import candidates, planner

    assert not [n for m in (pkg, candidates, planner) for n in _GONE if hasattr(m, n)]
    assert all(getattr(pkg, new) is getattr(planner if new == "DecMCTSState" else candidates, new)
               for new in _GONE.values())


def test_every_old_name_is_importable_from_the_package():
    import torchcomm.decmcts as pkg

    missing = [n for n in _OLD_NAMES if not hasattr(pkg, n)]
    assert missing == []
    ns = {}
    exec("from torchcomm.decmcts import " + ", ".join(_OLD_NAMES), ns)
    assert all(ns[n] is getattr(pkg, n) for n in _OLD_NAMES)
    # the ratio-policy cache is one dict: a policy made through the package is the one the planner uses
    from torchcomm.decmcts import rollouts

    assert pkg._RATIO_POLICIES is rollouts._RATIO_POLICIES
    eps = 0.0123
    pol = pkg.ratio_policy(eps)
    assert rollouts.ratio_policy(eps) is pol and rollouts._RATIO_POLICIES[eps] is pol
