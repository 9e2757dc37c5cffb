"""The config/CLI layer: flags generated from the config dataclass, --config < flags < --set,
--print-config, and every bad input one line on stderr with exit status 2 (no traceback).
In-process for the many cases, a few real subprocesses in a temp dir (none runs an experiment)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from torchcomm.experiment import cli
from torchcomm.experiment import config as C

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ROOT / "scripts" / "sweep.py"


@dataclasses.dataclass(frozen=True)
class Opt:
    lr: float = 0.1
    decay: float = 0.5


@dataclasses.dataclass(frozen=True)
class Toy:
    """A toy config.

    Attributes:
        trials: trials per run.
        seed: base seed.
        thetas: the swept values,
            several.
        noise_scale: belief noise.
        mode: one of two.
        device: torch device.
        opt: optimiser.
    """

    trials: int = 4
    seed: int = 0
    thetas: tuple[float, ...] = (0.0, 1e-3)
    noise_scale: float = 0.1
    mode: str = "a"
    device: str = "cpu"
    opt: Opt = Opt()

    def __post_init__(self):
        C.require(self.trials >= 1, f"trials: expected an int >= 1, got {self.trials!r}")
        C.require(self.mode in ("a", "b"), f"mode: expected one of ('a', 'b'), got {self.mode!r}")


CLI = cli.ConfigCli(Toy, prog="toy.py", description="Toy.\n\nMore.", experiment="toy")


def _fail(argv, capsys):
    with pytest.raises(SystemExit) as e:
        CLI.parse(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("toy.py: error: "), err  # one line, no usage, no traceback
    return lines[0]


def test_flags_from_the_dataclass_and_precedence(tmp_path):
    args, cfg = CLI.parse(["--trials", "3", "--thetas", "0,1e-2", "--opt.lr", "0.5", "--noise-scale", "0.2"])
    assert cfg == Toy(trials=3, thetas=(0.0, 1e-2), noise_scale=0.2, opt=Opt(lr=0.5))
    assert CLI.parse(["--thetas", "0", "1e-2"])[1].thetas == (0.0, 1e-2)  # several words = a comma list
    assert CLI.parse(["--thetas", "[0, 0.25]"])[1].thetas == (0.0, 0.25)  # a JSON list
    # defaults < --config FILE < flags < --set
    C.save_config(Toy(trials=7, seed=5, opt=Opt(decay=0.9)), tmp_path / "config.json", experiment="toy")
    _, cfg = CLI.parse(["--config", str(tmp_path / "config.json"), "--trials", "2", "--set", "trials=9",
                        "--set", "opt.lr=0.3"])
    assert cfg == Toy(trials=9, seed=5, opt=Opt(lr=0.3, decay=0.9))
    assert CLI.parse(["--set", "thetas=[]"])[1].thetas == ()  # an explicit empty list is allowed via --set


def test_help_lists_every_key_with_its_doc(capsys):
    with pytest.raises(SystemExit) as e:
        CLI.parse(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0
    for flag in ("--trials", "--opt.lr", "--opt.decay", "--noise_scale", "--noise-scale", "--set", "--config",
                 "--print-config", "--out", "--threads"):
        assert flag in out, flag
    assert "the swept values, several. (default [0.0, 0.001])" in " ".join(out.split())


def test_print_config(capsys):
    args, cfg = CLI.parse(["--print-config", "--trials", "2", "--out", "/sys/not_checked"])
    assert args.print_config and json.loads(capsys.readouterr().out) == C.to_dict(cfg)


@pytest.mark.parametrize("argv, msg", [
    (["--set", "trails=3"], "unknown config key 'trails' (valid keys: device, mode, noise_scale, opt.decay, opt.lr"),
    (["--trails", "3"], "unrecognized arguments: --trails 3"),
    (["--tri", "3"], "unrecognized arguments: --tri 3"),  # no silent abbreviations
    (["--trials", "abc"], "config key 'trials': expected int, got 'abc'"),
    (["--trials", "1.5"], "config key 'trials': expected int, got '1.5'"),
    (["--trials", "-2"], "trials: expected an int >= 1, got -2"),
    (["--mode", "c"], "mode: expected one of ('a', 'b'), got 'c'"),
    (["--thetas", ""], "--thetas: expected at least one value, got an empty list"),
    (["--thetas"], "argument --thetas: expected at least one argument"),
    (["--set", "thetas="], "--set thetas=: expected at least one value, got an empty list (write thetas=[] for none)"),
    (["--thetas", "0,x"], "config key 'thetas[1]': expected float, got 'x'"),
    (["--set", "trials"], "override 'trials': expected key=value"),
    (["--device", "meta"], "device: 'meta' is not supported"),
    (["--device", "potato"], "device: 'potato' is not a torch device"),
    (["--device", "cuda:99"], "device: 'cuda:99' requested but"),
    (["--threads", "-1"], "--threads: expected an int >= 0 (0 keeps torch's default), got -1"),
    (["--threads", "two"], "argument --threads: invalid int value: 'two'"),
    (["--config", "/nonexistent/c.json"], "config file /nonexistent/c.json does not exist"),
])
def test_bad_input_is_one_line_and_exit_2(argv, msg, capsys):
    assert msg in _fail(argv, capsys)


def test_bad_out_and_bad_config_file(tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert f"--out {f} is a file, not a folder" in _fail(["--out", str(f)], capsys)
    assert "is a file, so the folder cannot be created" in _fail(["--out", str(f / "sub")], capsys)
    if Path("/sys").is_dir():
        assert "--out /sys/tc_out cannot be created (/sys is not writable)" in _fail(["--out", "/sys/tc_out"], capsys)
    (tmp_path / "trunc.json").write_text('{"config": {"trials": ')
    assert "trunc.json is corrupted or truncated" in _fail(["--config", str(tmp_path / "trunc.json")], capsys)
    # a folder of another config of this experiment, and one of another experiment: refused, untouched
    run = tmp_path / "run"
    C.save_config(Toy(trials=5), run / "config.json", experiment="toy")
    assert "holds another config of toy (trials: 5 -> 4)" in _fail(["--out", str(run)], capsys)
    assert CLI.parse(["--out", str(run), "--trials", "5"])[1].trials == 5  # its own config: a resume
    C.save_config(Toy(), tmp_path / "cg" / "config.json", experiment="chain_game")
    assert "holds a run of 'chain_game', not 'toy'" in _fail(["--out", str(tmp_path / "cg")], capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cg", "file.txt", "run", "trunc.json"]


def test_field_selection_and_aliases(capsys):
    small = cli.ConfigCli(Toy, prog="toy.py", fields=("trials", "seed"), aliases={"theta": "thetas"})
    _, cfg = small.parse(["--trials", "2", "--theta", "0.5"])
    assert cfg.trials == 2 and cfg.thetas == (0.5,)
    with pytest.raises(SystemExit):
        small.parse(["--mode", "b"])
    assert "unrecognized arguments: --mode b" in capsys.readouterr().err
    with pytest.raises(C.ConfigError, match="fields: unknown config keys"):
        cli.ConfigCli(Toy, prog="x", fields=("nope",))


# ----------------------------------------------------------------------------- subprocesses

TOY_SCRIPT = '''
import dataclasses, sys
from pathlib import Path
from torchcomm.experiment import cli, runtime

@dataclasses.dataclass(frozen=True)
class Cfg:
    trials: int = 2
    seed: int = 0
    thetas: tuple[float, ...] = (0.0,)

CLI = cli.ConfigCli(Cfg, prog="toy.py", experiment="toy")

def main(argv=None):
    args, cfg = CLI.parse(argv)
    if args.print_config:
        return 0
    cli.set_threads(args.threads)
    with cli.exit_on_error(CLI.prog):
        with runtime.RunFolder(args.out or Path("runs/toy"), "toy", cfg) as run:
            done = run.records()  # a damaged checkpoint: one line, exit 2
            for t in range(cfg.trials):
                if f"t{t}" not in done:
                    run.write_record(f"t{t}", {"v": runtime.subseed(cfg.seed, f"trial/{t}") % 97})
            run.write_results({"sum": sum(r["v"] for r in run.records().values())})
    return 0

sys.exit(main())
'''


def _run(args, cwd, script=None):
    cmd = [sys.executable, str(script or SWEEP)] + args
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=180)


def test_script_adopting_the_cli_and_runtime(tmp_path):
    script = tmp_path / "toy.py"
    script.write_text(textwrap.dedent(TOY_SCRIPT))
    ok = _run(["--out", "r", "--trials", "3"], tmp_path, script)
    assert ok.returncode == 0, ok.stderr
    assert json.loads((tmp_path / "r" / "results.json").read_text())["sum"] >= 0
    rec = tmp_path / "r" / "partial" / "t1.json"
    d = json.loads(rec.read_text())
    d["payload"]["v"] = 99  # an edited checkpoint
    rec.write_text(json.dumps(d))
    bad = _run(["--out", "r", "--trials", "3"], tmp_path, script)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
    assert "t1.json fails its checksum" in bad.stderr and "Traceback" not in bad.stderr


def test_sweep_script_print_config_and_errors(tmp_path):
    ok = _run(["chain_game", "--print-config", "--trials", "3", "--set", "beta.gamma=0.5"], tmp_path)
    assert ok.returncode == 0, ok.stderr
    got = json.loads(ok.stdout)
    assert got["trials"] == 3 and got["beta"]["gamma"] == 0.5
    (tmp_path / "f").write_text("x")
    bad = _run(["chain_game", "--out", "f", "--device", "cpu"], tmp_path)
    assert bad.returncode == 2 and bad.stderr.strip() == "sweep.py: error: --out f is a file, not a folder"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def _script(name):
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(f"{name}_script", root / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("name, args, message", [
    ("chain_game", ["--device", "meta"], "'meta' is not supported"),
    ("chain_game", ["--threads", "-1"], "--threads: expected an int >= 0"),
    ("chain_game", ["--thetas="], "--thetas: expected at least one value"),
    ("chain_game", ["--set", "beta.gama=1"], "unknown config key 'beta.gama'"),
    ("chain_game", ["--trails", "3"], "unrecognized arguments"),
    ("info_gathering", ["--device", "meta"], "'meta' is not supported"),
    ("info_gathering", ["--threads", "-1"], "--threads: expected an int >= 0"),
    ("info_gathering", ["--scenarios="], "--scenarios: expected at least one value"),
    ("info_gathering", ["--protocol", "bogus"], "protocol: expected one of"),
    ("budget", ["--threads", "-1"], "--threads: expected an int >= 0"),
    ("budget", ["--budgets="], "--budgets: expected at least one value"),
    ("budget", ["--set", "chain.beta.gama=1"], "unknown config key 'chain.beta.gama'"),
    ("budget", ["--chain.beta.gamma", "1.5"], "beta: expected beta0 > 0, beta_min > 0, gamma in (0, 1]"),
    ("budget", ["--budgets", "-1"], "budgets: expected finite numbers >= 0"),
    ("budget", ["--trails", "3"], "unrecognized arguments"),
])
def test_experiment_scripts_bad_input_is_one_line_and_exit_2(name, args, message, tmp_path, capsys):
    """The experiment scripts' generated CLI: every bad input exits 2 with one line, writes nothing."""
    script = _script(name)
    with pytest.raises(SystemExit) as e:
        script.main(["--out", str(tmp_path / "run"), "--no-progress", *args])
    err = capsys.readouterr().err
    assert e.value.code == 2 and message in err and err.count("\n") == 1, err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("name", ["chain_game", "info_gathering", "budget"])
def test_experiment_scripts_refuse_a_file_as_out(name, tmp_path, capsys):
    script = _script(name)
    (tmp_path / "f").write_text("x")
    with pytest.raises(SystemExit) as e:
        script.main(["--out", str(tmp_path / "f"), "--no-progress"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "is a file, not a folder" in err and err.count("\n") == 1, err
    assert (tmp_path / "f").read_text() == "x"


def test_old_run_folder_resumes_and_a_real_difference_exits_2_naming_the_field(tmp_path, capsys):
    """Config identity (``config.added_field``): a folder written before ``trial_offset`` existed
    (its config.json lacks the key) is this run's and resumes; a folder whose stored config
    differs in a real value is refused with exit status 2, one line naming the field, nothing written."""
    script = _script("chain_game")
    out = tmp_path / "run"
    args = ["--out", str(out), "--no-progress", "--trials", "2", "--iterations", "2", "--thetas", "0",
            "--set", "references=none"]
    script.main(args)
    manifest = out / "config.json"
    data = json.loads(manifest.read_text())
    assert data["config"].pop("trial_offset") == 0  # as an old folder wrote it
    manifest.write_text(json.dumps(data))
    first = json.loads((out / "results.json").read_text())
    script.main(args)  # resumes: same config, same numbers
    again = json.loads((out / "results.json").read_text())
    volatile = ("timing", "environment", "run_name")
    assert {k: v for k, v in again.items() if k not in volatile} == \
        {k: v for k, v in first.items() if k not in volatile}
    capsys.readouterr()
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for extra, msg in ((["--trials", "3"], "trials: 2 -> 3"), (["--set", "trial_offset=4"], "trial_offset: (absent) -> 4")):
        with pytest.raises(SystemExit) as e:
            script.main(args + extra)
        err = capsys.readouterr().err
        assert e.value.code == 2 and msg in err and err.count("\n") == 1, err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
