"""Per-step request budgets for the staleness-aware planner (torchcomm.staleness.budget,
``CalibratedPlanner(budget_share=...)``): kernels against brute force and plain loops, the
planner's budget and first-action record against loops over its own tables."""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import pytest
import torch

from torchcomm.decmcts import TrialCoverage
from torchcomm.objectives import Chain
from torchcomm.staleness import (CALIBRATED_VARIANTS, CalibratedPlanner, MeasuredPolicy, calibration_record,
                                 first_action_differs, front_loaded_budgets, merge_calibration_records, share_budgets,
                                 team_budget_plan, unheard_fill, unheard_floor)
from torchcomm.team import BetaSchedule, gradient_step, run_team

DTYPES = (torch.float32, torch.float64)
SHAPES = ((1,), (3,), (2, 3))


def _acc(table, sched):
    """Accumulated σ of one pair's schedule (node semantics of torchcomm.schedule.plan), a loop."""
    T = len(sched)
    tot, last = 0.0, None
    for t in range(1, T + 1):
        if sched[t - 1]:
            last = t - 1
        tau = t if last is None else t - 1 - last
        tot += float(table[t - 1][tau])
    return tot


def _tables(g, shape, R, T, dtype, zero_frac=0.2):
    s = torch.rand(*shape, R, R, T, T + 1, generator=g, dtype=torch.float64)
    s = s.cumsum(-1)  # staler nodes carry more uncertainty, as real tables mostly do
    s[..., 0] = 0.0
    s = torch.where(torch.rand(*shape, R, R, 1, 1, generator=g) < zero_frac, torch.zeros_like(s), s)
    used = torch.ones(T, T + 1, dtype=torch.bool).tril(1)
    return torch.where(used, s, torch.full_like(s, float("nan"))).to(dtype)  # unused entries NaN: must be ignored


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_team_budget_plan_matches_brute_force(dtype, shape):
    """Every requester's schedule is feasible and as good as the best of all 2^(J T) schedules."""
    R, T = 3, 2
    g = torch.Generator().manual_seed(sum(shape))
    sigma = _tables(g, shape, R, T, dtype)
    budgets = torch.randint(0, 3, (*shape, R, T), generator=g)
    sched = team_budget_plan(sigma, budgets, method="exact")
    assert sched.shape == (*shape, R, R, T) and sched.dtype == torch.bool
    flat_s, flat_b, flat_x = sigma.reshape(-1, R, R, T, T + 1), budgets.reshape(-1, R, T), sched.reshape(-1, R, R, T)
    for e in range(flat_s.shape[0]):
        for i in range(R):
            mates = [j for j in range(R) if j != i]
            assert not bool(flat_x[e, i, i].any())
            for s in range(T):
                assert int(flat_x[e, i, :, s].sum()) <= int(flat_b[e, i, s])
            got = sum(_acc(flat_s[e, i, j].tolist(), flat_x[e, i, j].tolist()) for j in mates)
            best = math.inf
            for bits in itertools.product((False, True), repeat=len(mates) * T):
                a = [bits[k * T:(k + 1) * T] for k in range(len(mates))]
                if all(sum(a[k][s] for k in range(len(mates))) <= int(flat_b[e, i, s]) for s in range(T)):
                    best = min(best, sum(_acc(flat_s[e, i, j].tolist(), a[k]) for k, j in enumerate(mates)))
            assert got == pytest.approx(best, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_one_step_budget_plan_is_top_b_and_first_action_count_matches_loop(dtype, shape):
    R, T = 5, 3
    g = torch.Generator().manual_seed(7 + len(shape))
    sigma = _tables(g, shape, R, T, dtype)
    budgets = torch.randint(0, 4, (*shape, R, T), generator=g)
    greedy = team_budget_plan(sigma[..., :1, :2], budgets[..., :1])[..., 0]
    full = team_budget_plan(sigma, budgets)[..., 0]
    differ = first_action_differs(sigma, budgets, full)
    fs, fb, fg, ff = (x.reshape(-1, *x.shape[len(shape):]) for x in (sigma, budgets, greedy, full))
    for e in range(fs.shape[0]):
        n = 0
        for i in range(R):
            s1 = {j: float(fs[e, i, j, 0, 1]) for j in range(R) if j != i}
            top = sorted((j for j in s1 if s1[j] > 0), key=lambda j: -s1[j])[:int(fb[e, i, 0])]
            assert [j for j in range(R) if bool(fg[e, i, j])] == sorted(top)
            n += sum(bool(fg[e, i, j]) != bool(ff[e, i, j]) for j in range(R) if j != i)
        assert int(differ.reshape(-1)[e]) == n


def test_share_budgets_and_unheard_fill_match_loops():
    for share, R in ((0.2, 8), (0.5, 3), (1.0, 4), (0.13, 6)):
        b = share_budgets(share, torch.tensor(0), (2, R), 40)
        assert b.shape == (2, R, 40)
        for N in (1, 7, 40):
            assert int(b[1, 0, :N].sum()) == math.ceil(round(N * share * (R - 1), 9))
        later = share_budgets(share, torch.tensor(5), (2, R), 3)
        assert torch.equal(later, b[..., 5:8])
    g = torch.Generator().manual_seed(3)
    sigma = torch.rand(2, 3, 3, 3, 4, generator=g, dtype=torch.float64)
    heard = torch.rand(2, 3, 3, generator=g) < 0.5
    out = unheard_fill(sigma, heard, 7.0)
    for e, i, j, t, tau in itertools.product(range(2), range(3), range(3), range(3), range(4)):
        want = 7.0 if (not bool(heard[e, i, j]) and tau == t + 1) else float(sigma[e, i, j, t, tau])
        assert float(out[e, i, j, t, tau]) == want


def _chain_run(policy, trials=3, iterations=20, seed=0):
    obj = Chain(5, 5)
    from sims.chain import initial_distributions

    q0 = initial_distributions(trials, 5, 5, kind="random", dtype=torch.float64,
                               generator=torch.Generator().manual_seed(seed))
    return run_team(obj, q0, policy, iterations=iterations, local_step=gradient_step(obj, 0.5),
                    beta_schedule=BetaSchedule(1.0, 0.95, 0.05), horizon=policy.horizon,
                    generator=torch.Generator().manual_seed(seed + 1))


def test_budget_planner_spends_its_budget_on_the_largest_sigma_and_records_first_actions():
    """Chain game, 5 robots: each requester asks at most b_n teammates, never a non-neighbour
    (σ = 0), the first action is the budget plan of the planner's own table, and the record of
    first actions matches a recount from the decisions."""
    obj = Chain(5, 5)
    share = 0.3  # 1.2 requests per requester per iteration
    pol = CalibratedPlanner(obj, 3, 0.0, 8, 0.5, 0.1, budget_share=share, **{k: v for k, v in
                            CALIBRATED_VARIANTS["calibrated"].items()})
    views0 = torch.full((3, 5, 5, 5), 0.2, dtype=torch.float64)
    st = pol.init(views0)
    decisions = []

    class Spy:  # records every decision, changes nothing
        horizon = 3

        def init(self, v):
            return pol.init(v)

        def decide(self, s, v, *c, betas=1.0, generator=None):
            d = pol.decide(s, v, *c, betas=betas, generator=generator)
            decisions.append((d, s.n))
            return d

        def observe(self, s, d, dl, v):
            return pol.observe(s, d, dl, v)

    res = _chain_run(Spy())
    st = res.final.comm
    R, n_differ = 5, 0
    for k, (d, n) in enumerate(decisions):
        assert int(n) == k and d.schedule is None
        bud = share_budgets(share, n, (3, R), 3)
        assert bool((d.requests.sum(-1) <= bud[..., 0]).all())
        far = torch.tensor([[abs(i - j) > 1 for j in range(R)] for i in range(R)])
        assert not bool(d.requests[:, far].any())
        want = team_budget_plan(d.sigma, bud)[..., 0]
        assert torch.equal(want, d.requests)
        n_differ += int(first_action_differs(d.sigma, bud, d.requests).sum())
    assert int(res.requests.sum()) > 0
    rec = pol.planner_record(st)
    assert rec["budget_first_action"]["n_differ"] == n_differ
    assert rec["budget_first_action"]["n_pair_iterations"] == 3 * R * (R - 1) * len(decisions)
    # the record reaches calibration_record through MeasuredPolicy, and merges by summing
    meas = MeasuredPolicy(CalibratedPlanner(obj, 3, 0.0, 8, 0.5, 0.1, budget_share=share), obj, 0.5)
    r = _chain_run(meas)
    out = calibration_record(meas.stats(r.final.comm))
    fa = out["planner"]["budget_first_action"]
    assert fa["n_pair_iterations"] == 3 * R * (R - 1) * 20 and 0 <= fa["n_differ"] <= fa["n_pair_iterations"]
    both = merge_calibration_records([out, out])["planner"]["budget_first_action"]
    assert both["n_differ"] == 2 * fa["n_differ"] and both["rate"] == pytest.approx(fa["rate"])
    plain = MeasuredPolicy(CalibratedPlanner(obj, 3, 1e-3, 8, 0.5, 0.1), obj, 0.5)
    assert "planner" not in calibration_record(plain.stats(_chain_run(plain).final.comm))


def test_budget_with_unheard_sigma_asks_never_heard_first_and_traffic_is_the_share():
    """Coverage, 4 robots, every copy at its identical start candidates (particle σ = 0): with
    unheard_sigma each requester asks b_n never-heard teammates per iteration until all are heard."""
    D, K, R = 4, 2, 4
    obj = TrialCoverage(torch.ones(1, D, dtype=torch.float64))
    own = torch.zeros(1, R, K, D, dtype=torch.bool)
    for r in range(R):
        own[0, r, :, r] = True
    copies = own.unsqueeze(1).expand(1, R, R, K, D).clone()
    views = torch.full((1, R, R, K), 0.5, dtype=torch.float64)
    pol = CalibratedPlanner(obj, 2, 0.0, 4, 0.5, 0.01, **CALIBRATED_VARIANTS["particles_budget"] | {"budget_share": 1 / 3})
    st = pol.init(views)
    asked = torch.zeros(1, R, R, dtype=torch.long)
    for n in range(3):
        d = pol.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(n))
        assert bool((d.requests.sum(-1) == 1).all())  # b = 1/3 * 3 = 1 request each, all to never-heard
        assert not bool((d.requests & st.heard).any())
        asked += d.requests.long()
        st = pol.observe(st, d, d.requests, views)
    assert bool(st.heard.all()) and int(asked.sum()) == R * (R - 1)
    # heard and σ = 0 everywhere now: nothing is worth a request
    d = pol.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(9))
    assert not bool(d.requests.any())


def test_budget_options_reject_bad_input():
    obj = Chain(3, 3)
    for bad in (0.0, 1.5, True, "0.2"):
        with pytest.raises(ValueError, match="budget_share"):
            CalibratedPlanner(obj, 2, 1e-3, budget_share=bad)
    with pytest.raises(ValueError, match="budget_method"):
        CalibratedPlanner(obj, 2, 1e-3, budget_share=0.2, budget_method="greedy")
    with pytest.raises(ValueError, match="max_age"):
        CalibratedPlanner(obj, 2, 1e-3, budget_share=0.2, max_age=5)
    with pytest.raises(ValueError, match="max_age"):
        CalibratedPlanner(obj, 2, 1e-3, max_age=0)
    with pytest.raises(ValueError, match="unheard_sigma"):
        CalibratedPlanner(obj, 2, 1e-3, budget_share=0.2, unheard_sigma=-1.0)


def test_floor_asks_every_pair_that_can_move_before_it_is_max_age_old():
    """θ = inf (the DP never asks): with max_age the requests are exactly the pairs whose copy
    would be max_age old at the next step and whose one-step σ is positive (a loop over the
    decisions); non-neighbours of the chain (σ = 0) are never asked."""
    obj = Chain(5, 5)
    pol = CalibratedPlanner(obj, 2, math.inf, 6, 0.5, 0.1, change=False, fit_noise=False, prior=False, max_age=3)
    seen = []

    class Spy:
        horizon = 2

        def init(self, v):
            return pol.init(v)

        def decide(self, s, v, *c, betas=1.0, generator=None):
            d = pol.decide(s, v, *c, betas=betas, generator=generator)
            seen.append((d, s.age.clone()))
            return d

        def observe(self, s, d, dl, v):
            return pol.observe(s, d, dl, v)

    res = _chain_run(Spy())
    assert int(res.requests.sum()) > 0
    for d, age in seen:
        for e, i, j in itertools.product(range(3), range(5), range(5)):
            want = i != j and int(age[e, i, j]) + 1 >= 3 and float(d.sigma[e, i, j, 0, 1]) > 0
            assert bool(d.requests[e, i, j]) == want
            if abs(i - j) > 1:
                assert not bool(d.requests[e, i, j])
    # with the θ rule, unheard_sigma > θ asks every never-heard teammate at once (the first-contact rule)
    D, K, R = 4, 2, 3
    cov = TrialCoverage(torch.ones(1, D, dtype=torch.float64))
    own = torch.zeros(1, R, K, D, dtype=torch.bool)
    for r in range(R):
        own[0, r, :, r] = True
    copies = own.unsqueeze(1).expand(1, R, R, K, D).clone()
    views = torch.full((1, R, R, K), 0.5, dtype=torch.float64)
    fc = CalibratedPlanner(cov, 2, 1e-3, 4, 0.5, 0.01, change=False, fit_noise=False, prior=False, unheard_sigma=1.0)
    st = fc.init(views)
    d = fc.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(0))
    assert torch.equal(d.requests[0], ~torch.eye(R, dtype=torch.bool)) and float(d.sigma.abs().max()) == 0.0
    st = fc.observe(st, d, d.requests, views)
    assert not bool(fc.decide(st, views, copies, betas=0.1, generator=torch.Generator().manual_seed(1)).requests.any())


# -- session 15, §10.7: the front-loaded budget and the floor on the never-heard prior ----------


def _front_loaded_loop(share, R, N, n, steps, front=1.0):
    """Budgets of iterations n .. n + steps - 1, a loop in exact fractions: w_m = 1 + f (2 (N - m) / (N + 1) - 1)."""
    b = Fraction(share).limit_denominator(10 ** 6) * (R - 1)
    f = Fraction(front).limit_denominator(10 ** 6)
    cum = [Fraction(0)]
    for m in range(n + steps):
        w = 1 + f * (Fraction(2 * (N - m), N + 1) - 1) if m < N else Fraction(0)
        cum.append(cum[-1] + b * w)
    ceil = [math.ceil(c) for c in cum]
    return [ceil[m + 1] - ceil[m] for m in range(n, n + steps)], cum


def test_front_loaded_budgets_match_an_exact_loop_and_keep_the_total():
    """Exact-fraction loop: the budgets, the run's total = ceil(b N) = the flat budget's total, more
    early than late (the cumulative is concave: the first half allows at least half the total), none
    from n = N on; any start n gives the same budgets as the run from 0."""
    for share, R, N in ((0.2, 8, 50), (0.5, 3, 7), (1.0, 4, 1), (0.13, 6, 23), (0.2, 8, 13)):
        steps = N + 5
        b = front_loaded_budgets(share, torch.tensor(0), (2, 3, R), steps, N)
        assert b.shape == (2, 3, R, steps) and b.dtype == torch.int64
        want, cum = _front_loaded_loop(share, R, N, 0, steps)
        assert b[1, 2, 0].tolist() == want and bool((b == b[0, 0, 0]).all())
        assert int(b[0, 0, 0].sum()) == int(share_budgets(share, torch.tensor(0), (1, R), N)[0, 0].sum())
        assert int(b[0, 0, 0, :N].sum()) == math.ceil(round(N * share * (R - 1), 9))
        assert b[0, 0, 0, N:].tolist() == [0] * 5
        h = N // 2
        assert int(b[0, 0, 0, :h].sum()) >= int(b[0, 0, 0, h:2 * h].sum())
        for m in range(1, N):  # concave cumulative: the mean budget of the first m iterations never rises
            assert cum[m + 1] / (m + 1) <= cum[m] / m
        for n in (1, 4, N - 1):
            later = front_loaded_budgets(share, torch.tensor(n), (1, R), 3, N)[0, 0]
            assert later.tolist() == _front_loaded_loop(share, R, N, n, 3)[0]
    b = front_loaded_budgets(0.2, torch.tensor(0), (1, 8), 50, 50)[0, 0]
    assert int(b[:25].sum()) > 2 * int(b[25:].sum())  # 3 : 1 in the continuous limit
    for f in (0.0, 0.5, 0.25):  # the mixture with the flat budget; f = 0 is share_budgets
        for share, R, N in ((0.2, 8, 50), (0.13, 6, 23)):
            b = front_loaded_budgets(share, torch.tensor(0), (1, R), N + 2, N, front=f)[0, 0]
            assert b.tolist() == _front_loaded_loop(share, R, N, 0, N + 2, front=f)[0]
            if f == 0.0:
                assert b[:N].tolist() == share_budgets(share, torch.tensor(0), (1, R), N)[0, 0].tolist()


def _quantile(xs, q):
    xs = sorted(xs)
    pos = q * (len(xs) - 1)
    lo = math.floor(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", SHAPES)
def test_unheard_floor_matches_loop(dtype, shape):
    R, T = 4, 3
    g = torch.Generator().manual_seed(7 + len(shape))
    s = torch.rand(*shape, R, R, T, T + 1, generator=g, dtype=torch.float64)
    s = torch.where(torch.rand(*shape, R, R, 1, 1, generator=g) < 0.3, s * 1e-12, s).to(dtype)
    heard = torch.rand(*shape, R, R, generator=g) < 0.4
    for q in (0.0, 0.3, 0.5, 1.0):
        out = unheard_floor(s, heard, q)
        assert out.shape == s.shape and out.dtype == dtype
        fs, fh, fo = s.reshape(-1, R, R, T, T + 1), heard.reshape(-1, R, R), out.reshape(-1, R, R, T, T + 1)
        for e, i, j, t, tau in itertools.product(range(fs.shape[0]), range(R), range(R), range(T), range(T + 1)):
            want = float(fs[e, i, j, t, tau])
            if i != j and not bool(fh[e, i, j]) and tau == t + 1:
                want = max(want, _quantile([float(fs[e, i, k, t, tau]) for k in range(R) if k != i], q))
            assert float(fo[e, i, j, t, tau]) == pytest.approx(want, rel=1e-6, abs=0)


def test_front_loaded_planner_spends_its_budgets_and_floor_changes_only_the_measured_sigma():
    """Chain game: with budget_iterations every requester asks at most the front-loaded b_n and the
    decision is the budget plan of its own table with those budgets. Coverage world with never-heard
    teammates: with unheard_sigma the floor leaves every request unchanged (the plan's never-heard nodes
    are overridden) and raises only the never-heard no-reply nodes of the σ, to the observer's median."""
    obj = Chain(5, 5)
    share, N = 0.3, 20
    pol = CalibratedPlanner(obj, 3, 0.0, 8, 0.5, 0.1, budget_share=share, budget_iterations=N,
                            **CALIBRATED_VARIANTS["calibrated"])
    seen = []

    class Spy:
        horizon = 3

        def init(self, v):
            return pol.init(v)

        def decide(self, s, v, *c, betas=1.0, generator=None):
            d = pol.decide(s, v, *c, betas=betas, generator=generator)
            seen.append((d, s.n))
            return d

        def observe(self, s, d, dl, v):
            return pol.observe(s, d, dl, v)

    res = _chain_run(Spy(), iterations=N)
    assert int(res.requests.sum()) > 0
    for d, n in seen:
        bud = front_loaded_budgets(share, n, (3, 5), 3, N)
        assert bool((d.requests.sum(-1) <= bud[..., 0]).all())
        assert torch.equal(team_budget_plan(d.sigma, bud)[..., 0], d.requests)
    early = sum(int(d.requests.sum()) for d, _ in seen[:N // 2])
    assert early > sum(int(d.requests.sum()) for d, _ in seen[N // 2:])
    assert pol.planner_record(res.final.comm)["budget_iterations"] == N

    D, K, R = 6, 2, 4
    obj = TrialCoverage(torch.ones(1, D, dtype=torch.float64))
    g = torch.Generator().manual_seed(5)
    own = torch.rand(1, R, K, D, generator=g) < 0.4
    copies = own.unsqueeze(1).expand(1, R, R, K, D).clone()
    views = torch.full((1, R, R, K), 0.5, dtype=torch.float64)
    prior = (torch.rand(1, R, K, D, generator=g) < 0.5,)
    kw = dict(CALIBRATED_VARIANTS["calibrated_budget_first_contact"], budget_share=1 / 3)
    plain = CalibratedPlanner(obj, 2, 0.0, 4, 0.5, 0.01, prior_ctx=prior, **kw)
    floored = CalibratedPlanner(obj, 2, 0.0, 4, 0.5, 0.01, prior_ctx=prior, unheard_floor=0.5, **kw)
    sa, sb = plain.init(views), floored.init(views)
    raised = 0
    for n in range(3):
        da = plain.decide(sa, views, copies, betas=0.1, generator=torch.Generator().manual_seed(n))
        db = floored.decide(sb, views, copies, betas=0.1, generator=torch.Generator().manual_seed(n))
        assert torch.equal(da.requests, db.requests)
        want = unheard_floor(da.sigma.double() ** 2, sa.heard, 0.5).sqrt()
        assert torch.allclose(db.sigma.double(), want, rtol=1e-6, atol=0)
        raised += int((db.sigma > da.sigma).sum())
        sa, sb = plain.observe(sa, da, da.requests, views), floored.observe(sb, db, db.requests, views)
    assert raised > 0  # the floor did act (the first iteration's never-heard nodes)


def test_front_loaded_and_floor_options_reject_bad_input():
    obj = Chain(3, 3)
    with pytest.raises(ValueError, match="budget_iterations"):
        CalibratedPlanner(obj, 2, 1e-3, budget_iterations=10)
    with pytest.raises(ValueError, match="budget_iterations"):
        CalibratedPlanner(obj, 2, 1e-3, budget_share=0.2, budget_iterations=0)
    for bad in (-0.1, 1.5, True, "0.5"):
        with pytest.raises(ValueError, match="unheard_floor"):
            CalibratedPlanner(obj, 2, 1e-3, unheard_floor=bad)
        with pytest.raises(ValueError, match="budget_front"):
            CalibratedPlanner(obj, 2, 1e-3, budget_share=0.2, budget_iterations=5, budget_front=bad)
