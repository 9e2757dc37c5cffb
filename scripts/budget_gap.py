"""How far from optimal are the horizon-``T`` budget plans of the information-gathering runs?

With ``R - 1 = 7`` teammates and ``T = 4`` the exact joint DP is too large, so
:func:`torchcomm.schedule.plan_budget` (``method="auto"``) uses the Lagrangian method, whose
schedule is feasible but not always optimal; its dual ``lower_bound`` bounds the optimum. This
script runs the paper protocol on calibration planner seeds (``--seed 1000``; the evaluation
uses 0) with a budget belief, records every requester's plan, and reports the share of plans
whose gap ``total_sigma - lower_bound`` is above rounding, and the mean relative gap — so that
"the first actions differ from greedy's" can be told apart from "the plan is approximate".

Usage:
    nice -n 10 python scripts/budget_gap.py --trials 4
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

import torchcomm.staleness.budget as budget_mod  # noqa: E402
from torchcomm.experiment.info_gathering import InfoGatheringConfig, run_info_gathering  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--belief", default="calibrated_budget_first_contact")
    ap.add_argument("--seed", type=int, default=1000)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    gaps = []  # (T, total, lower) per requester-decision
    orig = budget_mod.plan_budget

    last = {}
    pairs = []  # per requester after each decide: (certified optimal horizon plan, first action differs from greedy's)

    def wrapped(sigma, budget, **kw):
        out = orig(sigma, budget, **kw)
        T = sigma.shape[-2]
        gaps.append((T, out.total_sigma.double().flatten(), out.lower_bound.double().flatten()))
        if T > 1:
            last["plan"] = out
        elif "plan" in last:  # the one-step plan of the same decide (first_action_differs runs it second)
            h = last.pop("plan")
            tot, low = h.total_sigma.double(), h.lower_bound.double()
            exact = (tot - low).clamp_min(0) <= 1e-6 * tot.abs().clamp_min(1e-300)
            differ = (h.requests[..., 0] != out.requests[..., 0]).any(-1)  # [E, R] requester's first action
            pairs.append(torch.stack([exact.flatten(), differ.flatten()], -1))
        return out

    budget_mod.plan_budget = wrapped
    cfg = InfoGatheringConfig(trials=args.trials, seed=args.seed, scenarios=("planned",), belief=args.belief,
                              planned_theta=1.0, reference_check=False)
    run_info_gathering(cfg, progress=False)
    res = {}
    for T in sorted({g[0] for g in gaps}):
        tot = torch.cat([g[1] for g in gaps if g[0] == T])
        low = torch.cat([g[2] for g in gaps if g[0] == T])
        gap = (tot - low).clamp_min(0)
        pos = tot > 0
        rel = gap[pos] / tot[pos]
        res[f"T={T}"] = {"plans": int(tot.numel()), "plans_with_sigma": int(pos.sum()),
                         "share_gap_above_1e-6_relative": float((rel > 1e-6).double().mean()) if pos.any() else None,
                         "mean_relative_gap": float(rel.mean()) if pos.any() else None,
                         "max_relative_gap": float(rel.max()) if pos.any() else None}
    if pairs:
        x = torch.cat(pairs)
        ex, df = x[:, 0], x[:, 1]
        res["first_action_differs_per_requester"] = {
            "certified_optimal_plans": int(ex.sum()), "differs_when_certified": float(df[ex].double().mean()) if ex.any() else None,
            "uncertified_plans": int((~ex).sum()), "differs_when_uncertified": float(df[~ex].double().mean()) if (~ex).any() else None}
    res.update(trials=args.trials, seed=args.seed, belief=args.belief, load=open("/proc/loadavg").read().strip(),
               command=" ".join(sys.argv))
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
