"""Sweep runner: grid and chunk plan, merge math, records, resume after SIGKILL, bad input,
devices, and the Ray backend (skipped without Ray; one local Ray for the whole module)."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import torch

from torchcomm.experiment import config as C
from torchcomm.experiment import sweep as S
from torchcomm.experiment.chain_game import ChainGameConfig, rows_from, run_chain_game
from torchcomm.experiment.chain_game.merge import chain_name

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "sweep.py"
# tiny: one planned θ row and one reference, a few iterations
TINY = ChainGameConfig(trials=3, iterations=3, references=("none",), thetas=(0.0,))


def tiny_plan(device="cpu", chunk_trials=2, grid=(("theta", ("0", "1e-2")),), **kw):
    base = dataclasses.replace(TINY, device=str(device), **kw)
    return S.plan_sweep("chain_game", base, grid=list(grid), chunk_trials=chunk_trials)


# ----------------------------------------------------------------------------- plan


def test_parse_grid_forms():
    assert S.parse_grid(["seed=0:3", "noise_scale=0.05, 0.1", "seed=4:0:-2", 'thetas=[[0, 0.001], [0.01]]']) == [
        ("seed", ("0", "1", "2")), ("noise_scale", ("0.05", "0.1")), ("seed", ("4", "2")),
        ("thetas", ("[0, 0.001]", "[0.01]"))]
    for bad, msg in [("seed=", "empty list"), ("seed=1,,2", "empty value"), ("seed=0:4:0", "step 0"),
                     ("seed=2:2", "is empty"), ("seed=1,1", "duplicate"), ("thetas=[1,", "bad JSON"),
                     ("seed", "key=values"), ("=1", "empty key")]:
        with pytest.raises(S.SweepError, match=msg):
            S.parse_grid([bad])


def test_plan_points_chunks_and_hash():
    plan = S.plan_sweep("chain_game", dataclasses.replace(TINY, trials=5),
                        grid=["theta=1e-4,1e-3", "seed=0:2"], chunk_trials=2)
    assert [p.name for p in plan.points] == ["theta=1e-4,seed=0", "theta=1e-4,seed=1", "theta=1e-3,seed=0",
                                             "theta=1e-3,seed=1"]
    p = plan.points[3]
    assert p.config.thetas == (1e-3,) and p.config.seed == 1 and p.trials == 5
    # chunks carry a trial offset, not a shifted seed (the one seeding scheme)
    assert [(c.trials, c.seed, c.offset) for c in p.chunks] == [(2, 1, 0), (2, 1, 2), (1, 1, 4)]
    assert [(c.config.trials, c.config.seed, c.config.trial_offset) for c in p.chunks] == [(2, 1, 0), (2, 1, 2), (1, 1, 4)]
    assert p.chunks[0].config is not p.config and p.chunks[0].hash == C.config_hash(p.chunks[0].config, 16)
    # the hash names the resolved plan, not its spelling; anything that changes numbers changes it
    same = S.plan_sweep("chain_game", dataclasses.replace(TINY, trials=5),
                        grid=[("thetas", [1e-4, 1e-3]), ("seed", [0, 1])], chunk_trials=2)
    assert same.hash == plan.hash
    for kw in ({"chunk_trials": 3}, {"threads": 2}):
        args = {"chunk_trials": 2, **kw}
        other = S.plan_sweep("chain_game", dataclasses.replace(TINY, trials=5), grid=["theta=1e-4,1e-3", "seed=0:2"],
                             **args)
        assert other.hash != plan.hash
    # no chunking: one chunk whose config is the point's config itself
    one = S.plan_sweep("chain_game", TINY)
    assert len(one.points) == 1 and one.points[0].chunks[0].config is one.points[0].config


@pytest.mark.parametrize("grid, chunk, exc, msg", [
    (["thta=1"], None, S.SweepError, "unknown config key 'thta'"),
    (["seed=a,b"], None, C.ConfigError, "expected int, got 'a'"),
    (["trials=4,-1"], None, C.ConfigError, "trials: expected an int >= 1"),
    (["theta=0", "thetas=1"], None, S.SweepError, "given twice"),
    (["alpha=x"], None, C.ConfigError, "expected float"),
    ([], 0, S.SweepError, "chunk_trials"),
])
def test_plan_rejects_bad_input(grid, chunk, exc, msg):
    with pytest.raises(exc, match=msg):
        S.plan_sweep("chain_game", TINY, grid=grid, chunk_trials=chunk)


def test_plan_rejects_other_experiment_config_and_counts():
    with pytest.raises(S.SweepError, match="expected a ChainGameConfig"):
        S.plan_sweep("chain_game", {"trials": 3})
    with pytest.raises(S.SweepError, match="threads"):
        S.plan_sweep("chain_game", TINY, threads=0)
    with pytest.raises(S.SweepError, match="unknown experiment"):
        S.plan_sweep("no_such_experiment")


# ----------------------------------------------------------------------------- merge


def test_merge_chain_game_equals_statistics_of_all_trials():
    """Merging chunk rows gives the weighted means and the pooled sample std of all trials."""
    g = torch.Generator().manual_seed(0)
    I, E, R = 5, 6, 4
    u = torch.rand(I, E, generator=g, dtype=torch.float64)
    rq = torch.rand(I, E, R, R, generator=g) < 0.3
    dl = rq & (torch.rand(I, E, R, R, generator=g) < 0.8)
    cf = torch.rand(I, E, R, generator=g, dtype=torch.float64)
    sizes = [2, 3, 1]

    def result(sl, th):
        rows = [rows_from(f"planned_theta={t:g}", "planned", t, u[:, sl] + t, rq[:, sl], dl[:, sl], cf[:, sl], R)
                for t in th]
        return {"experiment": "chain_game", "run_name": "x", "config": {}, "timing": {"total_s": 1.0},
                "environment": {}, "results": [dataclasses.asdict(r) for r in rows]}

    starts = [0, 2, 5]
    parts = [result(slice(s, s + n), (0.0, 0.5)) for s, n in zip(starts, sizes)]
    merged = S.merge_chain_game(parts, sizes, dataclasses.replace(TINY, trials=E))
    full = result(slice(0, E), (0.0, 0.5))
    for m, f in zip(merged["results"], full["results"]):
        for key in ("utility_mean", "utility_std", "utility_final", "utility_auc", "comm_rate", "requests",
                    "requests_per_iteration", "comm_rate_per_iteration", "requests_by_iteration", "confidence"):
            torch.testing.assert_close(torch.tensor(m[key], dtype=torch.float64),
                                       torch.tensor(f[key], dtype=torch.float64), msg=key)
        assert m["comm_rate_rel_theta0"] == pytest.approx(m["comm_rate"] / merged["results"][0]["comm_rate"])
    assert merged["timing"]["total_s"] == 3.0 and merged["timing"]["chunks"] == 3
    assert S.merge_chain_game(parts[:1], sizes[:1], TINY) is parts[0]  # one chunk: unchanged
    bad = json.loads(json.dumps(parts[1]))
    bad["results"][0]["name"] = "other"
    with pytest.raises(S.SweepError, match="different rows"):
        S.merge_chain_game([parts[0], bad], sizes[:2], TINY)


def test_merge_chain_game_pools_the_calibration_of_all_trials():
    """calibration=true chunks merge: the pooled calibration equals the summary of all trials'
    statistics (computed directly from the concatenated per-trial sums)."""
    from torchcomm.experiment.chain_game.merge import merge_sigma_calibration
    from torchcomm.staleness import CalibrationStats, calibration_record, calibration_summary

    g = torch.Generator().manual_seed(1)
    E, R, B = 6, 3, 4
    n = torch.randint(0, 4, (E, R, R, B), generator=g).double()
    n_pos = (n - torch.randint(0, 2, (E, R, R, B), generator=g)).clamp_min(0)
    covered = (n * torch.rand(E, R, R, B, generator=g)).floor()
    zero = (n - n_pos).clamp_min(0)
    stats = CalibrationStats(n, n_pos, torch.randn(E, R, R, B, generator=g) * n_pos, torch.rand(E, R, R, B, generator=g) * 3 * n_pos,
                             covered, zero, torch.rand(E, R, R, B, generator=g) * n, torch.rand(E, R, R, B, generator=g) * n)
    sizes, starts = [2, 3, 1], [0, 2, 5]
    rows = [{"name": "planned_theta=0.001", "policy": "planned", "theta": 0.001}]

    def part(sl):
        sel = torch.zeros(E, 1, 1, dtype=torch.bool)
        sel[sl] = True
        rec = json.loads(json.dumps(calibration_record(stats, select=sel)))
        return {"planner": "today (particles)", "theta": 0.001, **rec, "rows": {"planned_theta=0.001": rec},
                "definition": "d"}

    merged = merge_sigma_calibration([part(slice(a, a + k)) for a, k in zip(starts, sizes)], rows)
    want = calibration_summary(stats)  # all trials at once
    got = merged["rows"]["planned_theta=0.001"]
    for key in ("n", "n_sigma_positive", "z_mean", "z_rms", "z_std", "coverage_1sigma", "share_sigma0_e_nonzero",
                "rms_e", "rms_sigma"):
        assert got[key] == pytest.approx(want[key], rel=1e-12), key
        assert merged[key] == got[key]  # the report θ's summary is its row's
    assert [b["tau"] for b in got["by_tau"]] == [b["tau"] for b in want["by_tau"]]
    for a, b in zip(got["by_tau"], want["by_tau"]):
        assert a["n"] == b["n"] and a["last_bin_open"] == b["last_bin_open"]
        assert a["coverage_1sigma"] == pytest.approx(b["coverage_1sigma"], rel=1e-12)
    old = part(slice(0, 2))
    del old["rows"]["planned_theta=0.001"]["sums"]  # a results file from before the sums were recorded
    with pytest.raises(S.SweepError, match="no summed statistics"):
        merge_sigma_calibration([old, part(slice(2, 6))], rows)
    with pytest.raises(S.SweepError, match="some chunks measured"):
        merge_sigma_calibration([None, part(slice(2, 6))], rows)


def test_calibration_sweep_runs_and_merges(tmp_path):
    """A calibration=true point split into chunks runs end to end (its merge used to refuse
    the calibration fields); the merged reply count is the chunks' total."""
    plan = tiny_plan(chunk_trials=2, grid=(("theta", ("1e-3",)),), calibration=True)
    res = S.run_sweep(plan, tmp_path / "sw", progress=False, log=False)
    merged = res.point("theta=1e-3")["results"]["sigma_calibration"]
    chunks = [json.loads(p.read_text())["result"]["sigma_calibration"] for p in sorted((tmp_path / "sw" / "chunks").glob("*.json"))]
    assert len(chunks) == 2 and merged["n"] == sum(c["n"] for c in chunks) > 0
    assert merged["rows"]["planned_theta=0.001"]["n"] == merged["n"]


# ----------------------------------------------------------------------------- local runs


def test_one_chunk_is_the_plain_run(device, tmp_path):
    """A point of one chunk holds exactly the numbers of run_chain_game on its config."""
    plan = tiny_plan(device, chunk_trials=None)
    res = S.run_sweep(plan, tmp_path / "sw", progress=False, log=False)
    for p, (name, numbers) in zip(plan.points, res.numbers()):
        torch.set_num_threads(1)
        ref = run_chain_game(p.config, progress=False, run_name=chain_name(p.config)).to_dict()
        ref = json.loads(json.dumps(ref))
        assert numbers == {k: v for k, v in ref.items() if k not in ("timing", "environment")}
        assert numbers["config"]["device"] == str(device)


def test_two_chunks_hold_the_big_runs_trials():
    """A chunk carries a trial offset: its q0 are rows offset.. of the big run's "q0" stream, so
    the rows that draw nothing else (all-to-all, none: deterministic given q0) merge to the
    1-chunk run's numbers; the planned rows draw from the chunk's own batched streams."""
    base = ChainGameConfig(trials=5, iterations=6, thetas=(1e-2,), references=("all-to-all", "none"))
    torch.set_num_threads(1)
    whole = run_chain_game(base, progress=False)
    plan = S.plan_sweep("chain_game", base, chunk_trials=3)
    parts = [run_chain_game(c.config, progress=False).to_dict() for c in plan.points[0].chunks]
    assert [c.config.trial_offset for c in plan.points[0].chunks] == [0, 3]
    from torchcomm.experiment.chain_game import ChainGameResults
    merged = ChainGameResults.from_dict(S.merge_chain_game(parts, [3, 2], base))
    for ref in ("all-to-all", "none"):
        a, b = merged.row(policy=ref), whole.row(policy=ref)
        assert a.utility_mean == pytest.approx(b.utility_mean, rel=1e-12, abs=1e-12)
        assert a.utility_std == pytest.approx(b.utility_std, rel=1e-9, abs=1e-12)
    # the chunks' planned streams are their own (batch_subseed): not the big run's draws
    assert merged.row(theta=1e-2).comm_rate != whole.row(theta=1e-2).comm_rate


def test_chunked_sweep_on_device_files_and_resume(device, tmp_path):
    out = tmp_path / "sw"
    plan = tiny_plan(device)
    lines = []
    res = S.run_sweep(plan, out, progress=None, log=lines.append)
    assert sorted(p.name for p in (out / "chunks").iterdir()) == [f"p000{i}_c000{k}.json" for i in (0, 1) for k in (0, 1)]
    assert {"sweep.json", "results.json", "results.csv", "chunks"} <= {p.name for p in out.iterdir()}
    assert sum(ln.startswith("chunk ") and "trials/s" in ln for ln in lines) == 4  # log lines (not a TTY)
    assert "trials/s" in lines[-1] and res.timing["chunks_run"] == 4 and res.timing["trials_per_s"] > 0
    loaded = S.SweepResults.load(out)
    assert loaded.numbers() == res.numbers()
    rows = res.summary_rows()
    assert [r["point"] for r in rows] == ["theta=0"] * 2 + ["theta=1e-2"] * 2 and rows[0]["trials"] == 3
    # resume: a lost record is recomputed alone, the others are kept byte for byte
    keep = (out / "chunks" / "p0000_c0000.json").read_bytes()
    (out / "chunks" / "p0001_c0001.json").unlink()
    (out / "chunks" / ".p0001_c0001.json.abc.tmp").write_text('{"half')  # a killed write
    again = S.run_sweep(plan, out, progress=False, log=False)
    assert again.timing["chunks_run"] == 1 and again.timing["chunks_skipped"] == 3
    assert again.numbers() == res.numbers()
    assert (out / "chunks" / "p0000_c0000.json").read_bytes() == keep
    assert not list((out / "chunks").glob(".*.tmp"))


def _corrupt_truncate(p):
    p.write_bytes(p.read_bytes()[:100])


def _corrupt_foreign(p):
    d = json.loads(p.read_text())
    d["sweep_hash"] = "0" * 16
    p.write_text(json.dumps(d))


def _corrupt_edit(p):
    d = json.loads(p.read_text())
    d["result"]["results"][0]["utility_final"] += 1.0
    p.write_text(json.dumps(d))


def _corrupt_config(p):
    d = json.loads(p.read_text())
    d["config"]["seed"] += 1
    p.write_text(json.dumps(d))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("finished") / "sw"
    plan = tiny_plan()
    S.run_sweep(plan, out, progress=False, log=False)
    return plan, out


@pytest.mark.parametrize("corrupt, msg", [(_corrupt_truncate, "corrupted or truncated"),
                                          (_corrupt_foreign, "belongs to another sweep"),
                                          (_corrupt_edit, "fails its checksum"),
                                          (_corrupt_config, "another chunk config")])
def test_damaged_record_is_an_error(finished, tmp_path, corrupt, msg):
    plan, src = finished
    out = tmp_path / "sw"
    shutil.copytree(src, out)
    corrupt(out / "chunks" / "p0001_c0000.json")
    before = (out / "results.json").read_bytes()
    with pytest.raises(S.SweepError, match=msg) as e:
        S.run_sweep(plan, out, progress=False, log=False)
    assert "p0001_c0000.json" in str(e.value)
    assert (out / "results.json").read_bytes() == before  # nothing merged, nothing rewritten


def test_foreign_files_and_folders_are_refused(finished, tmp_path):
    plan, src = finished
    out = tmp_path / "sw"
    shutil.copytree(src, out)
    (out / "chunks" / "p0007_c0000.json").write_text("{}")
    with pytest.raises(S.SweepError, match="not a chunk record of this sweep"):
        S.run_sweep(plan, out, progress=False, log=False)
    # another sweep's folder: refused before anything is written
    other = tiny_plan(chunk_trials=1)
    snap = {p: p.read_bytes() for p in src.rglob("*") if p.is_file()}
    with pytest.raises(S.SweepError, match="holds another sweep.*chunk_trials: 2 -> 1"):
        S.run_sweep(other, src, progress=False, log=False)
    assert {p: p.read_bytes() for p in src.rglob("*") if p.is_file()} == snap
    # a folder that is not a sweep's (e.g. a chain_game run folder)
    run = tmp_path / "run"
    run.mkdir()
    (run / "results.json").write_text("{}")
    with pytest.raises(S.SweepError, match="not empty and holds no sweep.json"):
        S.run_sweep(plan, run, progress=False, log=False)
    assert [p.name for p in run.iterdir()] == ["results.json"]


def test_unavailable_device_is_a_clear_error(tmp_path):
    with pytest.raises(C.ConfigError, match="not a torch device"):
        S.run_sweep(tiny_plan("gpu0"), tmp_path / "a", log=False)
    if not torch.cuda.is_available():
        with pytest.raises(C.ConfigError, match="CUDA is not available"):
            S.run_sweep(tiny_plan("cuda"), tmp_path / "b", log=False)
    assert not list(tmp_path.iterdir())


def test_progress_bar_forced(tmp_path, capsys):
    S.run_sweep(tiny_plan(grid=()), tmp_path / "sw", progress=True, log=False)
    assert "chunk" in capsys.readouterr().err


# ----------------------------------------------------------------------------- CLI

CLI_ARGS = ["chain_game", "--grid", "theta=0,1e-2", "--set", "trials=3", "--set", "iterations=3",
            "--set", "references=none", "--chunk-trials", "2", "--no-progress"]


def _main(argv):
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import sweep as script
    finally:
        sys.path.pop(0)
    return script.main(argv)


def test_cli_equals_api(tmp_path, capsys):
    assert _main(CLI_ARGS + ["--out", str(tmp_path / "cli")]) == 0
    assert "results.json" in capsys.readouterr().out
    api = S.run_sweep(tiny_plan(thetas=ChainGameConfig().thetas), tmp_path / "api", progress=False, log=False)
    cli = S.SweepResults.load(tmp_path / "cli")
    assert cli.sweep_hash == api.sweep_hash and cli.numbers() == api.numbers()


@pytest.mark.parametrize("extra, msg", [
    (["--grid", "bogus=1"], "unknown config key 'bogus'"),
    (["--grid", "seed=x"], "expected int"),
    (["--grid", "seed="], "empty list"),
    (["--set", "trials=-2"], "trials: expected an int >= 1"),
    (["--chunk-trials", "-1"], "--chunk-trials: expected an int >= 1"),
    (["--threads", "0"], "--threads"),
    (["--set", "nope=1"], "unknown config key 'nope'"),
    (["--device", "tpu"], "not a torch device"),
    (["--device", "meta"], "not supported"),
])
def test_cli_bad_input_exits_2(tmp_path, capsys, extra, msg):
    out = tmp_path / "sw"
    with pytest.raises(SystemExit) as e:
        _main(CLI_ARGS + ["--out", str(out)] + extra)
    if e.value.code == 2 and msg in capsys.readouterr().err:
        assert not out.exists()
        return
    pytest.fail(f"expected exit 2 with {msg!r}")


def test_cli_out_of_another_sweep_exits_2(finished, capsys):
    _, src = finished
    snap = {p: p.read_bytes() for p in src.rglob("*") if p.is_file()}
    assert _main(CLI_ARGS + ["--out", str(src), "--set", "iterations=4"]) == 2
    assert "holds another sweep" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in src.rglob("*") if p.is_file()} == snap


def test_cli_dry_run(capsys, tmp_path):
    assert _main(CLI_ARGS + ["--out", str(tmp_path / "x"), "--dry-run"]) == 0
    assert "2 points, 4 chunks" in capsys.readouterr().out and not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------- SIGKILL


def test_sigkill_part_way_then_resume_equals_uninterrupted(tmp_path):
    """Kill a real sweep process with SIGKILL after its first record, re-run the same
    command, compare the merged numbers with an uninterrupted run."""
    out = tmp_path / "killed"
    args = ["chain_game", "--out", str(out), "--grid", "theta=0,1e-2", "--set", "trials=12", "--set", "iterations=12",
            "--set", "references=none", "--chunk-trials", "2", "--quiet"]
    cmd = [sys.executable, str(SCRIPT)] + args
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    chunks, deadline = out / "chunks", time.monotonic() + 120
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if chunks.exists() and any(p.suffix == ".json" for p in chunks.iterdir()):
                break
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
        err = proc.stderr.read().decode()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL, err
    before = {p.name: p.read_bytes() for p in chunks.glob("*.json")}
    assert 1 <= len(before) < 12, sorted(before)
    rerun = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    after = {p.name: p.read_bytes() for p in chunks.glob("*.json")}
    assert len(after) == 12 and all(after[k] == v for k, v in before.items())  # done chunks not redone
    plan = tiny_plan(chunk_trials=2, trials=12, iterations=12, thetas=ChainGameConfig().thetas)
    whole = S.run_sweep(plan, tmp_path / "whole", progress=False, log=False)
    resumed = S.SweepResults.load(out)
    assert resumed.sweep_hash == whole.sweep_hash
    assert resumed.numbers() == whole.numbers()
    assert resumed.timing["chunks_skipped"] == len(before)


# ----------------------------------------------------------------------------- Ray


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray (127.0.0.1, 2 CPUs, no dashboard) for the module; skipped without Ray."""
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray = pytest.importorskip("ray", exc_type=ImportError)  # absent or broken: skip
    S.import_ray(local=True)
    tmp = tempfile.mkdtemp(prefix="tcray-", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    ray.init(address="local", num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", _temp_dir=tmp,
             object_store_memory=100 * 1024 ** 2, log_to_driver=False, configure_logging=False)
    try:
        yield ray
    finally:
        ray.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)


def test_ray_equals_local(ray_local, tmp_path):
    plan = tiny_plan()
    local = S.run_sweep(plan, tmp_path / "local", progress=False, log=False)
    remote = S.run_sweep(plan, tmp_path / "ray", backend="ray", progress=False, log=False)
    assert remote.numbers() == local.numbers()
    recs = [json.loads(p.read_text()) for p in sorted((tmp_path / "ray" / "chunks").iterdir())]
    assert {r["backend"] for r in recs} == {"ray"} and all(r["pid"] != os.getpid() for r in recs)
    assert ray_local.is_initialized()  # a Ray the caller started is left running


def test_ray_finishes_a_sweep_started_locally(ray_local, finished, tmp_path):
    plan, src = finished
    out = tmp_path / "sw"
    shutil.copytree(src, out)
    for p in list((out / "chunks").iterdir())[1:]:
        p.unlink()
    res = S.run_sweep(plan, out, backend="ray", progress=False, log=False)
    assert res.timing["chunks_run"] == 3
    assert res.numbers() == S.SweepResults.load(src).numbers()


def test_ray_without_gpus_rejects_cuda_chunks(ray_local, tmp_path):
    with pytest.raises(S.SweepError, match="asks for 1 GPU but the Ray cluster has 0"):
        S.run_sweep(tiny_plan(), tmp_path / "sw", backend="ray", gpus_per_chunk=1.0, progress=False, log=False)


# ----------------------------------------------------------------------------- registry


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    trials: int = 5
    seed: int = 0
    scale: float = 1.0


@dataclasses.dataclass
class ToyResults:
    values: list

    def to_dict(self):
        return {"values": self.values}


def run_toy(cfg):
    """Trial t is seeded seed + t: chunks with trial-range seeds hold exactly the big run's trials."""
    return ToyResults([cfg.scale * float(torch.rand((), generator=torch.Generator().manual_seed(cfg.seed + t)))
                       for t in range(cfg.trials)])


def merge_toy(results, trials, cfg):
    return {"values": [v for r in results for v in r["values"]]}


def test_registered_experiment_with_trial_range_seeds_merges_to_the_big_run(tmp_path):
    exp = S.register(S.Experiment("toy", ToyConfig, run_toy, merge_toy, seeds="trials"), replace=True)
    assert "toy" in S.experiments()
    plan = S.plan_sweep("toy", ToyConfig(trials=5, seed=10), grid={"scale": [1.0, 2.0]}, chunk_trials=2)
    assert [c.seed for c in plan.points[0].chunks] == [10, 12, 14]
    res = S.run_sweep(plan, tmp_path / "toy", progress=False, log=False)
    for p, (_, numbers) in zip(plan.points, res.numbers()):
        assert numbers == run_toy(p.config).to_dict()
    # without a merge: the chunk results side by side
    plain = S.register(dataclasses.replace(exp, name="toy_stacked", merge=None), replace=True)
    res = S.run_sweep(S.plan_sweep(plain, ToyConfig(trials=3), chunk_trials=2), tmp_path / "st", progress=False,
                      log=False)
    assert res.points[0]["results"]["trials"] == [2, 1] and len(res.points[0]["results"]["chunks"]) == 2
    with pytest.raises(S.SweepError, match="lacks the fields"):
        S.Experiment("bad", _NoTrials, run_toy)


@dataclasses.dataclass(frozen=True)
class _NoTrials:
    seed: int = 0


def test_info_gathering_chunks_hold_the_big_runs_worlds(tmp_path):
    """Trial-offset chunks evaluate exactly the big run's worlds (the reachable-overlap matrices
    and the deterministic centralised reference depend on the worlds only, trial by trial);
    the merged curve statistics are those of all trials."""
    ig = pytest.importorskip("torchcomm.experiment.info_gathering")
    base = ig.InfoGatheringConfig(world=ig.TINY_WORLD, protocol="worlds", trials=3, robot_iterations=6, report_every=3,
                                  sims_per_iteration=3, scenarios=("all-to-all", "none", "centralised"), example_trial=2,
                                  reference_beam_width=8, reference_check=False)
    plan = S.plan_sweep("info_gathering", base, chunk_trials=2)
    assert [(c.seed, c.offset, c.trials, c.config.trial_offset, c.config.example_trial)
            for c in plan.points[0].chunks] == [(0, 0, 2, 0, 0), (0, 2, 1, 2, 0)]
    assert plan.points[0].chunks[1].config.world_seeds() == base.world_seeds()[2:]
    res = S.run_sweep(plan, tmp_path / "ig", progress=False, log=False)
    merged = res.points[0]["results"]
    torch.set_num_threads(1)
    whole = json.loads(json.dumps(ig.run_info_gathering(base, progress=False).to_dict()))
    assert merged["overlap"] == whole["overlap"]
    c, w = merged["scenarios"]["centralised"], whole["scenarios"]["centralised"]
    assert c["reward_percent_final_by_trial"] == w["reward_percent_final_by_trial"]
    assert ig.InfoGatheringResults.from_dict(merged).config == base
    for s in base.scenarios:
        m = merged["scenarios"][s]
        fin = torch.tensor(m["reward_percent_final_by_trial"], dtype=torch.float64)
        assert len(fin) == 3 and len(m["request_rates_by_trial"]) == 3
        for row in m.get("reward_percent_by_trial", []):  # [counts][E]
            assert len(row) == 3
        if "reward_percent_by_trial" in m:
            assert m["reward_percent_by_trial"][-1] == m["reward_percent_final_by_trial"]
        assert m["reward_percent_mean"][-1] == pytest.approx(float(fin.mean()))
        assert m["reward_percent_std"][-1] == pytest.approx(float(fin.std()))
    assert merged["claims"]["final_reward_percent"]["none"] == merged["scenarios"]["none"]["reward_percent_mean"][-1]
    assert {r["scenario"] for r in res.summary_rows()} == set(base.scenarios)


def test_cli_ray_backend_starts_and_stops_its_own_ray(tmp_path, finished):
    """The whole CLI path: a local Ray on 127.0.0.1 started and shut down by the command."""
    pytest.importorskip("ray", exc_type=ImportError)
    plan, src = finished
    before = set(Path("/tmp").glob("tcray-*"))
    out = tmp_path / "cli_ray"
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    run = subprocess.run([sys.executable, str(SCRIPT)] + CLI_ARGS + ["--out", str(out), "--backend", "ray"],
                         env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "starting a local Ray on 127.0.0.1" in run.stderr
    res = S.SweepResults.load(out)
    assert res.backend == "ray" and res.numbers() == S.SweepResults.load(src).numbers()
    assert set(Path("/tmp").glob("tcray-*")) <= before  # its temp folder is removed


def test_ray_sweep_killed_part_way_resumes_to_the_local_results(tmp_path):
    """The issue's acceptance: a sweep started with the Ray backend is SIGKILLed part-way
    (its whole process group, Ray's own processes included), re-run with the same command,
    and the merged results equal an uninterrupted local-backend run's."""
    pytest.importorskip("ray", exc_type=ImportError)
    out = tmp_path / "killed_ray"
    args = ["chain_game", "--out", str(out), "--grid", "theta=0,1e-2", "--set", "trials=12", "--set", "iterations=12",
            "--set", "references=none", "--chunk-trials", "2", "--quiet", "--backend", "ray"]
    cmd = [sys.executable, str(SCRIPT)] + args
    env = {**os.environ, "OMP_NUM_THREADS": "1", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    chunks, deadline = out / "chunks", time.monotonic() + 240
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if chunks.exists() and any(p.suffix == ".json" for p in chunks.iterdir()):
                break
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
        err = proc.stderr.read().decode()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL, err[-3000:]
    before = {p.name: p.read_bytes() for p in chunks.glob("*.json")}
    assert 1 <= len(before) < 12, sorted(before)
    rerun = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    after = {p.name: p.read_bytes() for p in chunks.glob("*.json")}
    assert len(after) == 12 and all(after[k] == v for k, v in before.items())  # done chunks not redone
    plan = tiny_plan(chunk_trials=2, trials=12, iterations=12, thetas=ChainGameConfig().thetas)
    whole = S.run_sweep(plan, tmp_path / "whole_local", backend="local", progress=False, log=False)
    resumed = S.SweepResults.load(out)
    assert resumed.backend == "ray"
    assert resumed.sweep_hash == whole.sweep_hash
    assert resumed.numbers() == whole.numbers()
    assert resumed.timing["chunks_skipped"] == len(before)
