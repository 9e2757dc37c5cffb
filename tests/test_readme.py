"""Every example of README.md runs (issue #10: "all examples are executed by the tests").

- Python blocks run as written, except the experiment calls listed in :data:`PY_REDUCE`, whose
  sizes are shrunk by a textual substitution (the substitution must match: a changed example
  fails here rather than running at full size).
- Shell commands (``python scripts/...``, ``make demo``) run in-process through the script's
  ``main(argv)`` in a temporary working folder; the long ones get the extra arguments of
  :data:`REDUCE` (appended: a later flag and ``--set`` win) or the substitutions of
  :data:`SUBST`. A command in neither list runs as written.
- The commands that are not run are listed in :data:`SKIP` and :data:`SKIP_OUT`, with why.

Also checked: every example writes its own folder, and every shell command (but the skipped
ones) and every experiment's Python block states how long it took.
"""

from __future__ import annotations

import importlib.util
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TEXT = README.read_text()

#: commands that are not run, and why
SKIP = {
    "make test": "it is this test suite",
    "tensorboard --logdir runs/demo": "a server",
    "tensorboard --logdir runs/info_full/tb": "a server",
}
RAY_OUT = "runs/sw_ray"
#: examples not run here though they could: starting a local Ray takes ~40 s on this machine; the
#: same claim (Ray's numbers equal the local backend's) is tests/test_sweep.py::test_ray_equals_local
SKIP_OUT = {RAY_OUT: "a local Ray start costs ~40 s; tests/test_sweep.py::test_ray_equals_local checks it"}

_TINY_INFO = None


def tiny_info_sets() -> list:
    """``--set`` overrides that shrink an information-gathering run to seconds (the tiny world)."""
    from torchcomm.experiment import config as C
    from torchcomm.experiment.info_gathering import TINY_WORLD

    world = [f"world.{k}={C.format_value(v)}" for k, v in C.to_dict(TINY_WORLD).items()]
    rest = ["trials=2", "robot_iterations=6", "report_every=3", "sims_per_iteration=2", "calibration_trials=1",
            "calibration_grid=2", "calibration_rounds=1", "reference_beam_width=4", "reference_check=false",
            "prior_walks=4", "scenarios=all-to-all,centralised"]
    return [a for kv in world + rest for a in ("--set", kv)]


def tiny_budget_sets() -> list:
    from torchcomm.experiment import config as C
    from torchcomm.experiment.info_gathering import TINY_WORLD

    world = [f"info.world.{k}={C.format_value(v)}" for k, v in C.to_dict(TINY_WORLD).items()]
    rest = ["chain.trials=2", "chain.iterations=3", "chain.calibration_trials=1", "chain.theta_grid=1e-3,1e-1",
            "chain.channels=perfect", "chain.references=[]", "info.trials=1", "info.iterations=2",
            "info.sims_per_iteration=2", "info.calibration_trials=1", "info.theta_grid=1e-4,1e-2", "info.horizon=2",
            "info.dual_iterations=2", "info.channels=contention", "info.references=[]", "budgets=1",
            "policies=budgeted,random-b", "gap.tables=2", "gap.sizes=[[2,2]]", "gap.dual_iterations=2"]
    return [a for kv in world + rest for a in ("--set", kv)]


def _chain_tiny():
    return ["--trials", "2", "--iterations", "2", "--thetas", "0,1e-3", "--set", "references=none"]


#: --out folder -> extra arguments appended to the command (the long examples)
REDUCE = {
    "runs/demo": _chain_tiny,
    "runs/chain_small": _chain_tiny,
    "runs/chain_x": _chain_tiny,
    "runs/sw": lambda: ["--set", "trials=2", "--set", "iterations=2", "--set", "references=none"],
    "runs/sw_budget": tiny_budget_sets,
    "runs/info_full": tiny_info_sets,
    "runs/info_worlds": tiny_info_sets,
    "runs/info_small": tiny_info_sets,
    "runs/info_x": tiny_info_sets,
    "runs/ablation.json": lambda: ["--trials", "1", *tiny_info_sets()],
    "runs/budget": tiny_budget_sets,
    "runs/budget_small": tiny_budget_sets,
}
#: --out folder -> (old, new) substitutions in the command line
SUBST = {
    "runs/sw": [("seed=0:8", "seed=0:2"), ("theta=1e-4,1e-3,1e-2", "theta=1e-3")],
    "runs/sw_budget": [("seed=0:2", "seed=0:1")],
}
#: marker in a python block -> (old, new) substitutions that shrink it
PY_REDUCE = {
    "runs/api_chain": [("ChainGameConfig(trials=20, thetas=(0.0, 1e-3, 1e-2))",
                        "ChainGameConfig(trials=2, iterations=2, thetas=(0.0, 1e-3, 1e-2))")],
    "runs/sw_api": [("ChainGameConfig(trials=20, iterations=50)",
                     "ChainGameConfig(trials=2, iterations=2, references=('none',))"),
                    ('"seed": range(4)', '"seed": range(2)')],
    "runs/api_info": [("InfoGatheringConfig(trials=10, ",
                       "InfoGatheringConfig(world=TINY_WORLD, trials=2, robot_iterations=6, report_every=3, "
                       "sims_per_iteration=2, calibration_trials=1, calibration_grid=2, calibration_rounds=1, "
                       "reference_beam_width=4, reference_check=False, prior_walks=4, "),
                      ("from torchcomm.experiment.info_gathering import ",
                       "from torchcomm.experiment.info_gathering import TINY_WORLD, ")],
}
TIME = re.compile(r"\d+(\.\d+)?\s*(ms|s|min)\b")


def python_blocks() -> list:
    return re.findall(r"```python\n(.*?)```", TEXT, re.S)


def shell_commands() -> list:
    """Every command line of the ``bash`` blocks, continuation lines joined: ``(command, comment)``
    (``make demo`` appears twice: with the comment that says more)."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", TEXT, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            if line.strip():
                cmd, _, comment = line.partition("#")
                out.append((" ".join(cmd.split()), comment.strip()))
    return out


def _out_of(cmd: str) -> str | None:
    m = re.search(r"--out (\S+)", cmd)
    return m.group(1) if m else None


_SCRIPTS: dict = {}


def _script(name: str):
    if name not in _SCRIPTS:
        spec = importlib.util.spec_from_file_location(f"readme_{name}", ROOT / "scripts" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        _SCRIPTS[name] = mod
    return _SCRIPTS[name]


def _argv(cmd: str) -> tuple[str, list]:
    if cmd.startswith("make demo"):
        make = (ROOT / "Makefile").read_text()
        assert "scripts/chain_game.py --out $(OUT)" in make and "OUT ?= runs/demo" in make  # what `make demo` runs
        cmd = "python scripts/chain_game.py --out runs/demo"
    out = _out_of(cmd)
    for old, new in SUBST.get(out, []):
        assert old in cmd, (old, cmd)
        cmd = cmd.replace(old, new)
    words = shlex.split(cmd)
    assert words[0] == "python" and words[1].startswith("scripts/"), cmd
    extra = REDUCE[out]() if out in REDUCE else []
    return Path(words[1]).stem, words[2:] + extra


# ----------------------------------------------------------------------------- the examples


def test_every_command_is_run_or_skipped_with_a_reason():
    cmds = [c for c, _ in shell_commands()]
    runnable = [c for c in cmds if c not in SKIP and _out_of(c) not in SKIP_OUT]
    assert len(_runnable()) == len(set(runnable)) >= 14
    assert all(c.startswith(("python scripts/", "make demo")) for c in runnable), runnable
    assert set(SKIP) <= set(cmds) and set(SKIP_OUT) <= {_out_of(c) for c in cmds}  # no stale entries
    outs = {_out_of(_argv(c)[0] and c.replace("make demo", "python scripts/chain_game.py --out runs/demo"))
            for c in runnable}
    for key in REDUCE:  # every reduction belongs to an example
        assert key in outs, key


def _runnable() -> list:
    return list(dict.fromkeys(c for c, _ in shell_commands() if c not in SKIP and _out_of(c) not in SKIP_OUT))


@pytest.mark.parametrize("cmd", _runnable())
def test_shell_example_runs(cmd, tmp_path, monkeypatch, capsys):
    name, argv = _argv(cmd)
    monkeypatch.chdir(tmp_path)
    try:
        rc = _script(name).main(argv)
    except SystemExit as e:  # argparse / fail(): a README command must not error
        rc = e.code
    assert rc in (0, None), capsys.readouterr().err[-2000:]
    out = _out_of(cmd)
    if out is not None and "--dry-run" not in cmd:
        assert (tmp_path / out).exists(), out


@pytest.mark.parametrize("k", range(1, len(python_blocks())))  # block 0: test_readme_library_example_runs
def test_python_example_runs(k, tmp_path, monkeypatch):
    code = python_blocks()[k]
    for marker, subs in PY_REDUCE.items():
        if marker in code:
            for old, new in subs:
                assert old in code, (old, marker)
                code = code.replace(old, new)
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(code, f"README.md python block {k}", "exec"), ns)
    for out in re.findall(r'"(runs/[^"]+)"', code):
        assert (tmp_path / out / "results.json").exists(), out


def test_readme_library_example_runs():
    text = TEXT
    block = re.search(r"## The library in one example\n\n```python\n(.*?)```", text, re.S).group(1)
    ns: dict = {}
    exec(compile(block.replace("print(", "(lambda *a: None)("), "README.md", "exec"), ns)
    res = ns["result"]
    assert 0.1 < res.comm_rate < 0.4  # "0.22 of all replies"
    assert 0.458 < float(res.utility[-1].mean()) < 0.473  # between none and all-to-all


# ----------------------------------------------------------------------------- folders and times


def test_every_example_writes_its_own_folder():
    # one entry per example: a shell command's --out; the folders a python block names (it may
    # name its own folder twice: written, then loaded)
    cmds = list(dict.fromkeys(c.replace("make demo", "python scripts/chain_game.py --out runs/demo")
                              for c, _ in shell_commands()))
    outs = [o for c in cmds if (o := _out_of(c))]
    outs += [o for block in python_blocks() for o in sorted(set(re.findall(r'"(runs/[^"]+)"', block)))]
    dup = sorted({o for o in outs if outs.count(o) > 1})
    assert not dup, dup
    assert len(outs) >= 15


def test_every_example_says_how_long_it_takes():
    assert "⟨T:" not in TEXT  # every timing filled in from a measurement
    untimed = [c for c, comment in shell_commands() if c not in SKIP and not TIME.search(comment)]
    assert not untimed, untimed
    for block in python_blocks():
        if "runs/" in block:  # an experiment: the time is on its call line
            assert TIME.search(block), block[:200]
