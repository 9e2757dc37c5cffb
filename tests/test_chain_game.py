"""Chain-game experiment end to end at tiny size: files, numbers, TensorBoard, API == file == CLI,
progress bar, notebook."""

from __future__ import annotations

import importlib
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchcomm.experiment.chain_game import ChainGameConfig, ChainGameResults, claims, run_chain_game

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(trials=4, iterations=12, thetas=(0.0, 1e-3, 1e-1))
TINY_ARGS = ["--trials", "4", "--iterations", "12", "--thetas", "0,0.001,0.1"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    torch.set_num_threads(1)  # small tensors; also makes the CLI comparison bit-exact
    out = tmp_path_factory.mktemp("chain") / "run"
    return out, run_chain_game(ChainGameConfig(**TINY), out=out, progress=False)


def test_files_exist(run):
    out, res = run
    for f in ("config.json", "results.json", "results.csv", "requests.md", "utility.png", "requests.png",
              "requests_per_iteration.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    assert (out / "utility.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((out / "config.json").read_text())
    assert saved["run_name"] == res.run_name and saved["config"]["trials"] == 4
    assert res.run_name.startswith("chain_game_R4A4_")
    md = (out / "requests.md").read_text()
    assert "## planned_theta=0.001" in md and "| i \\ j | 0 | 1 | 2 | 3 |" in md
    assert not [p for p in out.rglob("*.tmp*")]


def test_numbers_consistent(run):
    _, res = run
    cfg = res.config
    R, I = cfg.robots, cfg.iterations
    assert [r.name for r in res.rows] == ["planned_theta=0", "planned_theta=0.001", "planned_theta=0.1",
                                          "all-to-all", "random_p=0.2", "none"]
    for r in res.rows:
        assert 0.0 <= r.comm_rate <= 1.0
        assert len(r.utility_mean) == len(r.utility_std) == len(r.requests_per_iteration) == I
        assert all(0.0 <= u <= R - 1 + 1e-5 for u in r.utility_mean)
        assert all(r.requests[i][i] == 0 for i in range(R))
        # perfect channel: requests = deliveries, and the counts add up
        total = sum(map(sum, r.requests))
        assert math.isclose(total, sum(r.requests_per_iteration), rel_tol=1e-9, abs_tol=1e-9)
        assert math.isclose(r.comm_rate, total / (R * (R - 1) * I), rel_tol=1e-9, abs_tol=1e-12)
        assert r.utility_final == r.utility_mean[-1]
    for r in res.sweep:  # non-neighbours never request each other: exactly 0
        assert all(r.requests[i][j] == 0.0 for i in range(R) for j in range(R) if abs(i - j) > 1), r.name
    t0 = res.row(theta=0.0)
    assert t0.comm_rate_rel_theta0 == 1.0
    assert all(r.comm_rate <= t0.comm_rate + 0.02 for r in res.sweep)  # θ = 0 talks most, up to noise
    assert res.row(theta=0.1).comm_rate < t0.comm_rate
    assert res.row(policy="all-to-all").comm_rate == 1.0 and res.row(policy="none").comm_rate == 0.0
    assert 0.05 < res.row(policy="random").comm_rate < 0.4
    assert res.row(policy="none").comm_rate_rel_theta0 == 0.0
    by_id = {c["id"]: c for c in claims(res)}
    assert by_id["non_neighbours_zero"]["holds"] is True
    assert res.timing["sweep_s"] > 0 and len(res.timing["sweep_iteration_s"]) == I


def test_seeds_reproducible_and_trials_differ(run):
    _, res = run
    again = run_chain_game(ChainGameConfig(**TINY), progress=False, run_name=res.run_name)
    assert again.rows == res.rows
    assert max(res.row(policy="all-to-all").utility_std) > 0  # random q0: trials differ


def test_api_equals_file(run):
    out, res = run
    loaded = ChainGameResults.load(out / "results.json")
    assert loaded == res
    raw = json.loads((out / "results.json").read_text())
    row = raw["results"][1]
    for key in ("theta", "policy", "comm_rate", "comm_rate_rel_theta0", "utility_mean", "utility_std",
                "requests", "requests_per_iteration"):
        assert row[key] == getattr(res.rows[1], key), key
    assert raw["config"]["thetas"] == [0.0, 0.001, 0.1] and "sweep_s" in raw["timing"]


def test_cli_equals_api(run, tmp_path):
    _, res = run
    out = tmp_path / "cli"
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "chain_game.py"), "--out", str(out), "--threads", "1",
                        *TINY_ARGS], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "planned_theta=0.001" in p.stdout
    assert p.stderr.strip() == ""  # no progress bar when stderr is not a TTY
    cli = ChainGameResults.load(out)
    assert cli.config == res.config
    assert cli.rows == res.rows


def test_tensorboard_read_back(run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.plugins.hparams import plugin_data_pb2

    out, res = run
    tb = out / "tb"
    assert sorted(p.name for p in tb.iterdir()) == sorted([r.name for r in res.rows] + ["summary"])
    for d in tb.iterdir():  # hparams go into the same run: no nested run folders
        assert [p for p in d.iterdir() if p.is_dir()] == []
        assert len(list(d.glob("events.out.tfevents.*"))) == 1
    ea = EventAccumulator(str(tb / "planned_theta=0.001"), size_guidance={"scalars": 0, "images": 0})
    ea.Reload()
    tags = ea.Tags()
    row = res.row(theta=1e-3)
    for tag in ("utility/mean", "utility/std", "comm/rate", "comm/requests/0_1", "comm/requests/1_0",
                "comm/requests/0_2", "time/iteration_s", "utility/final", "comm/rate_overall"):
        assert tag in tags["scalars"], tag
    um = ea.Scalars("utility/mean")
    assert [e.step for e in um] == list(range(1, 13))
    assert [e.value for e in um] == pytest.approx(row.utility_mean, rel=1e-6)
    cr = ea.Scalars("comm/rate")
    assert sum(e.value for e in cr) / len(cr) == pytest.approx(row.comm_rate, rel=1e-6)
    assert all(e.value == 0 for e in ea.Scalars("comm/requests/0_2"))
    assert sum(e.value for e in ea.Scalars("comm/requests/1_0")) == pytest.approx(row.requests[1][0], rel=1e-6)
    assert "requests/matrix" in tags["images"]
    img = ea.Images("requests/matrix")[0]
    assert img.width > 0 and img.encoded_image_string[:4] == b"\x89PNG"
    content = ea.PluginTagToContent("hparams")
    assert set(content) >= {"_hparams_/experiment", "_hparams_/session_start_info", "_hparams_/session_end_info"}
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"]).session_start_info
    hp = start.hparams
    assert hp["trials"].number_value == 4 and hp["beta.gamma"].number_value == pytest.approx(0.95)
    assert hp["policy"].string_value == "planned" and hp["theta"].number_value == pytest.approx(1e-3)
    assert hp["thetas"].string_value == "0.0,0.001,0.1"
    exp = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    assert {m.name.tag for m in exp.metric_infos} >= {"utility/final", "utility/auc", "comm/rate_overall"}
    summ = EventAccumulator(str(tb / "summary"), size_guidance={"images": 0})
    summ.Reload()
    assert {"figures/utility", "figures/requests"} <= set(summ.Tags()["images"])


def test_progress_bar_modes(capsys):
    cfg = ChainGameConfig(trials=1, iterations=2, thetas=(0.0,), references=("none",))
    run_chain_game(cfg)  # default: tqdm with disable=None -> quiet when stderr is not a TTY
    assert capsys.readouterr().err == ""
    run_chain_game(cfg, progress=True)
    assert "chain_game" in capsys.readouterr().err

    class Bar:
        n = 0

        def update(self, k):
            self.n += k

    bar = Bar()
    run_chain_game(cfg, progress=bar)
    assert bar.n == 4  # iterations x (sweep + one reference)


def test_rejects_bad_config():
    with pytest.raises(ValueError, match="cfg: expected a ChainGameConfig"):
        run_chain_game({"trials": 3})


def test_notebook_executes(tmp_path):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(ROOT / "notebooks" / "chain_game.ipynb", as_version=4)
    env = {"CHAIN_GAME_TRIALS": "3", "CHAIN_GAME_ITERATIONS": "10", "CHAIN_GAME_THETAS": "0,0.001,0.1",
           "CHAIN_GAME_OUT": str(tmp_path / "nb")}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the kernel inherits the environment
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
    assert "structural checks passed" in outputs
    assert "non-neighbours never request each other" in outputs
    assert (tmp_path / "nb" / "results.json").is_file()


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_runs_on_cuda(tmp_path):
    res = run_chain_game(ChainGameConfig(device="cuda", **TINY), out=tmp_path, progress=False)
    R = res.config.robots
    assert res.environment["device"] == "cuda"
    for r in res.sweep:
        assert all(r.requests[i][j] == 0.0 for i in range(R) for j in range(R) if abs(i - j) > 1)
    assert res.row(policy="all-to-all").comm_rate == 1.0


# ----------------------------------------------------------------------------- sigma calibration (issue #9)


def test_default_results_have_no_calibration_and_measuring_changes_nothing(run, tmp_path):
    out, res = run
    assert res.sigma_calibration is None
    assert "sigma_calibration" not in json.loads((out / "results.json").read_text())
    meas = run_chain_game(ChainGameConfig(calibration=True, **TINY), out=tmp_path / "m", progress=False)
    assert meas.rows == res.rows  # the measuring wrapper changes no decision and no random draw
    sc = meas.sigma_calibration
    assert sc["planner"] == "today (particles)" and sc["theta"] == 1e-3
    assert set(sc["rows"]) == {"planned_theta=0", "planned_theta=0.001", "planned_theta=0.1"}
    for key in ("z_std", "coverage_1sigma", "n", "by_tau", "share_sigma0_e_nonzero"):
        assert key in sc, key
    # every delivered reply but the last iteration's is measured (perfect channel: requests)
    row = meas.row(theta=1e-3)
    delivered_but_last = sum(row.requests_per_iteration[:-1]) * TINY["trials"]
    assert sc["rows"][row.name]["n"] == round(delivered_but_last)
    assert sum(b["n"] for b in sc["by_tau"]) == sc["n"]
    loaded = ChainGameResults.load(tmp_path / "m")
    assert loaded == meas and (tmp_path / "m" / "calibration.png").is_file()
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(tmp_path / "m" / "tb" / "planned_theta=0.001"), size_guidance={"scalars": 0})
    ea.Reload()
    assert ea.Scalars("calibration/n")[0].value == sc["rows"]["planned_theta=0.001"]["n"]
    assert "calibration/coverage_1sigma_by_tau" in ea.Tags()["scalars"]


def test_calibrated_planner_runs_and_keeps_non_neighbours_silent(tmp_path):
    res = run_chain_game(ChainGameConfig(calibrated=True, **TINY), progress=False)
    R = res.config.robots
    assert res.sigma_calibration["planner"] == "calibrated" and res.sigma_calibration["n"] > 0
    for r in res.sweep:
        assert all(r.requests[i][j] == 0.0 for i in range(R) for j in range(R) if abs(i - j) > 1), r.name
    with pytest.raises(ValueError, match="belief"):
        ChainGameConfig(calibrated=True, belief="gaussian")


def test_calibrated_variant_config_field():
    """``calibrated_variant`` names a version of CalibratedPlanner (the staleness package's table);
    the default is the first version, a non-default needs ``calibrated``, unknown names and the
    information-gathering-only first-contact rule are refused, naming the field."""
    from torchcomm.experiment.chain_game.run import planned_policy
    from torchcomm.objectives import Chain
    from torchcomm.staleness import CALIBRATED_VARIANTS

    assert ChainGameConfig().calibrated_variant == "calibrated_v1"
    for bad, cal in (("calibrated_v3", True), ("calibrated_first_contact", True), ("calibrated", False)):
        with pytest.raises(ValueError, match="calibrated_variant"):
            ChainGameConfig(calibrated=cal, calibrated_variant=bad)
    obj = Chain(4, 4)
    for name in ("calibrated_v1", "calibrated", "calibrated_no_fit", "calibrated_no_forget"):
        pol = planned_policy(ChainGameConfig(calibrated=True, calibrated_variant=name), obj, 1e-3)
        want = {"noise_fit": "mean", "forget": 1.0, "fit_noise": True, **CALIBRATED_VARIANTS[name]}
        assert (pol.noise_fit, pol.forget, pol.fit_noise) == (want["noise_fit"], want["forget"], want["fit_noise"]), name
    cli = subprocess.run([sys.executable, "scripts/chain_game.py", "--set", "calibrated=true", "--set",
                          "calibrated_variant=calibrated", "--print-config"], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert cli.returncode == 0, cli.stderr
    assert json.loads(cli.stdout)["calibrated_variant"] == "calibrated"


def test_second_calibrated_version_runs_and_differs_from_the_first():
    """The second version (moment noise fit, forgetting) runs in the chain game, is measured and
    labelled, and plans differently from the first on the same seeds."""
    kw = dict(TINY, thetas=(1e-3,), references=("none",))
    v1 = run_chain_game(ChainGameConfig(calibrated=True, **kw), progress=False)
    v2 = run_chain_game(ChainGameConfig(calibrated=True, calibrated_variant="calibrated", **kw), progress=False)
    assert v2.sigma_calibration["planner"] == "calibrated (calibrated)" and v2.sigma_calibration["n"] > 0
    a, b = v1.sweep[0], v2.sweep[0]
    assert a.requests_per_iteration != b.requests_per_iteration or a.utility_mean != b.utility_mean
    assert v1.sigma_calibration["z_std"] != v2.sigma_calibration["z_std"]


def test_run_folder_refuses_another_config_and_foreign_folders(run, tmp_path):
    """The shared runtime: another config or a non-empty foreign folder is refused before
    anything is written (the README's two API examples used to overwrite each other)."""
    from torchcomm.experiment.errors import RunFolderError

    out, _ = run
    before = sorted(p.name for p in out.rglob("*"))
    with pytest.raises(RunFolderError, match="another config"):
        run_chain_game(ChainGameConfig(**{**TINY, "trials": TINY["trials"] + 1}), out=out, progress=False)
    assert sorted(p.name for p in out.rglob("*")) == before
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(RunFolderError, match="not empty"):
        run_chain_game(ChainGameConfig(**TINY), out=other, progress=False)
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]


# ----------------------------------------------------------------------------- same numbers as before


@pytest.mark.parametrize("case", ["plain", "calibration", "calibrated"])
def test_numbers_equal_the_recorded_pre_package_run(case):
    """The package gives the numbers the single-module chain game gave (recorded at commit
    c386f4f in tests/data/equality_chain_game.json; everything but wall times and machine):
    structure, ints, strings exactly, floats to 1e-12 relative (kernel work elsewhere moves
    the last bits of the σ statistics; `python tests/experiment_equality.py side-by-side`
    shows old and new experiment code bit-identical on today's kernels)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import experiment_equality as EQ

    got = EQ.run_case("chain_game", case)
    # the config gained a field after the recording; at its default it is the recorded planner
    assert got["config"].pop("calibrated_variant") == "calibrated_v1"
    assert EQ.close(EQ.without_sums(got), EQ.recorded("chain_game")[case]) == []
    # the one addition: the calibration's summed statistics, which the sweep merge adds up
    if case == "plain":
        assert "sigma_calibration" not in got
    else:
        sc = got["sigma_calibration"]
        assert "sums" in sc and all("sums" in r for r in sc["rows"].values())


def test_package_layout_and_old_names():
    """One package, one job per module; every old public name still importable, the old private aliases gone."""
    import torchcomm.experiment.chain_game as CG
    from torchcomm.experiment import sweep as S

    for name in CG.__all__:
        assert hasattr(CG, name), name
    for name in ("subseed", "rows_from", "theta_label", "BetaConfig", "check_device", "plot_calibration"):
        assert hasattr(CG, name), name
    old = ["_first_reach", "_label", "_pct", "_md_matrix", "_write_tensorboard", "_calibration", "_environment",
           "_planned_policy", "_progress", "_rows_from", "_run", "_theta_label"]  # the old private aliases (issue #10)
    assert not [n for n in old if hasattr(CG, n)]
    where = {"claims": ["_first_reach"], "config": ["_theta_label"], "plots": ["_label", "_pct"],
             "report": ["_md_matrix", "_write_tensorboard"]}  # where each was defined
    mod = {m: importlib.import_module(f"torchcomm.experiment.chain_game.{m}") for m in where}
    assert not [(m, n) for m, names in where.items() for n in names if hasattr(mod[m], n)]
    assert CG.merge_chain_game is S.merge_chain_game
    with pytest.raises(ImportError):  # the old adapter module is gone (session 16): the package is the one home
        import torchcomm.experiment._chain_game_sweep  # noqa: F401
    from torchcomm.experiment.beta import BetaConfig

    assert CG.BetaConfig is BetaConfig
    pkg = Path(CG.__file__).parent
    assert sorted(p.stem for p in pkg.glob("*.py")) == ["__init__", "claims", "config", "merge", "plots", "policies",
                                                        "registration", "report", "results", "run"]
    assert all(len(p.read_text().splitlines()) < 300 for p in pkg.glob("*.py"))


def test_the_equality_comparison_can_fail():
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import experiment_equality as EQ

    rec = EQ.recorded("chain_game")["plain"]
    assert EQ.close(rec, json.loads(json.dumps(rec))) == []
    moved = json.loads(json.dumps(rec))
    moved["results"][0]["utility_final"] *= 1 + 1e-9
    assert EQ.close(moved, rec) == ["/results[0]/utility_final: %r != %r" % (moved["results"][0]["utility_final"],
                                                                              rec["results"][0]["utility_final"])]
    other = json.loads(json.dumps(rec))
    other["results"][1]["requests"][0][1] += 0.25
    other["extra"] = 1
    assert len(EQ.close(other, rec)) == 2


# ----------------------------------------------------------------------------- budget variants, paired records (#9)

BUDGET = dict(trials=3, iterations=10, budget_shares=(1.0, 0.2), references=("random",), calibrated=True)


@pytest.fixture(scope="module")
def budget_run():
    torch.set_num_threads(1)
    return run_chain_game(ChainGameConfig(calibrated_variant="calibrated_budget", paired=True, **BUDGET), progress=False)


def test_budget_variant_sweeps_shares_with_exact_traffic(budget_run):
    """A budget variant's sweep runs over ``budget_shares``: rows ``planned_share=<s>`` with θ None;
    every requester spends exactly ⌈N·s·(R−1)⌉ requests over N iterations (a loop over the
    requesters' budgets, perfect channel), never on a non-neighbour (σ = 0)."""
    res = budget_run
    R, I, E = 4, BUDGET["iterations"], BUDGET["trials"]
    assert [r.name for r in res.rows] == ["planned_share=1", "planned_share=0.2", "random_p=0.2"]
    for r in res.sweep:
        assert r.theta is None and r.share in BUDGET["budget_shares"]
        assert all(r.requests[i][j] == 0.0 for i in range(R) for j in range(R) if abs(i - j) > 1), r.name
        want = 0
        for i in range(R):
            neighbours = sum(1 for j in range(R) if abs(i - j) == 1)
            per_it = [math.ceil((n + 1) * r.share * (R - 1) - 1e-12) - math.ceil(n * r.share * (R - 1) - 1e-12)
                      for n in range(I)]
            want += sum(min(b, neighbours) for b in per_it)
        assert math.isclose(sum(map(sum, r.requests)), want, rel_tol=1e-12), r.name
    share1, share02 = res.sweep
    assert share1.comm_rate_rel_theta0 == 1.0 and math.isclose(share02.comm_rate, 0.2, rel_tol=1e-12)
    assert res.report_row() is share02
    sc = res.sigma_calibration
    assert sc["share"] == 0.2 and sc["theta"] is None and set(sc["rows"]) == {"planned_share=1", "planned_share=0.2"}
    assert sc["planner"] == "calibrated (calibrated_budget)" and sc["n"] > 0
    fa = sc["rows"]["planned_share=0.2"]["planner"]["budget_first_action"]
    assert fa == share02.first_action  # the budget plan's own record, per row
    assert fa["n_pair_iterations"] == I * R * (R - 1) * E
    by_id = {c["id"]: c for c in claims(res)}
    assert by_id["non_neighbours_zero"]["holds"] is True and by_id["cut_keeps_utility"]["numbers"]["share"] == 0.2
    assert ChainGameResults.from_dict(json.loads(json.dumps(res.to_dict()))) == res


def test_never_heard_keywords_do_nothing_in_the_chain_game(budget_run):
    """Every chain-game copy starts at the true q0: the first-contact and floor budget rows run
    exactly as their base row (the never-heard keywords are dropped), and front-loaded rows spread
    over the config's iterations."""
    from torchcomm.experiment.chain_game.policies import planned_policy
    from torchcomm.objectives import Chain

    for v in ("calibrated_budget_first_contact", "calibrated_budget_first_contact_floor"):
        other = run_chain_game(ChainGameConfig(calibrated_variant=v, paired=True, **BUDGET), progress=False)
        assert other.rows == budget_run.rows, v
    pol = planned_policy(ChainGameConfig(calibrated=True, calibrated_variant="calibrated_budget_first_contact_early",
                                         iterations=37), Chain(4, 4), 0.3)
    assert (pol.budget_share, pol.budget_iterations, pol.unheard_sigma, pol.unheard_floor) == (0.3, 37, None, None)


def test_budget_shares_and_paired_fields_are_checked():
    for bad in ((), (0.0,), (1.5,), (0.2, 0.2), ("a",)):
        with pytest.raises(ValueError, match="budget_shares"):
            ChainGameConfig(calibrated=True, calibrated_variant="calibrated_budget", budget_shares=bad)
    with pytest.raises(ValueError, match="budget_shares"):  # a θ-rule config has no share sweep
        ChainGameConfig(calibrated=True, calibrated_variant="calibrated", budget_shares=(0.2,))
    with pytest.raises(ValueError, match="paired"):
        ChainGameConfig(paired=1)
    assert ChainGameConfig(calibrated=True, calibrated_variant="particles_budget").budget_variant
    assert not ChainGameConfig(calibrated=True, calibrated_variant="particles_floor").budget_variant


def test_paired_records_change_nothing_and_count_first_actions_like_the_probe():
    """``paired`` adds per-trial curves and the first-action record and changes nothing else; the
    per-row first-action counts add up to the information-gathering experiment's batch-wide probe
    (an independent implementation) on the same run."""
    from torchcomm.experiment.info_gathering.policies import FirstActionProbe
    import torchcomm.experiment.chain_game.run as run_mod

    kw = dict(TINY, thetas=(1e-3, 5e-3, 1e-2), references=("random",))
    plain = run_chain_game(ChainGameConfig(**kw), progress=False)
    cfg = ChainGameConfig(paired=True, **kw)
    probes = []
    orig = run_mod.FirstActionCount

    def spy(policy, theta):  # the batch-wide probe inside our per-trial counter
        probes.append(FirstActionProbe(policy, theta))
        return orig(probes[-1], theta)

    run_mod.FirstActionCount = spy
    try:
        res = run_chain_game(cfg, progress=False)
    finally:
        run_mod.FirstActionCount = orig
    strip = lambda r: {k: v for k, v in r.to_dict().items() if k not in r.OPTIONAL}  # noqa: E731
    assert [strip(r) for r in res.rows] == [strip(r) for r in plain.rows]
    for r in res.rows:
        u = torch.tensor(r.utility_trials, dtype=torch.float64)  # [I, E]
        assert u.shape == (TINY["iterations"], TINY["trials"])
        assert torch.allclose(u.mean(1), torch.tensor(r.utility_mean, dtype=torch.float64), rtol=0, atol=1e-12)
    total = sum(r.first_action["n_differ"] for r in res.sweep)
    assert total == probes[0].differ and total > 0
    assert all(r.first_action["n_pair_iterations"] == TINY["iterations"] * 12 * TINY["trials"] for r in res.sweep)
    assert "utility_trials" not in json.dumps(plain.to_dict())  # absent unless asked for


def test_budget_chunks_merge_to_the_whole_run():
    """A sweep's chunks of a budget config merge: the share rows' per-trial curves concatenate
    (the chunk of trials 1..2 holds the whole run's q0 rows), first-action counts add up."""
    from torchcomm.experiment.chain_game import merge_chain_game

    kw = dict(BUDGET, calibrated_variant="calibrated_budget", paired=True, budget_shares=(0.2,))
    whole = ChainGameConfig(**kw)
    a = run_chain_game(ChainGameConfig(**{**kw, "trials": 1}), progress=False)
    b = run_chain_game(ChainGameConfig(**{**kw, "trials": 2, "trial_offset": 1}), progress=False)
    m = ChainGameResults.from_dict(merge_chain_game([a.to_dict(), b.to_dict()], [1, 2], whole))
    r, ra, rb = m.sweep[0], a.sweep[0], b.sweep[0]
    assert r.share == 0.2 and len(r.utility_trials[0]) == 3
    assert r.utility_trials[0] == ra.utility_trials[0] + rb.utility_trials[0]
    assert r.first_action["n_differ"] == ra.first_action["n_differ"] + rb.first_action["n_differ"]
    assert m.sigma_calibration["share"] == 0.2 and m.sigma_calibration["n"] == a.sigma_calibration["n"] + \
        b.sigma_calibration["n"]


def test_theta_rule_variant_with_first_contact_never_asks_non_neighbours():
    """``particles_floor`` (θ rule, floor max_age, first contact) in the chain game: the first-contact
    keyword is dropped (every copy starts at q0), so non-neighbours (σ = 0) are never asked, while
    the floor still asks every neighbour whose copy is ``max_age`` old."""
    res = run_chain_game(ChainGameConfig(trials=3, iterations=25, thetas=(1.0,), references=(), calibrated=True,
                                         calibrated_variant="particles_floor"), progress=False)
    r, R = res.sweep[0], 4
    assert all(r.requests[i][j] == 0.0 for i in range(R) for j in range(R) if abs(i - j) > 1)
    # θ = 1 asks nobody through the DP: only the floor asks, every 10 iterations, each neighbour
    assert all(r.requests[i][j] == 2.0 for i in range(R) for j in range(R) if abs(i - j) == 1)


def test_coverage_bound_recorder_matches_the_experiment_and_the_bound_is_exact(tmp_path):
    """scripts/coverage_bound.py: the recorded replies of a chain run give back the experiment's own
    n, z_std and coverage; every σ covers at least the 1 − h zero moves; the least coverage at
    z_rms <= zmax over σ constant per cell equals a brute force over all σ choices (tiny data)."""
    import itertools

    sys.path.insert(0, str(ROOT / "scripts"))
    import coverage_bound as CB

    orig = (CB.measure_mod.measure_replies, CB.planner_mod.measure_replies)
    try:
        rows = CB.record_replies()
        res = run_chain_game(ChainGameConfig(trials=3, iterations=12, thetas=(1e-4,), references=(), calibration=True),
                             progress=False)
    finally:
        CB.measure_mod.measure_replies, CB.planner_mod.measure_replies = orig
    t = torch.tensor(rows, dtype=torch.float64)
    d = {c: t[:, k] for k, c in enumerate(CB.COLUMNS)}
    got, sc = CB.calib(d["e"], d["sigma"], d["tol"]), res.sigma_calibration
    assert got["n"] == sc["n"] and math.isclose(got["coverage"], sc["coverage_1sigma"], rel_tol=1e-12)
    assert math.isclose(got["z_std"], sc["z_std"], rel_tol=1e-9)
    h = CB.spike_shares(d)["all"]
    assert got["coverage"] >= h["coverage_bound"] - 1e-12
    # brute force: 2 cells (τ = 1, 2), 3 moves each, σ from {just below each |e|, above all}
    e = torch.tensor([0.0, 0.1, 1.0, 0.2, 0.3, 2.0], dtype=torch.float64)
    tiny = {"e": e, "tau": torch.tensor([1.0, 1, 1, 2, 2, 2]), "tol": torch.zeros(6, dtype=torch.float64),
            "prev_e2": torch.full((6,), float("nan"), dtype=torch.float64)}
    for zmax in (0.8, 1.25, 3.0):
        best = math.inf
        cand = lambda x: [v * (1 - 1e-9) for v in x if v > 0] + [2 * max(x)]  # noqa: E731
        for s1, s2 in itertools.product(cand([0.0, 0.1, 1.0]), cand([0.2, 0.3, 2.0])):
            sig = torch.tensor([s1] * 3 + [s2] * 3, dtype=torch.float64)
            if float(((e / sig) ** 2).mean()) <= zmax ** 2:
                best = min(best, float((e.abs() <= sig).double().mean()))
        m = CB.min_coverage(tiny, None, zmax=zmax)
        assert m["dual_lower_bound"] <= best + 1e-9 <= m["min_coverage"] + 2e-9, (zmax, best, m)
