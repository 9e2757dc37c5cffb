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
