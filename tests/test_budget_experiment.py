"""Smoke tests of the bandwidth-budget experiment (torchcomm.experiment.budget, scripts/budget.py)
and of the budget policies and channels (torchcomm.budgeted)."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchcomm.budgeted import (
    BroadcastChannel,
    BudgetedPlanner,
    RandomBudget,
    RoundRobin,
    TopSigma,
    make_budget_channel,
    make_budget_policy,
    messages,
    step_budgets,
)
from torchcomm.experiment import logging as L
from torchcomm.experiment.budget import (
    BudgetConfig,
    BudgetResults,
    ChainBudgetConfig,
    GapConfig,
    InfoBudgetConfig,
    paired,
    run_budget,
)
from torchcomm.experiment.config import ConfigError
from torchcomm.objectives import Chain

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- budgets and policies


def test_step_budgets_alternate_and_sum():
    for b in (0.0, 0.25, 0.5, 1.0, 1.1, 1.5, 2.0, 2.5, 3.0):
        per = step_budgets(torch.tensor(b, dtype=torch.float64), torch.tensor(0), 40)
        assert torch.equal(per, step_budgets(torch.tensor(b, dtype=torch.float32), torch.tensor(0), 40))
        assert per.sum().item() == math.ceil(40 * b - 1e-9), b
        assert (per >= 0).all() and (per.max() - per.min()) <= 1
        # each prefix allows ceil(N b) requests (N = 1..40)
        assert all(int(per[:N].sum()) == math.ceil(N * b - 1e-9) for N in range(1, 41))
    assert step_budgets(torch.tensor(1.5), torch.tensor(0), 4).tolist() == [2, 1, 2, 1]
    assert step_budgets(torch.tensor(1.5), torch.tensor(1), 3).tolist() == [1, 2, 1]


def _views(E=3, R=4, K=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.rand(E, R, K, generator=g, dtype=torch.float64)
    q = q / q.sum(-1, keepdim=True)
    return q.unsqueeze(1).expand(E, R, R, K).clone()


@pytest.mark.parametrize("name", ["budgeted", "top-b", "random-b", "round-robin"])
@pytest.mark.parametrize("b", [0.5, 1.0, 2.0])
def test_policies_respect_budget(name, b):
    R = 4
    kw = {"budget": b}
    if name in ("budgeted", "top-b"):
        kw.update(objective=Chain(R, 4), num_particles=6, alpha=0.5, noise_scale=0.1)
    if name == "budgeted":
        kw["horizon"] = 3
    pol = make_budget_policy(name, **kw)
    views = _views(R=R)
    st = pol.init(views)
    g = torch.Generator().manual_seed(1)
    for n in range(6):
        d = pol.decide(st, views, betas=torch.full((3,), 0.5, dtype=torch.float64), generator=g)
        allowed = step_budgets(torch.tensor(b), torch.tensor(n), 1)[0]
        assert d.requests.shape == (3, R, R)
        assert not d.requests.diagonal(dim1=-2, dim2=-1).any()
        assert (d.requests.sum(-1) <= allowed).all()
        if name in ("random-b", "round-robin"):  # always spend the budget
            assert (d.requests.sum(-1) == min(int(allowed), R - 1)).all()
        st = pol.observe(st, d, d.requests, views)
    assert int(st.n) == 6


def test_round_robin_cycles_over_teammates():
    R = 4
    pol = RoundRobin(1)
    views = _views(E=1, R=R)
    st = pol.init(views)
    asked = []
    for _ in range(2 * (R - 1)):
        d = pol.decide(st, views)
        asked.append(d.requests[0].int().argmax(-1).tolist())
        st = pol.observe(st, d, d.requests, views)
    for i in range(R):
        seq = [a[i] for a in asked]
        assert seq[: R - 1] == [(i + 1 + k) % R for k in range(R - 1)] and seq[R - 1:] == seq[: R - 1]


def test_budgeted_chain_never_asks_non_neighbours():
    """σ of non-neighbours is exactly 0 in the chain: budgeted and top-b never ask them."""
    R = 5
    obj = Chain(R, 4)
    views = _views(E=2, R=R, K=4)
    for pol in (BudgetedPlanner(obj, 3, 2, num_particles=8), TopSigma(obj, 2, num_particles=8)):
        st = pol.init(views)
        g = torch.Generator().manual_seed(3)
        for _ in range(4):
            d = pol.decide(st, views, betas=0.5, generator=g)
            i, j = torch.meshgrid(torch.arange(R), torch.arange(R), indexing="ij")
            assert not d.requests[:, (i - j).abs() > 1].any()
            st = pol.observe(st, d, torch.zeros_like(d.requests), views)


def test_budgeted_matches_kernel_on_its_tables():
    from torchcomm.schedule import plan_budget

    R, obj = 4, Chain(4, 4)
    pol = BudgetedPlanner(obj, 3, 1.0, num_particles=8)
    views = _views(E=2, R=R)
    st = pol.init(views)
    d = pol.decide(st, views, betas=0.5, generator=torch.Generator().manual_seed(0))
    for e in range(2):
        for i in range(R):
            others = [j for j in range(R) if j != i]
            out = plan_budget(d.inner.sigma[e, i, others], 1)
            assert torch.equal(d.schedule[e, i, others], out.requests)
            assert not d.schedule[e, i, i].any()


def test_first_contact_within_budget():
    R, obj = 4, Chain(4, 4)
    views = _views(E=1, R=R)
    pol = BudgetedPlanner(obj, 2, 1, num_particles=4, first_contact=True)
    st = pol.init(views)
    d = pol.decide(st, views, betas=0.5, generator=torch.Generator().manual_seed(0))
    assert (d.requests.sum(-1) == 1).all()  # everyone unheard: one (the budget) each
    # robot 0 has heard from everyone: no unheard bonus for it
    st = st._replace(heard=torch.ones(1, R, R, dtype=torch.bool))
    d2 = pol.decide(st, views, betas=0.5, generator=torch.Generator().manual_seed(0))
    assert (d2.requests.sum(-1) <= 1).all()


def test_bad_budget_policy_args():
    with pytest.raises(ValueError, match="budget"):
        RandomBudget(-1)
    with pytest.raises(ValueError, match="budget"):
        RandomBudget(float("inf"))
    with pytest.raises(ValueError, match="name"):
        make_budget_policy("top-k", budget=1)
    with pytest.raises(ValueError, match="policy"):
        make_budget_policy("random-b", budget=1, horizon=3)
    with pytest.raises(ValueError, match="budget"):
        RandomBudget(torch.ones(5)).init(_views(E=3, R=4))


# --------------------------------------------------------------------------- channels


def test_broadcast_channel_and_messages():
    req = torch.zeros(1, 3, 3, dtype=torch.bool)
    req[0, 0, 2] = req[0, 1, 2] = req[0, 2, 0] = True  # robot 2 asked twice, robot 0 once
    d = BroadcastChannel().deliver(req)
    assert torch.equal(d, req)
    assert messages(d, True).tolist() == [2] and messages(d, False).tolist() == [3]


def test_broadcast_contention_statistics():
    """Each message gets through with probability capacity / n, all its requesters together."""
    E, R = 4000, 4
    req = ~torch.eye(R, dtype=torch.bool).expand(E, R, R)  # n = 4 messages per trial
    d = BroadcastChannel(capacity=1.0).deliver(req, generator=torch.Generator().manual_seed(0))
    col = d.any(-2)  # replier j's message arrived
    assert torch.equal(d, req & col.unsqueeze(-2))  # all or none of its requesters
    p = col.double().mean().item()
    assert abs(p - 0.25) < 4 * (0.25 * 0.75 / (E * R)) ** 0.5
    assert torch.equal(make_budget_channel("broadcast").deliver(req), req)
    with pytest.raises(ValueError, match="capacity"):
        make_budget_channel("contention")
    with pytest.raises(ValueError, match="name"):
        make_budget_channel("wifi")


# --------------------------------------------------------------------------- the experiment


def tiny_config(**kw) -> BudgetConfig:
    from torchcomm.experiment.info_gathering import TINY_WORLD

    base = dict(budgets=(0.5, 1.0), gap=GapConfig(sizes=((3, 2), (5, 3)), tables=6, dual_iterations=5),
                chain=ChainBudgetConfig(trials=3, iterations=5, channels=("perfect", "broadcast-contention"),
                                        theta_grid=(1e-3, 1e-1), calibration_trials=2, references=("none",)),
                info=InfoBudgetConfig(world=TINY_WORLD, trials=2, iterations=3, sims_per_iteration=3, horizon=2,
                                      channels=("contention",), capacity=2.0, theta_grid=(1e-4, 1e-2),
                                      calibration_trials=1, references=(), dual_iterations=3))
    base.update(kw)
    return BudgetConfig(**base)


def test_run_budget_smoke(tmp_path):
    cfg = tiny_config()
    res = run_budget(cfg, out=tmp_path, progress=False)
    on_disk = L.read_results(tmp_path)
    assert on_disk == json.loads(json.dumps(res.to_dict()))  # results object == results.json
    assert BudgetResults.load(tmp_path).rows == on_disk["rows"]
    for f in ("config.json", "results.csv", "tables.md", "budget_chain.png", "budget_info.png"):
        assert (tmp_path / f).exists(), f
    assert list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    pols = {r["policy"] for r in res.rows}
    assert pols == {"budgeted", "top-b", "random-b", "round-robin", "planned", "none"}
    for r in res.rows:
        if r["budget"] is not None and r["policy"] != "planned":  # planned runs at budgeted's traffic, unbudgeted
            I = len(r["utility_curve_mean"])
            assert r["requests_per_robot"] <= math.ceil(I * r["budget"]) / I + 1e-9
        if r["policy"] in ("random-b", "round-robin", "top-b", "planned"):
            assert r["diff_vs_budgeted_final"]["n"] == r["trials"]
        if r["channel"] == "broadcast-contention":
            assert r["messages"] <= r["replies_per_robot"] + 1e-12
    budgeted = [r for r in res.rows if r["policy"] == "budgeted" and r["experiment"] == "info"]
    assert budgeted and budgeted[0]["gap"]["problems"] > 0
    assert any(g["source"] == "chain-recorded" for g in res.kernel_gap)
    assert all(g["excess_over_exact"] is None or g["excess_over_exact"]["bound_valid"] for g in res.kernel_gap)


def test_paired_difference():
    d = paired([1.0, 2.0, 3.0], [0.0, 2.0, 2.0])
    assert abs(d["mean"] - 2 / 3) < 1e-12 and d["n"] == 3
    assert abs(d["se"] - torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64).std().item() / 3 ** 0.5) < 1e-12


def test_config_errors():
    with pytest.raises(ConfigError, match="policies"):
        BudgetConfig(policies=("random-b",))
    with pytest.raises(ConfigError, match="budgets"):
        BudgetConfig(budgets=(-1.0,))
    with pytest.raises(ConfigError, match="channels"):
        BudgetConfig(chain=ChainBudgetConfig(channels=("wifi",)))


def test_script_print_config_and_bad_key():
    script = str(ROOT / "scripts" / "budget.py")
    out = subprocess.run([sys.executable, script, "--print-config", "--set", "chain.trials=7"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["chain"]["trials"] == 7
    bad = subprocess.run([sys.executable, script, "--print-config", "--set", "chain.trails=7"],
                         capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "trails" in bad.stderr


def test_replace_rows_keeps_budgeted_and_checks_it():
    from torchcomm.experiment.budget import replace_rows

    chain = ChainBudgetConfig(trials=2, iterations=4, channels=("perfect",), theta_grid=(1e-3,),
                              calibration_trials=2, references=())
    gap = GapConfig(sizes=((2, 2),), tables=2, dual_iterations=2)
    a = run_budget(BudgetConfig(experiments=("chain",), budgets=(1.0,), policies=("budgeted", "random-b"),
                                chain=chain, gap=gap), progress=False)
    wide = dataclasses.replace(chain, theta_grid=(1e-6, 1e-3, 1e-1))
    b = run_budget(BudgetConfig(experiments=("chain",), budgets=(1.0,), policies=("budgeted",), chain=wide, gap=gap),
                   progress=False)
    m = replace_rows(a, b)
    assert [r["policy"] for r in m.rows] == [r["policy"] for r in a.rows]
    assert [r for r in m.rows if r["policy"] == "planned"] == [r for r in b.rows if r["policy"] == "planned"]
    assert m.calibration["chain"]["perfect"]["theta_grid"] == [1e-6, 1e-3, 1e-1]
    other = dataclasses.replace(b, rows=[dict(r, utility_auc=[0.0] * len(r["utility_auc"])) if r["policy"] == "budgeted"
                                         else r for r in b.rows])
    with pytest.raises(ValueError, match="budgeted"):
        replace_rows(a, other)


def test_comm_registry_builds_budget_policies_and_broadcast():
    from torchcomm.comm import CHANNELS, POLICIES, make_channel, make_policy

    assert {"budgeted", "top-b", "random-b", "round-robin"} <= set(POLICIES) and "broadcast" in CHANNELS
    assert isinstance(make_policy("round-robin", budget=2), RoundRobin)
    assert isinstance(make_policy("budgeted", objective=Chain(3, 2), horizon=2, budget=1), BudgetedPlanner)
    assert make_channel("broadcast", capacity=3.0).capacity == 3.0
    with pytest.raises(ValueError, match="policy"):
        make_policy("random-b", budget=1, theta=0.1)
    with pytest.raises(ValueError, match="channel"):
        make_channel("broadcast", loss=0.1)


# --------------------------------------------------------------------------- the package, the runtime


def test_numbers_equal_the_recorded_pre_package_run():
    """The package gives the numbers the single-module budget experiment gave (recorded at
    commit c386f4f in tests/data/equality_budget.json; everything but wall times and machine)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import experiment_equality as EQ

    assert EQ.close(EQ.run_case("budget", "chain"), EQ.recorded("budget")["chain"]) == []  # floats to 1e-12


def _small_chain(**kw) -> BudgetConfig:
    base = dict(experiments=("chain",), budgets=(1.0,), policies=("budgeted", "random-b"),
                chain=ChainBudgetConfig(trials=2, iterations=4, channels=("perfect", "contention"), theta_grid=(1e-3, 1e-1),
                                        calibration_trials=2, references=("none",)),
                gap=GapConfig(sizes=((2, 2),), tables=2, dual_iterations=2))
    base.update(kw)
    return BudgetConfig(**base)


def _numbers(res) -> dict:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import experiment_equality as EQ

    return EQ.numbers(res.to_dict())


def test_run_folder_records_resume_and_results_last(tmp_path, monkeypatch):
    """The budget experiment runs in the shared runtime: config.json first, one checksummed
    record per environment x channel and for the gap table, results.json last; a killed run
    resumes from its records with the same numbers, running only what is missing."""
    from torchcomm.experiment import runtime as RT

    cfg, out = _small_chain(), tmp_path / "run"
    full = run_budget(cfg, out=out, progress=False, run_name="r")
    assert json.loads((out / "config.json").read_text())["format"] == RT.RUN_FORMAT
    assert sorted(p.name for p in (out / "partial").iterdir()) == ["chain_contention.json", "chain_perfect.json",
                                                                  "kernel_gap.json"]
    # killed after the first channel: its record survives, results.json is gone
    (out / "results.json").unlink()
    (out / "partial" / "chain_contention.json").unlink()
    lines = []
    again = run_budget(cfg, out=out, progress=False, run_name="r", log=lines.append)
    assert _numbers(again) == _numbers(full) == _numbers(run_budget(cfg, progress=False, run_name="r"))
    assert "chain_perfect: recorded, not rerun" in lines and "kernel_gap: recorded, not rerun" in lines
    assert any(line.startswith("chain contention budgeted") for line in lines)
    # everything recorded: nothing runs at all
    import torchcomm.experiment.budget.run as BR

    def boom(*a, **k):
        raise AssertionError("an environment was built although every part is recorded")

    monkeypatch.setattr(BR, "Env", boom)
    assert _numbers(run_budget(cfg, out=out, progress=False, run_name="r")) == _numbers(full)


def test_run_folder_refuses_damage_foreign_folders_and_locks(tmp_path):
    from torchcomm.experiment.errors import RecordError, RunFolderError
    from torchcomm.experiment.runtime import folder_lock

    cfg, out = _small_chain(), tmp_path / "run"
    run_budget(cfg, out=out, progress=False)
    rec = out / "partial" / "chain_perfect.json"
    d = json.loads(rec.read_text())
    d["payload"]["rows"][0]["utility_final_mean"] = 99.0  # an edited checkpoint
    rec.write_text(json.dumps(d))
    with pytest.raises(RecordError, match="chain_perfect.json fails its checksum"):
        run_budget(cfg, out=out, progress=False)
    assert not (out / "results.json").exists()  # the run never looks finished
    rec.write_text(rec.read_text()[:50])  # truncated
    with pytest.raises(RecordError, match="chain_perfect.json is corrupted or truncated"):
        run_budget(cfg, out=out, progress=False)
    before = sorted(p.name for p in out.rglob("*"))
    with pytest.raises(RunFolderError, match="another config of budget .*budgets"):
        run_budget(dataclasses.replace(cfg, budgets=(2.0,)), out=out, progress=False)
    assert sorted(p.name for p in out.rglob("*")) == before  # nothing written
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    with pytest.raises(RunFolderError, match="not empty and holds no config.json"):
        run_budget(cfg, out=tmp_path / "other", progress=False)
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    with folder_lock(fresh):
        with pytest.raises(RunFolderError, match="another process is running"):
            run_budget(cfg, out=fresh, progress=False)


def test_budget_registers_itself_and_sweeps_one_chunk_per_point(tmp_path):
    from torchcomm.experiment import registry, sweep as S
    from torchcomm.experiment.errors import SweepError

    assert "budget" in registry.experiments()
    cfg = _small_chain(chain=dataclasses.replace(_small_chain().chain, channels=("perfect",)))
    plan = S.plan_sweep("budget", cfg, grid={"seed": [0, 1]})
    assert [(p.name, len(p.chunks), p.trials) for p in plan.points] == [("seed=0", 1, 2), ("seed=1", 1, 2)]
    res = S.run_sweep(plan, tmp_path / "sw", progress=False, log=False)
    direct = registry.get_experiment("budget").run(plan.points[1].config)  # the plain run, its dateless name
    assert _numbers(BudgetResults.from_dict(res.point("seed=1")["results"])) == _numbers(direct)
    assert res.point("seed=0")["results"]["rows"] != res.point("seed=1")["results"]["rows"]
    with pytest.raises(SweepError, match="not split into chunks"):
        S.plan_sweep("budget", cfg, chunk_trials=1)


def test_package_layout_and_old_names():
    """One package, one job per module; every old public name still importable, the old private aliases gone."""
    import torchcomm.experiment.budget as BU

    for name in BU.__all__ + ["subseed", "Env", "Recorder", "make_row", "mean_se", "theta_for", "gap_summary",
                              "row_label", "environment_info", "load_average", "REFERENCES", "Beta"]:
        assert hasattr(BU, name), name
    old = ["_Env", "_Recorder", "_label", "_environment", "_loadavg", "_row", "_mean_se", "_gap_summary", "_theta_for"]
    assert not [(m.__name__, n) for m in (BU, BU.envs, BU.report, BU.run, BU.stats) for n in old if hasattr(m, n)]
    pkg = Path(BU.__file__).parent
    assert sorted(p.stem for p in pkg.glob("*.py")) == ["__init__", "config", "envs", "gap", "plots", "registration",
                                                        "report", "results", "run", "stats"]
    assert all(len(p.read_text().splitlines()) < 300 for p in pkg.glob("*.py"))
