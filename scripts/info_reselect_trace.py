"""Per-iteration trace of the all-to-all planner's re-selections (issue #8, session 15: the collapses).

Runs ``scripts/info_ablation.py``'s variants (paper protocol, scenarios all-to-all, centralised,
independent) with a planner that records, at every lock-step iteration and for every robot:
whether its champion was replaced, its ``q`` on the champion slot before the step (the slot
that is replaced), ``q`` on the new champion after the step, whether the old champion is still
in the new set, and whether the robot's plan (argmax of ``q``) changed. Prints, per variant,
these over the trials ending below 60% ("bad") and the others ("good"), one JSON
line per variant on stdout. It records only: no decision or random draw changes.

    nice -n 10 .venv/bin/python scripts/info_reselect_trace.py 50 sims64:sims_per_iteration=64 \
        sims64_keep:sims_per_iteration=64,decmcts.reinit=carry_keep
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402

import info_ablation as A  # noqa: E402
import torchcomm.experiment.info_gathering as IG  # noqa: E402
from torchcomm.experiment import config as C  # noqa: E402
from torchcomm.experiment.info_gathering import InfoGatheringConfig  # noqa: E402

#: every planner built (the last one is the variant's all-to-all planner)
LOG = []


class Tracing(IG.DecMCTS):
    """A ``DecMCTS`` that appends one record per lock-step iteration to ``self.trace``."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.trace = []
        LOG.append(self)
    def local_step(self, n, state, beta):
        E, R, K = self.E, self.R, self.K
        oldp = self.state.paths.view(E, R, K, -1).clone()
        oldc = self.state.champion_paths.view(E, R, -1).clone()
        q0 = state.q.clone()
        q, ctx = super().local_step(n, state, beta)
        newp = self.state.paths.view(E, R, K, -1)
        newc = self.state.champion_paths.view(E, R, -1)
        champ = (newc != oldc).any(-1)  # [E,R]
        k0 = q0.argmax(-1); k1 = q.argmax(-1)
        pl0 = oldp.gather(2, k0[..., None, None].expand(E, R, 1, oldp.shape[-1])).squeeze(2)
        pl1 = newp.gather(2, k1[..., None, None].expand(E, R, 1, newp.shape[-1])).squeeze(2)
        plan_changed = (pl0 != pl1).any(-1)
        # old champion still among the new candidates?
        kept = (newp[:, :, :, None, :] == oldc[:, :, None, None, :]).all(-1).any(-1).any(-1)
        self.trace.append({"n": n, "champ": champ, "q_slot": q0[..., K - 1], "qmax_old": q0.max(-1).values,
                           "plan_changed": plan_changed, "old_kept": kept, "qmax_new": q.max(-1).values,
                           "q_newchamp": q[..., K - 1]})
        return q, ctx

def main():
    torch.set_num_threads(1)
    trials = int(sys.argv[1]); variants = sys.argv[2:]
    IG.DecMCTS = Tracing
    base = C.apply_overrides(InfoGatheringConfig(), [f"trials={trials}", "scenarios=all-to-all,centralised,independent",
                                                     "reference_check=false"])
    out = {}
    for v in variants:
        name, ov = A.parse_variant(v)
        LOG.clear()
        l0 = A._load(); t = time.perf_counter()
        r = A.run_variant(base, ov, 60.0)
        pl = LOG[-1]
        fin = torch.tensor(r["all-to-all_by_trial"])
        tr = pl.trace
        champ = torch.stack([x["champ"] for x in tr])  # [T,E,R]
        qs = torch.stack([x["q_slot"] for x in tr]); pc = torch.stack([x["plan_changed"] for x in tr])
        kept = torch.stack([x["old_kept"] for x in tr]); qnew = torch.stack([x["q_newchamp"] for x in tr])
        bad = fin < 60
        def summ(mask_e):
            m = mask_e[None, :, None].expand_as(champ)
            c = champ & m
            n_c = int(c.sum())
            sim = pc.sum(-1).float()  # robots changing plan per iteration per trial
            return {"trials": int(mask_e.sum()), "champ_changes_per_robot": n_c / max(1, int(m.sum()) // champ.shape[0]),
                    "q_slot_at_replace_mean": float(qs[c].mean()) if n_c else None,
                    "frac_q_slot_gt_0.9": float((qs[c] > 0.9).float().mean()) if n_c else None,
                    "q_newchamp_after_mean": float(qnew[c].mean()) if n_c else None,
                    "old_champ_kept_frac": float(kept[c].float().mean()) if n_c else None,
                    "plan_changes_per_robot_iter": float(pc[:, mask_e].float().mean()) if mask_e.any() else None,
                    "iters_with_>=4_plan_changes": float((sim[:, mask_e] >= 4).float().sum(0).mean()) if mask_e.any() else None,
                    "iters_with_>=4_plan_changes_after_10": float((sim[10:, mask_e] >= 4).float().sum(0).mean()) if mask_e.any() else None}
        out[name] = {"final_mean": float(fin.mean()), "below60": int(bad.sum()), "below65": int((fin < 65).sum()),
                     "worst": float(fin.min()), "by_trial": fin.tolist(), "bad": summ(bad), "good": summ(~bad),
                     "load": [l0, A._load()], "wall_s": time.perf_counter() - t}
        print(name, json.dumps({k: v for k, v in out[name].items() if k != "by_trial"}), flush=True)
    return out


if __name__ == "__main__":
    main()
