"""The own-view measure (issue #8): a ``none`` robot's plan against the best path under the view it
plans with (:func:`torchcomm.experiment.info_gathering.own_view_measures`, reported by the
experiment in ``results.json`` and used by scripts/info_ablation.py), checked against exhaustive
enumeration on a tiny world; the recording planner changes no number of the run."""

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
    # (the planner's beam rule runs the functional chunked search, torchcomm.decmcts.candidates)
    import torchcomm.functional.centralised as FC

    A = _script()
    widths, original = [], FC.chunked_beam_search

    def spy(*a, beam_width, **k):
        widths.append(beam_width)
        return original(*a, beam_width=beam_width, **k)

    monkeypatch.setattr(FC, "chunked_beam_search", spy)
    wide, log = [], []
    pl_w, _ = _run(A._recording(DecMCTS, {"beam_width": 64}, wide), "none", beam_width=1)
    assert widths == [64, 64, 64]  # iterations 0, 2, 4 (beam_every = 2, 5 iterations)
    widths.clear()
    pl_f, _ = _run(A._recording(DecMCTS, {"first_beam_width": 64}, log), "none", beam_width=1)
    assert widths == [64, 1, 1] and pl_f.beam_width == 1
    # a never-heard robot's view never changes: the first (wide) beam's champion stays
    assert torch.equal(pl_f.state.champion_paths, pl_w.state.champion_paths)


def test_final_state_equals_the_last_step_for_none():
    # the experiment measures none under the final team state; the script under the last step's:
    # a never-heard view does not move, so both give the same numbers
    from torchcomm.experiment.info_gathering import own_view_measures

    A = _script()
    log = []
    pl, res = _run(A._recording(DecMCTS, {}, log), "none")
    got = own_view_measures(pl, res.final, res.final.q, beam_width=64, max_depth=DEPTH)
    assert got == A.own_view_measures(pl, beam_width=64, max_depth=DEPTH)


def test_experiment_reports_own_view_against_exhaustive_search(tmp_path):
    # the run's none_own_view numbers (results.json claims) against a plain-Python enumeration of
    # every path under each robot's never-heard view; the summary and the results.md line
    import json

    import torchcomm.experiment.info_gathering as IG

    A = _script()
    cfg = IG.InfoGatheringConfig(world=WORLD, max_depth=DEPTH, protocol="worlds", trials=2, robot_iterations=9,
                                 report_every=3, sims_per_iteration=4, reference_beam_width=256,
                                 reference_check=False, scenarios=("none", "independent"))
    original, built = IG.DecMCTS, []
    IG.DecMCTS = A._recording(original, {}, built)
    try:
        res = IG.run_info_gathering(cfg, out=tmp_path / "run", progress=False)
    finally:
        IG.DecMCTS = original
    (pl,) = built
    m = res.claims["none_own_view"]
    team = pl.last_team
    vw = pl.own_value_weights(team.views, team.copies[0]).clamp(min=0)
    W = pl.objective.weights
    E, R = pl.E, pl.R
    cover = pl.state.cover.view(E, R, pl.K, -1)
    k = pl.last_q.argmax(-1)
    g = pl.graph
    for e in range(E):
        for r in range(R):
            c = cover[e, r, k[e, r]].to(W.dtype)
            best = _exhaustive_best(g.succ, g.edge_len, g.vertex_cover, int(pl.roots[e, r]), WORLD.budget, vw[e, r])
            torch.testing.assert_close(m["view_ratio"][e][r], float((c * vw[e, r]).sum()) / best, rtol=1e-5, atol=1e-6)
    solo = torch.tensor(res.claims["references"]["solo_fraction"], dtype=torch.float64)
    ceil = torch.tensor(m["ceiling_full"], dtype=torch.float64)
    st = res.claims["strength"]
    assert bool((ceil <= solo + 1e-6).all())  # a path under the view is a solo path: never above the best
    assert st["none_own_view_ratio"]["mean"] == pytest.approx(float(torch.tensor(m["view_ratio"]).double().mean()))
    assert st["none_own_view_ceiling"]["mean"] == pytest.approx(float((ceil / solo).mean()))
    assert st["none_own_view_target"] == {"ratio": st["none_own_view_ratio"]["mean"], "target": 0.95,
                                          "holds": st["none_own_view_ratio"]["mean"] >= 0.95}
    assert json.loads((tmp_path / "run" / "results.json").read_text())["claims"]["strength"] == st
    md = (tmp_path / "run" / "results.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("Strength of `none`"))
    assert "best solo path" in line and "own never-heard view" in line and line.count("target 0.95") == 2
    assert f"{st['none_own_view_ratio']['mean']:.3f}" in line and f"{st['none_own_view_ceiling']['mean']:.3f}" in line


def test_own_view_checks_and_summary():
    from torchcomm.experiment.info_gathering import own_view_measures, own_view_summary

    A = _script()
    pl, res = _run(A._recording(DecMCTS, {}, []), "none")
    with pytest.raises(ValueError, match="q"):
        own_view_measures(pl, res.final, res.final.q[:1], beam_width=8, max_depth=DEPTH)
    with pytest.raises(ValueError, match="beam_width"):
        own_view_measures(pl, res.final, res.final.q, beam_width=0, max_depth=DEPTH)
    m = {"view_ratio": [[1.0, 0.5]], "plan_full": [[0.2, 0.1]], "ceiling_full": [[0.2, 0.25]]}
    with pytest.raises(ValueError, match="solo"):
        own_view_summary(m, [[0.2, 0.3, 0.1]])
    s = own_view_summary(m, [[0.0, 0.5]])  # a zero solo value is left out of the ceiling
    assert s["none_own_view_ceiling"] == {"mean": 0.5, "min": 0.5, "n": 1}
    assert s["none_plan_over_own_view_best"]["mean"] == pytest.approx(0.7)
    assert s["none_own_view_ratio"] == {"mean": 0.75, "min": 0.5, "n": 2} and not s["none_own_view_target"]["holds"]
