"""Check: the split sweep (registry / plan / stats / chunk_records / backends / progress +
the experiments' adapters) merges exactly the numbers of the one-file ``sweep.py`` it
replaced (commit 8ffa210), on a chain-game grid and an information-gathering run in chunks.

Usage:
    python benchmarks/check_sweep_split.py

Both versions run the same plans in this process, one after the other; the merged numbers
(``SweepResults.numbers()``, wall times left out — including the per-scenario ``time_s`` of
information gathering, which varies from run to run) are compared for equality, and the
sweep hashes too. Exit status 0 when everything is identical.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OLD_COMMIT = "8ffa2107aeed38bdb463895a8ecfe61de4d8cc2e"  # the last commit with the one-file sweep.py


def _old_sweep():
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{OLD_COMMIT}:torchcomm/experiment/sweep.py"],
                         capture_output=True, text=True, check=True).stdout
    mod = importlib.util.module_from_spec(importlib.util.spec_from_loader("old_sweep", loader=None))
    sys.modules["old_sweep"] = mod
    exec(compile(src, "old_sweep.py", "exec"), mod.__dict__)
    return mod


def _strip(x):
    if isinstance(x, dict):
        return {k: _strip(v) for k, v in x.items() if k != "time_s"}
    if isinstance(x, (list, tuple)):
        return [_strip(v) for v in x]
    return x


def main() -> int:
    import torch

    torch.set_num_threads(1)
    old = _old_sweep()
    from torchcomm.experiment import info_gathering as ig
    from torchcomm.experiment import sweep as new
    from torchcomm.experiment.chain_game import ChainGameConfig

    cases = [("chain_game", ChainGameConfig(trials=5, iterations=6, references=("none", "random")),
              ["theta=0,1e-2", "seed=0:2"], 2),
             ("info_gathering", ig.InfoGatheringConfig(world=ig.TINY_WORLD, trials=3, robot_iterations=6,
                                                       report_every=3, sims_per_iteration=3,
                                                       scenarios=("all-to-all", "none"), example_trial=2), [], 2)]
    ok = True
    for name, base, grid, chunk in cases:
        with tempfile.TemporaryDirectory() as d:
            a = old.run_sweep(old.plan_sweep(name, base, grid=grid, chunk_trials=chunk), d + "/old", progress=False,
                              log=False)
            b = new.run_sweep(new.plan_sweep(name, base, grid=grid, chunk_trials=chunk), d + "/new", progress=False,
                              log=False)
        same = json.dumps(_strip(a.numbers()), sort_keys=True) == json.dumps(_strip(b.numbers()), sort_keys=True)
        n = sum(len(p["results"].get("results", p["results"].get("scenarios", []))) for p in b.points)
        print(f"{name}: {len(b.points)} points, {sum(p['chunks'] for p in b.points)} chunks, {n} rows; sweep hash "
              f"old {a.sweep_hash} new {b.sweep_hash}; identical merged numbers: {same}")
        ok &= same and a.sweep_hash == b.sweep_hash
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
