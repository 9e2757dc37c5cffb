"""Can a lagged feature of a pair predict which replies carry the large moves? (issue #9, coverage)

Runs the information-gathering experiment's paper protocol on **calibration planner seeds**
(``--set seed=1000``: the evaluation uses seed 0) with a calibrated belief and records, at every
measured reply of pair ``(i, j)``: the move ``e``, the σ the belief had assigned it, the reply's
staleness, whether ``j``'s candidate set changed, and features known *before* the reply
arrives: the previous reply's ``e²`` of the same pair and the L1 change of ``j``'s ``q`` that
the previous reply showed (``|q^j_fresh − q̂^j|``, a proxy of the teammate's search activity
sent with its reply). It then reports the rank correlation of ``|e|`` with each feature and the
calibration of a σ' whose square is log-linear in σ² and the features (least squares of
``log e²`` on half the replies, one scale so that the mean ``e²`` is the mean ``σ'²``; measured on
the other half).

Usage:
    nice -n 10 python scripts/calibration_features.py --out runs/features --trials 8
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

import torchcomm.staleness.planner as planner_mod  # noqa: E402
from torchcomm.experiment.info_gathering import InfoGatheringConfig, run_info_gathering  # noqa: E402


def record_replies():
    """Wrap the planner's ``measure_replies`` so that every measured reply is recorded (rows of floats)."""
    rows, last = [], {}
    orig = planner_mod.measure_replies

    def wrapped(objective, pending, views, ctx):
        m = orig(objective, pending, views, ctx)
        key = tuple(views.shape)
        prev_e2, prev_dq = last.get(key, (None, None))
        if prev_e2 is None or pending.age.shape != prev_e2.shape:
            prev_e2 = torch.full(pending.age.shape, float("nan"), dtype=torch.float64)
            prev_dq = prev_e2.clone()
        dq = (views - pending.pred_views).abs().sum(-1).double()  # [E, R, R]
        for e, i, j in m.mask.nonzero().tolist():
            rows.append([float(m.e[e, i, j]), float(pending.sigma[e, i, j]), int(m.tau[e, i, j]),
                         float(m.changed[e, i, j]), float(prev_e2[e, i, j]), float(prev_dq[e, i, j])])
        prev_e2 = torch.where(m.mask, m.e.double() ** 2, prev_e2)
        prev_dq = torch.where(m.mask, dq, prev_dq)
        last[key] = (prev_e2, prev_dq)
        return m

    planner_mod.measure_replies = wrapped
    return rows


def spearman(x: torch.Tensor, y: torch.Tensor) -> float:
    rx, ry = x.argsort().argsort().double(), y.argsort().argsort().double()
    return float(torch.corrcoef(torch.stack([rx, ry]))[0, 1])


def calib(e: torch.Tensor, s: torch.Tensor) -> dict:
    z = e / s
    return {"z_std": float(z.std()), "coverage_1sigma": float((e.abs() <= s).double().mean()), "n": int(e.numel()),
            "kurtosis": float(((z - z.mean()) ** 4).mean() / z.var(unbiased=False) ** 2)}


def analyse(rows) -> dict:
    x = torch.tensor(rows, dtype=torch.float64)
    e, s, tau, ch, pe2, pdq = x.unbind(-1)
    ok = (s > 0) & torch.isfinite(pe2)  # a previous reply of the pair exists
    out = {"n_replies": len(rows), "n_with_previous": int(ok.sum()), "base": calib(e[s > 0], s[s > 0]),
           "base_with_previous": calib(e[ok], s[ok])}
    a = e[ok].abs()
    out["spearman_abs_e"] = {"prev_e2": spearman(a, pe2[ok]), "prev_dq": spearman(a, pdq[ok]),
                             "changed_now": spearman(a, ch[ok]), "sigma": spearman(a, s[ok])}
    half = torch.arange(int(ok.sum())) % 2 == 0  # fit on even replies, measure on odd ones
    ee, ss = e[ok], s[ok]
    tiny = 1e-30
    y = torch.log(ee ** 2 + tiny)
    out["base_test_half"] = calib(ee[~half], ss[~half])
    for name, feats in (("sigma_and_prev_e2", [ss ** 2, pe2[ok]]), ("sigma_and_prev_dq", [ss ** 2, pdq[ok] ** 2]),
                        ("sigma_prev_e2_prev_dq", [ss ** 2, pe2[ok], pdq[ok] ** 2])):
        # log-linear model of the squared move: log e² ≈ a + Σ b_k log f_k (least squares on the fit half),
        # then one scale c on the fit half so that mean e² = mean σ'² (the RMS meaning of σ)
        X = torch.stack([torch.ones_like(y)] + [torch.log(f + tiny) for f in feats], -1)
        coef = torch.linalg.lstsq(X[half], y[half].unsqueeze(-1)).solution.squeeze(-1)
        s2 = torch.exp(X @ coef)
        c = float((ee[half] ** 2).mean() / s2[half].mean())
        sp = torch.sqrt(c * s2)
        out[f"log_linear_{name}"] = {"coef": coef.tolist(), "scale": c, **calib(ee[~half], sp[~half]),
                                     "spearman_abs_e_test": spearman(ee[~half].abs(), sp[~half])}
    # additive variance model σ'² = a σ² + b e²_prev, (a, b) the Gaussian MLE of e on the fit half (log grid)
    best = None
    for la in torch.linspace(-4, 4, 81).tolist():
        for lb in torch.linspace(-8, 2, 101).tolist():
            v = math.exp(la) * ss[half] ** 2 + math.exp(lb) * pe2[ok][half]
            nll = float((torch.log(v) + ee[half] ** 2 / v).mean())
            if best is None or nll < best[0]:
                best = (nll, la, lb)
    _, la, lb = best
    sp = torch.sqrt(math.exp(la) * ss ** 2 + math.exp(lb) * pe2[ok])
    out["additive_mle_sigma_prev_e2"] = {"a": math.exp(la), "b": math.exp(lb), **calib(ee[~half], sp[~half]),
                                         "spearman_abs_e_test": spearman(ee[~half].abs(), sp[~half])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--belief", default="calibrated_budget")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--rows", type=Path, default=None, help="analyse a saved rows.pt instead of running")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.rows is not None:
        print(json.dumps(analyse(torch.load(args.rows).tolist()), indent=1))
        return 0
    rows = record_replies()
    cfg = InfoGatheringConfig(trials=args.trials, seed=args.seed, scenarios=("planned",), belief=args.belief,
                              planned_theta=1.0, reference_check=False)
    run_info_gathering(cfg, progress=False)
    args.out.mkdir(parents=True, exist_ok=True)
    torch.save(torch.tensor(rows, dtype=torch.float64), args.out / "rows.pt")  # e, sigma, tau, changed, prev_e2, prev_dq
    res = analyse(rows)
    res.update(trials=args.trials, seed=args.seed, belief=args.belief, load=open("/proc/loadavg").read().strip(),
               command=" ".join(sys.argv))
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "features.json").write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
