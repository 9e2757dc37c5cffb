"""Recorded comparison (issue #10 point 2): DecMCTS before the functional split (torchcomm/decmcts.py
at commit 39f5956, read with ``git show``) vs the current wrapper over make_params / init / step,
side by side on three tiny worlds, 12 iterations, a random policy: q, plan reward and candidate
paths after every iteration, the counters and the final trees must be bit-identical.

    .venv/bin/python benchmarks/check_decmcts_old_new.py [--commit 39f5956]   # exit 1 on a difference
"""
import argparse, importlib.util, subprocess, sys, tempfile, torch
torch.set_num_threads(1)
ap = argparse.ArgumentParser(); ap.add_argument("--commit", default="39f5956"); args = ap.parse_args()
import torchcomm.decmcts as new
tmp = tempfile.NamedTemporaryFile("w", suffix=".py", delete=False)
tmp.write(subprocess.run(["git", "show", f"{args.commit}:torchcomm/decmcts.py"], check=True, capture_output=True, text=True).stdout)
tmp.close()
spec = importlib.util.spec_from_file_location("decmcts_orig", tmp.name)
old = importlib.util.module_from_spec(spec); sys.modules[spec.name] = old; spec.loader.exec_module(old)  # registered: dataclasses need it
old.TrialCoverage = new.TrialCoverage
from sims.info_world import make_world
from sims.info_world import WorldConfig
from torchcomm.comm import make_policy
from torchcomm.team import BetaSchedule, run_team
TINY_WORLD = WorldConfig(width=40.0, height=40.0, num_obstacles=2, num_vertices=120, num_disks=15, num_robots=3,
                         budget=25.0, min_reachable=8)  # the experiment's TINY_WORLD
ws = [make_world(TINY_WORLD, s) for s in range(3)]
g, V = new.stack_graphs([w.succ for w in ws], [w.edge_len for w in ws], [w.vertex_cover for w in ws])
roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
W = torch.stack([w.weights for w in ws])
obj = new.TrialCoverage(W)
RULES = [{}, dict(candidates="value"), dict(candidates="hybrid", reinit="carry", rollout="ratio"),
         dict(candidates="beam", reinit="carry", rollout="ratio2"), dict(candidates="beam", reinit="carry"),
         dict(rollout="greedy", normalise_uct=True, reselect_every=2), dict(rollout="softmax", share_draws=3),
         dict(search_options={"expand": "first"})]
ok = True
for kw in RULES:
    out = []
    for mod in (old, new):
        pl = mod.DecMCTS(g, roots, TINY_WORLD.budget, obj, iterations=12, sims_per_iteration=8, max_depth=8,
                         num_candidates=5, generator=torch.Generator().manual_seed(7), **kw)
        q0, ctx = pl.initial(); rec = []
        res = run_team(obj, q0, make_policy("random", p=0.4), iterations=12, local_step=pl.local_step,
                       beta_schedule=BetaSchedule(0.05, 0.9, 0.002), own_ctx=ctx, generator=torch.Generator().manual_seed(1),
                       callback=lambda n, s, u, r, d: rec.append((s.q.clone(), new.plan_reward(s.q, s.own_ctx[0], W), pl.paths.clone())))
        out.append((rec, pl.changed_count.clone(), pl.champion_changes.clone(), pl.state.tree))
    (ra, ca, cha, ta), (rb, cb, chb, tb) = out
    same = all(torch.equal(x, y) for a, b in zip(ra, rb) for x, y in zip(a, b)) and torch.equal(ca, cb) and torch.equal(cha, chb) \
        and all(torch.equal(x, y) for x, y in zip(ta, tb))
    first = next((n for n, (a, b) in enumerate(zip(ra, rb)) if not all(torch.equal(x, y) for x, y in zip(a, b))), None)
    print(kw, "identical" if same else f"DIFFERENT from iteration {first}", "| champion changes:", int(cha.sum()))
    ok &= same
sys.exit(0 if ok else 1)
