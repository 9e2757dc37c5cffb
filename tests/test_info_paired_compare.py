"""scripts/info_paired_compare.py: the per-trial comparison of two information-gathering runs
(session 16's old vs new default), against plain loops on made-up results."""

import importlib.util
import json
import math
import random
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("info_paired_compare", ROOT / "scripts" / "info_paired_compare.py")
PC = importlib.util.module_from_spec(spec)
spec.loader.exec_module(PC)


def fake(reinit: str, rng: random.Random, trials: int = 6, counts=(50, 100)) -> dict:
    scen = {}
    for s in ("all-to-all", "random", "planned", "none"):
        by = [[rng.uniform(40, 75) for _ in range(trials)] for _ in counts]
        scen[s] = {"reward_percent_by_trial": by, "reward_percent_final_by_trial": by[-1], "comm_rate": 0.2}
    return {"run_name": reinit, "config": {"reinit": reinit, "trials": trials, "world": {"num_robots": 8}},
            "counts": list(counts), "scenarios": scen,
            "claims": {"strength": {"all-to-all_over_centralised": {"mean": 1.0}}}}


def test_paired_rows_match_loops(tmp_path):
    rng = random.Random(3)
    old, new = fake("carry", rng), fake("carry_keep", rng)
    new["scenarios"]["none"] = json.loads(json.dumps(old["scenarios"]["none"]))  # identical trials
    new["scenarios"]["random"]["reward_percent_final_by_trial"][2] = old["scenarios"]["random"]["reward_percent_final_by_trial"][2]
    rows = {r["scenario"]: r for r in PC.scenario_rows(new, old, below=60.0)}
    for s, r in rows.items():
        a, b = new["scenarios"][s]["reward_percent_final_by_trial"], old["scenarios"][s]["reward_percent_final_by_trial"]
        d = [x - y for x, y in zip(a, b)]
        m = sum(d) / len(d)
        se = math.sqrt(sum((x - m) ** 2 for x in d) / (len(d) - 1)) / math.sqrt(len(d))
        assert r["diff"][0] == pytest.approx(m) and r["diff"][1] == pytest.approx(se)
        assert r["identical"] == sum(x == y for x, y in zip(a, b))
        assert r["new_below"] == [t for t in range(len(a)) if a[t] < 60] and r["old_below"] == [t for t in range(len(b)) if b[t] < 60]
        assert r["five_below"] == [t for t in range(len(d)) if d[t] <= -5]
    assert rows["none"]["identical"] == 6 and rows["none"]["diff"] == (0.0, 0.0) and rows["random"]["identical"] >= 1
    # the paired difference of two scenarios at a count, per trial
    pr = PC.by_count(new, "planned", "random")
    assert pr[0][1] == new["scenarios"]["planned"]["reward_percent_by_trial"][0][1] - new["scenarios"]["random"]["reward_percent_by_trial"][0][1]
    text = PC.report(new, old, ("carry_keep", "carry"))
    assert "reinit: 'carry' (carry) -> 'carry_keep' (carry_keep)" in text and "| none |" in text
    # the CLI reads run folders
    for name, res in (("a", new), ("b", old)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "results.json").write_text(json.dumps(res))
    assert PC.main([str(tmp_path / "a"), str(tmp_path / "b"), "--names", "carry_keep,carry"]) == 0


def test_unpaired_runs_are_refused():
    rng = random.Random(0)
    old, new = fake("carry", rng), fake("carry_keep", rng)
    new["config"]["trials"] = 7
    with pytest.raises(SystemExit, match="differ beyond planner settings"):
        PC.report(new, old)
    new = fake("carry_keep", rng, trials=5)
    new["config"]["trials"] = 6
    with pytest.raises(SystemExit, match="not paired"):
        PC.report(new, old)
