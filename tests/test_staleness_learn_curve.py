"""The staleness curve fitted within pairs and the first replies in the curve (session 17, ``docs/belief_horizon.md``).

References: ``curve(curve_fit="pair")`` against a per-observer plain loop (the ratio estimator
``(Σ_j E_ijb + λ ḡ) / (Σ_j S_ijb + λ)``, cummax, the pair factors); ``learn`` with
``curve_fit="pair"`` / ``prior_fit="first_curve"`` against a loop over the replies (which sums take
which reply); the defaults leave every sum exactly as before; ``scripts/horizon_diag.py``'s reply /
node pairing against a plain loop over decisions, and its :class:`Recorder` changes no decision.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from torchcomm.decmcts import TrialCoverage
from torchcomm.staleness import CalibratedPlanner
from torchcomm.staleness import learn as L
from torchcomm.staleness.measure import Measured, Pending
from staleness_refs import curve_loop, random_learned_state

B, LAM = 4, 2.0


def _case(E, R=3, K=2, D=5, W=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.1
    views = views / views.sum(-1, keepdim=True)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
    walks = torch.rand(E, R, W, D, generator=g) < 0.4
    weights = torch.rand(E, D, generator=g, dtype=torch.float64) + 0.05
    return views, cover, walks, weights


def _state(pol, views, seed=4, sum_s=True):
    return random_learned_state(pol, views, seed, unheard=((0, 2),), n_prior_low=1, sum_s_bin=sum_s)


def _planner(weights, walks, **kw):
    return CalibratedPlanner(TrialCoverage(weights), 2, 1e-3, 4, prior_walks=walks, staleness="curve",
                             noise_fit="moment", prior_scale=True, bins=B, shrink=LAM, prior_kind="reach",
                             unheard_model="stale", **kw)


def _curve_loop(st, prior, e, i, R):
    """The pair curve of observer ``i`` and its pair factors, one float at a time."""
    return curve_loop(st, prior, e, i, bins=B, lam=LAM, pair=True)


@pytest.mark.parametrize("E", [1, 3])
def test_pair_curve_matches_loop_and_equals_pooled_with_unit_factors(E):
    R = 3
    views, cover, walks, weights = _case(E, R=R)
    pol = _planner(weights, walks, prior_fit="first", curve_fit="pair")
    st = _state(pol, views)
    prior = torch.rand(E, R, R, generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 1e-3
    prior[0, 1] = 0.0  # an observer nobody can move: its factors are 0
    g, s = pol.curve(st, prior)
    assert g.dtype == torch.float64 and g.shape == (E, R, R, B) and s.shape == (E, R, R)
    for e in range(E):
        for i in range(R):
            curve, sref = _curve_loop(st, prior, e, i, R)
            for j in range(R):
                assert g[e, i, j].tolist() == pytest.approx(curve, rel=1e-12)
                assert float(s[e, i, j]) == pytest.approx(sref[j], rel=1e-12, abs=1e-300)
    # every reply's factor 1 (sum_s_bin = the counts): exactly today's pooled curve
    unit = st._replace(sum_s_bin=st.hist_changed + st.hist_same)
    gp, sp = L.curve(unit, prior, shrink=LAM, curve_fit="pair")
    g0, s0 = L.curve(unit, prior, shrink=LAM)
    assert torch.equal(gp, g0) and torch.equal(sp, s0)
    # no sum_s_bin yet (None): as if every factor so far were 0, finite
    gn, _ = L.curve(st._replace(sum_s_bin=None), prior, shrink=LAM, curve_fit="pair")
    assert torch.isfinite(gn).all()


def _measured(st, views, cover, E, R, seed=8):
    g = torch.Generator().manual_seed(seed)
    mask = (torch.rand(E, R, R, generator=g) < 0.7) & ~torch.eye(R, dtype=torch.bool)
    unheard = torch.rand(E, R, R, generator=g) < 0.5
    pm = torch.rand(E, R, R, generator=g, dtype=torch.float64) * 1e-3
    z = torch.zeros(E, R, R, dtype=torch.float64)
    pend = Pending(views, (cover,), z[..., 0], z + 0.01, z + 0.005, st.age, mask, pm, unheard=unheard)
    m = Measured(torch.randn(E, R, R, generator=g, dtype=torch.float64) * 1e-2, z + 1e-12,
                 torch.randint(1, 7, (E, R, R), generator=g), torch.rand(E, R, R, generator=g) < 0.5, mask)
    return st._replace(pending=pend), m, mask & unheard


@pytest.mark.parametrize("prior_fit", ["first", "first_curve"])
def test_learn_pair_and_first_curve_take_the_right_replies(prior_fit):
    E, R = 2, 3
    views, cover, walks, weights = _case(E, R=R, seed=5)
    pol = _planner(weights, walks, prior_fit=prior_fit, curve_fit="pair")
    st, m, first = _measured(_state(pol, views), views, cover, E, R)
    got = L.learn(st, m, B, prior_fit=prior_fit, curve_fit="pair", shrink=LAM)
    _, sf = L.curve(st, st.pending.prior_m2, shrink=LAM, curve_fit="pair")  # the factors before these replies
    rest = L.learn(st, m._replace(mask=m.mask & ~first), B)  # the other replies alone, today's learn
    curve_keys = ("hist_changed", "hist_same", "sum_e2_bin")
    for k in L.LEARNED:  # the noise fit, change size and drift sums: the later replies only
        if k in ("sum_e2_prior", "sum_m02_prior", "n_prior") or (prior_fit == "first_curve" and k in curve_keys):
            continue
        assert torch.equal(getattr(got, k), getattr(rest, k)), k
    prior_only = L.learn(st, m, B, prior_fit=prior_fit)  # the prior sums: the first replies only, either way
    for k in ("sum_e2_prior", "sum_m02_prior", "n_prior"):
        assert torch.equal(getattr(got, k), getattr(prior_only, k)), k
    assert all(torch.equal(a, b) for a, b in zip(got.stats, L.learn(st, m, B).stats))  # statistics: every reply
    # loop over the replies: which feed the curve, with which factor
    feeds = m.mask if prior_fit == "first_curve" else m.mask & ~first
    for e in range(E):
        for i in range(R):
            for j in range(R):
                b = min(int(m.tau[e, i, j]), B) - 1
                for bb in range(B):
                    on = bool(feeds[e, i, j]) and bb == b
                    e2 = float(m.e[e, i, j]) ** 2 if on else 0.0
                    ch = on and bool(m.changed[e, i, j])
                    assert float(got.sum_e2_bin[e, i, j, bb] - st.sum_e2_bin[e, i, j, bb]) == pytest.approx(e2, abs=1e-18)
                    assert float(got.hist_changed[e, i, j, bb] - st.hist_changed[e, i, j, bb]) == float(ch)
                    assert float(got.hist_same[e, i, j, bb] - st.hist_same[e, i, j, bb]) == float(on and not ch)
                    ds = float(got.sum_s_bin[e, i, j, bb] - st.sum_s_bin[e, i, j, bb])
                    assert ds == pytest.approx(float(sf[e, i, j]) if on else 0.0, rel=1e-12, abs=1e-300)


def test_defaults_leave_every_sum_and_decay_as_before():
    E, R = 2, 3
    views, cover, walks, weights = _case(E, R=R, seed=6)
    pol = _planner(weights, walks)
    assert (pol.prior_fit, pol.curve_fit) == ("changed", "pooled") and "curve_fit" not in repr(pol)
    st, m, _ = _measured(_state(pol, views, sum_s=False), views, cover, E, R)
    assert pol.init(views).sum_s_bin is None
    a = L.learn(st, m, B)
    b = L.learn(st, m, B, prior_fit="changed", curve_fit="pooled", shrink=LAM)
    assert a.sum_s_bin is None and b.sum_s_bin is None
    for k in (*L.LEARNED, "stats"):
        x, y = getattr(a, k), getattr(b, k)
        assert all(torch.equal(u, v) for u, v in zip(x, y)) if k == "stats" else torch.equal(x, y), k
    # decay: every learned sum times forget; sum_s_bin too when present, untouched (None) otherwise
    d = L.decay(st, 0.5)
    assert d.sum_s_bin is None and all(torch.equal(getattr(d, k), 0.5 * getattr(st, k)) for k in L.LEARNED)
    s2 = _state(pol, views)
    assert torch.equal(L.decay(s2, 0.5).sum_s_bin, 0.5 * s2.sum_s_bin)
    # a planner with the new options learns through them (and says so in its repr)
    p2 = _planner(weights, walks, prior_fit="first_curve", curve_fit="pair")
    assert "curve_fit='pair'" in repr(p2) and "first_curve" in repr(p2)
    st2 = p2._learn(st, m)
    ref = L.learn(st, m, B, prior_fit="first_curve", curve_fit="pair", shrink=LAM)
    assert torch.equal(st2.sum_s_bin, ref.sum_s_bin) and torch.equal(st2.sum_e2_bin, ref.sum_e2_bin)


def test_bad_options():
    views, cover, walks, weights = _case(1)
    with pytest.raises(ValueError, match="curve_fit"):
        _planner(weights, walks, curve_fit="within")
    with pytest.raises(ValueError, match="prior_fit"):
        _planner(weights, walks, prior_fit="all")
    pol = _planner(weights, walks, curve_fit="pair")
    st, m, _ = _measured(_state(pol, views), views, cover, 1, 3)
    with pytest.raises(ValueError, match="shrink"):
        L.learn(st, m, B, curve_fit="pair")


# ----------------------------------------------------------------------------- scripts/horizon_diag.py


def _diag():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import horizon_diag

    return horizon_diag


def test_node_predictions_match_a_loop_over_decisions():
    H = _diag()
    g = torch.Generator().manual_seed(2)
    E, R, T, N = 2, 3, 3, 7
    rec, age = [], torch.zeros(E, R, R, dtype=torch.int64)
    unheard = torch.ones(E, R, R, dtype=torch.bool)
    prev_dl = None
    for d in range(N):
        r = {"node": torch.rand(E, R, R, T, generator=g, dtype=torch.float64), "age": age.clone()}
        if prev_dl is not None:
            mask = prev_dl & ~torch.eye(R, dtype=torch.bool)
            r.update(e=torch.randn(E, R, R, generator=g, dtype=torch.float64), tau=rec[-1]["age"] + 1, mask=mask,
                     first=mask & rec[-1]["unheard"])
        r["unheard"] = unheard.clone()
        dl = torch.rand(E, R, R, generator=g) < 0.35
        unheard = unheard & ~dl
        age = torch.where(dl, 0, age + 1)
        rec.append(r)
        prev_dl = dl
    out = H.node_predictions(rec, T)
    rows = []
    for d in range(1, N):  # the loop: every reply, and the table t - 1 decisions before its last one
        for e in range(E):
            for i in range(R):
                for j in range(R):
                    if not bool(rec[d]["mask"][e, i, j]):
                        continue
                    a = int(rec[d - 1]["age"][e, i, j])
                    sig = [float(rec[d - t]["node"][e, i, j, t - 1]) if d - t >= 0 and a >= t - 1 else float("nan")
                           for t in range(1, T + 1)]
                    rows.append((d, e, i, j, float(rec[d]["e"][e, i, j]), a + 1, bool(rec[d]["first"][e, i, j]), sig))
    assert len(rows) == out["e"].numel() > 0
    for k, (d, e, i, j, ev, tau, fi, sig) in enumerate(rows):
        assert (int(out["d"][k]), int(out["trial"][k]), int(out["i"][k]), int(out["j"][k])) == (d, e, i, j)
        assert float(out["e"][k]) == ev and int(out["tau"][k]) == tau and bool(out["first"][k]) == fi
        got = out["sigma"][k].tolist()
        assert all((x != x and y != y) or x == y for x, y in zip(got, sig)), (k, got, sig)


def test_recorder_changes_no_decision():
    H = _diag()
    E, R = 1, 3
    views, cover, walks, weights = _case(E, R=R, seed=7)
    kw = dict(budget_share=0.5, prior_fit="first", curve_fit="pair")
    a, b = _planner(weights, walks, **kw), H.Recorder(_planner(weights, walks, **kw))
    sa, sb = a.init(views), b.init(views)
    for n in range(3):
        da = a.decide(sa, views, cover, betas=0.1, generator=torch.Generator().manual_seed(n))
        db = b.decide(sb, views, cover, betas=0.1, generator=torch.Generator().manual_seed(n))
        assert torch.equal(da.requests, db.requests) and torch.equal(da.sigma, db.sigma)
        sa, sb = a.observe(sa, da, da.requests, views), b.observe(sb, db, db.requests, views)
    assert len(b.rec) == 3 and b.rec[-1]["greedy"].shape == (E, R, R) and "e" in b.rec[-1]
    assert b.rec[0]["g"].shape == (E, R, B) and torch.equal(b.rec[-1]["requests"], da.requests)
