"""Configs: dataclass <-> CLI overrides <-> JSON round trip, strict errors, run names, writers."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from torchcomm.experiment import config as C
from torchcomm.experiment.chain_game import BetaConfig, ChainGameConfig
from torchcomm.experiment.logging import flatten, write_csv, write_json

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "chain_game.py"


def _script():
    spec = importlib.util.spec_from_file_location("chain_game_script", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _custom():
    return ChainGameConfig(trials=7, iterations=13, seed=5, thetas=(0.0, 1e-4, 0.1 + 0.2), alpha=0.25,
                           beta=BetaConfig(beta0=2.0, gamma=0.9, beta_min=0.01), init="uniform",
                           references=("none", "random"), random_p=0.35, report_theta=1e-4, dtype="float64")


def test_round_trip_dataclass_cli_json(tmp_path):
    cfg = _custom()
    script = _script()
    argv = ["--out", str(tmp_path)]
    for item in C.to_overrides(cfg):
        argv += ["--set", item]
    via_cli = script.resolve_config(script.build_parser().parse_args(argv))
    assert via_cli == cfg
    C.save_config(via_cli, tmp_path / "config.json", run_name="x")
    back = C.load_config(ChainGameConfig, tmp_path / "config.json")
    assert back == cfg and back.thetas[2] == 0.1 + 0.2  # floats exact through CLI and JSON
    assert C.from_dict(ChainGameConfig, C.to_dict(cfg)) == cfg
    # a config.json from a run is a valid --config file; flags override it
    args = script.build_parser().parse_args(["--config", str(tmp_path / "config.json"), "--trials", "3"])
    assert script.resolve_config(args) == dataclasses.replace(cfg, trials=3)


def test_overrides_parse_by_type():
    cfg = C.apply_overrides(ChainGameConfig(), ["thetas=0,1e-3", "beta.gamma=0.9", "references=[\"none\"]",
                                                "init=uniform", "trials= 4"])
    assert cfg.thetas == (0.0, 1e-3) and cfg.beta.gamma == 0.9 and cfg.references == ("none",)
    assert cfg.trials == 4 and cfg.beta.beta0 == 1.0  # untouched nested keys keep their values
    assert C.apply_overrides(cfg, ["thetas="]).thetas == ()


@pytest.mark.parametrize("items, message", [
    (["trails=3"], "unknown config key 'trails'"),
    (["beta.gama=0.9"], "unknown config key 'beta.gama'"),
    (["trials=abc"], "config key 'trials': expected int, got 'abc'"),
    (["trials=1.5"], "config key 'trials': expected int, got '1.5'"),
    (["alpha=fast"], "config key 'alpha': expected float, got 'fast'"),
    (["thetas=0,x"], "config key 'thetas[1]': expected float, got 'x'"),
    (["trials=-2"], "trials: expected an int >= 1, got -2"),
    (["thetas=0,-1e-3"], "thetas: expected numbers >= 0"),
    (["references=all-to-all,bogus"], "references: expected a subset of"),
    (["trials"], "expected key=value"),
])
def test_overrides_rejected(items, message):
    with pytest.raises(C.ConfigError, match=re.escape(message)):
        C.apply_overrides(ChainGameConfig(), items)


@pytest.mark.parametrize("values, message", [
    ({"trials": "3"}, "config key 'trials': expected int, got '3'"),
    ({"trials": True}, "config key 'trials': expected int, got True"),
    ({"alpha": None}, "config key 'alpha': expected float, got None"),
    ({"beta": {"beta0": 1.0, "oops": 1}}, "unknown config key 'beta.oops'"),
    ({"beta": 3}, "config key 'beta': expected a mapping"),
    ({"beta": []}, "config key 'beta': expected a mapping"),
    ({"thetas": 0.1}, "config key 'thetas': expected a list of float"),
    ({"trials": -1}, "trials: expected an int >= 1, got -1"),
])
def test_json_rejected(values, message):
    with pytest.raises(C.ConfigError, match=re.escape(message)):
        C.from_dict(ChainGameConfig, values)


def test_dataclass_rejects_negative_trials():
    with pytest.raises(ValueError, match=re.escape("trials: expected an int >= 1, got -5")):
        ChainGameConfig(trials=-5)


@pytest.mark.parametrize("argv, message", [
    (["--trials", "-3"], "trials: expected an int >= 1, got -3"),
    (["--set", "foo=1"], "unknown config key 'foo'"),
    (["--iterations", "ten"], "config key 'iterations': expected int, got 'ten'"),
    (["--device", "potato"], "'potato'"),  # the old and the generated CLI's messages both name the value
])
def test_cli_errors_exit_nonzero(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        _script().main(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_subprocess_error_and_print_config():
    bad = subprocess.run([sys.executable, str(SCRIPT), "--set", "trials=-1"], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)
    assert bad.returncode != 0 and "trials: expected an int >= 1, got -1" in bad.stderr
    ok = subprocess.run([sys.executable, str(SCRIPT), "--print-config", "--trials", "3", "--set", "beta.gamma=0.5"],
                        capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert ok.returncode == 0, ok.stderr
    got = json.loads(ok.stdout)
    assert got["trials"] == 3 and got["beta"]["gamma"] == 0.5


def test_run_name_and_hash():
    import datetime as dt

    cfg = ChainGameConfig()
    when = dt.datetime(2026, 1, 2, 3, 4, 5)
    name = C.run_name("chain_game", cfg.scenario, cfg, when)
    assert re.fullmatch(r"chain_game_R4A4_[0-9a-f]{8}_20260102-030405", name), name
    assert C.config_hash(cfg) == C.config_hash(ChainGameConfig())
    assert C.config_hash(cfg) != C.config_hash(dataclasses.replace(cfg, trials=3))
    keys = C.flat_keys(ChainGameConfig)  # sorted, nested keys dotted, the section itself not a key
    assert keys == sorted(keys) and {"alpha", "beta.beta0", "beta.gamma"} <= set(keys) and "beta" not in keys


def test_writers_atomic(tmp_path):
    assert flatten({"a": {"b": {"c": 1}}, "d": 2}) == {"a.b.c": 1, "d": 2}
    p = write_json(tmp_path / "x.json", {"m": [[1.0, 2.0], [3.0, float("nan")]], "t": (1, 2)})
    assert json.loads(p.read_text()) == {"m": [[1.0, 2.0], [3.0, None]], "t": [1, 2]}
    write_csv(tmp_path / "x.csv", [{"a": 1, "b": None}, {"a": 2, "c": "z"}])
    assert (tmp_path / "x.csv").read_text() == "a,b,c\n1,,\n2,,z\n"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["x.csv", "x.json"]  # no temp files left


def test_log_hparams_writes_into_the_writers_own_run(tmp_path):
    from torchcomm.experiment.logging import log_hparams, open_writer

    w = open_writer(tmp_path / "tb")
    flat = log_hparams(w, {"beta": {"gamma": 0.9}, "thetas": [0.0, 1e-3], "x": None}, {"utility/final": 2.5})
    w.close()
    assert flat == {"beta.gamma": 0.9, "thetas": "0.0,0.001", "x": "none"}
    tb = tmp_path / "tb"
    assert [p for p in tb.iterdir() if p.is_dir()] == [] and len(list(tb.glob("events.out.tfevents.*"))) == 1
    with pytest.raises(ValueError, match="closed"):  # public API only: a closed writer is an error, not a crash
        log_hparams(w, {"a": 1}, {})


# ----------------------------------------------------------------------------- the shared β schedule


def test_one_shared_beta_config_and_the_mapping_of_info_gathering():
    """One β-schedule dataclass for the chain game, both budget parts and information
    gathering (its defaults written at the field); its JSON and config hash are those of the
    former information-gathering class (same field names and values)."""
    import torch

    from torchcomm.experiment import beta as B
    from torchcomm.experiment import budget as BU
    from torchcomm.experiment import info_gathering as IG
    from torchcomm.team import BetaSchedule

    assert BetaConfig is B.BetaConfig is BU.BetaConfig is BU.Beta is IG.BetaConfig
    assert type(ChainGameConfig().beta) is type(BU.ChainBudgetConfig().beta) is type(BU.InfoBudgetConfig().beta)
    assert type(IG.InfoGatheringConfig().beta) is B.BetaConfig
    theirs = IG.InfoGatheringConfig().beta
    assert (theirs.beta0, theirs.gamma, theirs.beta_min) == (0.05, 0.9, 0.002)

    @dataclasses.dataclass(frozen=True)
    class FormerBetaConfig:  # information gathering's own class before the switch
        beta0: float = 0.05
        gamma: float = 0.9
        beta_min: float = 0.002

    mine = B.BetaConfig(theirs.beta0, theirs.gamma, theirs.beta_min)
    assert C.to_dict(mine) == C.to_dict(FormerBetaConfig())
    swapped = dataclasses.replace(IG.InfoGatheringConfig(), beta=FormerBetaConfig())
    assert C.config_hash(swapped) == C.config_hash(IG.InfoGatheringConfig())
    s = mine.schedule()
    ref = BetaSchedule(theirs.beta0, theirs.gamma, theirs.beta_min)
    assert torch.equal(s(0, 50, dtype=torch.float64), ref(0, 50, dtype=torch.float64))
    for bad in (dict(gamma=0.0), dict(gamma=1.5), dict(beta0=-1.0), dict(beta_min=0.0), dict(beta0=float("nan"))):
        with pytest.raises(C.ConfigError, match="beta: expected beta0 > 0"):
            B.BetaConfig(**bad)
    with pytest.raises(C.ConfigError, match="beta: expected beta0 > 0"):
        C.apply_overrides(ChainGameConfig(), ["beta.gamma=2"])
    with pytest.raises(C.ConfigError, match="beta: expected beta0 > 0"):
        C.apply_overrides(BU.BudgetConfig(), ["info.beta.beta_min=-1"])


def test_shared_decmcts_config_keeps_keys_and_hashes():
    """InfoGatheringConfig and the budget's InfoBudgetConfig inherit one DecMCTSConfig: the JSON /
    CLI keys and the config hashes are those recorded before the fields moved (commit 6e6cc27),
    the experiments' own defaults kept (budget: reinit "values", max_depth 10)."""
    from torchcomm.experiment.budget import BudgetConfig, InfoBudgetConfig
    from torchcomm.experiment.info_gathering import InfoGatheringConfig
    from torchcomm.experiment.planner_config import DECMCTS_FIELDS, DecMCTSConfig

    assert issubclass(InfoGatheringConfig, DecMCTSConfig) and issubclass(InfoBudgetConfig, DecMCTSConfig)
    recorded = {  # config_hash(., 16) before the move (the information-gathering default was reinit="carry"
        # then; it became "carry_keep" on purpose in 18c6cf8, which moved its default hash to de00da82)
        BudgetConfig(): "4201856ff852792c",
        C.apply_overrides(InfoGatheringConfig(), ["reinit=carry", "belief=particles"]): "c440c3e0e333e5f4",
        C.apply_overrides(BudgetConfig(), ["info.reinit=carry", "info.max_depth=8"]): "bb7e852f62e61ebf",
        C.apply_overrides(InfoGatheringConfig(), ["reinit=values", "max_depth=8", "sims_per_iteration=4",
                                                  "belief=particles"]):
            "bdf78dc5ceed7cf0",
    }
    for cfg, h in recorded.items():
        assert C.config_hash(cfg, 16) == h, type(cfg).__name__
    info_keys, budget_keys = set(C.flat_keys(InfoGatheringConfig)), set(C.flat_keys(BudgetConfig))
    assert set(DECMCTS_FIELDS) <= info_keys and {f"info.{k}" for k in DECMCTS_FIELDS} <= budget_keys
    assert (len(info_keys), len(budget_keys)) == (68, 74)
    b = InfoBudgetConfig()
    assert (b.reinit, b.max_depth, InfoGatheringConfig().reinit, InfoGatheringConfig().max_depth) == (
        "values", 10, "carry_keep", None)
    assert C.from_dict(BudgetConfig, C.to_dict(BudgetConfig())) == BudgetConfig()
    # one validation for both, naming the key
    for cls, key in ((InfoGatheringConfig, "reinit"), (BudgetConfig, "info.reinit")):
        with pytest.raises(C.ConfigError, match="reinit: expected one of"):
            C.apply_overrides(cls(), [f"{key}=bogus"])
    with pytest.raises(C.ConfigError, match="sims_per_iteration: expected an int >= 1"):
        C.apply_overrides(BudgetConfig(), ["info.sims_per_iteration=0"])
    # the CLI keys and their help come from the shared class
    from torchcomm.experiment import cli

    assert cli.field_docs(InfoBudgetConfig)["c_p"] == cli.field_docs(InfoGatheringConfig)["c_p"] != ""
    assert DecMCTSConfig(sims_per_iteration=3).decmcts_kwargs(depth=7) == {
        "sims_per_iteration": 3, "num_candidates": 10, "reselect_every": 1, "reinit": "carry_keep", "max_depth": 7,
        "gamma": 0.9, "c_p": 0.1}
