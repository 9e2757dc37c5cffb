"""Information-gathering experiment: calibration, results schema, resume, script and notebook
end to end, all at tiny size."""

import dataclasses
import json
import os
from pathlib import Path

import pytest
import torch

from torchcomm.experiment import config as C
from torchcomm.experiment.runtime import subseed
from torchcomm.experiment.info_gathering import (
    ALL_SCENARIOS,
    REFERENCES,
    SCENARIOS,
    TINY_WORLD,
    InfoGatheringConfig,
    InfoGatheringResults,
    TrialBatch,
    calibrate,
    load_worlds,
    run_info_gathering,
    run_scenario,
    trial_rates,
)

ROOT = Path(__file__).resolve().parents[1]
#: the tiny run of the θ-rule tests: ``belief="particles"`` pinned (the default until session 17; its θ is
#: calibrated, which these tests check — the default's own numbers are the equality fixture's)
TINY = dict(world=TINY_WORLD, trials=2, robot_iterations=12, report_every=6, sims_per_iteration=4, max_depth=6,
            calibration_trials=2, calibration_grid=3, calibration_rounds=2, belief="particles")


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ig")
    cfg = InfoGatheringConfig(**TINY)
    return cfg, run_info_gathering(cfg, out=out, progress=False), out


def test_counts_map_to_lock_step_iterations():
    cfg = InfoGatheringConfig()
    assert cfg.iterations == 50 and cfg.counts == list(range(50, 401, 50))
    assert cfg.count_iterations == [7, 13, 19, 25, 32, 38, 44, 50]


def test_calibration_hits_target_rate():
    # 20 lock-step iterations: the first-contact requests alone are 5% of the traffic; the bracket
    # reaches 1e-2 so that the target lies inside it on these calibration worlds
    cfg = InfoGatheringConfig(**{**TINY, "calibration_grid": 4, "robot_iterations": 60, "protocol": "worlds",
                                 "calibration_trials": 3, "theta_range": (1e-7, 1e-2)})
    worlds = load_worlds(cfg, cfg.calibration_seeds(), None)
    assert len(worlds) == 3 and not set(cfg.calibration_seeds()) & set(cfg.world_seeds())
    cal = calibrate(cfg, "greedy", worlds)
    assert cfg.theta_range[0] < cal["theta"] < cfg.theta_range[1]
    assert len(cal["history"]) == 8
    rates = [r for _, r in sorted(cal["history"])]
    assert rates[0] > cfg.target_rate > rates[-1]
    assert abs(cal["verified_rate"] - cfg.target_rate) <= 0.05
    # the verification is an ordinary run of the calibrated θ on the calibration worlds
    _, res, _, _ = run_scenario(cfg, TrialBatch(worlds, 1, torch.float32, torch.device("cpu")), "greedy", cal["theta"],
                        cfg.calibration_policy_seed("greedy", cfg.calibration_rounds),
                        search_seed=cfg.calibration_search_seed("greedy"))
    assert float(trial_rates(res).mean()) == pytest.approx(cal["verified_rate"])


def test_calibration_seeds_disjoint_and_results_schema(tiny_run):
    cfg, res, out = tiny_run
    d = json.loads((out / "results.json").read_text())
    assert set(d["scenarios"]) == set(ALL_SCENARIOS) and cfg.protocol == "paper"
    R = cfg.robots
    for name, s in d["scenarios"].items():
        assert len(s["reward_percent_mean"]) == len(s["reward_percent_std"]) == len(cfg.counts)
        assert all(0.0 <= x <= 100.0 for x in s["reward_percent_mean"])
        if name in REFERENCES:
            assert s["comm_rate"] is None and s["theta"] is None
            continue
        assert 0.0 <= s["comm_rate"] <= 1.0
        assert len(s["request_rates"]) == R and all(len(r) == R for r in s["request_rates"])
        assert all(s["request_rates"][i][i] == 0.0 for i in range(R))
        assert ("theta" in s) and ((s["theta"] is not None) == (name in ("planned", "greedy")))
    assert d["scenarios"]["all-to-all"]["comm_rate"] == 1.0 and d["scenarios"]["none"]["comm_rate"] == 0.0
    for p in ("planned", "greedy"):  # paper protocol: the same world, other planner seeds
        cal = d["calibration"][p]
        assert cal["calibration_seeds"] == [cfg.paper_seed] and cal["trials"] == cfg.calibration_trials
        # hashed sub-seeds: the calibration's streams are not the evaluation's
        assert cal["evaluation_planner_seed"] == cfg.search_seed() == subseed(cfg.seed, "search")
        assert cal["calibration_search_seed"] == subseed(cfg.seed, "calibration", p, "search") != cfg.search_seed()
        assert cal["calibration_planner_seeds"] == [subseed(cfg.seed, "calibration", p, "round", r)
                                                    for r in range(cfg.calibration_rounds + 1)]
        assert not {cfg.policy_seed(s) for s in SCENARIOS} & set(cal["calibration_planner_seeds"])
    assert d["counts"] == [6, 12] and d["count_iterations"] == [2, 4]
    assert "breakdown_s" in d["timing"] and "tree_search" in d["timing"]["breakdown_s"]
    again = InfoGatheringResults.load(out)
    assert again.config == cfg and again.table() == res.table()
    for f in ("config.json", "results.md", "reward.png", "paths.png", "requests_planned.png"):
        assert (out / f).is_file(), f
    assert "| 6 (2) |" in (out / "results.md").read_text()


def test_tensorboard_curves_and_hparams_in_same_run(tiny_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg, _, out = tiny_run
    runs = sorted(p.name for p in (out / "tb").iterdir())
    assert "planned" in runs and "summary" in runs
    acc = EventAccumulator(str(out / "tb" / "planned"))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert "reward/percent" in tags and "comm/rate" in tags
    steps = [e.step for e in acc.Scalars("reward/percent")]
    assert steps == [cfg.robots * (n + 1) for n in range(cfg.iterations)]  # robot-iterations
    plugins = acc.PluginTagToContent("hparams")
    assert "_hparams_/session_start_info" in plugins
    assert len([p for p in (out / "tb" / "planned").iterdir()]) == 1  # no sub-run folder


def test_resume_reuses_finished_scenarios(tiny_run):
    cfg, res, out = tiny_run
    again = run_info_gathering(cfg, out=out, progress=False)
    assert again.table() == res.table()
    assert again.timing["breakdown_s"]["calibration"] == res.timing["breakdown_s"]["calibration"]


def test_same_numbers_from_api_and_repeat():
    cfg = InfoGatheringConfig(**{**TINY, "scenarios": ("random", "none")})
    a = run_info_gathering(cfg, progress=False)
    b = run_info_gathering(cfg, progress=False)
    assert a.table() == b.table()


def test_script_end_to_end(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("ig_script", ROOT / "scripts" / "info_gathering.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    cfgfile = tmp_path / "cfg.json"
    C.save_config(InfoGatheringConfig(**TINY), cfgfile)
    rc = script.main(["--out", str(tmp_path / "run"), "--config", str(cfgfile), "--trials", "2",
                      "--scenarios", "all-to-all,random,none", "--seed", "3", "--set", "sims_per_iteration=3",
                      "--no-progress", "--quiet"])
    assert rc == 0
    d = json.loads((tmp_path / "run" / "results.json").read_text())
    assert list(d["scenarios"]) == ["all-to-all", "random", "none"]
    assert d["config"]["seed"] == 3 and d["config"]["sims_per_iteration"] == 3
    with pytest.raises(SystemExit):
        script.main(["--set", "no_such_key=1", "--print-config"])


def test_notebook_executes(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "notebooks" / "info_gathering.ipynb", as_version=4)
    env = {"IG_SIZE": "tiny", "IG_RESULTS": str(tmp_path / "missing"), "IG_OUT": str(tmp_path / "nb")}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                                resources={"metadata": {"path": str(ROOT / "notebooks")}}).execute()
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "claims evaluated" in outputs
    assert (tmp_path / "nb" / "results.json").is_file()


def test_paper_protocol_references_match_direct_calls(tiny_run):
    # one world (paper_seed) shared by every trial; the reference rows are flat and equal the
    # centralised module called directly on that world; overlap is that world's, per trial
    from sims.info_world import make_world
    from torchcomm.centralised import centralised, independent
    from torchcomm.mcts import Graph

    cfg, res, out = tiny_run
    w = make_world(cfg.world, cfg.paper_seed)
    g = Graph(w.succ, w.edge_len, w.vertex_cover)
    for name, fn in (("centralised", centralised), ("independent", independent)):
        ref = fn(g, w.starts[None], w.budget, w.weights[None], beam_width=cfg.reference_beam_width,
                 max_depth=cfg.depth)
        row = res.scenarios[name]
        assert row.reward_percent_final_by_trial == pytest.approx([100 * float(ref.reward)] * cfg.trials, abs=1e-4)
        assert len(set(row.reward_percent_curve_mean)) == 1
        assert row.example_paths == [[v for v in p if v >= 0] for p in ref.paths[0].tolist()]
    ov = torch.tensor(res.overlap)
    assert ov.shape == (cfg.trials, cfg.robots, cfg.robots) and torch.equal(ov[0], ov[-1])
    st = res.claims["strength"]
    c = torch.tensor(res.scenarios["centralised"].reward_percent_final_by_trial)
    a = torch.tensor(res.scenarios["all-to-all"].reward_percent_final_by_trial)
    assert st["all-to-all_over_centralised"]["mean"] == pytest.approx(float((a / c).mean()))
    assert "none_solo_ratio" in st and 0 < st["none_solo_ratio"]["mean"] <= 1.5
    assert res.claims["references"]["beam_width"] == cfg.reference_beam_width
    assert set(res.claims["references"]["convergence"]) == set(REFERENCES)
    assert "centralised" in res.table().splitlines()[0] and "| comm rate |" in res.table()


def test_worlds_protocol_per_trial_worlds_and_solo_ratio():
    # one world per trial (seeds seed + t); the references are per world; none's solo ratio
    # is recomputed from the per-robot plans by a loop over robots and trials
    from sims.info_world import make_world
    from torchcomm.centralised import independent
    from torchcomm.experiment import info_gathering as ig
    from torchcomm.mcts import Graph

    cfg = InfoGatheringConfig(**{**TINY, "protocol": "worlds", "trials": 2, "reference_check": False,
                                 "scenarios": ("none", "independent")})
    batch = TrialBatch(load_worlds(cfg, cfg.world_seeds(), None), 1, torch.float32, torch.device("cpu"))
    assert not batch.shared and batch.offset == [0, batch.graph.succ.shape[0] // 2]
    reward, res, planner, _ = run_scenario(cfg, batch, "none", None, 7)
    solo = ig.plan_solo(planner, res.final.q, batch.weights)
    refs = ig.run_references(cfg, batch)
    for e, seed in enumerate(cfg.world_seeds()):
        w = make_world(cfg.world, seed)
        ref = independent(Graph(w.succ, w.edge_len, w.vertex_cover), w.starts[None], w.budget, w.weights[None],
                          beam_width=cfg.reference_beam_width, max_depth=cfg.depth)
        assert refs["solo_fraction"][e] == pytest.approx(ref.solo[0].tolist(), abs=1e-6)
        plans = planner.plans(res.final.q)[e]
        for i in range(cfg.robots):  # loop reference of one robot's plan value alone
            vs = [v - batch.offset[e] for v in plans[i].tolist() if v >= 0]
            disks = set()
            for v in vs:
                disks |= set(w.vertex_cover[v].nonzero().flatten().tolist())
            val = sum(float(w.weights[d]) for d in disks) / float(w.weights.sum())
            assert float(solo[e, i]) == pytest.approx(val, abs=1e-6)
    scen = {"independent": ig.ScenarioResult.from_dict(refs["scenarios"]["independent"])}
    st = ig.strength_measures(cfg, scen, {"none": solo.tolist()}, refs["solo_fraction"])
    ratio = (solo / torch.tensor(refs["solo_fraction"], dtype=torch.float64)).mean()
    assert st["none_solo_ratio"]["mean"] == pytest.approx(float(ratio))


def test_protocol_config_checks():
    with pytest.raises(C.ConfigError, match="protocol"):
        C.apply_overrides(InfoGatheringConfig(), ["protocol=fig3"])
    with pytest.raises(C.ConfigError, match="scenarios"):
        C.apply_overrides(InfoGatheringConfig(), ["scenarios=all-to-all,oracle"])
    cfg = InfoGatheringConfig()
    assert cfg.protocol == "paper" and cfg.scenarios == ALL_SCENARIOS and cfg.world_seeds() == [cfg.paper_seed]
    w = C.apply_overrides(cfg, ["protocol=worlds", "trials=3"])
    assert w.world_seeds() == [subseed(0, "world", t) for t in range(3)] and w.scenario.endswith("_worlds")
    # a chunk of trials 1.. holds the whole run's worlds 1..; the paper world is the environment's identity
    assert dataclasses.replace(w, trials=2, trial_offset=1).world_seeds() == w.world_seeds()[1:]
    assert dataclasses.replace(cfg, trial_offset=5).world_seeds() == [cfg.paper_seed]
    # a scenario's policy stream is keyed by its name, the batched streams by the first trial
    assert cfg.policy_seed("random") == subseed(cfg.seed, "policy", "random") != cfg.policy_seed("planned")
    assert dataclasses.replace(cfg, trial_offset=2).search_seed() == subseed(cfg.seed, "search", "offset", 2)
    with pytest.raises(C.ConfigError, match="trial_offset"):
        InfoGatheringConfig(trial_offset=-1)
    assert C.apply_overrides(cfg, ["world.budget=120"]).depth == 20 and C.apply_overrides(cfg, ["world.budget=60"]).depth == 10


def test_run_folder_refuses_edited_records_other_configs_and_damaged_worlds(tiny_run, tmp_path):
    """The shared runtime guards the run folder: nothing edited, foreign or truncated is merged."""
    import shutil

    from torchcomm.experiment.errors import RecordError, RunFolderError

    cfg, res, out = tiny_run
    run = tmp_path / "copy"
    shutil.copytree(out, run)
    # an edited checkpoint (a planned reward "improved" by hand) is an error naming the file
    rec = run / "partial" / "scenario_none.json"
    d = json.loads(rec.read_text())
    d["payload"]["reward_percent_mean"] = [99.0] * len(d["payload"]["reward_percent_mean"])
    rec.write_text(json.dumps(d))
    with pytest.raises(RecordError, match="scenario_none.json"):
        run_info_gathering(cfg, out=run, progress=False)
    assert not (run / "results.json").exists()  # a failed resume never looks finished
    # another config is refused before anything is written
    before = sorted(p.name for p in run.rglob("*"))
    with pytest.raises(RunFolderError, match="another config"):
        run_info_gathering(InfoGatheringConfig(**{**TINY, "trials": 3}), out=run, progress=False)
    assert sorted(p.name for p in run.rglob("*")) == before
    # a truncated cached world names its file
    run2 = tmp_path / "copy2"
    shutil.copytree(out, run2)
    world = next((run2 / "worlds").glob("world_*.pt"))
    world.write_bytes(world.read_bytes()[:100])
    with pytest.raises(RecordError, match=world.name):
        run_info_gathering(cfg, out=run2, progress=False)


def test_report_every_beyond_the_run_is_a_config_error():
    with pytest.raises(C.ConfigError, match="report_every"):
        InfoGatheringConfig(robot_iterations=16, report_every=50)


# ----------------------------------------------------------------------------- issue #9: σ calibration


def test_measurement_changes_no_decision_and_counts_every_reply():
    """planned / greedy inside MeasuredPolicy and the first-action counter: the same rewards,
    requests and deliveries bit for bit; every delivered off-diagonal reply but the last
    iteration's is measured; the first-action counter sees every off-diagonal pair-iteration."""
    cfg = InfoGatheringConfig(**TINY)
    batch = TrialBatch(load_worlds(cfg, cfg.world_seeds(), None), 1, torch.float32, torch.device("cpu"), trials=cfg.trials)
    R = cfg.robots
    off = ~torch.eye(R, dtype=torch.bool)
    for name, theta in (("planned", 3e-5), ("greedy", 3e-5)):
        r0, res0, _, _ = run_scenario(cfg, batch, name, theta, 11)
        m = {}
        r1, res1, _, _ = run_scenario(cfg, batch, name, theta, 11, measure=m)
        assert torch.equal(r0, r1) and torch.equal(res0.requests, res1.requests)
        assert torch.equal(res0.delivered, res1.delivered) and torch.equal(res0.final.q, res1.final.q)
        sc = m["sigma_calibration"]
        assert sc["n"] == int((res1.delivered[:-1] & off).sum()) > 0
        assert sum(b["n"] for b in sc["by_tau"]) == sc["n"]
        for k in ("z_std", "coverage_1sigma", "share_sigma0_e_nonzero", "by_tau", "sums"):
            assert k in sc
        assert sc["first_action"]["n_pair_iterations"] == cfg.iterations * cfg.trials * R * (R - 1)
        if name == "greedy":
            assert sc["first_action"]["n_differ"] == 0  # T = 1: nothing to differ from


def test_first_action_counter_matches_loop():
    """FirstActionProbe against a per-pair loop of the T = 1 DP on the table's first row."""
    from torchcomm.comm import Decision
    from torchcomm.experiment.info_gathering import FirstActionProbe
    from torchcomm.schedule import plan

    g = torch.Generator().manual_seed(3)
    E, R, T, theta = 2, 3, 3, 0.5
    sig = torch.rand(E, R, R, T, T + 1, generator=g)
    sig[..., 0] = 0
    sched, _ = plan(sig, theta)

    class Fixed:
        horizon = T

        def init(self, views):
            return None

        def decide(self, state, views, *ctx, betas=1.0, generator=None):
            return Decision(sched[..., 0], sig, sched, None, None)

        def observe(self, *a):
            return None

    p = FirstActionProbe(Fixed(), theta)
    p.decide(None, torch.zeros(E, R, R, 2))
    differ = 0
    for e in range(E):
        for i in range(R):
            for j in range(R):
                if i != j:
                    s1, _ = plan(sig[e, i, j, :1, :2], theta)
                    differ += int(bool(s1[0]) != bool(sched[e, i, j, 0]))
    assert p.record() == {"n_differ": differ, "n_pair_iterations": E * R * (R - 1), "rate": differ / (E * R * (R - 1))}


def test_results_carry_sigma_calibration_figure_and_tensorboard(tiny_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg, res, out = tiny_run
    d = json.loads((out / "results.json").read_text())
    for s, row in d["scenarios"].items():
        sc = row["sigma_calibration"]
        if s in ("planned", "greedy"):
            assert sc["n"] > 0 and set(sc) >= {"z_std", "coverage_1sigma", "n", "by_tau", "share_sigma0_e_nonzero"}
            assert f"{s}_sigma_calibrated" in d["claims"]
        else:
            assert sc is None
    assert "planned_first_action_differs_from_greedy" in d["claims"]
    assert (out / "calibration.png").is_file() and "Calibration of σ" in (out / "results.md").read_text()
    acc = EventAccumulator(str(out / "tb" / "planned"))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert "calibration/coverage_1sigma" in tags and "calibration/z_std_by_tau" in tags


@pytest.mark.parametrize("belief", ["calibrated", "calibrated_no_prior", "calibrated_v1"])
def test_calibrated_belief_variant_runs_and_is_measured(belief):
    """The config field selects issue #9's belief: CalibratedPlanner (no first-contact rule),
    its θ bracket is calibrated_theta_range, and its replies are measured too."""
    from torchcomm.experiment.info_gathering import make_scenario_policy
    from torchcomm.staleness import CalibratedPlanner

    cfg = InfoGatheringConfig(**{**TINY, "belief": belief, "scenarios": ("planned",), "planned_theta": 1e-3})
    assert cfg.theta_bracket == cfg.calibrated_theta_range
    batch = TrialBatch(load_worlds(cfg, cfg.world_seeds(), None), 1, torch.float32, torch.device("cpu"), trials=cfg.trials)
    from torchcomm.decmcts import TrialCoverage

    pol = make_scenario_policy("planned", cfg, TrialCoverage(batch.weights), 1e-3, batch)
    assert isinstance(pol, CalibratedPlanner) and pol.use_prior == (belief != "calibrated_no_prior")
    assert pol.staleness == ("hazard" if belief == "calibrated_v1" else "curve")
    res = run_info_gathering(cfg, progress=False)
    sc = res.scenarios["planned"].sigma_calibration
    assert sc is not None and sc["n"] == sum(b["n"] for b in sc["by_tau"])


def test_budgeted_belief_needs_no_theta_and_records_its_first_actions():
    """A budget belief (issue #9, ``budget_share`` rows): no θ calibration, θ recorded as None,
    the budget is the config's target_rate, and the first-action claim reads the budget plan's
    own record (the θ-rule probe sees no schedule)."""
    from torchcomm.decmcts import TrialCoverage
    from torchcomm.experiment.info_gathering.policies import make_scenario_policy
    from torchcomm.experiment.info_gathering.worlds import TrialBatch, load_worlds

    belief = "calibrated_budget_first_contact"
    cfg = InfoGatheringConfig(**{**TINY, "belief": belief, "scenarios": ("random", "planned", "greedy"),
                                 "target_rate": 0.3})
    assert cfg.budgeted_belief and not InfoGatheringConfig(**TINY).budgeted_belief
    batch = TrialBatch(load_worlds(cfg, cfg.world_seeds(), None), 1, torch.float32, torch.device("cpu"),
                       trials=cfg.trials)
    pol = make_scenario_policy("planned", cfg, TrialCoverage(batch.weights), None, batch)
    assert pol.budget_share == 0.3 and pol.theta == float("inf")
    res = run_info_gathering(cfg, progress=False)
    assert "planned" not in res.calibration and "greedy" not in res.calibration
    for s in ("planned", "greedy"):
        sc = res.scenarios[s]
        assert sc.theta is None
        fa = sc.sigma_calibration["first_action"]
        assert fa["source"] == "budget plan" and fa["n_pair_iterations"] > 0
        assert fa == {**sc.sigma_calibration["planner"]["budget_first_action"], "source": "budget plan"}
    assert res.scenarios["greedy"].sigma_calibration["first_action"]["n_differ"] == 0  # T = 1: nothing to differ
    # a front-loaded budget spreads over this run's iterations (the variant row's 50 is the default run's)
    early = InfoGatheringConfig(**{**TINY, "belief": "calibrated_budget_first_contact_early"})
    pol = make_scenario_policy("planned", early, TrialCoverage(batch.weights), None, batch)
    assert early.iterations != 50 and pol.budget_iterations == early.iterations


def test_belief_config_checks():
    with pytest.raises(C.ConfigError, match="belief"):
        InfoGatheringConfig(belief="oracle")
    with pytest.raises(C.ConfigError, match="calibrated_theta_range"):
        InfoGatheringConfig(calibrated_theta_range=(1.0, 0.1))
    assert InfoGatheringConfig(belief="particles").theta_bracket == InfoGatheringConfig().theta_range
    assert InfoGatheringConfig().theta_bracket == InfoGatheringConfig().calibrated_theta_range  # the default is calibrated


def test_sweep_merge_sums_sigma_calibration(tiny_run):
    """Two chunks merge: the calibration sums add and the summary is that of the sums."""
    from torchcomm.experiment.info_gathering import merge_info_gathering

    cfg, res, out = tiny_run
    d = json.loads((out / "results.json").read_text())
    merged = merge_info_gathering([d, d], [cfg.trials, cfg.trials], dataclasses.replace(cfg, trials=2 * cfg.trials))
    for s in ("planned", "greedy"):
        a, m = d["scenarios"][s]["sigma_calibration"], merged["scenarios"][s]["sigma_calibration"]
        assert m["n"] == 2 * a["n"] and m["z_std"] == pytest.approx(a["z_std"])
        assert m["coverage_1sigma"] == pytest.approx(a["coverage_1sigma"])
        assert m["first_action"]["n_pair_iterations"] == 2 * a["first_action"]["n_pair_iterations"]
    assert merged["scenarios"]["none"]["sigma_calibration"] is None
    assert merged["claims"]["planned_sigma_calibrated"]["n"] == 2 * d["scenarios"]["planned"]["sigma_calibration"]["n"]


def test_calibration_report_tables_read_run_folders(tiny_run):
    """scripts/calibration_info.py --ig-report: one claims row per folder, paired with random."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("calib_script", ROOT / "scripts" / "calibration_info.py")
    script = importlib.util.module_from_spec(spec)
    import sys

    sys.modules["calib_script"] = script  # its dataclasses need their module registered
    try:
        spec.loader.exec_module(script)
    finally:
        sys.modules.pop("calib_script", None)
    cfg, res, out = tiny_run
    text = script.ig_tables([out])
    row = next(line for line in text.splitlines() if line.startswith("| particles |"))
    d = res.claims["paired_differences_points"]["planned - random"]
    assert f"{d['mean'][-1]:+.2f} ± {d['se'][-1]:.2f}" in row
    assert "| random p = 0.2 |" in text


# ----------------------------------------------------------------------------- the package (issue #10)


def _equality():
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import experiment_equality as EQ

    return EQ


#: the information-gathering equality fixture as it was before ``reinit="carry_keep"`` became the
#: default (session 16): a byte-identical copy of tests/data/equality_info_gathering.json at commit
#: 4ef524e, every case recorded under ``reinit="carry"`` (the single module's numbers, hashed seeds)
CARRY_FIXTURE = ROOT / "tests" / "data" / "equality_info_gathering_carry.json"
#: the fixture as it was before the default belief became ``NEW_DEFAULT`` (session 17, issue #9
#: deliver 4, docs/default_belief.md): a byte-identical copy of tests/data/equality_info_gathering.json
#: at commit ea15dd8, every case recorded under ``belief="particles"`` and ``reinit="carry_keep"``
PARTICLES_FIXTURE = ROOT / "tests" / "data" / "equality_info_gathering_particles.json"
#: the default belief since session 17 (chosen by measurement: docs/default_belief.md)
NEW_DEFAULT = "calibrated_budget_stale_first_learned"


@pytest.mark.parametrize("case", ["tiny", "tiny_calibrated_worlds", "paper"])
def test_numbers_equal_the_recording(case):
    """Issue #10 "same config -> same numbers": the package reproduces the numbers recorded in
    tests/data/equality_info_gathering.json (everything but wall times and machine). ``paper`` is
    the default config reduced (R = 8, V = 1000, every scenario and reference, θ calibrated for the
    θ-rule beliefs); its worlds-protocol twin is compared by `python tests/experiment_equality.py
    compare info_gathering`. The fixture was re-recorded on purpose twice (``python
    tests/experiment_equality.py record info_gathering``): when the default became
    ``reinit="carry_keep"`` (session 16) and when it became ``belief=NEW_DEFAULT`` (session 17); that
    only the default moved is
    :func:`test_reinit_carry_reproduces_the_numbers_before_the_default_changed` and
    :func:`test_belief_particles_reproduces_the_numbers_before_the_default_belief_changed`."""
    EQ = _equality()
    got = EQ.run_case("info_gathering", case)
    want = EQ.recorded("info_gathering")[case]
    assert want["config"]["reinit"] == "carry_keep"
    assert want["config"]["belief"] == (NEW_DEFAULT if case != "tiny_calibrated_worlds" else "calibrated")
    assert EQ.close(got, want) == []
    assert C.config_hash(EQ.info_cases()[case]) == C.config_hash(C.from_dict(InfoGatheringConfig, want["config"]))


@pytest.mark.parametrize("case", ["tiny", "paper"])
def test_reinit_carry_reproduces_the_numbers_before_the_default_changed(case):
    """Only the default moved (session 16): the cases with ``--set reinit=carry`` (and, since
    session 17, ``--set belief=particles``) give exactly the numbers recorded before, under the old
    default (:data:`CARRY_FIXTURE`: the single module's numbers, re-recorded only for the seed
    scheme). The worlds-protocol and calibrated twins are compared the same way by the command in
    docs/info_gathering_strength.md, session 16."""
    EQ = _equality()
    want = json.loads(CARRY_FIXTURE.read_text())[case]
    assert want["config"]["reinit"] == "carry" and want["config"]["belief"] == "particles"
    cfg = C.apply_overrides(EQ.info_cases()[case], ["reinit=carry", "belief=particles"])
    torch.set_num_threads(1)
    got = EQ.numbers(run_info_gathering(cfg, progress=False, run_name=f"equality_info_gathering_{case}").to_dict())
    assert EQ.close(got, want) == []
    assert C.config_hash(cfg) == C.config_hash(C.from_dict(InfoGatheringConfig, want["config"]))
    if case == "paper":  # the reinit default did move these numbers (the session-16 re-recording was needed)
        now = json.loads(PARTICLES_FIXTURE.read_text())[case]
        assert now["scenarios"]["all-to-all"]["reward_percent_by_trial"] != want["scenarios"]["all-to-all"]["reward_percent_by_trial"]


@pytest.mark.parametrize("case", ["tiny", "paper"])
def test_belief_particles_reproduces_the_numbers_before_the_default_belief_changed(case):
    """Only the default belief moved (session 17): the cases with ``--set belief=particles`` give
    exactly the numbers recorded before (:data:`PARTICLES_FIXTURE`, the fixture of session 16 kept
    byte-identical), the belief-independent scenarios (all-to-all, random, none, the references)
    are the same under the new default, and ``planned`` did change (the re-recording was needed)."""
    EQ = _equality()
    want = json.loads(PARTICLES_FIXTURE.read_text())[case]
    assert want["config"]["belief"] == "particles" and want["config"]["reinit"] == "carry_keep"
    cfg = C.apply_overrides(EQ.info_cases()[case], ["belief=particles"])
    torch.set_num_threads(1)
    got = EQ.numbers(run_info_gathering(cfg, progress=False, run_name=f"equality_info_gathering_{case}").to_dict())
    assert EQ.close(got, want) == []
    assert C.config_hash(cfg) == C.config_hash(C.from_dict(InfoGatheringConfig, want["config"]))
    now = EQ.recorded("info_gathering")[case]
    for s in ("all-to-all", "random", "none") + REFERENCES:
        assert now["scenarios"][s]["reward_percent_by_trial"] == want["scenarios"][s]["reward_percent_by_trial"], s
    assert now["scenarios"]["planned"]["reward_percent_by_trial"] != want["scenarios"]["planned"]["reward_percent_by_trial"]


def test_default_config_hash():
    """The default config's hash moved twice, on purpose: with ``reinit="carry_keep"`` (session 16)
    and with ``belief=NEW_DEFAULT`` (session 17, docs/default_belief.md). ``belief=particles`` is the
    config of every run folder written in session 16 (hash de00da82), ``reinit=carry`` and
    ``belief=particles`` that of every folder written before (c440c3e0, the hash recorded before the
    package split); such folders resume only under those overrides and are refused otherwise."""
    cfg = InfoGatheringConfig()
    assert cfg.belief == NEW_DEFAULT and cfg.reinit == "carry_keep"
    assert C.config_hash(cfg) == "cfe61f45"
    assert C.config_hash(C.apply_overrides(cfg, ["belief=particles"])) == "de00da82"
    assert C.config_hash(C.apply_overrides(cfg, ["reinit=carry", "belief=particles"])) == "c440c3e0"


def test_old_default_run_folder_is_refused_under_the_new_default(tmp_path):
    """A run folder written under the old default (``reinit="carry"``) does not resume silently as
    ``carry_keep``: refused before anything is written, the message naming ``reinit``; it
    resumes with ``--set reinit=carry``."""
    from torchcomm.experiment.errors import RunFolderError
    from torchcomm.experiment.runtime import open_run

    old = C.apply_overrides(InfoGatheringConfig(**TINY), ["reinit=carry"])
    with open_run(tmp_path / "run", "info_gathering", old) as run:
        run.write_record("part_0", {"x": 1})
    before = sorted(p.name for p in (tmp_path / "run").rglob("*"))
    with pytest.raises(RunFolderError, match="reinit: 'carry' -> 'carry_keep'"):
        open_run(tmp_path / "run", "info_gathering", InfoGatheringConfig(**TINY)).open()
    assert sorted(p.name for p in (tmp_path / "run").rglob("*")) == before
    with open_run(tmp_path / "run", "info_gathering", old) as run:
        assert run.records()["part_0"] == {"x": 1}


def test_session16_run_folder_is_refused_under_the_new_default_belief(tmp_path, capsys):
    """A run folder written under the session-16 default (``belief="particles"``) does not resume
    silently under the new default belief: refused before anything is written (the message names
    ``belief``, old -> new); it resumes with ``--set belief=particles``. Through the script too:
    exit status 2 and the message on stderr."""
    import importlib.util

    from torchcomm.experiment.errors import RunFolderError
    from torchcomm.experiment.runtime import open_run

    tiny = {k: v for k, v in TINY.items() if k != "belief"}
    new = InfoGatheringConfig(**tiny)
    assert new.belief == NEW_DEFAULT
    old = C.apply_overrides(new, ["belief=particles"])
    with open_run(tmp_path / "run", "info_gathering", old) as run:
        run.write_record("part_0", {"x": 1})
    before = sorted(p.name for p in (tmp_path / "run").rglob("*"))
    with pytest.raises(RunFolderError, match=f"belief: 'particles' -> '{NEW_DEFAULT}'"):
        open_run(tmp_path / "run", "info_gathering", new).open()
    assert sorted(p.name for p in (tmp_path / "run").rglob("*")) == before
    with open_run(tmp_path / "run", "info_gathering", old) as run:
        assert run.records()["part_0"] == {"x": 1}
    # the script: a folder of the old default is refused under the new default's config (exit 2)
    spec = importlib.util.spec_from_file_location("ig_script_belief", ROOT / "scripts" / "info_gathering.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    cfgfile = tmp_path / "tiny.json"
    C.save_config(new, cfgfile)
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        script.main(["--config", str(cfgfile), "--out", str(tmp_path / "run"), "--no-progress", "--quiet"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and f"belief: 'particles' -> '{NEW_DEFAULT}'" in err, err
    assert sorted(q.name for q in (tmp_path / "run").rglob("*")) == before


#: every public name the single module torchcomm/experiment/info_gathering.py defined or imported
#: (commit 383b198), stdlib modules and torch aside
OLD_NAMES = (
    "EXPERIMENT SCENARIOS REFERENCES ALL_SCENARIOS PROTOCOLS TINY_WORLD CALIBRATION_OFFSET CALIBRATED_VARIANTS "
    "CALIBRATED_BELIEFS BELIEFS InfoGatheringConfig ScenarioResult InfoGatheringResults reachable_overlap "
    "prior_cover calibrate compute_claims CALIBRATION_TARGETS FIRST_ACTION_TARGET run_info_gathering "
    "plot_reward plot_paths write_outputs calibration_table make_policy CANDIDATES REINIT ROLLOUTS DecMCTS "
    "FirstContact TrialCoverage plan_reward stack_graphs Graph BetaConfig ConfigError read_file open_run "
    "CalibratedPlanner MeasuredPolicy calibration_record plot_calibration random_walk_cover run_team "
    "WorldConfig PAPER_SEED PAPER_WORLD").split()

#: its private names, kept as aliases until session 17 (issue #10: gone), and their public homes
OLD_PRIVATE = {
    "_corr": "correlations", "_ratio": "ratio_summary", "_strength": "strength_measures", "_within": "within",
    "_policy": "make_scenario_policy", "_FirstAction": "FirstActionProbe", "_Timed": "TimedPolicy",
    "_search_options": "search_options", "_references": "run_references", "_fmt": "fmt",
    "_calibrations": "calibrations", "_write_tensorboard": "write_tensorboard", "_environment": "environment_info",
    "_progress": "progress_bar", "_run_all": "run_all", "_run": "run_scenario", "_rates": "trial_rates",
    "_plan_solo": "plan_solo", "_scenario_result": "scenario_result", "_worlds": "load_worlds",
    "_Batch": "TrialBatch"}


def test_package_layout_and_old_names():
    """One package, one job per module (each < 400 lines); every old public name still importable
    (the old private aliases gone), the old sweep adapter gone; the registry finds the package (no BUILTIN entry)."""
    import torchcomm.experiment.info_gathering as IG
    from torchcomm.experiment import registry
    from torchcomm.experiment import sweep as S

    missing = [n for n in OLD_NAMES + list(OLD_PRIVATE.values()) + list(IG.__all__) if not hasattr(IG, n)]
    assert not missing
    assert not [n for n in OLD_PRIVATE if hasattr(IG, n)]  # the old private aliases are gone (issue #10)
    mods = [getattr(IG, m) for m in ("claims", "merge", "policies", "references", "report", "run", "scenario", "worlds")]
    assert not [(m.__name__, n) for m in mods for n in OLD_PRIVATE if hasattr(m, n)]
    assert not hasattr(IG.merge, "_merge_sigma_calibration") and not hasattr(IG.registration, "_experiment")
    assert IG.EXPERIMENT == "info_gathering"
    assert IG.merge_info_gathering is S.merge_info_gathering
    with pytest.raises(ImportError):  # the old adapter module is gone (session 16): the package is the one home
        import torchcomm.experiment._info_gathering_sweep  # noqa: F401
    assert registry.get_experiment("info_gathering") is IG.registration.EXPERIMENT
    assert IG.registration.EXPERIMENT.run.__module__ == "torchcomm.experiment.info_gathering.registration"
    assert "info_gathering" not in registry.BUILTIN and "info_gathering" in registry.experiments()
    pkg = Path(IG.__file__).parent
    assert sorted(p.stem for p in pkg.glob("*.py")) == [
        "__init__", "calibration", "claims", "config", "merge", "own_view", "plots", "policies", "references", "registration",
        "report", "results", "run", "scenario", "worlds"]
    sizes = {p.name: len(p.read_text().splitlines()) for p in pkg.glob("*.py")}
    assert max(sizes.values()) < 400, sizes


def test_planner_swapped_on_the_package_is_used(monkeypatch):
    """scripts/info_ablation.py passes a variant's Dec-MCTS keywords by setting the package's
    ``DecMCTS``: the runs must build their planners through it, as the single module did."""
    import torchcomm.experiment.info_gathering as IG

    calls = []
    original = IG.DecMCTS

    def planner(*a, **k):
        calls.append(k["sims_per_iteration"])
        return original(*a, **k)

    monkeypatch.setattr(IG, "DecMCTS", planner)
    cfg = InfoGatheringConfig(world=TINY_WORLD, trials=1, robot_iterations=3, report_every=3, sims_per_iteration=2,
                              scenarios=("none",))
    run_info_gathering(cfg, progress=False)
    assert calls == [2]
