"""Where a calibrated budget belief's z outliers come from (issue #9, ``docs/belief_outliers.md``).

Runs the information-gathering ``planned`` scenario of a :data:`~torchcomm.staleness.CALIBRATED_VARIANTS`
budget row exactly as ``scripts/info_gathering.py`` does (through ``scripts/horizon_diag.py``'s
``run_diag``: same worlds, streams and decisions) and records at every decision the parts of every
DAG node's variance (shape letters DESIGN §4: ``E`` trials, ``R`` robots, ``T`` horizon, ``B`` bins):

- ``A = κ²_ij σ̃²[t-1, τ]``: the fitted noise multiplier times the particle table at the reference noise;
- ``S = s_ij g_i(τ_eff)``: the staleness term (pair factor times the observer's curve);
- ``P = c_i σ⁰²_ij``: the never-heard prior (used as ``max(P, S)`` on a never-heard pair's no-reply node);

plus the learned sums behind ``κ²`` (``Σ e²``, ``Σ σ̃²``, ``n`` of the unchanged later replies) and the
curve (per-bin counts and ``Σ e²``). The wrapper changes no decision and no random draw: the particle
table is captured, not recomputed, and every other part is a pure function of the decision's state.

Every measured reply is then paired with the no-reply node of the table ``t - 1`` decisions earlier
(``t = 1..T``; ``horizon_diag.node_predictions``'s rule) and its parts.

Usage (calibration seeds only)::

    nice -n 10 .venv/bin/python scripts/belief_outliers.py record --belief calibrated_budget_stale_first_learned \\
        --seed 1000 --trials 8 --out runs/h38/rec_learned_s1000.pt
    .venv/bin/python scripts/belief_outliers.py analyse runs/h38/rec_learned_s1000.pt
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402

import horizon_diag  # noqa: E402
import torchcomm.staleness.planner as _planner_mod  # noqa: E402


class PartsRecorder(horizon_diag.Recorder):
    """Pass-through wrapper of a budget :class:`~torchcomm.staleness.CalibratedPlanner` recording σ²'s parts
    (:class:`horizon_diag.Recorder`'s pass-through, with its own ``decide``)."""

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        p = self.policy
        box = {}
        orig = _planner_mod.uncertainty_table

        def capture(*a, **k):
            box["t"] = orig(*a, **k)
            return box["t"]

        _planner_mod.uncertainty_table = capture
        try:
            d = p.decide(state, views, *ctx, betas=betas, generator=generator)
        finally:
            _planner_mod.uncertainty_table = orig
        st, prior_m2 = d.memo[0], d.memo[-1]
        T = d.sigma.shape[-2]
        kappa2, _, _ = p.estimates(st, prior_m2)
        g, sf = p.curve(st, prior_m2)
        c = p.prior_factor(st)
        t = torch.arange(1, T + 1)
        sig_t = box["t"].sigma.double()[..., t - 1, t]  # [E, R, R, T] the particle σ̃ of the no-reply nodes
        eff = st.age[..., None] + t  # [E, R, R, T] τ_eff of the no-reply node t
        bins = g.shape[-1]
        S = sf[..., None] * torch.gather(g, -1, (eff.clamp(1, bins) - 1).long())
        r = dict(n=int(st.n), sigma=d.sigma.double()[..., t - 1, t].clone(), A=(kappa2[..., None] * sig_t ** 2).clone(),
                 S=S.clone(), P=(prior_m2 * c).clone() if prior_m2 is not None else None,
                 prior_m2=None if prior_m2 is None else prior_m2.clone(), kappa2=kappa2.clone(), sig_ref=sig_t.clone(),
                 s=sf.clone(), c=c.clone(), g=g[:, :, 0].clone() if False else g.clone(), heard=st.heard.clone(),
                 age=st.age.clone(), n_same=st.n_same.clone(), sum_e2_same=st.sum_e2_same.clone(),
                 sum_s2_same=st.sum_s2_same.clone(), n_bin=(st.hist_changed + st.hist_same).clone(),
                 e2_bin=st.sum_e2_bin.clone(), n_prior=st.n_prior.clone(), sum_e2_prior=st.sum_e2_prior.clone(),
                 sum_m02_prior=st.sum_m02_prior.clone(), requests=d.requests.clone())
        if state.pending is not None and bool(state.pending.delivered.any()):
            m = horizon_diag.measure_replies(p.objective, state.pending, views, ctx)
            r.update(e=m.e.double().clone(), tau=m.tau.clone(), mask=m.mask.clone(), changed=m.changed.clone(),
                     first=(m.mask & state.pending.unheard).clone())
        self.rec.append(r)
        return d


def record(belief: str, seed: int, trials: int, out: Path) -> None:
    horizon_diag.Recorder = PartsRecorder
    t0 = time.time()
    run = horizon_diag.run_diag(belief, "planned", seed=seed, trials=trials)
    torch.save(run, out)
    print(f"{belief} planned seed {seed} x{trials}: {time.time() - t0:.0f} s, final "
          f"{100 * float(run['reward'][-1].mean()):.2f}", flush=True)


def replies(rec: list[dict], T: int = 4) -> dict:
    """Every measured reply with, per node ``t = 1..T``, σ and its parts ``A``, ``S``, ``P`` and the learned sums
    of the table ``t - 1`` decisions before (NaN where the copy was refreshed in between)."""
    keys = ("sigma", "A", "S", "P", "kappa2", "sig_ref", "s", "c", "prior_m2", "n_same", "sum_e2_same", "sum_s2_same",
            "heard", "age")
    out = {k: [] for k in ("e", "tau", "first", "changed", "d", "trial", "i", "j", *[f"{k}_t" for k in keys])}
    for d, r in enumerate(rec):
        if "e" not in r:
            continue
        idx = r["mask"].nonzero()
        if idx.numel() == 0:
            continue
        e_, i_, j_ = idx.unbind(-1)
        age = rec[d - 1]["age"][e_, i_, j_]
        M = idx.shape[0]
        per = {k: torch.full((M, T), float("nan"), dtype=torch.float64) for k in keys}
        for t in range(1, T + 1):
            if d - t < 0:
                continue
            ok = age >= t - 1
            src = rec[d - t]
            for k in keys:
                v = src[k]
                if v is None:
                    continue
                v = v[e_, i_, j_]
                if v.dim() == 2:
                    v = v[:, t - 1]
                per[k][:, t - 1] = torch.where(ok, v.double(), per[k][:, t - 1])
        for k, v in (("e", r["e"][e_, i_, j_]), ("tau", r["tau"][e_, i_, j_]), ("first", r["first"][e_, i_, j_]),
                     ("changed", r["changed"][e_, i_, j_]), ("d", torch.full_like(e_, d)), ("trial", e_), ("i", i_),
                     ("j", j_)):
            out[k].append(v)
        for k in keys:
            out[f"{k}_t"].append(per[k])
    return {k: torch.cat(v) for k, v in out.items()}


def _z(e, s):
    ok = torch.isfinite(s) & (s > 0)
    z = e[ok] / s[ok]
    return dict(n=int(ok.sum()), z_std=float(z.std()), cov=float((z.abs() <= 1).double().mean()))


def analyse(path: Path, top: int = 12) -> dict:
    run = torch.load(path, weights_only=False)
    rp = replies(run["rec"])
    e, first = rp["e"], rp["first"].bool()
    res = {"replies": int(e.numel()), "first": int(first.sum())}
    for t in range(1, 5):
        s = rp["sigma_t"][:, t - 1]
        res[f"t{t}"] = {lab: _z(e[m], s[m]) for lab, m in (("all", torch.ones_like(first)), ("later", ~first),
                                                              ("first", first))}
        # σ reconstructed from its parts: A + S (heard), A + max(P, S) (never-heard no-reply node)
        A, S, P, hd = (rp[f"{k}_t"][:, t - 1] for k in ("A", "S", "P", "heard"))
        rec2 = A + torch.where(hd.bool() | torch.isnan(P), S, torch.maximum(P.nan_to_num(0.0), S))
        ok = torch.isfinite(s)
        res[f"t{t}"]["recon_max_rel_err"] = float(((rec2[ok].sqrt() - s[ok]).abs() / s[ok].clamp_min(1e-30)).max())
        z = e / s
        order = torch.argsort(z.abs().nan_to_num(-1.0), descending=True)[:top]
        res[f"t{t}"]["top_z"] = [{k: (float(rp[k][q]) if rp[k].dim() == 1 else float(rp[k][q, t - 1]))
                                   for k in ("e", "tau", "first", "changed", "d", "trial", "i", "j", "sigma_t", "A_t",
                                             "S_t", "P_t", "kappa2_t", "sig_ref_t", "s_t", "c_t", "prior_m2_t",
                                             "n_same_t", "sum_e2_same_t", "sum_s2_same_t", "heard_t", "age_t")}
                                  | {"z": float(z[q])} for q in order]
    return rp, res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    a1 = sub.add_parser("record")
    a1.add_argument("--belief", default="calibrated_budget_stale_first_learned")
    a1.add_argument("--seed", type=int, default=1000)
    a1.add_argument("--trials", type=int, default=8)
    a1.add_argument("--out", type=Path, required=True)
    a2 = sub.add_parser("analyse")
    a2.add_argument("path", type=Path)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    if a.cmd == "record":
        a.out.parent.mkdir(parents=True, exist_ok=True)
        record(a.belief, a.seed, a.trials, a.out)
    else:
        _, res = analyse(a.path)
        print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
