"""Recorded comparison (issue #10): the single module torchcomm/functional/mcts.py (read with
``git show COMMIT:torchcomm/functional/mcts.py``, default 25f134e, the last version before the
package split) vs the package torchcomm/functional/mcts/, through torchcomm.mcts.search with its
kernel module swapped: 144 configurations (float64/float32, 4 seeds, B = 1/3/40, default,
expand="first", normalised UCT, softmax and greedy rollouts, gamma = 1; two calls, the second in
place), every Tree field must be bit-identical.

    .venv/bin/python benchmarks/check_functional_mcts_old_new.py [--commit 25f134e]   # exit 1 on a difference
"""
import argparse, importlib.util, subprocess, sys, tempfile, torch
from pathlib import Path
torch.set_num_threads(1)
ap = argparse.ArgumentParser(); ap.add_argument("--commit", default="25f134e"); args = ap.parse_args()
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_mcts import random_graph
import torchcomm.mcts as M
import torchcomm.functional.mcts as NEW
tmp = tempfile.NamedTemporaryFile("w", suffix=".py", delete=False)
tmp.write(subprocess.run(["git", "show", f"{args.commit}:torchcomm/functional/mcts.py"], check=True, capture_output=True,
                         text=True).stdout)
tmp.close()
spec = importlib.util.spec_from_file_location("fmcts_orig", tmp.name)
OLD = importlib.util.module_from_spec(spec); sys.modules[spec.name] = OLD; spec.loader.exec_module(OLD)
n = bad = 0
for dt in (torch.float64, torch.float32):
    for seed in range(4):
        for B in (1, 3, 40):
            for kw in ({}, dict(expand="first"), dict(normalise_uct=True, c_p=0.3), dict(rollout="softmax"),
                       dict(rollout="greedy"), dict(gamma=1.0)):
                g = random_graph(9, 4, 12, seed)
                gen = torch.Generator().manual_seed(seed)
                roots = torch.randint(0, 9, (B,), generator=gen)
                bud = (torch.rand(B, generator=gen, dtype=torch.float64) * 6).to(dt)
                w = torch.rand(B, 12, generator=gen, dtype=dt)
                outs = []
                for F in (OLD, NEW):
                    M.F = F
                    k = dict(kw)
                    if k.get("rollout") == "softmax": k["rollout"] = F.softmax_policy(1.0)
                    if k.get("rollout") == "greedy": k["rollout"] = F.epsilon_greedy_policy(0.1)
                    t = M.init_tree(roots, bud, num_nodes=30, max_depth=6, num_actions=4)
                    t = M.search(t, g, w, 25, generator=torch.Generator().manual_seed(11 + seed), **k)
                    t = M.search(t, g, w, 10, generator=torch.Generator().manual_seed(99), inplace=True, **k)
                    outs.append(t)
                M.F = NEW
                diff = [name for name, a, b in zip(outs[0]._fields, outs[0], outs[1])
                        if not (a.dtype == b.dtype and torch.equal(a, b))]
                if diff:
                    print("DIFFERENT", dt, seed, B, kw, diff)
                    bad += 1
                n += 1
print(f"{n} configurations, {bad} with a difference (old module at {args.commit} vs the split package)")
sys.exit(1 if bad else 0)
