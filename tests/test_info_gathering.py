"""Information-gathering experiment: calibration, results schema, resume, script and notebook
end to end, all at tiny size."""

import json
import os
from pathlib import Path

import pytest
import torch

from torchcomm.experiment import config as C
from torchcomm.experiment.info_gathering import (
    SCENARIOS,
    TINY_WORLD,
    InfoGatheringConfig,
    InfoGatheringResults,
    _Batch,
    _rates,
    _run,
    _worlds,
    calibrate,
    run_info_gathering,
)

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(world=TINY_WORLD, trials=2, robot_iterations=12, report_every=6, sims_per_iteration=4, max_depth=6,
            calibration_trials=2, calibration_grid=3, calibration_rounds=2)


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
    # 20 lock-step iterations: the first-contact requests alone are 5% of the traffic
    cfg = InfoGatheringConfig(**{**TINY, "calibration_grid": 4, "robot_iterations": 60})
    worlds = _worlds(cfg, [cfg.seed + 100000 + c for c in range(3)], None)
    cal = calibrate(cfg, "greedy", worlds)
    assert cfg.theta_range[0] < cal["theta"] < cfg.theta_range[1]
    assert len(cal["history"]) == 8
    rates = [r for _, r in sorted(cal["history"])]
    assert rates[0] > cfg.target_rate > rates[-1]
    assert abs(cal["verified_rate"] - cfg.target_rate) <= 0.05
    # the verification is an ordinary run of the calibrated θ on the calibration worlds
    _, res, _, _ = _run(cfg, _Batch(worlds, 1, torch.float32, torch.device("cpu")), "greedy", cal["theta"],
                        cfg.seed + 50000 + cfg.calibration_rounds)
    assert float(_rates(res).mean()) == pytest.approx(cal["verified_rate"])


def test_calibration_seeds_disjoint_and_results_schema(tiny_run):
    cfg, res, out = tiny_run
    d = json.loads((out / "results.json").read_text())
    assert set(d["scenarios"]) == set(SCENARIOS)
    R = cfg.robots
    for name, s in d["scenarios"].items():
        assert len(s["reward_percent_mean"]) == len(s["reward_percent_std"]) == len(cfg.counts)
        assert all(0.0 <= x <= 100.0 for x in s["reward_percent_mean"])
        assert 0.0 <= s["comm_rate"] <= 1.0
        assert len(s["request_rates"]) == R and all(len(r) == R for r in s["request_rates"])
        assert all(s["request_rates"][i][i] == 0.0 for i in range(R))
        assert ("theta" in s) and ((s["theta"] is not None) == (name in ("planned", "greedy")))
    assert d["scenarios"]["all-to-all"]["comm_rate"] == 1.0 and d["scenarios"]["none"]["comm_rate"] == 0.0
    for p in ("planned", "greedy"):
        assert set(d["calibration"][p]["calibration_seeds"]).isdisjoint(range(cfg.seed, cfg.seed + cfg.trials))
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
