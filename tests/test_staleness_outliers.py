"""The staleness curve with its pseudo-replies at the never-heard prior (session 17, helper-38, ``docs/belief_outliers.md``).

References: ``curve(prior_level=...)`` against a per-observer plain loop (the overall target
``ḡ_i = (Σ_jb E_ijb + λ p̄_i) / (Σ_jb n_ijb + λ)``, ``p̄_i`` the mean prior over ``j ≠ i``, then the
per-bin shrinkage, cummax and the pair factors); without ``prior_level`` the loop with ``p̄ = 0`` (the
default, unchanged); on an empty curve (no reply measured yet) the staleness term ``s_ij g_i(τ)`` is
exactly the prior ``c_i σ⁰²_ij`` with the option and exactly 0 without it (the gap the option closes);
the planner passes ``c_i σ⁰²`` and refuses the option where it is not defined. ``noise_fit="moment_pool"``
(the moment fit's pair pseudo-replies at the observer's pooled mean ``σ̃²``) against a loop, and its bound.
"""

from __future__ import annotations

import pytest
import torch

from torchcomm.staleness import CALIBRATED_VARIANTS
from torchcomm.staleness import learn as L
from staleness_refs import curve_loop, first_fit_planner, random_learned_state, views_walks_weights

B, LAM = 4, 2.0


def _planner(weights, walks, **kw):
    return first_fit_planner(weights, walks, bins=B, lam=LAM, **kw)


_case = views_walks_weights


def _loop(st, prior, level, e, i, R):
    """Observer ``i``'s pooled curve and pair factors, one float at a time (``level=None``: target 0)."""
    o = [j for j in range(R) if j != i]
    pbar = 0.0 if level is None else sum(float(level[e, i, j]) for j in o) / len(o)
    return curve_loop(st, prior, e, i, bins=B, lam=LAM, pbar=pbar)


@pytest.mark.parametrize("E", [1, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_curve_with_prior_level_matches_loop_and_default_is_target_zero(E, dtype):
    R = 3
    views, walks, weights = _case(E, R=R)
    st = random_learned_state(_planner(weights, walks), views, 4, unheard=((0, 2),), n_prior_low=1)
    st = st._replace(sum_e2_bin=st.sum_e2_bin.to(dtype), hist_same=st.hist_same.to(dtype))
    gen = torch.Generator().manual_seed(3)
    prior = torch.rand(E, R, R, generator=gen, dtype=torch.float64) * 1e-3
    prior[0, 1] = 0.0  # an observer nobody can move
    level = prior * (torch.rand(E, R, 1, generator=gen, dtype=torch.float64) + 0.5)  # c_i σ⁰²_ij
    for lv in (None, level):
        g, s = L.curve(st, prior, shrink=LAM, prior_level=lv)
        for e in range(E):
            for i in range(R):
                curve, sref = _loop(st, prior, lv, e, i, R)
                for j in range(R):
                    assert g[e, i, j].tolist() == pytest.approx(curve, rel=1e-5 if dtype == torch.float32 else 1e-12)
                    assert float(s[e, i, j]) == pytest.approx(sref[j], rel=1e-5 if dtype == torch.float32 else 1e-12,
                                                              abs=1e-300)
    # the default is bit-identical to not passing the keyword
    g0, s0 = L.curve(st, prior, shrink=LAM)
    g1, s1 = L.curve(st, prior, shrink=LAM, prior_level=None)
    assert torch.equal(g0, g1) and torch.equal(s0, s1)


@pytest.mark.parametrize("E", [1, 3])
def test_empty_curve_gives_the_prior_with_the_option_and_zero_without(E):
    """Before observer i has measured a reply that feeds the curve, a heard copy's staleness term is 0
    by default (σ² = κ² σ̃² alone, the outliers of docs/belief_outliers.md) and c_i σ⁰²_ij with the option."""
    R = 4
    views, walks, weights = _case(E, R=R, seed=5)
    pol = _planner(weights, walks, curve_prior="prior")
    st = random_learned_state(pol, views, 7, n_prior_low=1)
    st = st._replace(hist_changed=torch.zeros_like(st.hist_changed), hist_same=torch.zeros_like(st.hist_same),
                     sum_e2_bin=torch.zeros_like(st.sum_e2_bin))
    prior = torch.rand(E, R, R, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 1e-3
    prior = prior * ~torch.eye(R, dtype=torch.bool)
    g, s = pol.curve(st, prior)
    level = prior * pol.prior_factor(st)
    staleness = s.unsqueeze(-1) * g  # [E, R, R, B]: the same at every τ
    off = ~torch.eye(R, dtype=torch.bool)
    assert torch.allclose(staleness[:, off], level[:, off].unsqueeze(-1).expand(-1, -1, B), rtol=1e-12, atol=0)
    assert (staleness[:, off] > 0).all()
    pd = _planner(weights, walks)  # the default: exactly 0
    gd, sd = pd.curve(st, prior)
    assert torch.equal(sd.unsqueeze(-1) * gd, torch.zeros_like(staleness))
    # the planner's curve is learn.curve with prior_level = c_i σ⁰²
    st2 = random_learned_state(pol, views, 9, n_prior_low=1)
    g2, s2 = pol.curve(st2, prior)
    g3, s3 = L.curve(st2, prior, shrink=LAM, prior_level=prior * pol.prior_factor(st2))
    assert torch.equal(g2, g3) and torch.equal(s2, s3)


def test_options_checked_and_variant_row():
    views, walks, weights = _case(1)
    with pytest.raises(ValueError, match="curve_prior"):
        _planner(weights, walks, curve_prior="bad")
    with pytest.raises(ValueError, match="curve_prior"):
        _planner(weights, walks, curve_prior="prior", curve_fit="pair")
    st = random_learned_state(_planner(weights, walks), views, 4, sum_s_bin=True)
    with pytest.raises(ValueError, match="prior_level"):
        L.curve(st, None, shrink=LAM, curve_fit="pair", prior_level=torch.zeros(1, 3, 3))
    row = dict(CALIBRATED_VARIANTS["calibrated_budget_stale_first_learned_curveprior"])
    assert row.pop("curve_prior") == "prior"
    assert row == CALIBRATED_VARIANTS["calibrated_budget_stale_first_learned"]
    assert "curve_prior='prior'" in repr(_planner(weights, walks, curve_prior="prior"))
    assert "curve_prior" not in repr(_planner(weights, walks))


@pytest.mark.parametrize("E", [1, 3])
def test_moment_pool_noise_fit_matches_loop_and_bounds_one_tiny_reply(E):
    """κ²_ij = (Σ e² + λ κ²_i· s̄²_i) / (Σ σ̃² + λ s̄²_i) with s̄²_i the observer's pooled mean σ̃² (a loop);
    a pair whose one unchanged reply had σ̃² = 1e-20 gets κ² ~ its z̃² = 1e16 from "moment", and at most
    κ²_i· + e² / (λ s̄²_i) from "moment_pool"; "moment" itself is unchanged (the loop with the pair's own mean)."""
    R = 3
    views, walks, weights = _case(E, R=R, seed=2)
    pm_ = _planner(weights, walks, noise_fit="moment_pool")
    st = random_learned_state(pm_, views, 11)
    st = st._replace(n_same=st.n_same.clone(), sum_e2_same=st.sum_e2_same.clone(), sum_s2_same=st.sum_s2_same.clone())
    st.n_same[0, 0, 1], st.sum_e2_same[0, 0, 1], st.sum_s2_same[0, 0, 1] = 1.0, 1e-4, 1e-20  # one tiny-σ̃ reply
    st.n_same[0, 0, 2] = 2.0
    k2p, _, _ = pm_.estimates(st)
    k2m, _, _ = _planner(weights, walks, noise_fit="moment").estimates(st)
    for e in range(E):
        for i in range(R):
            o = [j for j in range(R) if j != i]
            pn, pe, ps = (sum(float(x[e, i, j]) for j in o) for x in (st.n_same, st.sum_e2_same, st.sum_s2_same))
            pmean = ps / max(pn, 1.0)
            kpool = (pe + LAM * pmean) / (ps + LAM * pmean) if ps > 0 else 1.0
            for j in range(R):
                n, se, ss = (float(x[e, i, j]) for x in (st.n_same, st.sum_e2_same, st.sum_s2_same))
                ref_p = (se + LAM * kpool * pmean) / (ss + LAM * pmean) if ss + pmean > 0 else kpool
                mean = ss / n if n > 0 else pmean
                ref_m = (se + LAM * kpool * mean) / (ss + LAM * mean) if ss + mean > 0 else kpool
                assert float(k2p[e, i, j]) == pytest.approx(ref_p, rel=1e-12)
                assert float(k2m[e, i, j]) == pytest.approx(ref_m, rel=1e-12)
    assert float(k2m[0, 0, 1]) > 1e15  # the moment fit's explosion
    o = [1, 2]
    pmean = float(st.sum_s2_same[0, 0, o].sum()) / max(float(st.n_same[0, 0, o].sum()), 1.0)
    bound = float((st.sum_e2_same[0, 0, o].sum() + LAM * pmean) / (st.sum_s2_same[0, 0, o].sum() + LAM * pmean)) \
        + 1e-4 / (LAM * pmean)
    assert float(k2p[0, 0, 1]) <= bound * (1 + 1e-12)
    with pytest.raises(ValueError, match="noise_fit"):
        _planner(weights, walks, noise_fit="moments")
