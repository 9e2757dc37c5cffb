"""Functional Dec-MCTS (issue #10 point 2): ``make_params`` / ``init`` / ``step`` with the planner
state carried in ``TeamState.local`` give exactly the numbers of the stateful ``DecMCTS``
wrapper; ``step`` with ``donate=False`` never modifies its input; every tensor the planner and
the team loop create follows the inputs' device."""

import pytest
import torch

from sims.info_world import WorldConfig, make_world
from torchcomm.comm import make_policy
from torchcomm.decmcts import (DecMCTS, DecMCTSParams, DecMCTSState, TrialCoverage, init, initial, make_params,
                               plan_reward, plans, stack_graphs, step, team_step)
from torchcomm.team import BetaSchedule, TeamState, gradient_step, run_team

#: the information-gathering experiment's TINY_WORLD (kept here: the planner tests do not import the experiments)
TINY_WORLD = WorldConfig(width=40.0, height=40.0, num_obstacles=2, num_vertices=120, num_disks=15, num_robots=3,
                         budget=25.0, min_reachable=8)
ITERS = 6
BETA = BetaSchedule(0.05, 0.9, 0.002)


@pytest.fixture(scope="module")
def batch():
    ws = [make_world(TINY_WORLD, s) for s in range(2)]
    g, V = stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
    W = torch.stack([w.weights for w in ws])
    return g, roots, W


KW = dict(iterations=ITERS, sims_per_iteration=5, max_depth=6, num_candidates=4)
RULES = [
    {},  # the default (candidates="mean", reinit="values", uniform rollouts)
    dict(candidates="value"),
    dict(candidates="hybrid", reinit="carry", rollout="ratio", hybrid_margin=0.1),
    dict(candidates="beam", reinit="carry", beam_width=4, beam_every=2),
    dict(candidates="beam", reinit="carry", rollout="ratio2", rollout_top=3, beam_width=4, beam_every=2),
    dict(reselect_every=2, reinit="uniform", rollout="greedy", normalise_uct=True),
    dict(share_draws=2, candidates="value"),
]


def _wrapper_run(batch, policy, **kw):
    g, roots, W = batch
    obj = TrialCoverage(W)
    pl = DecMCTS(g, roots, TINY_WORLD.budget, obj, generator=torch.Generator().manual_seed(3), **KW, **kw)
    q0, ctx = pl.initial()
    rec = []
    res = run_team(obj, q0, make_policy(policy), iterations=ITERS, local_step=pl.local_step, beta_schedule=BETA,
                   own_ctx=ctx, generator=torch.Generator().manual_seed(1),
                   callback=lambda n, s, u, r, d: rec.append((s.q, plan_reward(s.q, s.own_ctx[0], W), pl.paths)))
    return pl, res, rec


def _functional_run(batch, policy, donate=True, **kw):
    g, roots, W = batch
    obj = TrialCoverage(W)
    p = make_params(g, roots, TINY_WORLD.budget, obj, donate=donate, **KW, **kw)
    s0 = init(p)
    q0, ctx = initial(p, s0)
    rec, timing = [], {}
    res = run_team(obj, q0, make_policy(policy), iterations=ITERS, beta_schedule=BETA, own_ctx=ctx,
                   local_step=team_step(p, generator=torch.Generator().manual_seed(3), timing=timing),
                   local_state=s0, generator=torch.Generator().manual_seed(1),
                   callback=lambda n, s, u, r, d: rec.append(
                       (s.q, plan_reward(s.q, s.own_ctx[0], W), s.local.paths.view(p.E, p.R, p.K, -1))))
    return p, res, rec, timing


@pytest.mark.parametrize("kw", RULES, ids=lambda kw: "-".join(f"{k}={v}" for k, v in kw.items()) or "default")
def test_functional_path_equals_the_wrapper_exactly(batch, kw):
    pl, ra, rec_a = _wrapper_run(batch, "all-to-all", **kw)
    p, rb, rec_b, timing = _functional_run(batch, "all-to-all", **kw)
    assert len(rec_a) == len(rec_b) == ITERS
    for (qa, wa, pa), (qb, wb, pb) in zip(rec_a, rec_b):  # every iteration: q, plan reward, candidate paths
        assert torch.equal(qa, qb) and torch.equal(wa, wb) and torch.equal(pa, pb)
    assert torch.equal(ra.utility, rb.utility) and torch.equal(ra.requests, rb.requests)
    st = rb.final.local
    assert isinstance(st, DecMCTSState) and ra.final.local is None
    for name in DecMCTSState._fields:  # trees, candidates, champion, node covers, counters
        a, b = getattr(pl.state, name), getattr(st, name)
        if isinstance(a, torch.Tensor):
            assert torch.equal(a, b), name
        elif name == "tree":
            assert all(torch.equal(x, y) for x, y in zip(a, b))
        else:
            assert a == b, name
    assert torch.equal(pl.plans(ra.final.q), plans(p, st, rb.final.q))
    assert torch.equal(pl.changed_count, st.changed_count) and torch.equal(pl.champion_changes, st.champion_changes)
    if kw.get("candidates") in ("hybrid", "beam"):
        assert int(st.champion_changes.sum()) > 0  # the champion rule did act in this run
    assert set(timing) >= {"search_s", "select_s", "update_s"} and set(pl.timing) == {"search_s", "select_s", "update_s"}
    assert ("beam_s" in timing) == (kw.get("candidates") == "beam") and (pl.timing_beam_s > 0) == ("beam_s" in timing)


@pytest.mark.parametrize("kw", [{}, RULES[3]], ids=["default", "beam"])
def test_step_without_donation_leaves_its_input_unchanged(batch, kw):
    g, roots, W = batch
    obj = TrialCoverage(W)
    p = make_params(g, roots, TINY_WORLD.budget, obj, donate=False, **KW, **kw)
    s = init(p)
    q0, ctx = initial(p, s)
    team = TeamState(q0, q0[:, None].expand(-1, p.R, -1, -1), ctx, (ctx[0][:, None].expand(-1, p.R, -1, -1, -1),),
                     None)
    gen = torch.Generator().manual_seed(0)
    for n in range(3):
        before = [x.clone() for x in (*s.tree, *s[1:6], s.changed_count)]
        s2, q, (cov,) = step(p, s, n, team, torch.tensor(0.05), generator=gen)
        after = [*s.tree, *s[1:6], s.changed_count]
        assert all(torch.equal(x, y) for x, y in zip(before, after))  # the input state is untouched
        assert int(s2.tree.num_nodes.min()) > int(s.tree.num_nodes.min())
        s, team = s2, team._replace(q=q, own_ctx=(cov,))
    # and donation changes nothing but memory: the same run with donate=True
    _, rd, _, _ = _functional_run(batch, "all-to-all", donate=True, **kw)
    _, rn, _, _ = _functional_run(batch, "all-to-all", donate=False, **kw)
    assert torch.equal(rd.final.q, rn.final.q) and torch.equal(rd.final.local.paths, rn.final.local.paths)


def test_params_validated_once_and_frozen(batch):
    g, roots, W = batch
    obj = TrialCoverage(W)
    with pytest.raises(ValueError, match="roots"):
        make_params(g, roots + 10_000, 10.0, obj, iterations=2)
    with pytest.raises(ValueError, match="donate"):
        make_params(g, roots, 10.0, obj, iterations=2, donate=1)
    p = make_params(g, roots, 10.0, obj, iterations=2)
    assert isinstance(p, DecMCTSParams)
    with pytest.raises(Exception):  # frozen: a static configuration
        p.K = 3
    pl = DecMCTS(g, roots, 10.0, obj, iterations=2, num_candidates=3)
    assert (pl.E, pl.R, pl.K, pl.S, pl.share) == (2, TINY_WORLD.num_robots, 3, 16, 1) and pl.search_options == {}


# Device: with ``torch.device("meta")`` as the default device, every factory call that does not
# name a device (torch.full/zeros/arange/...) makes a meta tensor; the inputs are on the CPU, so
# such a tensor either raises when mixed with them or turns the outputs into meta tensors. The
# run must give CPU outputs identical to the plain run. Every rule, candidates="beam" included (its
# beam search draws its hash codes with a generator of the inputs' device).
DEVICE_RULES = RULES


def test_the_device_check_can_fail():
    def careless(x):
        return x + torch.arange(x.shape[0])  # no device=: follows the default device, not x's

    x = torch.zeros(3)
    with torch.device("meta"):
        with pytest.raises((RuntimeError, NotImplementedError)):
            float(careless(x).sum())


@pytest.mark.parametrize("kw", DEVICE_RULES, ids=lambda kw: "-".join(f"{k}={v}" for k, v in kw.items()) or "default")
def test_every_created_tensor_follows_the_inputs_device(batch, kw):
    p, ref, _, _ = _functional_run(batch, "all-to-all", **kw)
    with torch.device("meta"):
        p2, res, _, _ = _functional_run(batch, "all-to-all", **kw)
        pl, res_w, _ = _wrapper_run(batch, "all-to-all", **kw)
        _, (c0,) = pl.initial()
    for x in (res.final.q, res.utility, res_w.final.q, c0, pl.candidate_costs(), *res.final.local.tree,
              *res.final.local[1:6], res.final.local.changed_count, p2.budget, p2.prepared.walk_len):
        assert x.device.type == "cpu"
    assert torch.equal(res.final.q, ref.final.q) and torch.equal(res_w.final.q, ref.final.q)
    assert torch.equal(res.final.local.paths, ref.final.local.paths)


def test_stack_graphs_follows_the_inputs_device(batch):
    ws = [make_world(TINY_WORLD, s) for s in range(2)]
    ref, V = stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
    with torch.device("meta"):
        got, V2 = stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
    assert V == V2 and all(x.device.type == "cpu" and torch.equal(x, y) for x, y in zip(got, ref))


def test_run_team_loop_follows_the_inputs_device():
    from torchcomm.objectives import Chain

    ch = Chain(4, 3)
    q0 = torch.full((2, 4, 3), 1 / 3, dtype=torch.float64)
    args = dict(iterations=5, local_step=gradient_step(ch, 0.5), beta_schedule=BetaSchedule(1.0, 0.9, 0.05))
    ref = run_team(ch, q0, make_policy("random", p=0.5), generator=torch.Generator().manual_seed(0), **args)
    with torch.device("meta"):
        got = run_team(ch, q0, make_policy("random", p=0.5), generator=torch.Generator().manual_seed(0), **args)
    assert got.utility.device.type == "cpu" and got.final.views.device.type == "cpu"
    assert torch.equal(got.utility, ref.utility) and torch.equal(got.delivered, ref.delivered)


@pytest.mark.parametrize("kw", [{}, dict(rollout="ratio2", share_draws=2), dict(rollout="softmax", normalise_uct=True),
                                dict(rollout="greedy", candidates="hybrid", reinit="carry")],
                         ids=["default", "ratio2-shared", "softmax-normalised", "greedy-hybrid"])
@pytest.mark.parametrize("donate", [True, False])
def test_unchecked_growth_equals_the_checked_search(batch, kw, donate):
    # step grows the trees through the unchecked simulation kernels (checks once in make_params);
    # the same params with sim_options=None make every step call torchcomm.mcts.search instead
    import dataclasses

    g, roots, W = batch
    obj = TrialCoverage(W)
    p = make_params(g, roots, TINY_WORLD.budget, obj, donate=donate, **KW, **kw)
    assert p.sim_options is not None
    out = []
    for params in (p, dataclasses.replace(p, sim_options=None)):
        s = init(params)
        q0, ctx = initial(params, s)
        res = run_team(obj, q0, make_policy("random", p=0.5), iterations=ITERS, beta_schedule=BETA, own_ctx=ctx,
                       local_step=team_step(params, generator=torch.Generator().manual_seed(3)), local_state=s,
                       generator=torch.Generator().manual_seed(1))
        out.append(res)
    a, b = out
    assert all(torch.equal(x, y) for x, y in zip(a.final.local.tree, b.final.local.tree))
    assert torch.equal(a.final.q, b.final.q) and torch.equal(a.utility, b.utility)
    # other search options go through the checked search
    assert make_params(g, roots, 10.0, obj, iterations=2, search_options={"expand": "first"}).sim_options is None
    with pytest.raises(ValueError, match="gamma"):
        make_params(g, roots, 10.0, obj, iterations=2, gamma=0.3)
    with pytest.raises(ValueError, match="rollout_temperature"):
        make_params(g, roots, 10.0, obj, iterations=2, rollout="softmax", rollout_temperature=0.0)


def test_wrapper_keeps_every_attribute_of_before(batch):
    # the experiments and scripts read these from DecMCTS (names of before the functional split)
    g, roots, W = batch
    obj = TrialCoverage(W)
    pl = DecMCTS(g, roots, 20.0, obj, iterations=3, sims_per_iteration=4, num_candidates=3, max_depth=5, alpha=0.3,
                 reselect_every=2, reinit="carry", gamma=0.8, c_p=0.2, share_draws=2, candidates="hybrid",
                 hybrid_margin=0.5, beam_width=3, beam_every=4, generator=torch.Generator().manual_seed(0))
    E, R = roots.shape
    assert (pl.E, pl.R, pl.K, pl.S, pl.iterations, pl.max_depth, pl.reselect_every) == (E, R, 3, 4, 3, 5, 2)
    assert (pl.alpha, pl.reinit, pl.gamma, pl.c_p, pl.share) == (0.3, "carry", 0.8, 0.2, 2)
    assert (pl.candidates, pl.hybrid_margin, pl.beam_width, pl.beam_every) == ("hybrid", 0.5, 3, 4)
    assert pl.graph is g and pl.objective is obj and torch.equal(pl.roots, roots) and pl.generator is not None
    assert pl.budget.shape == (E * R,) and pl.prepared is pl.params.prepared and pl.search_options == {}
    assert pl.state.tree.num_nodes.shape == (E * R,) and pl.state.paths.shape == (E * R, 3, 6)
    assert pl.state.cover.shape == (E * R, 3, g.vertex_cover.shape[1]) and pl.paths.shape == (E, R, 3, 6)
    assert pl.changed_count.shape == pl.champion_changes.shape == (E, R) and pl.timing_beam_s == 0.0
    assert pl.timing == {"search_s": 0.0, "select_s": 0.0, "update_s": 0.0}
    q0, (c0,) = pl.initial()
    assert pl.plans(q0).shape == (E, R, 6) and pl.candidate_costs().shape == (E, R, 3)
    views, copies = q0[:, None].expand(-1, R, -1, -1), c0[:, None].expand(-1, R, -1, -1, -1)
    assert pl.own_value_weights(views, copies).shape == (E, R, g.vertex_cover.shape[1])
    assert torch.equal(pl.state.champion_paths, pl.state.paths[:, 0])
    assert pl.state.node_cover.shape[:2] == (E * R, 3 * 4 + 1)
    assert not hasattr(pl, "_champion") and not hasattr(pl, "_node_cover")  # the old private names are gone (#10)
