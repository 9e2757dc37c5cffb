"""The learned cover model's rates as a posterior with the direct paths as prior (issue #9, session 17, helper-37;
``docs/belief_learned_early.md``): ``learned_cover_rates(..., prior_mean, prior_weight)`` and
``PlanPrior.prior_weight``, against a per-observer loop; ``prior_weight = 0`` is the plain mean, bit for bit."""

from __future__ import annotations

import pytest
import torch

from torchcomm.decmcts import TrialCoverage
from torchcomm.staleness import CalibratedPlanner
from torchcomm.staleness.plans import (PlanPrior, bernoulli_prior_m2, direct_path_moments, learned_cover_rates,
                                       moment_prior_m2, plan_prior_m2, scaled_cover_rates)
from torchcomm.staleness.prior import pair_disk_values
from torchcomm.staleness.variants import CALIBRATED_VARIANTS


def _loop_rates(p, heard, ratio, mu, B, w):
    """Per observer, per bin: (sum, count) of the heard copies plus ``w`` plans' worth at ``mu`` (the average
    teammate ``l != i``'s disks of the bin), then ``pi[e, i, l, d]`` — plain Python floats."""
    E, R, _, D = p.shape
    out = torch.zeros(E, R, R, D, dtype=torch.float64)
    fitted = torch.zeros(E, R, dtype=torch.bool)
    for e in range(E):
        for i in range(R):
            s, n = [0.0] * B, [0.0] * B
            for j in range(R):
                for d in range(D):
                    r = float(ratio[e, j, d])
                    if j == i or r > 1:
                        continue
                    b = min(int(r * B), B - 1)
                    if bool(heard[e, i, j]):
                        s[b] += float(p[e, i, j, d])
                        n[b] += 1.0
                        fitted[e, i] = True
                    if w > 0:  # the pseudo-plan: 1 / (R - 1) of teammate j's disks at the prior mean
                        s[b] += w / (R - 1) * float(mu[e, j, d])
                        n[b] += w / (R - 1)
            tot = sum(s) / sum(n) if sum(n) > 0 else 0.0
            rate = [s[b] / n[b] if n[b] > 0 else tot for b in range(B)]
            for l in range(R):
                for d in range(D):
                    r = float(ratio[e, l, d])
                    out[e, i, l, d] = rate[min(int(r * B), B - 1)] if r <= 1 else 0.0
    return out, fitted


def _data(E, R, D, dtype, seed):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(E, R, R, D, generator=g, dtype=torch.float64).to(dtype)
    heard = torch.rand(E, R, R, generator=g) < 0.4
    heard[0, 1] = False  # observer 1 of trial 0 has heard nobody
    heard[0, 1, 1] = True  # (itself does not count)
    ratio = torch.rand(E, R, D, generator=g, dtype=torch.float64) * 1.4
    ratio[0, 2, 0] = float("inf")
    mu = torch.rand(E, R, D, generator=g, dtype=torch.float64) * 0.3
    return p, heard, ratio, mu


@pytest.mark.parametrize("E", [1, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("w", [0.0, 1.0, 2.5])
def test_posterior_rates_match_per_observer_loop(E, dtype, w):
    R, D, B = 4, 9, 4
    p, heard, ratio, mu = _data(E, R, D, dtype, seed=3 + E)
    pi, fitted = learned_cover_rates(p, heard, ratio, B, prior_mean=mu, prior_weight=w)
    ref, ref_fit = _loop_rates(p.double(), heard, ratio, mu, B, w)
    assert pi.dtype == torch.float64 and pi.shape == (E, R, R, D)
    assert torch.equal(fitted, ref_fit) and not bool(fitted[0, 1])
    if w == 0:  # the loop gives an unfitted observer rate 0 everywhere, as the kernel
        assert torch.allclose(pi, ref, rtol=1e-12, atol=1e-15)
    else:
        assert torch.allclose(pi, ref, rtol=1e-12, atol=1e-15)
        plain, _ = learned_cover_rates(p, heard, ratio, B)
        assert not torch.allclose(pi[fitted], plain[fitted])  # the prior moves the rates (the test can fail)


def test_weight_zero_is_bit_identical_to_the_plain_mean():
    p, heard, ratio, mu = _data(3, 5, 8, torch.float64, seed=11)
    a = learned_cover_rates(p, heard, ratio, 10)
    b = learned_cover_rates(p, heard, ratio, 10, prior_mean=mu, prior_weight=0.0)
    b2 = learned_cover_rates(p, heard, ratio, 10, prior_weight=0)
    assert torch.equal(a[0], b[0]) and torch.equal(a[0], b2[0]) and torch.equal(a[1], b[1])
    assert PlanPrior(mu, mu, mu, ratio).prior_weight == 0.0


def test_limits_of_the_weight():
    """A huge weight gives the prior's own bin rates (every observer alike up to its teammates); a bin without
    observations sits exactly at the prior's rate for any weight."""
    E, R, D, B = 2, 4, 6, 3
    p, heard, ratio, mu = _data(E, R, D, torch.float64, seed=5)
    pi, _ = learned_cover_rates(p, heard, ratio, B, prior_mean=mu, prior_weight=1e12)
    none = torch.zeros_like(heard)
    ref, _ = _loop_rates(p, none, ratio, mu, B, 1.0)  # the prior alone
    assert torch.allclose(pi, ref, rtol=1e-9, atol=1e-12)
    # one heard teammate whose disks all fall in bin 0: the other bins are the prior's, for every weight
    ratio2 = torch.full((1, 3, 4), 0.5, dtype=torch.float64)
    ratio2[0, 1] = 0.1  # teammate 1's disks: bin 0 of 3
    h = torch.zeros(1, 3, 3, dtype=torch.bool)
    h[0, 0, 1] = True
    p2 = torch.rand(1, 3, 3, 4, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    mu2 = torch.full((1, 3, 4), 0.2, dtype=torch.float64)
    for w in (0.5, 1.0, 7.0):
        pi2, _ = learned_cover_rates(p2, h, ratio2, 3, prior_mean=mu2, prior_weight=w)
        assert torch.allclose(pi2[0, 0, 2], torch.full((4,), 0.2, dtype=torch.float64), rtol=1e-12, atol=0)
        # bin 0: 4 observations of teammate 1 plus w/2 plans' worth of its 4 disks at 0.2
        want = (float(p2[0, 0, 1].sum()) + w / 2 * 4 * 0.2) / (4 + w / 2 * 4)
        assert float(pi2[0, 0, 1, 0]) == pytest.approx(want, rel=1e-12)


def _prior_case(seed):
    """A random graph's direct-path moments (3 bins), views, covers and weights; two pairs heard."""
    E, R, K, D, V = 2, 3, 2, 5, 9
    g = torch.Generator().manual_seed(seed)
    succ = torch.randint(-1, V, (V, 3), generator=g)
    length = torch.rand(V, 3, generator=g, dtype=torch.float64) + 0.5
    vc = torch.rand(V, D, generator=g) < 0.4
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.full((E, R), 2.5, dtype=torch.float64)
    pp = direct_path_moments(succ, length, vc, roots, budget, bins=3)
    views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.1
    views = views / views.sum(-1, keepdim=True)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
    obj = TrialCoverage(torch.rand(E, D, generator=g, dtype=torch.float64) + 0.1)
    heard = torch.zeros(E, R, R, dtype=torch.bool)
    heard[0, 0, 1] = heard[1, 2, 0] = True
    _, p = pair_disk_values(views, cover, obj.weights)
    return (E, R, D), pp, views, cover, obj, heard, p


def test_plan_prior_m2_with_weight_is_the_bernoulli_model_of_the_posterior_rates():
    (E, R, D), pp, views, cover, obj, heard, p = _prior_case(21)
    kind = "current_or_reach"
    base = plan_prior_m2(pp, views, cover, obj.weights, heard, kind=kind)
    assert torch.equal(base, plan_prior_m2(pp._replace(prior_weight=0.0), views, cover, obj.weights, heard, kind=kind))
    pw = pp._replace(prior_weight=1.0)
    got = plan_prior_m2(pw, views, cover, obj.weights, heard, kind=kind)
    pi, fitted = _loop_rates(p, heard, pp.ratio.expand(E, -1, -1), pp.mean.expand(E, -1, -1), 3, 1.0)
    ref = torch.where(fitted.unsqueeze(-1), bernoulli_prior_m2(views, cover, obj.weights, pi, kind=kind),
                      moment_prior_m2(views, cover, obj.weights, pp.mean, pp.cov, pp.second, kind=kind))
    assert torch.allclose(got, ref, rtol=1e-12, atol=0)
    assert not torch.allclose(got, base)
    # the planner passes it through (its prior m0² is the last memo entry)
    pol = CalibratedPlanner(obj, 2, float("inf"), 4, prior_walks=pw,
                            **CALIBRATED_VARIANTS["calibrated_budget_stale_first_learned"])
    st = pol.init(views)
    st = st._replace(heard=heard | st.heard)
    d = pol.decide(st, views, cover, generator=torch.Generator().manual_seed(0))
    assert torch.allclose(d.memo[-1], plan_prior_m2(pw, views, cover, obj.weights, st.heard, kind=kind),
                          rtol=1e-12, atol=0)


def test_bad_input():
    p, heard, ratio, mu = _data(1, 3, 4, torch.float64, seed=1)
    for w in (-1.0, float("nan"), float("inf"), True, "1"):
        with pytest.raises(ValueError, match="prior_weight"):
            learned_cover_rates(p, heard, ratio, 2, prior_mean=mu, prior_weight=w)
    with pytest.raises(ValueError, match="prior_mean"):
        learned_cover_rates(p, heard, ratio, 2, prior_weight=1.0)
    with pytest.raises(ValueError, match="prior_mean"):
        learned_cover_rates(p, heard, ratio, 2, prior_mean=mu[..., :2], prior_weight=1.0)


def _loop_scaled(p, heard, ratio, mu, B):
    """Per observer: rho(b) = sum of heard copies / sum of the direct paths' mean over the same (j, d)."""
    E, R, _, D = p.shape
    out = torch.zeros(E, R, R, D, dtype=torch.float64)
    for e in range(E):
        for i in range(R):
            s, m = [0.0] * B, [0.0] * B
            for j in range(R):
                for d in range(D):
                    r = float(ratio[e, j, d])
                    if j != i and r <= 1 and bool(heard[e, i, j]):
                        b = min(int(r * B), B - 1)
                        s[b] += float(p[e, i, j, d])
                        m[b] += float(mu[e, j, d])
            tot = sum(s) / sum(m) if sum(m) > 0 else 0.0
            rho = [s[b] / m[b] if m[b] > 0 else tot for b in range(B)]
            for l in range(R):
                for d in range(D):
                    r = float(ratio[e, l, d])
                    out[e, i, l, d] = min(1.0, float(mu[e, l, d]) * rho[min(int(r * B), B - 1)]) if r <= 1 else 0.0
    return out


@pytest.mark.parametrize("E", [1, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_scaled_rates_match_per_observer_loop(E, dtype):
    R, D, B = 4, 9, 4
    p, heard, ratio, mu = _data(E, R, D, dtype, seed=17 + E)
    mu = mu + 0.05  # > 0 wherever reachable, as the direct paths' mean
    pi, fitted = scaled_cover_rates(p, heard, ratio, B, mu)
    ref = _loop_scaled(p.double(), heard, ratio, mu, B)
    assert torch.allclose(pi, ref, rtol=1e-12, atol=1e-15)
    assert torch.equal(fitted, learned_cover_rates(p, heard, ratio, B)[1])
    assert float(pi.max()) == 1.0 or float(ref.max()) < 1.0  # the clip is exercised or not needed
    # without clipping, the model's sum over the heard (j, d) of a bin is the heard copies' sum (ratio estimator)
    big = _data(E, R, D, torch.float64, seed=40 + E)
    p2, mu2 = big[0] * 0.05, big[3] + 0.05
    pi2, f2 = scaled_cover_rates(p2, big[1], big[2], B, mu2)
    assert float(pi2.max()) < 1.0
    inside = big[2] <= 1
    b = (big[2].clamp(0, 1) * B).floor().long().clamp_max(B - 1)
    for e in range(E):
        for i in range(R):
            use = [(j, d) for j in range(R) for d in range(D) if j != i and bool(big[1][e, i, j]) and bool(inside[e, j, d])]
            for bb in range(B):
                ids = [(j, d) for j, d in use if int(b[e, j, d]) == bb]
                if ids:
                    got = sum(float(pi2[e, i, j, d]) for j, d in ids)
                    want = sum(float(p2[e, i, j, d]) for j, d in ids)
                    assert got == pytest.approx(want, rel=1e-10)


def test_plan_prior_m2_scaled_shape():
    (E, R, D), pp, views, cover, obj, heard, p = _prior_case(23)
    pp = pp._replace(shape="scaled")
    kind = "current_or_reach"
    got = plan_prior_m2(pp, views, cover, obj.weights, heard, kind=kind)
    pi = _loop_scaled(p, heard, pp.ratio.expand(E, -1, -1), pp.mean.expand(E, -1, -1), 3)
    fitted = (heard & ~torch.eye(R, dtype=torch.bool)).any(-1)
    ref = torch.where(fitted.unsqueeze(-1), bernoulli_prior_m2(views, cover, obj.weights, pi, kind=kind),
                      moment_prior_m2(views, cover, obj.weights, pp.mean, pp.cov, pp.second, kind=kind))
    assert torch.allclose(got, ref, rtol=1e-12, atol=0)
    assert not torch.allclose(got, plan_prior_m2(pp._replace(shape="pooled"), views, cover, obj.weights, heard, kind=kind))
    with pytest.raises(ValueError, match="shape"):
        plan_prior_m2(pp._replace(shape="nope"), views, cover, obj.weights, heard, kind=kind)
    with pytest.raises(ValueError, match="mean"):
        scaled_cover_rates(p, heard, pp.ratio, 3, pp.mean[..., :2])
