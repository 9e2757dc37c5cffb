"""Never-heard plan models (issue #9 deliver 4, §13; ``torchcomm/staleness/plans.py``).

References: every direct path against a plain Dijkstra; the moment form of the prior against a per-pair
loop that evaluates the objective's own ``expected_local`` with the teammate (and, for "reach", the
observer) at each plan of a list of any length (no closed form in the reference); the Bernoulli closed
form against exact enumeration of all ``2^D`` covers; the learned cover rates against a per-observer
loop; the tiny world's isolated robot at exactly 0.
"""

from __future__ import annotations

import itertools

import pytest
import torch

from torchcomm.decmcts import TrialCoverage
from torchcomm.staleness import CalibratedPlanner
from torchcomm.staleness.plans import (PlanPrior, bernoulli_prior_m2, direct_path_covers, direct_path_moments,
                                       disk_reach_ratio, learned_cover_rates, moment_prior_m2, plan_prior_m2)
from torchcomm.staleness.prior import pair_disk_values, reachable_prior_m2
from torchcomm.staleness.variants import CALIBRATED_VARIANTS
from staleness_refs import dijkstra, tiny_world


def _local(obj, q, cover, i):
    return float(obj.kernel_expected_local(q.unsqueeze(0), cover.unsqueeze(0).to(q.dtype))[0, i])


def _loop(views, cover, weights, plans, kind, probs=None):
    """Per-pair mean squared move; ``plans[e][r]`` a list of covers ``[D]`` (``probs[e][r]`` their
    probabilities, uniform if omitted). ``kind`` "current" or "reach"."""
    E, R, _, K = views.shape
    out = torch.zeros(E, R, R, dtype=torch.float64)
    for e in range(E):
        obj = TrialCoverage(weights[e:e + 1].double())
        pr = probs[e] if probs is not None else [[1.0 / len(plans[e][r])] * len(plans[e][r]) for r in range(R)]
        for i in range(R):
            for j in range(R):
                if i == j:
                    continue
                q, cv = views[e, i].double(), cover[e, i].double()
                mine = [(None, 1.0)] if kind == "current" else list(zip(plans[e][i], pr[i]))
                acc = 0.0
                for ci_plan, wi in mine:
                    ci = cv.clone()
                    if ci_plan is not None:
                        ci[i] = ci_plan.double().expand(K, -1)
                    base = _local(obj, q, ci, i)
                    for cj_plan, wj in zip(plans[e][j], pr[j]):
                        cj = ci.clone()
                        cj[j] = cj_plan.double().expand(K, -1)
                        acc += wi * wj * (_local(obj, q, cj, i) - base) ** 2
                out[e, i, j] = acc
    return out


def _graph(seed=4, V=12, A=3):
    g = torch.Generator().manual_seed(seed)
    succ = torch.randint(-1, V, (V, A), generator=g)
    length = torch.rand(V, A, generator=g, dtype=torch.float64) + 0.5
    return succ, length, g


def test_direct_paths_are_shortest_paths_to_every_vertex_within_budget():
    succ, length, g = _graph()
    V, E, R = succ.shape[0], 2, 2
    vc = torch.eye(V, dtype=torch.bool)
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.full((E, R), 2.5, dtype=torch.float64)
    cov, ok, dist = direct_path_covers(succ, length, vc, roots, budget)
    assert cov.shape == (E, R, V, V) and ok.shape == dist.shape == (E, R, V)
    for e in range(E):
        for r in range(R):
            root = int(roots[e, r])
            ref = dijkstra(succ, length, root)
            for v in range(V):
                assert float(dist[e, r, v]) == pytest.approx(ref.get(v, float("inf")), rel=1e-12)
                assert bool(ok[e, r, v]) == (ref.get(v, float("inf")) <= 2.5)
                if not bool(ok[e, r, v]):
                    continue
                S = [u for u in range(V) if bool(cov[e, r, v, u])]
                assert root in S and v in S and all(ref[u] <= ref[v] + 1e-12 for u in S)
                sub = succ.clone()  # the path's vertices induce a subgraph with the same distance to v
                sub[~torch.isin(sub, torch.tensor(S))] = -1
                sub[[u for u in range(V) if u not in S]] = -1
                assert dijkstra(sub, length, root).get(v) == pytest.approx(ref[v], rel=1e-12)


@pytest.mark.parametrize("kind", ["current", "reach", "current_or_reach"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("E", [1, 3])
def test_every_direct_path_prior_matches_pair_loop(kind, dtype, E):
    """The moments of every direct path (a different number of plans per robot) give the loop's mean
    squared move over exactly those plans; on equal-size plan sets the moment form is the sampled prior."""
    succ, length, g = _graph(seed=E + 7, V=10)
    V, R, K, D = succ.shape[0], 3, 2, 6
    vc = torch.rand(V, D, generator=g) < 0.35
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.rand(E, R, generator=g, dtype=torch.float64) * 2 + 1.0
    pp = direct_path_moments(succ, length, vc, roots, budget)
    cov, ok, _ = direct_path_covers(succ, length, vc, roots, budget)
    plans = [[[cov[e, r, v] for v in range(V) if bool(ok[e, r, v])] for r in range(R)] for e in range(E)]
    assert len({len(plans[e][r]) for e in range(E) for r in range(R)}) > 1  # unequal plan counts
    views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.1
    views = (views / views.sum(-1, keepdim=True)).to(dtype)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
    w = torch.rand(E, D, generator=g, dtype=torch.float64) + 0.05
    w = (w / w.sum(-1, keepdim=True)).to(dtype)
    got = moment_prior_m2(views, cover, w, pp.mean, pp.cov, pp.second, kind=kind)
    if kind == "current_or_reach":
        cur, reach = (_loop(views, cover, w, plans, k) for k in ("current", "reach"))
        ref = torch.where((cur == 0).all(-1, keepdim=True), reach, cur)
    else:
        ref = _loop(views, cover, w, plans, kind)
    tol = 1e-12 if dtype == torch.float64 else 1e-6
    assert got.dtype == torch.float64 and float(ref.max()) > 0
    assert torch.allclose(got, ref, rtol=tol * 10, atol=tol * float(ref.max()))
    # equal-size plan sets (sampled walks): the moment form is reachable_prior_m2
    walks = torch.rand(E, R, 5, D, generator=g) < 0.4
    c = walks.double()
    m = c.mean(2)
    s = torch.einsum("erwd,erwf->erdf", c, c) / 5
    a = moment_prior_m2(views, cover, w, m, s - m[..., None] * m[..., None, :], s, kind=kind)
    assert torch.allclose(a, reachable_prior_m2(views, cover, w, walks, kind=kind), rtol=tol * 10,
                          atol=tol * float(ref.max()))


@pytest.mark.parametrize("kind", ["current", "reach"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_bernoulli_closed_form_matches_exact_enumeration(kind, dtype):
    E, R, K, D = 2, 3, 2, 4
    g = torch.Generator().manual_seed(13)
    views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.1
    views = (views / views.sum(-1, keepdim=True)).to(dtype)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
    w = torch.rand(E, D, generator=g, dtype=torch.float64) + 0.05
    w = (w / w.sum(-1, keepdim=True)).to(dtype)
    pi = torch.rand(E, R, R, D, generator=g, dtype=torch.float64)
    pi[0, :, :, 1] = 0.0  # a disk nobody can reach
    got = bernoulli_prior_m2(views, cover, w, pi, kind=kind)
    configs = [torch.tensor(c, dtype=torch.bool) for c in itertools.product([0, 1], repeat=D)]
    ref = torch.zeros(E, R, R, dtype=torch.float64)
    for e in range(E):
        for i in range(R):  # observer i's model of everyone
            probs = [[float(torch.where(c, pi[e, i, r], 1 - pi[e, i, r]).prod()) for c in configs] for r in range(R)]
            full = _loop(views[e:e + 1], cover[e:e + 1], w[e:e + 1], [[configs] * R], kind, [probs])
            ref[e, i] = full[0, i]
    tol = 1e-12 if dtype == torch.float64 else 1e-6
    assert float(ref.max()) > 0
    assert torch.allclose(got, ref, rtol=tol * 10, atol=tol * float(ref.max()))


def test_learned_cover_rates_match_loop():
    E, R, D, B = 2, 4, 7, 3
    g = torch.Generator().manual_seed(2)
    p = torch.rand(E, R, R, D, generator=g, dtype=torch.float64)
    heard = torch.rand(E, R, R, generator=g) < 0.5
    heard[1, 2] = False  # observer 2 of trial 1 has heard nobody
    heard[1, 2, 2] = True  # (itself does not count)
    ratio = torch.rand(E, R, D, generator=g, dtype=torch.float64) * 1.5
    ratio[0, 1, 3] = float("inf")
    pi, fitted = learned_cover_rates(p, heard, ratio, B)
    for e in range(E):
        for i in range(R):
            data = [(int(min(float(ratio[e, j, d]) * B, B - 1)), float(p[e, i, j, d])) for j in range(R) for d in range(D)
                    if j != i and bool(heard[e, i, j]) and float(ratio[e, j, d]) <= 1]
            assert bool(fitted[e, i]) == bool(data)
            if not data:
                continue
            allm = sum(x for _, x in data) / len(data)
            rate = [sum(x for b2, x in data if b2 == b) / max(1, sum(1 for b2, _ in data if b2 == b))
                    if any(b2 == b for b2, _ in data) else allm for b in range(B)]
            for l in range(R):
                for d in range(D):
                    r = float(ratio[e, l, d])
                    ref = rate[int(min(r * B, B - 1))] if r <= 1 else 0.0
                    assert float(pi[e, i, l, d]) == pytest.approx(ref, rel=1e-12, abs=1e-15)
    assert not bool(fitted[1, 2])


@pytest.mark.parametrize("bins", [0, 4])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_tiny_world_isolated_zero_exactly_overlapping_positive(bins, dtype):
    succ, length, vc, roots, budget = tiny_world()
    pp = direct_path_moments(succ, length, vc, roots, budget, bins=bins)
    assert torch.equal(pp.ratio[0, 2], torch.tensor([float("inf")] * 4 + [0.0, 0.5], dtype=torch.float64))
    K, D = 2, 6
    cover = vc[roots[0]].view(1, 1, 3, 1, D).expand(1, 3, 3, K, D).clone()
    views = torch.full((1, 3, 3, K), 0.5, dtype=dtype)
    w = torch.full((1, D), 1.0 / D, dtype=dtype)
    heard = torch.eye(3, dtype=torch.bool).unsqueeze(0).clone()
    heard[0, 0, 2] = heard[0, 2, 0] = True  # the learned model has data (the isolated pair's copies)
    cover[0, 0, 2, :, 5] = True  # observer 0's copy of robot 2 covers 4 and 5
    cover[0, 2, 0, :, 1] = True  # observer 2's copy of robot 0 covers 0 and 1
    for kind in ("current", "reach", "current_or_reach"):
        for hd in (None, heard):
            m2 = plan_prior_m2(pp, views, cover, w, hd, kind=kind)[0]
            for i, j in ((0, 2), (2, 0), (1, 2), (2, 1)):
                assert float(m2[i, j]) == 0.0, (kind, i, j)
            if kind != "current":
                assert float(m2[0, 1]) > 0 and float(m2[1, 0]) > 0, kind
    if bins:  # observer 0 learned from its copy of robot 2 (covers both disks it can reach): pi = 1 there
        a, p = pair_disk_values(views.double(), cover, w.double())
        pi, fitted = learned_cover_rates(p, heard, pp.ratio, bins)
        assert bool(fitted[0, 0]) and not bool(fitted[0, 1]) and float(pi[0, 0, 2, 4]) == 1.0
        assert float(pi[0, 0, 0, 3]) == 0.0  # disk 3 is 3 edges from robot 0: beyond its budget


def test_planner_with_plan_prior_asks_overlapping_first_and_never_the_isolated():
    succ, length, vc, roots, budget = tiny_world()
    K, D = 2, 6
    obj = TrialCoverage(torch.ones(1, D, dtype=torch.float64))
    copies = vc[roots[0]].view(1, 1, 3, 1, D).expand(1, 3, 3, K, D).clone()
    views = torch.full((1, 3, 3, K), 0.5, dtype=torch.float64)
    for plans in ("calibrated_budget_stale_first_allpaths", "calibrated_budget_stale_first_learned"):
        row = dict(CALIBRATED_VARIANTS[plans], budget_share=0.5)
        pp = direct_path_moments(succ, length, vc, roots, budget, bins=4 if row["prior_plans"] == "learned" else 0)
        pol = CalibratedPlanner(obj, 2, float("inf"), 4, 0.5, 0.01, prior_ctx=(pp.mean.unsqueeze(2).expand(1, 3, K, D),),
                                prior_walks=pp, **row)
        assert "moments" in repr(pol)
        st = pol.init(views)
        d = pol.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(0))
        req = d.requests[0]
        assert bool(req[0, 1]) and bool(req[1, 0]) and not bool(req[:, 2].any()) and not bool(req[2].any())
        assert float(d.sigma[0, 0, 2].abs().max()) == 0.0 and float(d.sigma[0, 2].abs().max()) == 0.0
        ref = plan_prior_m2(pp, views, copies, obj.weights, st.heard, kind=row["prior_kind"])
        assert torch.equal(d.memo[-1], ref)
        for t in range(2):  # never heard, κ = c = 1, σ̃ = 0, nothing learned: σ² = σ⁰²
            assert torch.allclose(d.sigma[0, 0, 1, t, t + 1].double() ** 2, ref[0, 0, 1], rtol=1e-9)


def test_planner_learned_prior_uses_the_heard_copies():
    """With some teammates heard, the planner's prior is the Bernoulli model of the heard copies for the
    observers that have data, the direct paths' moments for the others."""
    E, R, K, D, V = 2, 3, 2, 5, 9
    succ, length, g = _graph(seed=21, V=V)
    vc = torch.rand(V, D, generator=g) < 0.4
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.full((E, R), 2.5, dtype=torch.float64)
    pp = direct_path_moments(succ, length, vc, roots, budget, bins=3)
    views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.1
    views = views / views.sum(-1, keepdim=True)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
    obj = TrialCoverage(torch.rand(E, D, generator=g, dtype=torch.float64) + 0.1)
    pol = CalibratedPlanner(obj, 2, float("inf"), 4, prior_walks=pp, **CALIBRATED_VARIANTS[
        "calibrated_budget_stale_first_learned"])
    st = pol.init(views)
    heard = st.heard.clone()
    heard[0, 0, 1] = heard[1, 2, 0] = True
    st = st._replace(heard=heard)
    d = pol.decide(st, views, cover, generator=torch.Generator().manual_seed(0))
    a, p = pair_disk_values(views, cover, obj.weights)
    pi, fitted = learned_cover_rates(p, heard, pp.ratio, 3)
    assert fitted.sum() == 2
    kind = "current_or_reach"
    ref = torch.where(fitted.unsqueeze(-1), bernoulli_prior_m2(views, cover, obj.weights, pi, kind=kind),
                      moment_prior_m2(views, cover, obj.weights, pp.mean, pp.cov, pp.second, kind=kind))
    assert torch.allclose(d.memo[-1], ref, rtol=1e-12, atol=0)
    assert not torch.allclose(ref, moment_prior_m2(views, cover, obj.weights, pp.mean, pp.cov, pp.second, kind=kind))


def test_experiment_direct_path_prior_per_world_equals_the_stacked_graph():
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig
    from torchcomm.experiment.info_gathering.policies import direct_path_prior, prior_walks
    from torchcomm.experiment.info_gathering.worlds import TrialBatch, load_worlds

    for proto, trials in (("worlds", 3), ("paper", 2)):
        cfg = InfoGatheringConfig(protocol=proto, trials=trials, world=TINY_WORLD)
        b = TrialBatch(load_worlds(cfg, cfg.world_seeds(), None), 1, torch.float32, torch.device("cpu"),
                       trials=cfg.trials if proto == "paper" else None)
        g = b.graph
        ref = direct_path_moments(g.succ, g.edge_len, g.vertex_cover, b.roots, b.budget, bins=2)
        got = direct_path_prior(b, bins=2)
        E = b.E
        for x, y in zip(got[:4], ref[:4]):
            assert torch.allclose(x.expand_as(y), y, rtol=1e-12, atol=1e-15), proto
        assert got.bins == 2 and got.mean.shape[0] == (1 if proto == "paper" else E)
        assert prior_walks(cfg, b, "learned").bins > 0 and prior_walks(cfg, b, "all_paths").bins == 0


def test_bad_input():
    succ, length, vc, roots, budget = tiny_world()
    pp = direct_path_moments(succ, length, vc, roots, budget)
    views = torch.full((1, 3, 3, 1), 1.0, dtype=torch.float64)
    cover = torch.zeros(1, 3, 3, 1, 6, dtype=torch.bool)
    with pytest.raises(ValueError, match="kind"):
        moment_prior_m2(views, cover, torch.ones(6), pp.mean, pp.cov, pp.second, kind="mean")
    with pytest.raises(ValueError, match="kind"):
        bernoulli_prior_m2(views, cover, torch.ones(6), torch.zeros(1, 3, 3, 6), kind="mean")
    with pytest.raises(ValueError, match="bins"):
        direct_path_moments(succ, length, vc, roots, budget, bins=-1)
    with pytest.raises(ValueError, match="bins"):
        learned_cover_rates(torch.zeros(1, 3, 3, 6), torch.ones(1, 3, 3, dtype=torch.bool), pp.ratio, 0)
    with pytest.raises(ValueError, match="prior_walks"):
        CalibratedPlanner(TrialCoverage(torch.ones(1, 4)), 2, 1.0, prior_walks=pp)
    assert isinstance(pp, PlanPrior) and torch.equal(disk_reach_ratio(vc, torch.zeros(1, 3, 6), budget), 
                                                     torch.where(vc.any(0), 0.0, float("inf")).double().expand(1, 3, 6))


def test_learned_model_with_sampled_fallback():
    """``PlanPrior.fallback``: the observers that have heard nobody get the sampled plans' prior exactly
    (as ``reachable_prior_m2``), the others the Bernoulli model; the experiment's ``"learned_paths"`` falls
    back to its ``"paths"``."""
    E, R, K, D, V = 2, 3, 2, 5, 9
    succ, length, g = _graph(seed=23, V=V)
    vc = torch.rand(V, D, generator=g) < 0.4
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.full((E, R), 2.5, dtype=torch.float64)
    walks = torch.rand(E, R, 6, D, generator=g) < 0.4
    pp = direct_path_moments(succ, length, vc, roots, budget, bins=3)._replace(fallback=walks)
    views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.1
    views = views / views.sum(-1, keepdim=True)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
    w = torch.rand(E, D, generator=g, dtype=torch.float64) + 0.1
    for kind in ("current", "current_or_reach"):
        sampled = reachable_prior_m2(views, cover, w, walks, kind=kind)
        assert torch.equal(plan_prior_m2(pp, views, cover, w, None, kind=kind), sampled)
        heard = torch.eye(R, dtype=torch.bool).expand(E, R, R).clone()
        heard[1, 0, 2] = True
        got = plan_prior_m2(pp, views, cover, w, heard, kind=kind)
        a, p = pair_disk_values(views, cover, w)
        pi, fitted = learned_cover_rates(p, heard, pp.ratio, 3)
        assert torch.equal(got[~fitted], sampled[~fitted])
        assert torch.equal(got[1, 0], bernoulli_prior_m2(views, cover, w, pi, kind=kind)[1, 0])
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig
    from torchcomm.experiment.info_gathering.policies import prior_walks
    from torchcomm.experiment.info_gathering.worlds import TrialBatch, load_worlds

    cfg = InfoGatheringConfig(protocol="worlds", trials=2, world=TINY_WORLD)
    b = TrialBatch(load_worlds(cfg, cfg.world_seeds(), None), 1, torch.float32, torch.device("cpu"))
    lp = prior_walks(cfg, b, "learned_paths")
    assert lp.bins > 0 and torch.equal(lp.fallback, prior_walks(cfg, b, "paths"))
