"""The just-heard level: the staleness curve's pseudo-replies at the observer's first replies' level
(session 17, helper-39, ``docs/belief_justheard.md``).

References: ``learn.first_level`` against a per-observer plain loop (``f_i = Σ_{j≠i} e²_first,ij /
(Σ_{j≠i} n_first,ij + λ)``); the planner's ``curve_prior="first"`` against a plain loop of the whole pooled
curve with that target (``ḡ_i = (Σ_jb E_ijb + λ f_i) / (Σ_jb n_ijb + λ)``, the per-bin shrinkage, cummax,
the pair factors); on an empty curve the staleness term ``s_ij g_i(τ)`` is exactly ``s⁰_ij f_i``: 0 before any
first reply (today's curve, bit-identical), positive after one; the default and ``"prior"`` unchanged; the
option refused where it is not defined; the variant row is the default row plus the option.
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


def _first_loop(st, e, i, R):
    o = [j for j in range(R) if j != i]
    return sum(float(st.sum_e2_prior[e, i, j]) for j in o) / (sum(float(st.n_prior[e, i, j]) for j in o) + LAM)


def _curve_loop(st, prior, pbar, e, i, R):
    """Observer ``i``'s pooled curve and pair factors with the overall target ``pbar``, one float at a time."""
    return curve_loop(st, prior, e, i, bins=B, lam=LAM, pbar=pbar)


@pytest.mark.parametrize("E", [1, 3])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_first_level_matches_loop(E, dtype):
    R = 4
    views, walks, weights = _case(E, R=R, seed=1)
    st = random_learned_state(_planner(weights, walks), views, 5)
    st = st._replace(sum_e2_prior=st.sum_e2_prior.to(dtype), n_prior=st.n_prior.to(dtype))
    f = L.first_level(st, shrink=LAM)
    assert f.shape == (E, R, R) and f.dtype == torch.float64
    for e in range(E):
        for i in range(R):
            ref = _first_loop(st, e, i, R)
            for j in range(R):
                assert float(f[e, i, j]) == pytest.approx(ref, rel=1e-6 if dtype == torch.float32 else 1e-13)
    # the diagonal (i's own "reply") never counts: changing it leaves the level unchanged
    st2 = st._replace(sum_e2_prior=st.sum_e2_prior + torch.eye(R, dtype=dtype) * 7.0,
                      n_prior=st.n_prior + torch.eye(R, dtype=dtype) * 3.0)
    assert torch.equal(L.first_level(st2, shrink=LAM), f)


def test_first_level_batch_shape_two_by_three_is_per_trial():
    """The estimator is per trial: a [2·3]-trial state gives each trial the level of its own sums."""
    R = 3
    views, walks, weights = _case(6, R=R, seed=4)
    st = random_learned_state(_planner(weights, walks), views, 8)
    f = L.first_level(st, shrink=LAM)
    for e in range(6):
        one = st._replace(sum_e2_prior=st.sum_e2_prior[e:e + 1], n_prior=st.n_prior[e:e + 1])
        assert torch.equal(L.first_level(one, shrink=LAM)[0], f[e])
    assert f.view(2, 3, R, R).shape == (2, 3, R, R)


@pytest.mark.parametrize("E", [1, 3])
def test_planner_curve_first_matches_loop(E):
    R = 3
    views, walks, weights = _case(E, R=R)
    pol = _planner(weights, walks, curve_prior="first")
    st = random_learned_state(pol, views, 4, unheard=((0, 2),), n_prior_low=1)
    prior = torch.rand(E, R, R, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 1e-3
    prior[0, 1] = 0.0  # an observer nobody can move
    g, s = pol.curve(st, prior)
    for e in range(E):
        for i in range(R):
            curve, sref = _curve_loop(st, prior, _first_loop(st, e, i, R), e, i, R)
            for j in range(R):
                assert g[e, i, j].tolist() == pytest.approx(curve, rel=1e-12)
                assert float(s[e, i, j]) == pytest.approx(sref[j], rel=1e-12, abs=1e-300)
    # without a prior the option still sets the curve's target (the pair factors shrink towards 1)
    g1, s1 = pol.curve(st, None)
    g2, s2 = L.curve(st, None, shrink=LAM, prior_level=L.first_level(st, shrink=LAM))
    assert torch.equal(g1, g2) and torch.equal(s1, s2)


@pytest.mark.parametrize("E", [1, 3])
def test_empty_curve_staleness_term_is_zero_before_any_first_reply_and_first_level_after(E):
    """With no later reply in the curve, a heard copy's staleness term is exactly s⁰_ij f_i: 0 while the observer
    has measured no first reply (the default's 0, bit-identical), and positive after its first replies."""
    R = 4
    views, walks, weights = _case(E, R=R, seed=5)
    pol = _planner(weights, walks, curve_prior="first")
    st = random_learned_state(pol, views, 7, n_prior_low=1)
    st = st._replace(hist_changed=torch.zeros_like(st.hist_changed), hist_same=torch.zeros_like(st.hist_same),
                     sum_e2_bin=torch.zeros_like(st.sum_e2_bin))
    prior = torch.rand(E, R, R, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 1e-3
    off = ~torch.eye(R, dtype=torch.bool)
    prior = prior * off
    g, s = pol.curve(st, prior)
    f = L.first_level(st, shrink=LAM)
    s0 = prior / (L.pool(prior) / (R - 1))
    term = s.unsqueeze(-1) * g  # [E, R, R, B]
    assert torch.allclose(term[:, off], (s0 * f)[:, off].unsqueeze(-1).expand(-1, -1, B), rtol=1e-12, atol=0)
    assert (term[:, off] > 0).all()
    # no first reply yet: exactly the default (0), bit for bit
    none = st._replace(sum_e2_prior=torch.zeros_like(st.sum_e2_prior), n_prior=torch.zeros_like(st.n_prior))
    gf, sf = pol.curve(none, prior)
    gd, sd = _planner(weights, walks).curve(none, prior)
    assert torch.equal(gf, gd) and torch.equal(sf, sd)
    assert torch.equal(sf.unsqueeze(-1) * gf, torch.zeros_like(term))


def test_default_and_prior_option_unchanged():
    R = 3
    views, walks, weights = _case(3, R=R, seed=6)
    prior = torch.rand(3, R, R, generator=torch.Generator().manual_seed(2), dtype=torch.float64) * 1e-3
    pd, pp = _planner(weights, walks), _planner(weights, walks, curve_prior="prior")
    st = random_learned_state(pd, views, 9, n_prior_low=1)
    gd, sd = pd.curve(st, prior)
    g0, s0 = L.curve(st, prior, shrink=LAM)
    assert torch.equal(gd, g0) and torch.equal(sd, s0)
    gp, sp = pp.curve(st, prior)
    g1, s1 = L.curve(st, prior, shrink=LAM, prior_level=prior * pp.prior_factor(st))
    assert torch.equal(gp, g1) and torch.equal(sp, s1)


def test_options_checked_and_variant_row():
    views, walks, weights = _case(1)
    with pytest.raises(ValueError, match="curve_prior"):
        _planner(weights, walks, curve_prior="first", prior_fit="changed")
    with pytest.raises(ValueError, match="curve_prior"):
        _planner(weights, walks, curve_prior="first", prior_fit="first_curve")
    with pytest.raises(ValueError, match="curve_prior"):
        _planner(weights, walks, curve_prior="first", curve_fit="pair")
    with pytest.raises(ValueError, match="curve_prior"):
        _planner(weights, walks, curve_prior="firsts")
    assert "curve_prior='first'" in repr(_planner(weights, walks, curve_prior="first"))
    row = dict(CALIBRATED_VARIANTS["calibrated_budget_stale_first_learned_curvefirst"])
    assert row.pop("curve_prior") == "first"
    assert row == CALIBRATED_VARIANTS["calibrated_budget_stale_first_learned"]
    assert "curve_prior" not in CALIBRATED_VARIANTS["calibrated_budget_stale_first_learned"]
