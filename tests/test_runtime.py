"""Run-folder runtime and checkpoint records: lock, ownership refused before writing,
config first / results last, every damaged or foreign record an error naming the file,
hashed sub-seeds; and the split of the sweep (no experiment imported by the sweep)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from torchcomm.experiment import config as C
from torchcomm.experiment import records as REC
from torchcomm.experiment import runtime as RT
from torchcomm.experiment import seeding as SD
from torchcomm.experiment.errors import RecordError, RunError, RunFolderError

ROOT = Path(__file__).resolve().parents[1]


@dataclasses.dataclass(frozen=True)
class Inner:
    gamma: float = 0.9


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    trials: int = 4
    seed: int = 0
    thetas: tuple[float, ...] = (0.0, 1e-3)
    inner: Inner = Inner()


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _finished(tmp_path) -> Path:
    out = tmp_path / "run"
    with RT.RunFolder(out, "toy", ToyConfig()) as run:
        assert run.new
        run.write_record("part_a", {"x": [1.0, 0.1 + 0.2], "n": 3})
        run.write_record("part_b", {"x": [2.0]})
        run.write_results({"done": True})
    return out


# ----------------------------------------------------------------------------- seeds


def test_subseed_is_the_chain_game_scheme_and_spreads():
    from torchcomm.experiment import chain_game

    for seed in (0, 1, 7, 123456):
        for stream in ("q0", "planned", "none", "random", "world/3"):
            assert RT.subseed(seed, stream) == chain_game.subseed(seed, stream)  # one scheme everywhere
    seeds = {RT.subseed(s, k) for s in range(50) for k in ("q0", "planned")}
    assert len(seeds) == 100 and all(0 <= s < 2**63 for s in seeds)  # neighbouring seeds share no stream


# ----------------------------------------------------------------------------- folder lifecycle


def test_config_first_results_last_and_resume(tmp_path):
    out = _finished(tmp_path)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["experiment"] == "toy" and cfg["format"] == RT.RUN_FORMAT
    assert cfg["config"] == {"trials": 4, "seed": 0, "thetas": [0.0, 0.001], "inner": {"gamma": 0.9}}
    assert (out / "results.json").exists()
    # the same config resumes: records are back exactly, a stale results.json is removed on open
    with RT.RunFolder(out, "toy", ToyConfig()) as run:
        assert run.new is False and not run.finished
        assert run.records() == {"part_a": {"x": [1.0, 0.1 + 0.2], "n": 3}, "part_b": {"x": [2.0]}}
        assert run.read_record("part_a")["x"][1] == 0.1 + 0.2  # floats exact through the record
        assert run.read_record("missing") is None
    assert not (out / "results.json").exists()  # a run re-opened and killed never looks finished


def test_folder_of_another_experiment_or_config_is_refused_before_writing(tmp_path):
    out = _finished(tmp_path)
    snap = _snapshot(out)
    with pytest.raises(RunFolderError, match=r"holds a run of 'toy', not 'other'"):
        RT.RunFolder(out, "other", ToyConfig()).open()
    with pytest.raises(RunFolderError, match=r"another config of toy \(inner.gamma: 0.9 -> 0.5; trials: 4 -> 2\)"):
        RT.RunFolder(out, "toy", ToyConfig(trials=2, inner=Inner(0.5))).open()
    assert _snapshot(out) == snap  # nothing written, results.json kept
    # a non-empty folder without config.json (e.g. a sweep's) is not taken over
    other = tmp_path / "other"
    other.mkdir()
    (other / "sweep.json").write_text("{}")
    with pytest.raises(RunFolderError, match="is not empty and holds no config.json"):
        RT.RunFolder(other, "toy", ToyConfig()).open()
    assert [p.name for p in other.iterdir()] == ["sweep.json"]


@dataclasses.dataclass(frozen=True)
class ToyConfigLater:
    """:class:`ToyConfig` after a release added fields (the identity rule of ``added_field``)."""

    trials: int = 4
    seed: int = 0
    thetas: tuple[float, ...] = (0.0, 1e-3)
    inner: Inner = Inner()
    trial_offset: int = C.added_field(0)
    mode: str = C.added_field("a")


def test_added_fields_at_their_defaults_keep_the_hash_and_old_folders_resume(tmp_path):
    """A field added since a folder was written, at its default, changes neither the config hash
    nor the folder check: the old folder resumes and its checksummed records are still this
    run's; a real difference (an added field set, or any other value) is refused naming it."""
    assert C.config_hash(ToyConfigLater(), 16) == C.config_hash(ToyConfig(), 16)
    assert C.identity_dict(ToyConfigLater()) == C.to_dict(ToyConfig())
    assert C.config_hash(ToyConfigLater(trial_offset=2)) != C.config_hash(ToyConfig())
    out = _finished(tmp_path)  # written by the old class: config.json without the new fields
    assert "trial_offset" not in json.loads((out / "config.json").read_text())["config"]
    with RT.RunFolder(out, "toy", ToyConfigLater()) as run:
        assert run.new is False and run.records()["part_b"] == {"x": [2.0]}  # records still check
    snap = _snapshot(out)
    for cfg, msg in ((ToyConfigLater(mode="b"), "mode: \\(absent\\) -> 'b'"), (ToyConfigLater(trial_offset=3), "trial_offset"),
                     (ToyConfigLater(trials=5), "trials: 4 -> 5")):
        with pytest.raises(RunFolderError, match=f"another config of toy \\({msg}"):
            RT.RunFolder(out, "toy", cfg).open()
    assert _snapshot(out) == snap
    # a new folder stores every field; the later class reads it back as its own run, while code
    # older than the field (which cannot know what it means) refuses it
    new = tmp_path / "new"
    with RT.RunFolder(new, "toy", ToyConfigLater()) as run:
        run.write_record("part_a", {"x": 1})
    assert json.loads((new / "config.json").read_text())["config"]["mode"] == "a"
    with RT.RunFolder(new, "toy", ToyConfigLater()) as run:
        assert run.read_record("part_a") == {"x": 1}
    with pytest.raises(RunFolderError, match=r"mode: 'a' -> \(absent\)"):
        RT.RunFolder(new, "toy", ToyConfig()).open()


def test_out_that_is_a_file_or_unwritable(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(RunFolderError, match="is a file, not a folder"):
        RT.RunFolder(f, "toy", ToyConfig()).open()
    with pytest.raises(RunFolderError, match="is a file, so the folder cannot be created"):
        RT.RunFolder(f / "sub", "toy", ToyConfig()).open()
    if Path("/sys").is_dir():  # not writable even for root
        with pytest.raises(RunFolderError, match="cannot be created"):
            RT.check_writable("/sys/torchcomm_probe/out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file.txt"]  # the probes left nothing


def test_truncated_config_json_names_the_file(tmp_path):
    out = _finished(tmp_path)
    p = out / "config.json"
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(RunFolderError, match=r"config file .*config.json is corrupted or truncated"):
        RT.RunFolder(out, "toy", ToyConfig()).open()


def test_lock_keeps_a_second_process_out(tmp_path):
    out = _finished(tmp_path)
    # another process holds the folder's filelock (a bare interpreter: no torch import)
    holder = subprocess.Popen([sys.executable, "-c", "import filelock, sys; l = filelock.FileLock(sys.argv[1]); "
                               "l.acquire(); print('held', flush=True); sys.stdin.read()", str(out / RT.LOCK_FILE)],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunFolderError, match="another process is running on"):
            RT.RunFolder(out, "toy", ToyConfig()).open()
    finally:
        holder.stdin.close()
        holder.wait(30)
    with RT.RunFolder(out, "toy", ToyConfig()) as run:  # released by the other process: ours now
        assert run.new is False


def test_writes_need_an_open_folder(tmp_path):
    run = RT.RunFolder(tmp_path / "r", "toy", ToyConfig())
    with pytest.raises(RunError, match="is not open"):
        run.write_results({})
    with pytest.raises(RunError, match="file-name stem"):
        with run:
            run.write_record("../escape", {})


# ----------------------------------------------------------------------------- records


def _edit(p):
    d = json.loads(p.read_text())
    d["payload"]["x"][0] = 99.0
    p.write_text(json.dumps(d))


def _truncate(p):
    p.write_bytes(p.read_bytes()[:50])


def _foreign_config(p):
    d = json.loads(p.read_text())
    d["config_hash"] = "0" * 16
    p.write_text(json.dumps(d))


def _foreign_experiment(p):
    d = json.loads(p.read_text())
    d["experiment"] = "chain_game"
    p.write_text(json.dumps(d))


def _renamed(p):
    p.rename(p.with_name("part_c.json"))


def _bare(p):
    p.write_text(json.dumps({"x": [1.0]}))  # an old-style partial without an envelope


def _not_json(p):
    p.with_name("notes.txt").write_text("hello")


@pytest.mark.parametrize("damage, msg", [
    (_edit, "fails its checksum"),
    (_truncate, "is corrupted or truncated"),
    (_foreign_config, "belongs to another config"),
    (_foreign_experiment, "belongs to experiment 'chain_game', not 'toy'"),
    (_renamed, "holds part 'part_a', not 'part_c'"),
    (_bare, "is not a torchcomm.record/1 record"),
    (_not_json, "is not a checkpoint record of this run"),
])
def test_damaged_or_foreign_record_is_an_error_naming_the_file(tmp_path, damage, msg):
    out = _finished(tmp_path)
    damage(out / "partial" / "part_a.json")
    with RT.RunFolder(out, "toy", ToyConfig()) as run:
        with pytest.raises(RecordError, match=msg) as e:
            run.records()
    assert "partial/part_" in str(e.value) or "notes.txt" in str(e.value)


def test_killed_write_leftovers_are_removed(tmp_path):
    out = _finished(tmp_path)
    (out / "partial" / ".part_c.json.x1.tmp").write_text('{"half')
    with RT.RunFolder(out, "toy", ToyConfig()) as run:
        assert sorted(run.records()) == ["part_a", "part_b"]
    assert not list((out / "partial").glob(".*.tmp"))


def test_read_json_names_the_file(tmp_path):
    with pytest.raises(RecordError, match=r"file .*nope.json does not exist"):
        REC.read_json(tmp_path / "nope.json")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe{")
    with pytest.raises(RecordError, match=r"bin.json is corrupted \(not UTF-8"):
        REC.read_json(tmp_path / "bin.json")
    with pytest.raises(RecordError, match="cannot be read"):
        REC.read_json(tmp_path)  # a folder
    from torchcomm.experiment.logging import read_results

    (tmp_path / "results.json").write_text('{"a": ')
    with pytest.raises(RecordError, match=r"results file .*results.json is corrupted or truncated"):
        read_results(tmp_path)


def test_truncated_binary_file_names_the_file(tmp_path):
    import torch

    p = tmp_path / "world_3.pt"
    torch.save({"x": torch.zeros(64)}, p)
    p.write_bytes(p.read_bytes()[:100])  # a killed copy
    with pytest.raises(RecordError, match=r"world file .*world_3.pt cannot be read \(RuntimeError"):
        REC.read_file(p, lambda q: torch.load(q, weights_only=True), what="world file")


def test_checksum_is_of_the_written_json():
    rec = REC.make_record({"t": (1, 2), "nan": float("nan")}, experiment="e", config_hash="h", key="k")
    assert rec["payload"] == {"t": [1, 2], "nan": None}
    assert REC.check_record(json.loads(json.dumps(rec)), "x.json", experiment="e", config_hash="h", key="k") \
        == rec["payload"]


# ----------------------------------------------------------------------------- sweep split


def test_sweep_imports_no_experiment():
    code = ("import sys; import torchcomm.experiment.sweep as S; "
            "bad = [m for m in sys.modules if m.startswith(('torchcomm.experiment.chain_game', 'torchcomm.experiment.budget', "
            "'torchcomm.experiment.info_gathering'))]; "
            "assert not bad, bad; assert 'chain_game' in S.experiments(); "
            "S.get_experiment('chain_game'); assert 'torchcomm.experiment.chain_game.registration' in sys.modules; "
            "assert S.merge_chain_game.__module__ == 'torchcomm.experiment.chain_game.merge'; "
            "assert 'torchcomm.experiment.budget' not in sys.modules; assert 'budget' in S.experiments()")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]


def test_registry_refuses_a_different_experiment_under_a_taken_name():
    from torchcomm.experiment import registry as R

    def run(cfg):
        return None

    a = R.register(R.Experiment("toy_reg", ToyConfig, run))
    assert R.register(R.Experiment("toy_reg", ToyConfig, run)) == a  # the same again: fine
    with pytest.raises(RunError, match="already registered"):
        R.register(R.Experiment("toy_reg", ToyConfig, run, seeds="trials"))
    R.unregister("toy_reg")
    assert "toy_reg" not in R.experiments()
    with pytest.raises(RunError, match="importing torchcomm.experiment.config did not register it"):
        R.get_experiment("config")  # a module of the package looked up by name, but not an experiment
    with pytest.raises(RunError, match="unknown experiment 'nope' \\(known: budget, chain_game, info_gathering"):
        R.get_experiment("nope")


def test_no_private_name_imported_across_modules_of_the_experiment_layer():
    """Issue #10: inside torchcomm/experiment/** no module imports another's ``_private`` name or
    reaches one through a module alias; the old private names stay importable as aliases."""
    import ast

    root = ROOT / "torchcomm" / "experiment"
    bad = []
    for p in sorted(root.rglob("*.py")):
        tree = ast.parse(p.read_text())
        modules = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        bad.append(f"{p.relative_to(ROOT)}:{node.lineno} from {node.module} import {a.name}")
                    modules.add(a.asname or a.name)
            elif isinstance(node, ast.Import):
                modules |= {a.asname or a.name.split(".")[0] for a in node.names}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in modules
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                bad.append(f"{p.relative_to(ROOT)}:{node.lineno} {node.value.id}.{node.attr}")
    assert bad == []
    from torchcomm.experiment import budget as B, chain_game as CG, info_gathering as IG

    public = {IG: ["run_scenario", "TrialBatch", "load_worlds", "trial_rates", "run_references", "fmt"],
              CG: ["run_body", "write_tensorboard", "row_label"], B: ["Env", "mean_se", "gap_summary", "row_label"]}
    assert not [(m.__name__, n) for m, names in public.items() for n in names if not hasattr(m, n)]
    old = {IG: ["_run", "_Batch", "_worlds", "_rates", "_references", "_fmt"], CG: ["_run", "_write_tensorboard", "_label"],
           B: ["_Env", "_mean_se", "_gap_summary", "_label"]}  # the old private aliases are gone (issue #10)
    assert not [(m.__name__, n) for m, names in old.items() for n in names if hasattr(m, n)]


def test_a_folder_of_another_seed_scheme_is_refused_before_writing(tmp_path):
    """An experiment whose numbers moved with the hashed sub-seeds (information gathering, the
    budget experiment) refuses a folder written before them (no "seeds" in config.json): its
    checkpoints have the same config hash but other numbers, so they are never resumed or
    merged. The chain game (hashed before the scheme had a name) keeps its old folders."""
    import torchcomm.experiment.budget  # noqa: F401  (registers its seed scheme)
    import torchcomm.experiment.chain_game  # noqa: F401
    import torchcomm.experiment.info_gathering  # noqa: F401

    assert RT.seed_scheme_of("info_gathering") == RT.seed_scheme_of("budget") == RT.SEED_SCHEME
    assert RT.seed_scheme_of("chain_game") is None
    RT.require_seed_scheme("toy_seeded")
    try:
        out = tmp_path / "run"
        with RT.RunFolder(out, "toy_seeded", ToyConfig()) as run:
            run.write_record("part", {"x": 1})
        data = json.loads((out / "config.json").read_text())
        assert data["seeds"] == RT.SEED_SCHEME
        with RT.RunFolder(out, "toy_seeded", ToyConfig()) as run:  # the same scheme: resumes
            assert run.read_record("part") == {"x": 1}
        del data["seeds"]  # as written before the scheme
        (out / "config.json").write_text(json.dumps(data))
        snap = _snapshot(out)
        with pytest.raises(RunFolderError, match="made with the additive seeds of before commit 6e6cc27"):
            RT.RunFolder(out, "toy_seeded", ToyConfig()).open()
        data["seeds"] = "other/9"
        (out / "config.json").write_text(json.dumps(data))
        with pytest.raises(RunFolderError, match="made with seed scheme 'other/9'"):
            RT.check_run_folder(out, "toy_seeded", ToyConfig())
        assert {k: v for k, v in _snapshot(out).items() if k.name != "config.json"} == \
            {k: v for k, v in snap.items() if k.name != "config.json"}
    finally:
        SD._SEED_SCHEMES.pop("toy_seeded", None)
    # the sweep hash of such an experiment names the scheme: an additive-seed sweep is another sweep
    from torchcomm.experiment import plan as PL
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig

    base = InfoGatheringConfig(world=TINY_WORLD, trials=2)
    h = PL.plan_sweep("info_gathering", base).hash
    saved = SD._SEED_SCHEMES.pop("info_gathering")
    try:
        assert PL.plan_sweep("info_gathering", base).hash != h
    finally:
        SD._SEED_SCHEMES["info_gathering"] = saved
