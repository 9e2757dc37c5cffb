"""Calibration of σ and the staleness-aware belief (issue #9): kernels against per-pair loops,
statistics against plain Python, the hazard estimate on a synthetic process, wrappers that must
not change decisions."""

from __future__ import annotations

import math

import pytest
import torch

from torchcomm.comm import BeliefPlanner
from torchcomm.decmcts import TrialCoverage
from torchcomm.objectives import Chain
from torchcomm.staleness import (CalibratedPlanner, MeasuredPolicy, Measured, calibration_summary, change_probability,
                                 hazard_mle, init_stats, set_changed, substituted_local, update_stats)
from torchcomm.team import BetaSchedule, gradient_step, run_team
from staleness_refs import random_learned_state

DTYPES = (torch.float32, torch.float64)


def _rand_q(g, *shape, dtype=torch.float64):
    x = torch.rand(*shape, generator=g, dtype=torch.float64) + 0.05
    return (x / x.sum(-1, keepdim=True)).to(dtype)


def _coverage_case(E, R=4, K=3, D=6, dtype=torch.float64, seed=0):
    g = torch.Generator().manual_seed(seed)
    obj = TrialCoverage(torch.rand(E, D, generator=g, dtype=dtype) + 0.1)
    views = _rand_q(g, E, R, R, K, dtype=dtype)
    copies = torch.rand(E, R, R, K, D, generator=g) < 0.4
    fresh_q = _rand_q(g, E, R, K, dtype=dtype)
    fresh_c = torch.rand(E, R, K, D, generator=g) < 0.4
    return obj, views, copies, fresh_q, fresh_c


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("E", (1, 3))
def test_substituted_local_matches_pair_loop_coverage(dtype, E):
    obj, views, copies, fq, fc = _coverage_case(E, dtype=dtype)
    out = substituted_local(obj, views, (copies,), fq, (fc,))
    R = views.shape[1]
    for e in range(E):
        for i in range(R):
            for j in range(R):
                v = views[e, i].clone()
                c = copies[e, i].clone()
                v[j], c[j] = fq[e, j], fc[e, j]
                ref = TrialCoverage(obj.weights[e:e + 1])  # already normalised: unchanged
                val = ref.expected_local(v.unsqueeze(0), c.unsqueeze(0))[0, i]
                torch.testing.assert_close(out[e, i, j], val)


@pytest.mark.parametrize("dtype", DTYPES)
def test_substituted_local_matches_pair_loop_chain(dtype):
    g = torch.Generator().manual_seed(1)
    obj = Chain(4, 4)
    views = _rand_q(g, 3, 4, 4, 4, dtype=dtype)
    fq = _rand_q(g, 3, 4, 4, dtype=dtype)
    out = substituted_local(obj, views, (), fq, ())
    for e in range(3):
        for i in range(4):
            for j in range(4):
                v = views[e, i].clone()
                v[j] = fq[e, j]
                torch.testing.assert_close(out[e, i, j], obj.expected_local(v)[i])


def test_set_changed_matches_loop():
    g = torch.Generator().manual_seed(2)
    old = torch.rand(2, 3, 3, 4, 16, generator=g) < 0.5
    new = old.clone()
    new[0, 1, 2] = new[0, 1, 2].flip(0)  # a reordering: same set
    new[1, 0, 1, 2] = ~new[1, 0, 1, 2]  # a new row
    out = set_changed((old,), (new,))
    for idx in torch.cartesian_prod(torch.arange(2), torch.arange(3), torch.arange(3)).tolist():
        o, n = old[tuple(idx)], new[tuple(idx)]
        ref = not all(any(bool((n[a] == o[b]).all()) for b in range(o.shape[0])) for a in range(n.shape[0]))
        assert bool(out[tuple(idx)]) == ref, idx
    assert not bool(out[0, 1, 2]) and bool(out[1, 0, 1])
    with pytest.raises(ValueError, match="old/new"):
        set_changed((), ())


def test_stats_and_summary_match_plain_python():
    g = torch.Generator().manual_seed(3)
    shape = (2, 3, 3)
    st = init_stats(shape, bins=4)
    rows = []
    for _ in range(5):
        e = torch.randn(shape, generator=g, dtype=torch.float64)
        e = torch.where(torch.rand(shape, generator=g) < 0.2, torch.zeros_like(e), e)
        s = torch.rand(shape, generator=g, dtype=torch.float64)
        s = torch.where(torch.rand(shape, generator=g) < 0.3, torch.zeros_like(s), s)
        tau = torch.randint(1, 7, shape, generator=g)
        m = torch.rand(shape, generator=g) < 0.6
        st = update_stats(st, e, s, tau, m)
        rows += [(float(a), float(b), min(int(t), 4)) for a, b, t, k in zip(e.flatten(), s.flatten(), tau.flatten(),
                                                                             m.flatten()) if k]
    summ = calibration_summary(st)
    z = [a / b for a, b, _ in rows if b > 0]
    assert summ["n"] == len(rows) and summ["n_sigma_positive"] == len(z)
    mean = sum(z) / len(z)
    assert summ["z_std"] == pytest.approx(math.sqrt(sum((x - mean) ** 2 for x in z) / len(z)))
    assert summ["z_rms"] == pytest.approx(math.sqrt(sum(x * x for x in z) / len(z)))
    cov = sum(1 for a, b, _ in rows if (abs(a) <= b if b > 0 else a == 0)) / len(rows)
    assert summ["coverage_1sigma"] == pytest.approx(cov)
    assert summ["share_sigma0_e_nonzero"] == pytest.approx(sum(1 for a, b, _ in rows if b == 0 and a != 0) / len(rows))
    for bt in summ["by_tau"]:
        assert bt["n"] == sum(1 for r in rows if r[2] == bt["tau"])
    sel = calibration_summary(st, select=torch.tensor([True, False])[:, None, None])
    assert sel["n"] == int(st.n[0].sum())
    # records of disjoint trial sets merge into the record of all of them
    from torchcomm.staleness import calibration_record, merge_calibration_records

    rec = calibration_record(st)
    assert rec["by_tau"] == summ["by_tau"] and {k: v for k, v in rec.items() if k != "sums"} == summ
    parts = [calibration_record(st, select=torch.tensor([k == 0, k == 1])[:, None, None]) for k in range(2)]
    merged = merge_calibration_records(parts)
    assert merged["n"] == summ["n"] and merged["z_std"] == pytest.approx(summ["z_std"])
    assert merged["coverage_1sigma"] == pytest.approx(summ["coverage_1sigma"])
    assert [b["n"] for b in merged["by_tau"]] == [b["n"] for b in summ["by_tau"]]
    with pytest.raises(ValueError, match="records"):
        merge_calibration_records([summ])


def test_hazard_mle_matches_brute_force_and_converges():
    # brute force on one histogram
    C = torch.tensor([5.0, 3.0, 4.0], dtype=torch.float64)
    U = torch.tensor([9.0, 2.0, 1.0], dtype=torch.float64)
    h = hazard_mle(C, U, grid=400)
    best = max((x / 4000 for x in range(1, 4000)),
               key=lambda x: sum(c * math.log(1 - (1 - x) ** (b + 1)) + u * (b + 1) * math.log(1 - x)
                                 for b, (c, u) in enumerate(zip(C.tolist(), U.tolist()))))
    assert float(h) == pytest.approx(best, abs=0.02)
    # a synthetic process with a known hazard: replies of random staleness show a change with
    # probability 1 - (1 - h)^tau; the estimate converges to h
    g = torch.Generator().manual_seed(4)
    for true in (0.05, 0.3, 0.7):
        tau = torch.randint(1, 7, (20000,), generator=g)
        changed = torch.rand(20000, generator=g, dtype=torch.float64) < change_probability(torch.tensor(true, dtype=torch.float64), tau)
        Cb = torch.zeros(6, dtype=torch.float64).index_add_(0, tau - 1, changed.double())
        Ub = torch.zeros(6, dtype=torch.float64).index_add_(0, tau - 1, (~changed).double())
        est = float(hazard_mle(Cb, Ub, grid=400))
        assert abs(est - true) < 0.03, (true, est)


def _chain_run(policy, trials=4, iterations=25, seed=0):
    obj = Chain(4, 4)
    from sims.chain import initial_distributions

    q0 = initial_distributions(trials, 4, 4, kind="random", dtype=torch.float64,
                               generator=torch.Generator().manual_seed(seed))
    return run_team(obj, q0, policy, iterations=iterations, local_step=gradient_step(obj, 0.5),
                    beta_schedule=BetaSchedule(1.0, 0.95, 0.05), horizon=policy.horizon,
                    generator=torch.Generator().manual_seed(seed + 1))


def test_measured_policy_changes_nothing_and_measures_every_reply():
    obj = Chain(4, 4)
    base = _chain_run(BeliefPlanner(obj, 3, 1e-3, 10, 0.5, 0.1))
    pol = MeasuredPolicy(BeliefPlanner(obj, 3, 1e-3, 10, 0.5, 0.1), obj, 0.5)
    meas = _chain_run(pol)
    assert torch.equal(base.requests, meas.requests) and torch.equal(base.utility, meas.utility)
    st = pol.stats(meas.final.comm)
    # every delivered reply but the last iteration's is measured, never a non-neighbour's
    assert int(st.n.sum()) == int(meas.delivered[:-1].sum())
    far = torch.tensor([[abs(i - j) > 1 for j in range(4)] for i in range(4)])
    assert float(st.n[:, far].sum()) == 0.0


def test_measured_e_matches_per_pair_reference():
    """One step by hand: e of each reply is E_i[f^i] with the fresh copy minus with the predicted one."""
    obj = Chain(4, 4)
    g = torch.Generator().manual_seed(5)
    views = _rand_q(g, 2, 4, 4, 4)
    pol = MeasuredPolicy(BeliefPlanner(obj, 2, 0.0, 6, 0.5, 0.1), obj, 0.5)
    st = pol.init(views)
    d = pol.decide(st, views, betas=0.3, generator=g)
    delivered = torch.zeros(2, 4, 4, dtype=torch.bool)
    delivered[0, 1, 0] = delivered[1, 2, 3] = delivered[1, 1, 2] = True
    fresh = _rand_q(g, 2, 4, 4)  # the teammates' new q
    new_views = torch.where(delivered[..., None], fresh.unsqueeze(1).expand_as(views), views)
    st = pol.observe(st, d, delivered, new_views)
    stats = pol.decide(st, new_views, betas=0.3, generator=g).memo[1]
    # the measurement is made inside decide; recompute the statistics from a loop
    from torchcomm.belief import predict

    pred = predict(views, obj, alpha=0.5, betas=torch.tensor([0.3], dtype=torch.float64), horizon=1).views[1]
    for e, i, j in delivered.nonzero().tolist():
        v = pred[e, i].clone()
        ref_pred = obj.expected_local(v)[i]
        v[j] = fresh[e, j]
        ref_e = obj.expected_local(v)[i] - ref_pred
        s = d.sigma[e, i, j, 0, 1]
        assert float(stats.n[e, i, j].sum()) == 1.0 and float(stats.n[e, i, j, 0]) == 1.0  # tau = 1
        torch.testing.assert_close(stats.sum_e2[e, i, j, 0], ref_e ** 2)
        if s > 0:
            torch.testing.assert_close(stats.sum_z[e, i, j, 0], ref_e / s)


def test_calibrated_with_every_part_off_is_todays_planner():
    obj = Chain(4, 4)
    base = _chain_run(BeliefPlanner(obj, 3, 1e-3, 10, 0.5, 0.1))
    cal = _chain_run(CalibratedPlanner(obj, 3, 1e-3, 10, 0.5, 0.1, change=False, fit_noise=False, prior=False))
    assert torch.equal(base.requests, cal.requests)


def test_estimates_match_pair_loop():
    obj = Chain(3, 3)
    pol = CalibratedPlanner(obj, 2, 1e-3, 4, 0.5, 0.1, shrink=2.0, bins=3)
    g = torch.Generator().manual_seed(6)
    st = pol.init(torch.full((2, 3, 3, 3), 1 / 3, dtype=torch.float64))
    st = st._replace(hist_changed=torch.randint(0, 5, (2, 3, 3, 3), generator=g).double(),
                     hist_same=torch.randint(0, 5, (2, 3, 3, 3), generator=g).double(),
                     sum_e2_changed=torch.rand(2, 3, 3, generator=g, dtype=torch.float64),
                     sum_z2_same=3 * torch.rand(2, 3, 3, generator=g, dtype=torch.float64),
                     n_same=torch.randint(0, 4, (2, 3, 3), generator=g).double())
    k2, hz, m2 = pol.estimates(st)
    lam = 2.0
    for e in range(2):
        for i in range(3):
            others = [j for j in range(3) if j != i]
            pn = sum(float(st.n_same[e, i, j]) for j in others)
            pz = sum(float(st.sum_z2_same[e, i, j]) for j in others)
            kpool = (pz + lam) / (pn + lam)
            nch = [float(st.hist_changed[e, i, j].sum()) for j in range(3)]
            pe2 = sum(float(st.sum_e2_changed[e, i, j]) for j in others)
            m2pool = pe2 / (sum(nch[j] for j in others) + lam)
            pc = sum(st.hist_changed[e, i, j] for j in others)
            ps = sum(st.hist_same[e, i, j] for j in others)
            w = lam / max(float((pc + ps).sum()), 1.0)
            for j in range(3):
                assert float(k2[e, i, j]) == pytest.approx((float(st.sum_z2_same[e, i, j]) + lam * kpool)
                                                           / (float(st.n_same[e, i, j]) + lam))
                assert float(m2[e, i, j]) == pytest.approx((float(st.sum_e2_changed[e, i, j]) + lam * m2pool) / (nch[j] + lam))
                prior = torch.tensor([0.5, 0, 0], dtype=torch.float64)
                ref_h = hazard_mle(st.hist_changed[e, i, j] + w * pc + prior, st.hist_same[e, i, j] + w * ps + prior)
                assert float(hz[e, i, j]) == pytest.approx(float(ref_h))


def test_change_term_in_every_node_matches_loop():
    """σ² = κ² σ̃² + H(τ_eff) m²: with a coverage context, a fixed learned state, compare each node."""
    E, R, K, D, T = 1, 3, 2, 4, 3
    obj, views, copies, _, _ = _coverage_case(E, R, K, D)
    pol = CalibratedPlanner(obj, T, 1e-3, 5, 0.5, 0.01, prior=False)
    st = pol.init(views)
    st = st._replace(age=torch.tensor([[[0, 2, 5], [1, 0, 3], [4, 1, 0]]]),
                     hist_changed=st.hist_changed + 1.0, hist_same=st.hist_same + 2.0,
                     sum_e2_changed=torch.full((E, R, R), 1e-3, dtype=torch.float64))
    d = pol.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(0))
    ref_pol = BeliefPlanner(obj, T, 1e-3, 5, 0.5, 0.01)
    base = ref_pol.decide(st.particles, views, copies, betas=0.1, generator=torch.Generator().manual_seed(0))
    k2, hz, m2 = pol.estimates(st)
    for i in range(R):
        for j in range(R):
            for t in range(1, T + 1):
                for tau in range(0, t + 1):
                    if i == j or tau == 0:
                        ref = 0.0 if i == j else float(base.sigma[0, i, j, t - 1, 0])
                    else:
                        eff = int(st.age[0, i, j]) + t if tau == t else tau
                        H = 1 - (1 - float(hz[0, i, j])) ** eff
                        ref = math.sqrt(float(k2[0, i, j]) * float(base.sigma[0, i, j, t - 1, tau]) ** 2
                                        + H * float(m2[0, i, j]))
                    assert float(d.sigma[0, i, j, t - 1, tau]) == pytest.approx(ref, rel=1e-9, abs=1e-15), (i, j, t, tau)


def test_prior_asks_overlapping_never_heard_first_and_not_isolated():
    """Three robots, every copy 'stays at the start' (identical candidates, σ̃ = 0): robot 1's
    prior candidates reach the disks robot 0 values, robot 2's reach none of them."""
    D, K = 4, 2
    obj = TrialCoverage(torch.ones(1, D, dtype=torch.float64))
    own = torch.zeros(1, 3, K, D, dtype=torch.bool)
    own[0, 0, :, 0] = own[0, 0, :, 1] = True  # robot 0 covers disks 0, 1
    own[0, 1, :, 2] = True
    own[0, 2, :, 3] = True
    copies = own.unsqueeze(1).expand(1, 3, 3, K, D).clone()
    views = torch.full((1, 3, 3, K), 0.5, dtype=torch.float64)
    prior = torch.zeros(1, 3, K, D, dtype=torch.float64)
    prior[0, 1, :, :2] = 0.5  # robot 1 may well go for robot 0's disks
    prior[0, 2, :, 3] = 1.0  # robot 2 stays on its own disk
    pol = CalibratedPlanner(obj, 2, 1e-6, 4, 0.5, 0.01, prior_ctx=(prior,))
    st = pol.init(views)
    d = pol.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(0))
    assert bool(d.requests[0, 0, 1]) and not bool(d.requests[0, 0, 2])
    assert float(d.sigma[0, 0, 2].abs().max()) == 0.0 and float(d.sigma[0, 0, 1, 0, 1]) > 0
    # after a reply from robot 1, it is heard: the prior no longer applies to that pair
    delivered = d.requests.clone()
    st = pol.observe(st, d, delivered, views)
    assert bool(st.heard[0, 0, 1]) and not bool(st.heard[0, 0, 2])


def test_rejects_bad_input():
    obj = Chain(3, 3)
    with pytest.raises(ValueError, match="noise_scale"):
        CalibratedPlanner(obj, 2, 1e-3, noise_scale=-1.0)
    with pytest.raises(ValueError, match="horizon"):
        CalibratedPlanner(obj, 0, 1e-3)
    with pytest.raises(ValueError, match="views"):
        CalibratedPlanner(obj, 2, 1e-3).init(torch.full((3, 3, 3), 1 / 3))
    with pytest.raises(ValueError, match="bins"):
        init_stats((2, 2), bins=0)


def test_random_walk_cover_matches_walk_loop():
    from torchcomm.staleness import random_walk_cover

    g = torch.Generator().manual_seed(7)
    V, A, D, E, R, W, H = 7, 3, 5, 2, 2, 4, 3
    succ = torch.randint(-1, V, (V, A), generator=g)
    length = torch.rand(V, A, generator=g, dtype=torch.float64) * 2 + 0.5
    vc = torch.rand(V, D, generator=g) < 0.3
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.full((E, R), 3.0, dtype=torch.float64)
    u = torch.rand(H, E, R, W, A, generator=g)
    out = random_walk_cover(succ, length, vc, roots, budget, walks=W, max_depth=H, uniforms=u)
    for e in range(E):
        for r in range(R):
            acc = torch.zeros(D, dtype=torch.float64)
            for w in range(W):
                v, b, cov = int(roots[e, r]), 3.0, vc[int(roots[e, r])].clone()
                for s in range(H):
                    ok = [a for a in range(A) if succ[v, a] >= 0 and float(length[v, a]) <= b]
                    if ok:
                        a = max(ok, key=lambda a: float(u[s, e, r, w, a]))
                        b -= float(length[v, a])
                        v = int(succ[v, a])
                    cov |= vc[v]
                acc += cov.double()
            torch.testing.assert_close(out[e, r], acc / W)
    with pytest.raises(ValueError, match="uniforms"):
        random_walk_cover(succ, length, vc, roots, budget, walks=W, max_depth=H, uniforms=u[:1])


def test_calibration_info_script_smoke(tmp_path):
    """scripts/calibration_info.py end to end at tiny size: results.json, figure, tables."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "calibration_info.py"
    spec = importlib.util.spec_from_file_location("calibration_info", path)
    mod = importlib.util.module_from_spec(spec)
    import sys

    sys.modules["calibration_info"] = mod  # dataclasses look their module up
    try:
        spec.loader.exec_module(mod)
    except BaseException:
        sys.modules.pop("calibration_info", None)
        raise
    out = tmp_path / "ci"
    world = ["world.num_vertices=120", "world.num_robots=3", "world.num_disks=15", "world.min_reachable=8",
             "world.budget=25", "world.width=40", "world.height=40", "world.num_obstacles=2"]
    args = ["--out", str(out), "--trials", "2", "--set", "calibration_trials=1", "--set", "calibration_rounds=1",
            "--set", "calibration_grid=2", "--set", "robot_iterations=12", "--set", "report_every=6",
            "--set", "sims_per_iteration=4", "--set", "scenarios=random,today,calibrated"]
    for w in world:
        args += ["--set", w]
    assert mod.main(args) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["complete"] and set(res["scenarios"]) == {"random", "today", "calibrated"}
    for name in ("today", "calibrated"):
        sc = res["scenarios"][name]["sigma_calibration"]
        assert {"z_std", "coverage_1sigma", "n", "by_tau"} <= set(sc)
    assert len(res["paired_differences"]["calibrated-random"]) == 2
    assert (out / "calibration.png").is_file()
    assert "| calibrated |" in mod.markdown(out)


# ----------------------------------------------------------------------------- the second version's parts


def _learned_state(pol, views, seed=6):
    """A state with random learned counts and sums (every field the options read)."""
    return random_learned_state(pol, views, seed)


def test_moment_fit_curve_drift_and_prior_factor_match_pair_loop():
    E, R, K, D = 2, 3, 2, 4
    obj, views, copies, _, _ = _coverage_case(E, R, K, D)
    lam = 2.0
    pol = CalibratedPlanner(obj, 2, 1e-3, 4, 0.5, 0.01, noise_fit="moment", staleness="curve", prior_scale=True,
                            shrink=lam, bins=4)
    st = _learned_state(pol, views)
    k2, _, _ = pol.estimates(st)
    g, sf = pol.curve(st)
    prior = torch.rand(E, R, R, generator=torch.Generator().manual_seed(9), dtype=torch.float64) * 1e-3
    prior[0, 1] = 0.0  # an observer whose teammates cannot change its utility: factors 0
    _, sfp = pol.curve(st, prior)
    cf = pol.prior_factor(st)
    dpol = CalibratedPlanner(obj, 2, 1e-3, 4, 0.5, 0.01, noise_fit="drift", shrink=lam, bins=4)
    dr = dpol.drift(st)
    for e in range(E):
        for i in range(R):
            o = [j for j in range(R) if j != i]
            f = lambda x: float(x[e, i])  # noqa: E731
            pn, pe, ps = (sum(float(x[e, i, j]) for j in o) for x in (st.n_same, st.sum_e2_same, st.sum_s2_same))
            pm = ps / max(pn, 1.0)
            kpool = (pe + lam * pm) / (ps + lam * pm) if ps > 0 else 1.0
            # the staleness curve: observer pool per bin, shrunk to its overall mean, then cummax
            n_b = [[float(st.hist_changed[e, i, j, b] + st.hist_same[e, i, j, b]) for b in range(4)] for j in range(R)]
            e_b = [[float(st.sum_e2_bin[e, i, j, b]) for b in range(4)] for j in range(R)]
            PE = [sum(e_b[j][b] for j in o) for b in range(4)]
            PN = [sum(n_b[j][b] for j in o) for b in range(4)]
            overall = sum(PE) / (sum(PN) + lam)
            curve, run = [], 0.0
            for b in range(4):
                run = max(run, (PE[b] + lam * overall) / (PN[b] + lam))
                curve.append(run)
            M = sum(curve) / 4
            a = sum(float(st.sum_e2_prior[e, i, j]) for j in o)
            bb = sum(float(st.sum_m02_prior[e, i, j]) for j in o)
            npr = sum(float(st.n_prior[e, i, j]) for j in o)
            Mp = bb / max(npr, 1.0)
            dpool = sum(float(st.sum_r2_drift[e, i, j]) for j in o) / (sum(float(st.sum_tau_drift[e, i, j]) for j in o) + lam)
            for j in range(R):
                n, se, ss = (float(x[e, i, j]) for x in (st.n_same, st.sum_e2_same, st.sum_s2_same))
                mean = ss / n if n > 0 else pm
                ref = (se + lam * kpool * mean) / (ss + lam * mean) if ss + mean > 0 else kpool
                assert float(k2[e, i, j]) == pytest.approx(ref, rel=1e-12)
                assert g[e, i, j].tolist() == pytest.approx(curve, rel=1e-12)
                den = sum(n_b[j][b] * curve[b] for b in range(4)) + lam * M
                assert float(sf[e, i, j]) == pytest.approx((sum(e_b[j]) + lam * M) / den, rel=1e-12)
                pr = [float(prior[e, i, jj]) for jj in range(R)]
                pr_mean = sum(pr[jj] for jj in o) / len(o)
                s0 = pr[j] / pr_mean if pr_mean > 0 else 0.0
                assert float(sfp[e, i, j]) == pytest.approx((sum(e_b[j]) + lam * M * s0) / den, rel=1e-12)
                assert float(cf[e, i, j]) == pytest.approx((a + lam * Mp) / (bb + lam * Mp) if bb > 0 else 1.0, rel=1e-12)
                ref_d = (float(st.sum_r2_drift[e, i, j]) + lam * dpool) / (float(st.sum_tau_drift[e, i, j]) + lam)
                assert float(dr[e, i, j]) == pytest.approx(ref_d, rel=1e-12)


@pytest.mark.parametrize("noise_fit", ["moment", "drift"])
def test_curve_and_drift_terms_in_every_node_match_loop(noise_fit):
    """σ² = κ² σ̃² + s_ij g_i(τ_eff) (+ d² τ_eff for the drift fit): every node against a loop."""
    E, R, K, D, T = 1, 3, 2, 4, 3
    obj, views, copies, _, _ = _coverage_case(E, R, K, D)
    pol = CalibratedPlanner(obj, T, 1e-3, 5, 0.5, 0.01, prior=False, staleness="curve", noise_fit=noise_fit, bins=4)
    st = _learned_state(pol, views, seed=2)
    d = pol.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(0))
    base = BeliefPlanner(obj, T, 1e-3, 5, 0.5, 0.01).decide(st.particles, views, copies, betas=0.1,
                                                          generator=torch.Generator().manual_seed(0))
    k2, _, _ = pol.estimates(st)
    g, sf = pol.curve(st)
    dr = pol.drift(st)
    for i in range(R):
        for j in range(R):
            for t in range(1, T + 1):
                for tau in range(0, t + 1):
                    if i == j:
                        ref = 0.0
                    elif tau == 0:
                        ref = math.sqrt(float(k2[0, i, j])) * float(base.sigma[0, i, j, t - 1, 0])
                    else:
                        eff = int(st.age[0, i, j]) + t if tau == t else tau
                        ref = math.sqrt(float(k2[0, i, j]) * float(base.sigma[0, i, j, t - 1, tau]) ** 2
                                        + float(sf[0, i, j]) * float(g[0, i, j, min(eff, 4) - 1])
                                        + float(dr[0, i, j]) * eff)
                    assert float(d.sigma[0, i, j, t - 1, tau]) == pytest.approx(ref, rel=1e-6, abs=1e-12), (i, j, t, tau)


def test_forgetting_discounts_every_learned_sum_once_per_iteration():
    obj = Chain(3, 3)
    views = torch.full((2, 3, 3, 3), 1 / 3, dtype=torch.float64)
    pol = CalibratedPlanner(obj, 2, 1e-3, 4, 0.5, 0.1, forget=0.5, bins=4)
    st = _learned_state(pol, views)
    d = pol.decide(st, views, betas=0.1, generator=torch.Generator().manual_seed(0))
    st2 = pol.observe(st, d, torch.zeros(2, 3, 3, dtype=torch.bool), views)  # nothing delivered
    d2 = pol.decide(st2, views, betas=0.1, generator=torch.Generator().manual_seed(0))
    inner = d2.memo[0]  # the state the second decision used
    for k in CalibratedPlanner._LEARNED:
        torch.testing.assert_close(getattr(inner, k), 0.5 * getattr(st, k))
    with pytest.raises(ValueError, match="forget"):
        CalibratedPlanner(obj, 2, 1e-3, forget=0.0)
    with pytest.raises(ValueError, match="noise_fit"):
        CalibratedPlanner(obj, 2, 1e-3, noise_fit="median")
    with pytest.raises(ValueError, match="staleness"):
        CalibratedPlanner(obj, 2, 1e-3, staleness="poisson")


def test_second_version_learns_and_measures_in_a_chain_run():
    """Every option on, a short chain-game run: finite σ everywhere, every delivered reply but
    the last iteration's measured, the curve non-decreasing in τ."""
    obj = Chain(4, 4)
    pol = CalibratedPlanner(obj, 3, 1e-3, 6, 0.5, 0.1, staleness="curve", noise_fit="moment", forget=0.9)
    res = _chain_run(pol)
    st = res.final.comm
    R = 4
    off = ~torch.eye(R, dtype=torch.bool)
    assert int(st.stats.n.sum()) == int((res.delivered[:-1] & off).sum()) > 0
    g, sf = pol.curve(st)
    assert bool((g[..., 1:] >= g[..., :-1]).all()) and bool(torch.isfinite(sf).all())
    far = torch.tensor([[abs(i - j) > 1 for j in range(R)] for i in range(R)])
    assert not bool(res.requests[..., far].any())  # non-neighbours: σ = 0 forever, never asked


# ----------------------------------------------------------------------------- the package layout


def test_package_reexports_and_variant_table():
    """``torchcomm.staleness`` re-exports one object per name from its job modules; every entry of
    CALIBRATED_VARIANTS builds a CalibratedPlanner whose options are the entry's (v1 = the defaults)."""
    import torchcomm.staleness as st
    from torchcomm.staleness import budget, learn, measure, planner, report, variants

    for name in st.__all__:
        homes = [m for m in (measure, report, learn, planner, budget, variants) if name in m.__all__]
        assert len(homes) == 1 and getattr(homes[0], name) is getattr(st, name), name
    assert st.CALIBRATED_BELIEFS == tuple(st.CALIBRATED_VARIANTS) and "calibrated_v1" in st.CALIBRATED_VARIANTS
    obj = Chain(3, 3)
    for name, kw in st.CALIBRATED_VARIANTS.items():
        pol = CalibratedPlanner(obj, 2, 1e-3, **kw)
        for k, v in kw.items():
            attr = {"prior": "use_prior"}.get(k, k)
            assert getattr(pol, attr) == v, (name, k)
    v1 = CalibratedPlanner(obj, 2, 1e-3, **st.CALIBRATED_VARIANTS["calibrated_v1"])
    assert (v1.staleness, v1.noise_fit, v1.forget, v1.prior_scale) == ("hazard", "mean", 1.0, False)
    from pathlib import Path

    pkg = Path(st.__file__).parent
    assert sorted(p.stem for p in pkg.glob("*.py")) == ["__init__", "budget", "learn", "measure", "planner", "plans",
                                                             "prior", "report", "variants"]
    assert all(len(p.read_text().splitlines()) < 500 for p in pkg.glob("*.py"))  # the team's bound (session 16)
    olds = {"_Pending": "Pending", "_measure": "measure_replies", "_prediction": "one_step_prediction",
            "_MeasureState": "MeasureState", "_tol": "rounding_tolerance", "_own": "own_views", "_own_ctx": "own_context",
            "_summ": "summary_of_totals", "_summary_of_sums": "summary_of_sums", "_hazard_grid": "hazard_grid"}
    for old, new in olds.items():  # the single module's private names are gone (issue #10); the public ones stay
        assert hasattr(st, new) and new in st.__all__, new
        assert not hasattr(st, old), old
    from torchcomm.staleness import learn, measure, report

    assert not [n for m in (learn, measure, report) for n in olds if hasattr(m, n)]
    import ast

    for p in pkg.glob("*.py"):  # issue #10: no _private name imported across modules
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom):
                assert not [a.name for a in node.names if a.name.startswith("_")], (p.name, node.module)
