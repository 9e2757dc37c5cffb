"""The experiment layer shared by the three experiments (issue #10): the information-gathering
chunk merge keeps every claim of an unchunked run (``none``'s own-view measures, the references,
the solo ratios), the shared run-folder tail and the shared comm-planner config fields."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pytest
import torch

from torchcomm.experiment.errors import SweepError

ROOT = Path(__file__).resolve().parents[1]


def _equality():
    sys.path.insert(0, str(ROOT / "tests"))
    import experiment_equality as EQ

    return EQ


def _jsonable(d: dict) -> dict:
    return json.loads(json.dumps(d))


# ----------------------------------------------------------------------------- info-gathering chunk merge

#: a tiny point with ``none`` (its own-view measures) and both references (the solo paths the
#: ceiling divides by, the beam-width check); three trials, merged from chunks of 2 + 1
IG_TINY = dict(trials=3, robot_iterations=6, report_every=3, sims_per_iteration=3,
               scenarios=("none", "centralised", "independent"), reference_beam_width=8, reference_check=True)


def _ig_cfg(protocol: str):
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig

    return InfoGatheringConfig(world=TINY_WORLD, protocol=protocol, **IG_TINY)


@pytest.fixture(scope="module")
def ig_whole():
    """``{protocol: results dict}`` of the unchunked runs."""
    from torchcomm.experiment.info_gathering import run_info_gathering

    torch.set_num_threads(1)
    return {p: _jsonable(run_info_gathering(_ig_cfg(p), progress=False).to_dict()) for p in ("worlds", "paper")}


def _chunks(cfg, sizes):
    from torchcomm.experiment.info_gathering import run_info_gathering
    from torchcomm.experiment.info_gathering.registration import chunk_config

    out, start = [], 0
    for n in sizes:
        out.append(_jsonable(run_info_gathering(chunk_config(cfg, n, cfg.seed, start), progress=False).to_dict()))
        start += n
    return out


def _claims_diff(merged: dict, whole: dict) -> list:
    """Key-by-key differences of two claims dicts (floats to 1e-12 relative), wall times left out."""
    EQ = _equality()
    return EQ.close(EQ._without(merged, "time_s"), EQ._without(whole, "time_s"))


def test_sweep_merged_info_point_has_the_claims_of_one_run(ig_whole, tmp_path):
    """A worlds-protocol point run by the sweep in chunks of 2 + 1 trials (trial offsets) merges
    to the unchunked run's claims, key by key and in the same order: ``none``'s own-view ratio and
    ceiling (they used to be dropped), its solo ratio and target, the references' record. The
    ceiling and the solo paths depend on the worlds only, so they are exactly the whole run's on
    any config; on this tiny world every search reaches the same plans, so everything is."""
    from torchcomm.experiment import sweep as S

    cfg = _ig_cfg("worlds")
    plan = S.plan_sweep("info_gathering", cfg, chunk_trials=2)
    assert [c.trials for c in plan.points[0].chunks] == [2, 1]
    merged = S.run_sweep(plan, tmp_path / "sweep", progress=False, log=False).points[0]["results"]
    whole = ig_whole["worlds"]
    mc, wc = merged["claims"], whole["claims"]
    for key in ("none_own_view_ratio", "none_own_view_target", "none_plan_over_own_view_best",
                "none_own_view_ceiling", "none_solo_ratio", "none_solo_target"):
        assert key in mc["strength"], key
    assert mc["strength"]["none_own_view_ceiling"] == wc["strength"]["none_own_view_ceiling"]  # exact
    assert mc["references"]["solo_fraction"] == wc["references"]["solo_fraction"]
    assert mc["none_own_view"]["ceiling_full"] == wc["none_own_view"]["ceiling_full"]
    assert _claims_diff(mc, wc) == []
    assert list(mc) == list(wc) and list(mc["strength"]) == list(wc["strength"])


def test_paper_protocol_chunks_merge_to_the_claims_of_one_run(ig_whole):
    """The paper protocol (one world, every trial): the same, with ``searched_views`` counting the
    rows the chunks searched (each chunk searches the world's views once: 2 chunks x R)."""
    from torchcomm.experiment.info_gathering.merge import merge_info_gathering

    cfg = _ig_cfg("paper")
    parts = _chunks(cfg, [2, 1])
    merged = merge_info_gathering(parts, [2, 1], cfg)
    whole = ig_whole["paper"]
    mc, wc = merged["claims"], whole["claims"]
    R = cfg.robots
    assert wc["none_own_view"]["searched_views"] == R
    assert mc["none_own_view"]["searched_views"] == sum(p["claims"]["none_own_view"]["searched_views"] for p in parts) == 2 * R
    mc = {**mc, "none_own_view": {k: v for k, v in mc["none_own_view"].items() if k != "searched_views"}}
    wc = {**wc, "none_own_view": {k: v for k, v in wc["none_own_view"].items() if k != "searched_views"}}
    assert _claims_diff(mc, wc) == []
    # the references' check ran on the one world in each chunk: its numbers are the chunks'
    conv = merged["claims"]["references"]["convergence"]["centralised"]
    assert conv["mean_change_points"] == parts[0]["claims"]["references"]["convergence"]["centralised"]["mean_change_points"]


def _key_paths(d, prefix: str = "") -> set:
    out = set()
    if isinstance(d, dict):
        for k, v in d.items():
            out |= {f"{prefix}/{k}"} | _key_paths(v, f"{prefix}/{k}")
    return out


@pytest.mark.parametrize("kw", [dict(scenarios=("all-to-all", "none")),
                                dict(scenarios=("none", "independent", "random"), reference_check=False)],
                         ids=["no_references", "independent_unchecked"])
def test_merged_claims_have_the_keys_of_one_run(kw):
    """Whatever the scenarios, a merged point has exactly the claim keys of an unchunked run (no
    claim dropped, none added, never the ``{"chunks": ...}`` fallback). The numbers of policies
    that draw from the batched streams (all-to-all, random) are the chunks' own draws, so only
    the keys are compared here."""
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig, run_info_gathering
    from torchcomm.experiment.info_gathering.merge import merge_info_gathering

    torch.set_num_threads(1)
    cfg = InfoGatheringConfig(world=TINY_WORLD, trials=3, robot_iterations=6, report_every=3, sims_per_iteration=3,
                              reference_beam_width=8, protocol="worlds", **kw)
    whole = _jsonable(run_info_gathering(cfg, progress=False).to_dict())
    merged = merge_info_gathering(_chunks(cfg, [2, 1]), [2, 1], cfg)
    assert "chunks" not in merged["claims"]
    assert _key_paths(merged["claims"]) == _key_paths(whole["claims"])


def test_merged_own_view_strength_is_that_of_all_trials():
    """Against a plain loop over the chunks' per-robot measures (chunks whose trials differ):
    the merged ratio, target, plan share and ceiling are the means / mins over all trials."""
    from torchcomm.experiment.info_gathering.claims import SOLO_TARGET
    from torchcomm.experiment.info_gathering.merge import merge_own_view
    from torchcomm.experiment.info_gathering.own_view import OWN_VIEW_TARGET, own_view_summary

    g = torch.Generator().manual_seed(3)
    parts, solos = [], []
    for E in (2, 1, 3):
        r = (0.5 + torch.rand(E, 4, generator=g, dtype=torch.float64)).tolist()
        pf = torch.rand(E, 4, generator=g, dtype=torch.float64).tolist()
        cf = (torch.rand(E, 4, generator=g, dtype=torch.float64) + 0.1).tolist()
        parts.append({"view_ratio": r, "plan_full": pf, "ceiling_full": cf, "searched_views": E * 4, "beam_width": 8,
                      "time_s": 0.5})
        solos.append((torch.rand(E, 4, generator=g, dtype=torch.float64) + 0.2).tolist())
    m = merge_own_view(parts)
    assert m["searched_views"] == 24 and m["beam_width"] == 8 and m["time_s"] == 1.5
    solo = [x for s in solos for x in s]
    got = own_view_summary(m, solo)
    ratios = [x for p in parts for row in p["view_ratio"] for x in row]
    plans = [x for p in parts for row in p["plan_full"] for x in row]
    ceils = [x for p in parts for row in p["ceiling_full"] for x in row]
    sol = [x for row in solo for x in row]
    assert got["none_own_view_ratio"]["mean"] == pytest.approx(sum(ratios) / len(ratios), rel=1e-12)
    assert got["none_own_view_ratio"]["min"] == min(ratios) and got["none_own_view_ratio"]["n"] == 24
    assert got["none_own_view_target"]["holds"] == (sum(ratios) / len(ratios) >= OWN_VIEW_TARGET)
    share = [p / c for p, c in zip(plans, ceils)]
    assert got["none_plan_over_own_view_best"]["mean"] == pytest.approx(sum(share) / 24, rel=1e-12)
    ceiling = [c / s for c, s in zip(ceils, sol)]
    assert got["none_own_view_ceiling"]["mean"] == pytest.approx(sum(ceiling) / 24, rel=1e-12)
    assert got["none_own_view_ceiling"]["min"] == min(ceiling)
    assert SOLO_TARGET == OWN_VIEW_TARGET == 0.95


def test_merged_solo_ratios_pool_the_chunks():
    """``<s>_solo_ratio`` (per-trial plans not in results.json) pools the chunks' summaries: the
    n-weighted mean equals the mean of all the per-robot ratios; ``none_solo_target`` follows."""
    from torchcomm.experiment.info_gathering.merge import merge_solo_ratios

    values = [[1.0, 0.9, 0.95], [0.8], [0.99, 1.02]]
    strengths = [{"none_solo_ratio": {"mean": sum(v) / len(v), "min": min(v), "n": len(v)},
                  "greedy_solo_ratio": {"mean": 1.0, "min": 1.0, "n": len(v)}, "other": {"x": 1}} for v in values]
    m = merge_solo_ratios(strengths)
    flat = [x for v in values for x in v]
    assert m["none_solo_ratio"]["mean"] == pytest.approx(sum(flat) / len(flat), rel=1e-14)
    assert (m["none_solo_ratio"]["min"], m["none_solo_ratio"]["n"]) == (0.8, 6)
    assert m["none_solo_target"] == {"ratio": m["none_solo_ratio"]["mean"], "target": 0.95,
                                     "holds": sum(flat) / len(flat) >= 0.95}
    assert set(m) == {"none_solo_ratio", "greedy_solo_ratio", "none_solo_target"}
    with pytest.raises(SweepError, match="solo ratios"):
        merge_solo_ratios([strengths[0], {"none_solo_ratio": strengths[1]["none_solo_ratio"]}])


def test_merge_refuses_chunks_it_cannot_merge_exactly():
    """Mixed chunks (own-view measures or references in some only), other beam widths, and a
    field the merge does not know are errors, never a silently dropped claim."""
    from torchcomm.experiment.info_gathering.merge import merge_own_view, merge_references

    ov = {"view_ratio": [[1.0]], "plan_full": [[0.2]], "ceiling_full": [[0.2]], "searched_views": 1, "beam_width": 8}
    assert merge_own_view([None, None]) is None
    with pytest.raises(SweepError, match="some chunks have none's own-view"):
        merge_own_view([ov, None])
    with pytest.raises(SweepError, match="beam width"):
        merge_own_view([ov, {**ov, "beam_width": 16}])
    with pytest.raises(SweepError, match="unknown own-view fields \\['new'\\]"):
        merge_own_view([ov, {**ov, "new": 1}])
    ref = {"beam_width": 8, "max_depth": 5, "solo_fraction": [[0.2]], "convergence": {}}
    assert merge_references([ref, ref], [1, 1])["solo_fraction"] == [[0.2], [0.2]]
    with pytest.raises(SweepError, match="references' max_depth"):
        merge_references([ref, {**ref, "max_depth": 6}], [1, 1])
    with pytest.raises(SweepError, match="some chunks have reference records"):
        merge_references([ref, None], [1, 1])
    conv = {"centralised": {"beam_width_2x": 16, "mean_change_points": 0.5, "max_abs_change_points": 1.0,
                            "reward_percent_2x_mean": 60.0, "converged": False, "time_s": 0.1}}
    a = {**ref, "convergence": conv}
    b = {**ref, "convergence": {"centralised": {**conv["centralised"], "mean_change_points": -0.1,
                                                "max_abs_change_points": 2.0, "converged": True}}}
    c = merge_references([a, b], [1, 3])["convergence"]["centralised"]
    assert c["mean_change_points"] == pytest.approx((0.5 - 0.3) / 4) and c["converged"] is True
    assert c["max_abs_change_points"] == 2.0 and c["time_s"] == pytest.approx(0.2)


# ----------------------------------------------------------------------------- the comm-planner fields

#: ``config_hash(., 16)`` computed by the code before the comm-planner fields moved into
#: CommPlannerConfig (commit 60910e5: each config declared them itself); the information-gathering
#: and budget overrides pin ``reinit`` (and the information-gathering ones ``belief``, the default
#: until session 17), so neither the Dec-MCTS nor the belief default enters
RECORDED_HASHES = {
    ("chain_game", ()): "8836d5de8753f864",
    ("chain_game", ("alpha=0.3", "horizon=2", "beta.gamma=0.5", "particles=7", "noise_scale=0.02")): "0914493369430966",
    ("chain_game", ("trial_offset=3", "horizon=1")): "f1ba1858a254fa88",
    ("info_gathering", ("reinit=carry", "belief=particles")): "c440c3e0e333e5f4",
    ("info_gathering", ("reinit=carry", "belief=particles", "alpha=0.3", "horizon=2", "beta.gamma=0.5", "particles=7",
                        "noise_scale=0.02")): "8b0aae252588fb73",
    ("budget", ("info.reinit=values",)): "4201856ff852792c",
    ("budget", ("info.reinit=values", "info.alpha=0.3", "chain.horizon=2", "chain.noise_scale=0.2",
                "chain.beta.beta0=2.0", "info.particles=3")): "891a5be3c6ca1b9e",
}


def _config_classes():
    from torchcomm.experiment.budget import BudgetConfig, ChainBudgetConfig, InfoBudgetConfig
    from torchcomm.experiment.chain_game import ChainGameConfig
    from torchcomm.experiment.info_gathering import InfoGatheringConfig

    return {"chain_game": ChainGameConfig, "info_gathering": InfoGatheringConfig, "budget": BudgetConfig,
            "chain_part": ChainBudgetConfig, "info_part": InfoBudgetConfig}


def test_comm_planner_fields_are_shared_and_keep_keys_defaults_and_hashes():
    """The chain game, information gathering and both budget parts inherit one CommPlannerConfig:
    the keys, each experiment's defaults and the config hashes recorded before the move."""
    from torchcomm.experiment import config as C
    from torchcomm.experiment.beta import BetaConfig
    from torchcomm.experiment.comm_config import COMM_FIELDS, CommPlannerConfig
    from torchcomm.experiment.planner_config import DecMCTSConfig

    cls = _config_classes()
    for name in ("chain_game", "info_gathering", "chain_part", "info_part"):
        assert issubclass(cls[name], CommPlannerConfig), name
        assert set(COMM_FIELDS) <= set(C.flat_keys(cls[name])) | {"beta"}
    assert issubclass(cls["info_gathering"], DecMCTSConfig) and issubclass(cls["info_part"], DecMCTSConfig)
    assert COMM_FIELDS == ("horizon", "particles", "alpha", "noise_scale", "beta")
    chain = (3, 10, 0.5, 0.1, BetaConfig())
    info = (4, 10, 0.5, 0.01, BetaConfig(0.05, 0.9, 0.002))
    for name, want in (("chain_game", chain), ("chain_part", chain), ("info_gathering", info), ("info_part", info)):
        assert tuple(getattr(cls[name](), k) for k in COMM_FIELDS) == want, name
    for (experiment, overrides), h in RECORDED_HASHES.items():
        assert C.config_hash(C.apply_overrides(cls[experiment](), list(overrides)), 16) == h, (experiment, overrides)
    b = cls["budget"]()
    assert C.from_dict(cls["budget"], C.to_dict(b)) == b
    assert (b.info.reinit, b.info.max_depth, b.info.horizon, b.chain.horizon) == ("values", 10, 4, 3)


@pytest.mark.parametrize("experiment,prefix", [("chain_game", ""), ("info_gathering", ""), ("budget", "chain."),
                                               ("budget", "info.")])
def test_one_validation_of_the_comm_fields_names_the_key(experiment, prefix):
    """One check for every config (the budget parts' alpha / noise_scale went unchecked before);
    the Dec-MCTS fields of a config inheriting both are still checked."""
    from torchcomm.experiment import config as C

    cfg = _config_classes()[experiment]()
    for key, bad, msg in (("alpha", "0", "alpha: expected > 0, got 0.0"), ("alpha", "nan", "alpha: expected > 0"),
                          ("noise_scale", "-1", "noise_scale: expected >= 0, got -1.0"),
                          ("horizon", "0", "horizon: expected an int >= 1, got 0"),
                          ("particles", "0", "particles: expected an int >= 1, got 0"),
                          ("beta.gamma", "2", "beta: expected beta0 > 0, beta_min > 0, gamma in \\(0, 1\\]")):
        with pytest.raises(C.ConfigError, match=msg):
            C.apply_overrides(cfg, [f"{prefix}{key}={bad}"])
    if experiment != "chain_game":
        key = "num_candidates" if experiment == "info_gathering" else f"{prefix}num_candidates"
        if experiment == "info_gathering" or prefix == "info.":
            with pytest.raises(C.ConfigError, match="num_candidates: expected an int >= 1"):
                C.apply_overrides(cfg, [f"{key}=0"])


def test_run_folder_of_the_former_key_order_resumes(tmp_path):
    """A ``config.json`` written before the move lists the comm fields at their former place; the
    folder resumes (the identity is the mapping, not its order) and its records are read back."""
    from torchcomm.experiment.chain_game import ChainGameConfig
    from torchcomm.experiment.runtime import CONFIG_FILE, open_run

    cfg = ChainGameConfig(trials=2, iterations=3)
    with open_run(tmp_path / "run", "chain_game", cfg) as run:
        run.write_record("part_0", {"x": 1.5})
    path = tmp_path / "run" / CONFIG_FILE
    manifest = json.loads(path.read_text())
    new = manifest["config"]
    assert list(new)[:5] == ["horizon", "particles", "alpha", "noise_scale", "beta"]
    keys = [k for k in new if k not in ("horizon", "particles", "alpha", "noise_scale", "beta")]
    at = keys.index("thetas") + 1  # the former order: robots .. thetas, horizon .. beta, init ..
    old = keys[:at] + ["horizon", "particles", "alpha", "noise_scale", "beta"] + keys[at:]
    path.write_text(json.dumps({**manifest, "config": {k: new[k] for k in old}}, indent=2))
    with open_run(tmp_path / "run", "chain_game", cfg) as run:
        assert run.new is False and run.records() == {"part_0": {"x": 1.5}}
    with pytest.raises(ValueError, match="horizon: 3 -> 4"):
        open_run(tmp_path / "run", "chain_game", dataclasses.replace(cfg, horizon=4)).open()


# ----------------------------------------------------------------------------- the run-folder tail


@dataclasses.dataclass(frozen=True)
class _Toy:
    trials: int = 2
    seed: int = 0


class _ToyResult:
    def __init__(self, total):
        self.total = total

    def to_dict(self):
        return {"total": self.total}


def test_run_in_folder_writes_results_last_and_a_killed_run_never_looks_finished(tmp_path):
    from torchcomm.experiment.errors import RunError
    from torchcomm.experiment.runtime import CONFIG_FILE, RESULTS_FILE, NoRunFolder, run_in_folder

    out = tmp_path / "run"
    seen = []

    def body(run):
        seen.append((run.new, (out / CONFIG_FILE).exists(), (out / RESULTS_FILE).exists()))
        if run.read_record("part") is None:
            run.write_record("part", {"x": 2.5})
        return _ToyResult(run.read_record("part")["x"])

    def write(res, path):
        assert isinstance(path, Path) and not (path / RESULTS_FILE).exists()
        (path / "report.md").write_text(f"total {res.total}\n")
        (path / RESULTS_FILE).write_text(json.dumps(res.to_dict()))

    assert run_in_folder(out, "toy", _Toy(), body, write).total == 2.5
    assert json.loads((out / RESULTS_FILE).read_text()) == {"total": 2.5}
    # the same run again (a resume): results.json is gone while the body runs, the record is read back
    assert run_in_folder(out, "toy", _Toy(), body, write).total == 2.5
    assert seen == [(True, True, False), (False, True, False)]

    def killed(res, path):
        (path / "report.md").write_text("half")
        raise KeyboardInterrupt  # killed while writing its outputs

    with pytest.raises(KeyboardInterrupt):
        run_in_folder(out, "toy", _Toy(), body, killed)
    assert not (out / RESULTS_FILE).exists() and (out / CONFIG_FILE).exists()
    with pytest.raises(RunError, match="without writing .*results.json"):
        run_in_folder(out, "toy", _Toy(), body, lambda res, path: None)
    run_in_folder(out, "toy", _Toy(), body)  # no writer: results.json = result.to_dict(), last
    assert json.loads((out / RESULTS_FILE).read_text()) == {"total": 2.5}
    # no folder: nothing written, the writer not called
    got = run_in_folder(None, "toy", _Toy(), lambda run: (type(run), run.read_record("part")), killed)
    assert got == (NoRunFolder, None)
    with pytest.raises(ValueError, match="holds another config of toy"):
        run_in_folder(out, "toy", _Toy(trials=3), body, write)


def _tiny_runs():
    from torchcomm.experiment.budget import BudgetConfig, ChainBudgetConfig, GapConfig, run_budget
    from torchcomm.experiment.chain_game import ChainGameConfig, run_chain_game
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig, run_info_gathering

    return {
        "chain_game": (run_chain_game, ChainGameConfig(trials=2, iterations=3, thetas=(1e-3,), references=("none",))),
        "info_gathering": (run_info_gathering, InfoGatheringConfig(world=TINY_WORLD, trials=1, robot_iterations=3,
                                                                   report_every=3, sims_per_iteration=2,
                                                                   scenarios=("none",))),
        "budget": (run_budget, BudgetConfig(experiments=("chain",), budgets=(1.0,), planned=False,
                                            chain=ChainBudgetConfig(trials=2, iterations=3, channels=("perfect",),
                                                                    references=()),
                                            gap=GapConfig(sizes=((3, 2),), tables=2, dual_iterations=2))),
    }


@pytest.mark.parametrize("experiment", ["chain_game", "info_gathering", "budget"])
def test_each_experiment_writes_results_last_through_the_shared_tail(experiment, tmp_path, monkeypatch):
    """Every experiment's run function ends in the shared tail: killed while writing its outputs,
    the folder holds no results.json; run again, it finishes with results.json = the returned
    results; the machine record keeps its keys (in order)."""
    import importlib

    from torchcomm.experiment.logging import read_results

    torch.set_num_threads(1)
    mod = importlib.import_module(f"torchcomm.experiment.{experiment}.run")
    run, cfg = _tiny_runs()[experiment]
    real = mod.write_outputs

    def killed(results, out, **kw):
        (Path(out) / "partial_report.md").write_text("half")
        raise KeyboardInterrupt

    monkeypatch.setattr(mod, "write_outputs", killed)
    out = tmp_path / experiment
    with pytest.raises(KeyboardInterrupt):
        run(cfg, out=out, progress=False, run_name="tail")
    assert (out / "config.json").exists() and not (out / "results.json").exists()
    monkeypatch.setattr(mod, "write_outputs", real)
    res = run(cfg, out=out, progress=False, run_name="tail")
    assert read_results(out) == _jsonable(res.to_dict())
    base = ["torch", "device", "threads", "cpu_count", "platform", "python"]
    want = {"chain_game": base, "info_gathering": base + ["processor"],
            "budget": ["torch", "threads", "cpu_count", "platform", "python", "loadavg_start", "loadavg_end"]}
    assert list(res.environment) == want[experiment]


def test_write_run_outputs_shared_order_results_last(tmp_path):
    """The shared writer of every experiment's report: tables, figures, TensorBoard, results.json
    last; a writer killed on the way (here: TensorBoard raises) leaves no results.json, and a stale
    one from an earlier run is gone before anything else is written."""
    import dataclasses

    from torchcomm.experiment.outputs import write_run_outputs

    @dataclasses.dataclass(frozen=True)
    class Toy:
        seed: int = 0

    calls = []

    def figs():
        calls.append("figures")
        return {}

    def tb_fail(out, f):
        assert not (out / "results.json").exists() and (out / "t.md").exists() and (out / "r.csv").exists()
        raise RuntimeError("killed")

    out = tmp_path / "run"
    out.mkdir()
    (out / "results.json").write_text("{}")  # stale
    with pytest.raises(RuntimeError, match="killed"):
        write_run_outputs(out, Toy(), "toy", "toy", {"a": 1}, texts={"t.md": "x"}, csvs={"r.csv": [{"k": 1}]},
                          make_figures=figs, tensorboard=tb_fail)
    assert not (out / "results.json").exists() and calls == ["figures"]
    calls.clear()
    write_run_outputs(out, Toy(), "toy", "toy", {"a": 1}, make_figures=figs, figures=False)
    assert calls == [] and json.loads((out / "results.json").read_text()) == {"a": 1}
