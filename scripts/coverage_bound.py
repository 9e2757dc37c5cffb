"""Can σ meet both calibration targets when the moves are spike-and-slab? (issue #9, coverage)

The targets are ``coverage_1sigma`` (share of replies with ``|e| <= σ``) in [0.6, 0.76] and
``z_std`` in [0.8, 1.25]. At a delivered reply the move ``e`` is 0 up to rounding when nothing
that the observer's utility sees has changed (probability ``1 − h``), and a heavy-tailed jump
otherwise. A reply with ``e = 0`` is inside ``±σ`` for every ``σ >= 0``, so **every σ has
coverage ≥ 1 − h** (``h`` = the share of replies with ``|e|`` above the measurement's rounding
tolerance); the coverage target needs ``h >= 0.24`` whatever σ is. With a near-zero threshold
``δ > 0`` instead of rounding, the bound ``coverage >= 1 − h(δ)`` holds for every σ that is at
least ``δ`` everywhere.

``record-chain`` / ``record-info`` run an experiment with every measured reply recorded
(``e``, the σ its belief had assigned, ``τ``, the rounding tolerance, the previous reply's ``e²``
of the same pair); ``analyse`` measures ``h`` per τ and evaluates σ families **fitted on one
record (calibration seeds) and measured on another (evaluation seeds)**: a σ constant per τ
(RMS or 68% quantile of ``|e|``), and a two-part σ per cell (τ × decile of the lagged ``e²``).

Usage:
    nice -n 10 python scripts/coverage_bound.py record-chain --belief calibrated --seed 1000 --out runs/h31/cov/chain_calibrated_s1000.pt
    nice -n 10 python scripts/coverage_bound.py record-info --belief calibrated_budget_first_contact --seed 1000 --trials 8 --out runs/h31/cov/info_cbfc_s1000.pt
    python scripts/coverage_bound.py analyse --fit runs/h31/cov/chain_calibrated_s1000.pt --eval runs/h31/cov/chain_calibrated_s0.pt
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

import torchcomm.staleness.measure as measure_mod  # noqa: E402
import torchcomm.staleness.planner as planner_mod  # noqa: E402

COLUMNS = ("e", "sigma", "tau", "tol", "prev_e2")
TAUS = (1, 2, 3, 4, 5)  # the last bin is τ >= 5
DELTAS = (1e-9, 1e-6, 1e-4)


def record_replies() -> list:
    """Wrap ``measure_replies`` (today's ``MeasuredPolicy`` and the calibrated planner) so that every
    measured reply is appended to the returned list as ``COLUMNS``; decisions are unchanged."""
    rows, last = [], {}
    orig = measure_mod.measure_replies

    def wrapped(objective, pending, views, ctx):
        m = orig(objective, pending, views, ctx)
        key = tuple(views.shape)
        prev = last.get(key)
        if prev is None or prev.shape != m.e.shape:
            prev = torch.full(m.e.shape, float("nan"), dtype=torch.float64)
        sel = m.mask
        cols = [m.e.double()[sel], pending.sigma.double()[sel], m.tau.double()[sel], m.tol.double()[sel], prev[sel]]
        rows.extend(torch.stack(cols, -1).tolist())
        last[key] = torch.where(sel, m.e.double() ** 2, prev)
        return m

    measure_mod.measure_replies = wrapped
    planner_mod.measure_replies = wrapped
    return rows


def save(rows: list, out: Path, meta: dict) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"rows": torch.tensor(rows, dtype=torch.float64).reshape(-1, len(COLUMNS)), "columns": COLUMNS,
                "meta": {**meta, "load": open("/proc/loadavg").read().strip(), "command": " ".join(sys.argv)}}, out)
    print(f"{out}: {len(rows)} replies", file=sys.stderr)


def record_chain(args) -> None:
    from torchcomm.experiment.chain_game import ChainGameConfig, run_chain_game

    rows = record_replies()
    kw = dict(trials=args.trials, seed=args.seed, references=())
    if args.belief == "today":
        cfg = ChainGameConfig(calibration=True, thetas=(args.theta,), **kw)
    else:
        cfg = ChainGameConfig(calibrated=True, calibrated_variant=args.belief, **kw)
        cfg = ChainGameConfig(calibrated=True, calibrated_variant=args.belief, **kw,
                              **({"budget_shares": (args.share,)} if cfg.budget_variant else {"thetas": (args.theta,)}))
    res = run_chain_game(cfg, progress=False)
    save(rows, args.out, {"experiment": "chain_game", "belief": args.belief, "seed": args.seed, "trials": args.trials,
                          "row": res.sweep[0].name, "comm_rate": res.sweep[0].comm_rate,
                          "z_std": res.sigma_calibration["z_std"], "coverage": res.sigma_calibration["coverage_1sigma"]})


def record_info(args) -> None:
    from torchcomm.experiment.info_gathering import InfoGatheringConfig, run_info_gathering

    rows = record_replies()
    cfg = InfoGatheringConfig(trials=args.trials, seed=args.seed, scenarios=("planned",), belief=args.belief,
                              planned_theta=args.theta, reference_check=False, reinit=args.reinit)
    res = run_info_gathering(cfg, progress=False)
    try:
        sc = res.scenarios["planned"].sigma_calibration
    except (AttributeError, KeyError, TypeError):  # the rows are what matters; the summary is a cross-check
        sc = None
    save(rows, args.out, {"experiment": "info_gathering", "belief": args.belief, "seed": args.seed,
                          "trials": args.trials, "theta": args.theta, "reinit": args.reinit,
                          "z_std": None if sc is None else sc.get("z_std"),
                          "coverage": None if sc is None else sc.get("coverage_1sigma")})


# ----------------------------------------------------------------------------- analysis


def load(path: Path) -> tuple:
    d = torch.load(path)
    r = d["rows"]
    return {c: r[:, k] for k, c in enumerate(d["columns"])}, d["meta"]


def tau_bin(tau: torch.Tensor) -> torch.Tensor:
    return tau.clamp(max=TAUS[-1]).long()


def calib(e: torch.Tensor, s: torch.Tensor, tol: torch.Tensor) -> dict:
    """z_std (σ > 0, population std as the experiment), coverage (σ = 0 counts if e = 0 up to rounding): the experiment's definitions."""
    pos = s > 0
    z = e[pos] / s[pos]
    cov = torch.where(pos, e.abs() <= s, e.abs() <= tol)
    return {"z_std": float(z.std(correction=0)) if z.numel() > 1 else None, "coverage": float(cov.double().mean()),
            "n": int(e.numel())}


def spike_shares(d: dict) -> dict:
    """h (share of replies with |e| above rounding / above δ), overall and per τ, and the bound."""
    e, tol, tau = d["e"].abs(), d["tol"], tau_bin(d["tau"])
    rms = float(d["e"].pow(2).mean().sqrt())

    def shares(m):
        out = {"n": int(m.sum()), "h_rounding": float((e[m] > tol[m]).double().mean()) if m.any() else None}
        for delta in DELTAS:
            out[f"h_{delta:g}"] = float((e[m] > delta).double().mean()) if m.any() else None
        out["h_1e-3_rms"] = float((e[m] > 1e-3 * rms).double().mean()) if m.any() else None
        out["coverage_bound"] = None if out["h_rounding"] is None else 1 - out["h_rounding"]
        return out

    by = {f"tau={t}" if t < TAUS[-1] else f"tau>={t}": shares(tau == t) for t in TAUS}
    # the slab alone: its kurtosis, and the share of its moves inside ±(RMS of all moves) (a Gaussian
    # slab of the same h would give P(|x| <= sqrt(h) rms_slab) = erf(sqrt(h / 2)))
    slab = d["e"][e > tol]
    h = slab.numel() / max(e.numel(), 1)
    kurt = float((slab - slab.mean()).pow(4).mean() / (slab - slab.mean()).pow(2).mean() ** 2) if slab.numel() > 3 else None
    inside = float((slab.abs() <= rms).double().mean()) if slab.numel() else None
    return {"all": shares(torch.ones_like(e, dtype=torch.bool)), "by_tau": by, "rms_e": rms,
            "slab": {"kurtosis": kurt, "inside_rms_of_all": inside, "gaussian_slab_inside": math.erf(math.sqrt(h / 2)),
                     "coverage_at_rms_if_gaussian_slab": (1 - h) + h * math.erf(math.sqrt(h / 2))}}


def cells(d: dict, edges: torch.Tensor | None) -> torch.Tensor:
    """Cell index: τ bin × (lagged-e² bin by ``edges``; no earlier reply: its own bin)."""
    tb = tau_bin(d["tau"]) - 1
    if edges is None:
        return tb
    p = d["prev_e2"]
    lag = torch.where(p.isnan(), torch.full_like(tb, len(edges) + 1),
                      torch.bucketize(torch.nan_to_num(p, nan=0.0), edges))
    return tb * (len(edges) + 2) + lag


def fit_sigma(d: dict, edges, kind: str) -> dict:
    """Per cell: the RMS of e (σ for z_std = 1) or the 68.3% quantile of |e| (σ for coverage 0.683)."""
    c = cells(d, edges)
    out = {}
    for k in c.unique().tolist():
        e = d["e"][c == k]
        out[k] = float(e.pow(2).mean().sqrt()) if kind == "rms" else float(e.abs().quantile(0.6827))
    pooled = float(d["e"].pow(2).mean().sqrt()) if kind == "rms" else float(d["e"].abs().quantile(0.6827))
    return {"cells": out, "pooled": pooled}


def apply_sigma(d: dict, edges, fitted: dict) -> torch.Tensor:
    c = cells(d, edges)
    return torch.tensor([fitted["cells"].get(k, fitted["pooled"]) for k in c.tolist()], dtype=torch.float64)


def families(fit: dict, ev: dict) -> dict:
    """σ families fitted on ``fit``, measured on ``ev`` (and on ``fit`` itself, in-sample)."""
    out = {"belief σ (as run)": {"eval": calib(ev["e"], ev["sigma"], ev["tol"]),
                                 "fit": calib(fit["e"], fit["sigma"], fit["tol"])}}
    p = fit["prev_e2"][~fit["prev_e2"].isnan()]
    deciles = p.quantile(torch.linspace(0.1, 0.9, 9, dtype=torch.float64)).unique() if p.numel() > 20 else None
    for name, edges in (("per τ", None), ("per τ × lagged-e² decile (two-part)", deciles)):
        for kind in ("rms", "q68"):
            f = fit_sigma(fit, edges, kind)
            out[f"{name}, σ = {'RMS' if kind == 'rms' else '68% quantile'} of e"] = {
                "eval": calib(ev["e"], apply_sigma(ev, edges, f), ev["tol"]),
                "fit": calib(fit["e"], apply_sigma(fit, edges, f), fit["tol"])}
    return out


def min_coverage(d: dict, edges, zmax: float = 1.25) -> dict:
    """The least coverage any σ constant per cell can have with ``z_rms <= zmax`` (in-sample, so a
    bound that favours σ): minimise ``Σ_c n_c F_c(σ_c)`` subject to ``Σ e²/σ_c² <= N zmax²`` over
    ``σ_c`` just below each ``|e|`` of the cell (the steps of its coverage), by a Lagrange multiplier
    found by bisection. With one cell per reply the minimum is ``1 − h`` (every nonzero move just
    outside ``±σ``, z = 1); with coarser cells it is higher. ``z_rms >= z_std``: the constraint is on
    the RMS (the means of z are small, listed)."""
    c = cells(d, edges)
    e2 = d["e"].double() ** 2
    N = e2.numel()
    per = []
    for k in c.unique().tolist():
        ek = d["e"][c == k].abs().double()
        if float(ek.max()) == 0.0:  # every move 0: covered by any σ, no cost
            per.append((torch.tensor([float(ek.numel())], dtype=torch.float64), torch.zeros(1, dtype=torch.float64)))
            continue
        cand = torch.cat([ek.unique() * (1 - 1e-9), ek.max().reshape(1) * 2])  # just below each |e|, and above all
        cand = cand[cand > 0]
        cov = (ek.unsqueeze(0) <= cand.unsqueeze(1)).sum(1).double()  # covered replies at each candidate
        cost = (ek.pow(2).sum() / cand.pow(2))  # Σ e² / σ² of the cell
        per.append((cov, cost))

    def pick(lam):
        tot_cov, tot_cost = 0.0, 0.0
        for cov, cost in per:
            j = int(torch.argmin(cov + lam * cost))
            tot_cov += float(cov[j]); tot_cost += float(cost[j])
        return tot_cov / N, tot_cost / N

    lo, hi = 0.0, 1.0
    while pick(hi)[1] > zmax ** 2 and hi < 1e300:
        hi *= 10
    for _ in range(200):
        mid = math.sqrt(lo * hi) if lo > 0 else hi / 1e6
        if pick(mid)[1] > zmax ** 2:
            lo = mid
        else:
            hi = mid
        if hi / max(lo, 1e-300) < 1 + 1e-9:
            break
    cov, ms = pick(hi)
    # the Lagrange dual is a lower bound of the minimum (the feasible pick above is an upper one)
    dual = max(c_ + lam * (m_ - zmax ** 2) for lam in (lo, hi) for c_, m_ in [pick(lam)])
    return {"min_coverage": cov, "dual_lower_bound": dual, "z_rms": math.sqrt(ms), "cells": len(per)}


def analyse(args) -> dict:
    fit, mf = load(args.fit)
    ev, me = load(args.eval)
    res = {"fit": mf, "eval": me, "spike_eval": spike_shares(ev), "spike_fit": spike_shares(fit),
           "families": families(fit, ev)}
    p = ev["prev_e2"][~ev["prev_e2"].isnan()]
    dec = p.quantile(torch.linspace(0.1, 0.9, 9, dtype=torch.float64)).unique() if p.numel() > 20 else None
    res["min_coverage_eval"] = {"per τ": min_coverage(ev, None), "per τ × lagged-e² decile": min_coverage(ev, dec)}
    return res


def markdown(res: dict) -> str:
    se = res["spike_eval"]
    lines = [f"**{res['eval']['experiment']}, {res['eval']['belief']}** (fit: seed {res['fit']['seed']}, "
             f"{res['fit'].get('trials')} trials, {res['spike_fit']['all']['n']} replies / eval: seed {res['eval']['seed']}, "
             f"{se['all']['n']} replies)", "",
             "| τ | n | h (|e| > rounding) | h (|e| > 1e-9) | h (|e| > 1e-6) | h (|e| > 1e-4) | coverage bound 1 − h |",
             "|---|---|---|---|---|---|---|"]
    for k, v in [("all", se["all"])] + list(se["by_tau"].items()):
        if v["n"] == 0:
            continue
        lines.append(f"| {k} | {v['n']} | {v['h_rounding']:.3f} | {v['h_1e-09']:.3f} | {v['h_1e-06']:.3f} | "
                     f"{v['h_0.0001']:.3f} | {v['coverage_bound']:.3f} |")
    sl = se["slab"]
    lines += ["", f"Slab (|e| > rounding): kurtosis {sl['kurtosis']:.1f}; inside ±RMS(all e) {sl['inside_rms_of_all']:.3f} "
              f"(a Gaussian slab: {sl['gaussian_slab_inside']:.3f}, total coverage at σ = RMS then "
              f"{sl['coverage_at_rms_if_gaussian_slab']:.3f})"]
    lines += ["", "| σ (fitted on the fit seeds) | z_std eval | coverage eval | z_std fit | coverage fit |",
              "|---|---|---|---|---|"]
    for name, v in res["families"].items():
        z = lambda x: "—" if x is None else f"{x:.3g}"  # noqa: E731
        lines.append(f"| {name} | {z(v['eval']['z_std'])} | {v['eval']['coverage']:.3f} | {z(v['fit']['z_std'])} | "
                     f"{v['fit']['coverage']:.3f} |")
    lines += ["", "| least coverage of any σ constant per cell with z_rms ≤ 1.25 (eval, in-sample) | cells | "
              "min coverage (a feasible σ; dual lower bound) | its z_rms |", "|---|---|---|---|"]
    for name, v in res["min_coverage_eval"].items():
        lines.append(f"| {name} | {v['cells']} | {v['min_coverage']:.3f} ({v['dual_lower_bound']:.3f}) | {v['z_rms']:.3f} |")
    lines.append(f"| one cell per reply (σ knows the move: the bound 1 − h) | {se['all']['n']} | "
                 f"{se['all']['coverage_bound']:.3f} | 1 |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name in ("record-chain", "record-info"):
        p = sub.add_parser(name)
        p.add_argument("--belief", required=True)
        p.add_argument("--seed", type=int, required=True)
        p.add_argument("--trials", type=int, default=30 if name == "record-chain" else 8)
        p.add_argument("--theta", type=float, default=1e-4 if name == "record-chain" else 1.0)
        p.add_argument("--share", type=float, default=0.2)
        p.add_argument("--reinit", default="carry_keep", help="record-info: the search's reinit (passed explicitly)")
        p.add_argument("--out", type=Path, required=True)
    p = sub.add_parser("analyse")
    p.add_argument("--fit", type=Path, required=True)
    p.add_argument("--eval", type=Path, required=True)
    p.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.cmd == "record-chain":
        record_chain(args)
    elif args.cmd == "record-info":
        record_info(args)
    else:
        res = analyse(args)
        print(markdown(res))
        if args.json:
            args.json.write_text(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
