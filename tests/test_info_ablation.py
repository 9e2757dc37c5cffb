"""scripts/info_ablation.py's own-view measure (issue #8): a ``none`` robot's plan against the best
path under the view it plans with, checked against exhaustive enumeration on a tiny world; the
recording planner changes no number of the run."""

import dataclasses
import importlib.util
from pathlib import Path

import pytest
import torch

from sims.info_world import make_world
from torchcomm.comm import make_policy
from torchcomm.decmcts import DecMCTS, TrialCoverage, stack_graphs
from torchcomm.experiment.info_gathering import TINY_WORLD
from torchcomm.team import BetaSchedule, run_team

WORLD = dataclasses.replace(TINY_WORLD, budget=14.0, min_reachable=4)
DEPTH = 4


def _script():
    path = Path(__file__).resolve().parents[1] / "scripts" / "info_ablation.py"
    spec = importlib.util.spec_from_file_location("info_ablation", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _run(cls, policy: str, beam_width: int = 2):
    ws = [make_world(WORLD, s) for s in range(2)]
    g, V = stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
    roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
    W = torch.stack([w.weights for w in ws])
    obj = TrialCoverage(W)
    pl = cls(g, roots, WORLD.budget, obj, iterations=5, sims_per_iteration=4, max_depth=DEPTH, num_candidates=4,
             candidates="beam", reinit="carry", rollout="ratio", beam_width=beam_width, beam_every=2,
             generator=torch.Generator().manual_seed(3))
    q0, ctx = pl.initial()
    res = run_team(obj, q0, make_policy(policy), iterations=5, local_step=pl.local_step,
                   beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx, generator=torch.Generator().manual_seed(1))
    return pl, res


def _exhaustive_best(succ, edge_len, cover, root, budget, vw):
    """Best ``vw``-value over every path of <= DEPTH edges within the budget (plain-Python DFS;
    lengths summed in float32 like the kernels)."""
    best = 0.0
    stack = [(root, torch.tensor(0.0), cover[root].clone(), 0)]
    while stack:
        v, cost, cov, d = stack.pop()
        best = max(best, float((cov.to(vw.dtype) * vw).sum()))
        if d == DEPTH:
            continue
        for a, u in enumerate(succ[v].tolist()):
            if u < 0:
                continue
            c = cost + edge_len[v, a]
            if c <= budget:
                stack.append((u, c, cov | cover[u], d + 1))
    return best


def test_recording_planner_changes_nothing():
    A = _script()
    ref_pl, ref = _run(DecMCTS, "all-to-all")
    log = []
    pl, res = _run(A._recording(DecMCTS, {}, log), "all-to-all")
    assert log == [pl] and torch.equal(res.final.q, ref.final.q) and torch.equal(pl.paths, ref_pl.paths)
    assert torch.equal(pl.last_q, res.final.q)


@pytest.mark.parametrize("policy", ["none", "all-to-all"])
def test_own_view_ratio_against_exhaustive_search(policy):
    A = _script()
    log = []
    pl, res = _run(A._recording(DecMCTS, {}, log), policy)
    m = A.own_view_measures(pl, beam_width=4096, max_depth=DEPTH)
    E, R = pl.E, pl.R
    team = pl.last_team
    vw = pl.own_value_weights(team.views, team.copies[0]).clamp(min=0)
    g = pl.graph
    W = pl.objective.weights
    k = res.final.q.argmax(-1)
    cover = pl.state.cover.view(E, R, pl.K, -1)
    ratio = torch.tensor(m["view_ratio"])
    for e in range(E):
        for r in range(R):
            c = cover[e, r, k[e, r]].to(W.dtype)
            best = _exhaustive_best(g.succ, g.edge_len, g.vertex_cover, int(pl.roots[e, r]), WORLD.budget, vw[e, r])
            assert best > 0
            torch.testing.assert_close(ratio[e, r].item(), float((c * vw[e, r]).sum()) / best, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(m["plan_full"][e][r], float((c * W[e]).sum() / W[e].sum()), rtol=1e-6, atol=1e-7)
    assert bool((ratio <= 1 + 1e-6).all()) and bool((ratio > 0).all())
    assert m["searched_views"] == E * R  # two worlds: no (root, view) row repeats


def test_first_beam_width_changes_only_the_first_beam(monkeypatch):
    # first.beam_width=W: iteration 0's beam at width W, the later ones at the planner's own
    import torchcomm.centralised as CE

    A = _script()
    widths, original = [], CE.best_paths

    def spy(*a, beam_width, **k):
        widths.append(beam_width)
        return original(*a, beam_width=beam_width, **k)

    monkeypatch.setattr(CE, "best_paths", spy)
    wide, log = [], []
    pl_w, _ = _run(A._recording(DecMCTS, {"beam_width": 64}, wide), "none", beam_width=1)
    assert widths == [64, 64, 64]  # iterations 0, 2, 4 (beam_every = 2, 5 iterations)
    widths.clear()
    pl_f, _ = _run(A._recording(DecMCTS, {"first_beam_width": 64}, log), "none", beam_width=1)
    assert widths == [64, 1, 1] and pl_f.beam_width == 1
    # a never-heard robot's view never changes: the first (wide) beam's champion stays
    assert torch.equal(pl_f.state.champion_paths, pl_w.state.champion_paths)
