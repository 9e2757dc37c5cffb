"""The row ``calibrated_budget_stale_first_learned_pair`` (issue #9, session 17, helper-36; ``docs/belief_combined.md``).

Both of today's fixes together: helper-33's learned cover model (``prior_plans="learned"``, a
:class:`~torchcomm.staleness.plans.PlanPrior` passed as ``prior_walks``) and helper-34's staleness curve
fitted within pairs (``curve_fit="pair"``). The tests check that the row decides as its parts say:

- its keywords are ``…_learned``'s plus ``curve_fit="pair"`` (= ``…_pair``'s with the learned plan set), and
  the experiment builds for it the same plan prior as for ``…_learned``;
- driven in lock step with ``…_learned`` (same views, candidate covers, deliveries, generators), its prior
  ``m⁰²`` is the learned model's at every decision, every learned sum is ``…_learned``'s (plus the pair
  factors' sums ``sum_s_bin``), its σ is bit-identical to ``…_learned``'s until the first later reply is
  learned, and afterwards the heard pairs' σ² differs from ``…_learned``'s by exactly the change of the
  curve term ``s_ij g_i(τ)`` (pooled → within-pair, :func:`torchcomm.staleness.learn.curve`, recomputed
  here from the states), a difference that is not zero.
"""

from __future__ import annotations

import pytest
import torch

from torchcomm.decmcts import TrialCoverage
from torchcomm.staleness import CalibratedPlanner
from torchcomm.staleness import learn as learn_mod
from torchcomm.staleness.plans import direct_path_moments, plan_prior_m2
from torchcomm.staleness.variants import CALIBRATED_VARIANTS

ROW = "calibrated_budget_stale_first_learned_pair"
LEARNED = "calibrated_budget_stale_first_learned"
PAIR = "calibrated_budget_stale_first_pair"


def test_row_is_both_fixes_and_nothing_else():
    row, learned, pair = CALIBRATED_VARIANTS[ROW], CALIBRATED_VARIANTS[LEARNED], CALIBRATED_VARIANTS[PAIR]
    assert row == {**learned, "curve_fit": "pair"}
    assert row == {**pair, "prior_plans": "learned"}
    assert learned.get("curve_fit", "pooled") == "pooled" and pair["prior_plans"] == "paths"


def test_experiment_builds_the_learned_prior_and_the_pair_curve():
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig
    from torchcomm.experiment.info_gathering.policies import make_scenario_policy
    from torchcomm.experiment.info_gathering.worlds import TrialBatch, load_worlds

    pols = {}
    for b in (ROW, LEARNED):
        cfg = InfoGatheringConfig(world=TINY_WORLD, trials=2, robot_iterations=12, report_every=6, belief=b)
        batch = TrialBatch(load_worlds(cfg, cfg.world_seeds(), None), 1, torch.float32, torch.device("cpu"),
                           trials=cfg.trials)
        pols[b] = make_scenario_policy("planned", cfg, TrialCoverage(batch.weights), None, batch)
    a, b = pols[ROW], pols[LEARNED]
    assert isinstance(a, CalibratedPlanner) and a.curve_fit == "pair" and b.curve_fit == "pooled"
    assert a.prior_plans == "learned" and a.prior_fit == "first" and a.prior_walks.bins > 0
    for x, y in zip(a.prior_walks, b.prior_walks):
        assert torch.equal(x, y) if isinstance(x, torch.Tensor) else x == y
    assert repr(a) == repr(b)[:-1] + ", curve_fit='pair')"


def _world(E, R, D, V, seed):
    g = torch.Generator().manual_seed(seed)
    succ = torch.randint(-1, V, (V, 3), generator=g)
    length = torch.rand(V, 3, generator=g, dtype=torch.float64) + 0.5
    vc = torch.rand(V, D, generator=g) < 0.4
    roots = torch.randint(0, V, (E, R), generator=g)
    budget = torch.full((E, R), 3.0, dtype=torch.float64)
    return direct_path_moments(succ, length, vc, roots, budget, bins=3), g


def _same(x, y, path="state"):
    """Assert two (nested NamedTuple) states equal bit for bit, except ``sum_s_bin`` (the caller checks it) and
    what records the σ in use or the decisions made with it (``pending.sigma``, the decision's one-step σ;
    ``stats``, the calibration of σ at the replies; ``fa_differ``, the first-action counter): every learned
    sum and count must be equal."""
    if isinstance(x, torch.Tensor):
        assert isinstance(y, torch.Tensor) and torch.equal(x, y), path
    elif isinstance(x, tuple):
        assert type(x) is type(y), path
        names = getattr(x, "_fields", range(len(x)))
        for k, a, b in zip(names, x, y):
            if k not in ("sum_s_bin", "sigma", "stats", "fa_differ"):
                _same(a, b, f"{path}.{k}")
    else:
        assert x == y, path


@pytest.mark.parametrize("E", [1, 3])
def test_lock_step_with_the_learned_row_differs_only_by_the_pair_curve(E):
    R, K, D, V, N = 4, 3, 6, 14, 9
    pp, g = _world(E, R, D, V, seed=5 + E)
    obj = TrialCoverage(torch.rand(E, D, generator=g, dtype=torch.float64) + 0.1)
    pols = {b: CalibratedPlanner(obj, 2, float("inf"), 8, prior_walks=pp, **CALIBRATED_VARIANTS[b])
            for b in (ROW, LEARNED)}
    views = torch.full((E, R, R, K), 1.0 / K, dtype=torch.float64)
    sts = {b: p.init(views) for b, p in pols.items()}
    off = ~torch.eye(R, dtype=torch.bool)
    learned_later = torch.zeros((), dtype=torch.bool)  # has any reply of a heard pair been learned yet?
    n_diff = 0
    for n in range(N):
        views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.05
        views = views / views.sum(-1, keepdim=True)
        cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
        delivered = (torch.rand(E, R, R, generator=g) < 0.45) & off
        heard_before = sts[ROW].heard.clone()
        pend = sts[ROW].pending
        if pend is not None:
            learned_later = learned_later | (pend.delivered & ~pend.unheard & off).any()
        d = {b: p.decide(sts[b], views, cover, betas=0.3, generator=torch.Generator().manual_seed(100 + n))
             for b, p in pols.items()}
        sa, sb = d[ROW].memo[0], d[LEARNED].memo[0]  # the states after learning, before planning
        _same(sa, sb)
        assert sb.sum_s_bin is None and (sa.sum_s_bin is not None) == (n >= 1)  # made at the first learn
        prior = plan_prior_m2(pp, views, cover, obj.weights, heard_before, kind="current_or_reach")
        assert torch.equal(d[ROW].memo[-1], d[LEARNED].memo[-1])
        assert torch.allclose(d[ROW].memo[-1], prior, rtol=1e-12, atol=0)
        s2a, s2b = d[ROW].sigma.double() ** 2, d[LEARNED].sigma.double() ** 2  # [E, R, R, T, T+1]
        if not bool(learned_later):
            assert torch.equal(d[ROW].sigma, d[LEARNED].sigma), n
            assert torch.equal(d[ROW].requests, d[LEARNED].requests), n
        else:  # heard pairs, node (t=1, τ=1): σ² = κ² σ̃² + s_ij g_i(b(age + 1)); only the curve term differs
            ga, fa = learn_mod.curve(sa, prior, shrink=2.0, curve_fit="pair")
            gb, fb = learn_mod.curve(sb, prior, shrink=2.0, curve_fit="pooled")
            b = (sa.age + 1).clamp(1, ga.shape[-1]) - 1
            cha = fa * torch.gather(ga, -1, b.unsqueeze(-1)).squeeze(-1)
            chb = fb * torch.gather(gb, -1, b.unsqueeze(-1)).squeeze(-1)
            m = heard_before & off
            got = (s2a[..., 0, 1] - s2b[..., 0, 1])[m]
            want = (cha - chb)[m]
            assert torch.allclose(got, want, rtol=1e-7, atol=1e-12 * float(s2b.max())), n
            n_diff += int((want.abs() > 1e-9 * float(s2b[..., 0, 1].max())).sum())
        for b, p in pols.items():
            sts[b] = p.observe(d[b].memo[0], d[b], delivered, views)
    assert bool(learned_later) and n_diff > 0  # the pair curve did act: the test can fail
