"""The DESIGN §3 B claims and the issue #8 / #9 measures, each with its numbers and a verdict
(:func:`compute_claims`): strength against the references, paired differences, overlap vs
requests, calibration of σ."""

from __future__ import annotations

import math

import torch

from torchcomm.experiment.info_gathering.config import SCENARIOS
from torchcomm.experiment.info_gathering.own_view import own_view_summary

__all__ = ["CALIBRATION_TARGETS", "FIRST_ACTION_TARGET", "SOLO_TARGET", "compute_claims", "correlations",
           "ratio_summary", "solo_target", "strength_measures", "within"]

#: Issue #9's calibration targets for the planned scenario: ``z_std`` and ``coverage_1sigma`` ranges.
CALIBRATION_TARGETS = {"z_std": (0.8, 1.25), "coverage_1sigma": (0.6, 0.76)}
#: Issue #9: the horizon DP's first action should differ from greedy's on at least this share.
FIRST_ACTION_TARGET = 0.05
#: Issue #8: ``none``'s per-robot plans should reach this share of the robot's best solo path.
SOLO_TARGET = 0.95


def within(x, lohi) -> bool:
    return lohi[0] <= x <= lohi[1]


def correlations(x: torch.Tensor, y: torch.Tensor) -> dict:
    x, y = x.double().flatten(), y.double().flatten()
    if x.numel() < 3 or float(x.std()) == 0 or float(y.std()) == 0:
        return {"pearson": None, "spearman": None, "n": int(x.numel())}

    def rank(v):
        return v.argsort().argsort().double()

    pear = float(torch.corrcoef(torch.stack([x, y]))[0, 1])
    spear = float(torch.corrcoef(torch.stack([rank(x), rank(y)]))[0, 1])
    return {"pearson": pear, "spearman": spear, "n": int(x.numel())}


def solo_target(ratio: float) -> dict:
    """``strength["none_solo_target"]``: ``none``'s mean solo ratio against :data:`SOLO_TARGET`."""
    return {"ratio": ratio, "target": SOLO_TARGET, "holds": ratio >= SOLO_TARGET}


def ratio_summary(a: list, b: list) -> dict:
    """Mean and SE over trials of the per-trial ratio ``a / b`` (trials with ``b = 0`` skipped)."""
    x = torch.tensor(a, dtype=torch.float64)
    y = torch.tensor(b, dtype=torch.float64)
    ok = y > 0
    r = x[ok] / y[ok]
    n = int(r.numel())
    return {"mean": float(r.mean()) if n else None,
            "se": float(r.std() / math.sqrt(n)) if n > 1 else 0.0, "n": n}


def strength_measures(cfg, scen: dict, solo=None, reference_solo=None, own_view=None) -> dict:
    """The issue #8 strength measures of the Dec-MCTS team against the references.

    ``own_view``: ``none``'s :func:`~torchcomm.experiment.info_gathering.own_view.own_view_measures`
    (or ``None``): adds ``none_own_view_ratio`` (its plan ÷ the best path under its own
    never-heard view, both valued under that view), ``none_own_view_target`` (that ratio
    against 0.95), ``none_plan_over_own_view_best`` and, with ``reference_solo``,
    ``none_own_view_ceiling`` (the best own-view path valued as a solo path ÷ the best solo path).
    """
    out = {}
    if "centralised" in scen and "independent" in scen:
        c = torch.tensor(scen["centralised"].reward_percent_final_by_trial, dtype=torch.float64)
        i = torch.tensor(scen["independent"].reward_percent_final_by_trial, dtype=torch.float64)
        out["coordination_potential_points"] = {"mean": float((c - i).mean()),
                                                "centralised": float(c.mean()), "independent": float(i.mean())}
    if "centralised" in scen:
        for s in cfg.policies:
            if s in scen:
                r = ratio_summary(scen[s].reward_percent_final_by_trial,
                                  scen["centralised"].reward_percent_final_by_trial)
                out[f"{s}_over_centralised"] = r
        if "all-to-all_over_centralised" in out:
            r = out["all-to-all_over_centralised"]
            out["all_to_all_target"] = {"ratio": r["mean"], "target": 0.97,
                                        "holds": r["mean"] is not None and r["mean"] >= 0.97}
    if solo and reference_solo is not None:
        ref = torch.tensor(reference_solo, dtype=torch.float64)  # [E, R]
        for s, v in solo.items():
            x = torch.tensor(v, dtype=torch.float64)
            ok = ref > 0
            r = x[ok] / ref[ok]
            out[f"{s}_solo_ratio"] = {"mean": float(r.mean()), "min": float(r.min()), "n": int(r.numel())}
        if "none" in solo:
            r = out["none_solo_ratio"]["mean"]
            out["none_solo_target"] = solo_target(r)
    if own_view is not None:
        out.update(own_view_summary(own_view, reference_solo))
    if "all-to-all" in scen and len(cfg.counts) > 1:
        by = torch.tensor(scen["all-to-all"].reward_percent_by_trial, dtype=torch.float64)  # [counts, E]
        d = by[-1] - by[0]
        E = d.numel()
        se = float(d.std() / math.sqrt(E)) if E > 1 else 0.0
        out["all_to_all_curve_rises"] = {"first_count": cfg.counts[0], "first_percent": float(by[0].mean()),
                                         "final_percent": float(by[-1].mean()), "rise_points": float(d.mean()),
                                         "rise_se": se, "holds": float(d.mean()) > max(1.0, 3 * se)}
    return out


def compute_claims(cfg, scen: dict, overlap: torch.Tensor, *, solo=None, reference_solo=None,
                   own_view=None) -> dict:
    """The DESIGN §3 B claims, each with its numbers and a true/false verdict.

    The comparisons among policies use the five communication scenarios only; the references
    enter the ``strength`` measures (``solo``: ``{scenario: [E][R]}`` fraction each robot's
    plan covers alone; ``reference_solo``: ``[E][R]`` each robot's best solo path; ``own_view``:
    ``none``'s own-view measures, kept per robot under ``"none_own_view"`` and summarised in
    ``strength``).
    """
    out = {"final_reward_percent": {k: v.reward_percent_mean[-1] for k, v in scen.items()}}
    out["strength"] = strength_measures(cfg, scen, solo, reference_solo, own_view)
    if own_view is not None:
        out["none_own_view"] = own_view
    scen = {k: v for k, v in scen.items() if k in SCENARIOS}
    fin = {k: v.reward_percent_mean[-1] for k, v in scen.items()}
    if len(fin) > 1:
        out["all_to_all_best"] = {"holds": "all-to-all" in fin and fin["all-to-all"] >= max(fin.values())}
        out["none_worst"] = {"holds": "none" in fin and fin["none"] <= min(fin.values())}
    if "planned" in fin and "all-to-all" in fin:
        gap = fin["all-to-all"] - fin["planned"]
        out["planned_near_all_to_all"] = {"gap_points": gap, "planned_rate": scen["planned"].comm_rate,
                                          "holds": gap <= 3.0}
    if "planned" in fin and "random" in fin:
        out["planned_above_random"] = {"diff_points": fin["planned"] - fin["random"],
                                       "planned_rate": scen["planned"].comm_rate, "random_rate": scen["random"].comm_rate,
                                       "holds": fin["planned"] > fin["random"]}
    if "planned" in fin and "greedy" in fin:
        out["horizon_ge_greedy"] = {"diff_points": fin["planned"] - fin["greedy"], "holds": fin["planned"] >= fin["greedy"]}
    # paired differences (same worlds, same search draws): mean and standard error per count
    paired = {}
    for a, b in (("all-to-all", "planned"), ("planned", "random"), ("planned", "greedy"), ("greedy", "random"),
                 ("random", "none"), ("planned", "none"), ("all-to-all", "random")):
        if a in scen and b in scen:
            d = (torch.tensor(scen[a].reward_percent_by_trial, dtype=torch.float64)
                 - torch.tensor(scen[b].reward_percent_by_trial, dtype=torch.float64))  # [counts, E]
            E = d.shape[1]
            se = d.std(1) / math.sqrt(E) if E > 1 else torch.zeros(d.shape[0], dtype=torch.float64)
            paired[f"{a} - {b}"] = {"mean": d.mean(1).tolist(), "se": se.tolist()}
    out["paired_differences_points"] = paired
    R = overlap.shape[-1]
    off = ~torch.eye(R, dtype=torch.bool)
    for name in ("planned", "greedy", "random"):
        if name not in scen:
            continue
        rq = torch.tensor(scen[name].request_rates_by_trial, dtype=torch.float64)  # [E, R, R]
        pair = correlations(overlap[:, off], rq[:, off])
        ov_mean = (overlap * off).sum(-1) / (R - 1)  # [E, R] mean overlap of robot j with the others
        asked = (rq * off).sum(-2) / (R - 1)  # [E, R] how often robot j is asked
        iso = ov_mean.argmin(-1)
        asked_iso = asked.gather(1, iso[:, None]).squeeze(1)
        I = len(scen[name].requests_per_iteration)
        rpi = scen[name].requests_per_iteration
        h = max(1, I // 2)
        early, late = sum(rpi[1:h]) / max(1, len(rpi[1:h])), sum(rpi[h:]) / max(1, len(rpi[h:]))
        out[f"{name}_overlap_vs_requests"] = {
            "pair_corr": pair, "asked_corr": correlations(ov_mean, asked),
            "asked_rate_most_isolated": float(asked_iso.mean()), "asked_rate_mean": float(asked.mean()),
            "holds": bool(pair["pearson"] is not None and pair["pearson"] > 0 and float(asked_iso.mean()) < float(asked.mean())),
        }
        out[f"{name}_more_requests_early"] = {
            "requests_per_iteration_first_half_excl_iteration0": early, "requests_per_iteration_second_half": late,
            "holds": early > late}
    # issue #9: calibration of σ at the delivered replies, and horizon T vs greedy's first actions
    for name in ("planned", "greedy"):
        sc = getattr(scen.get(name), "sigma_calibration", None)
        if not sc:
            continue
        z, cov = sc.get("z_std"), sc.get("coverage_1sigma")
        out[f"{name}_sigma_calibrated"] = {
            "z_std": z, "coverage_1sigma": cov, "z_rms": sc.get("z_rms"), "n": sc.get("n"),
            "share_sigma0": sc.get("share_sigma0"), "share_sigma0_e_nonzero": sc.get("share_sigma0_e_nonzero"),
            "targets": {"z_std": list(CALIBRATION_TARGETS["z_std"]),
                        "coverage_1sigma": list(CALIBRATION_TARGETS["coverage_1sigma"])},
            "holds": bool(z is not None and cov is not None and within(z, CALIBRATION_TARGETS["z_std"])
                          and within(cov, CALIBRATION_TARGETS["coverage_1sigma"]))}
        fa = sc.get("first_action") or {}
        if name == "planned" and fa.get("rate") is not None:
            out["planned_first_action_differs_from_greedy"] = {
                **fa, "target": FIRST_ACTION_TARGET, "holds": fa["rate"] >= FIRST_ACTION_TARGET}
    return out
