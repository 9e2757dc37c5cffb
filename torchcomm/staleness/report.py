"""The calibration report: :class:`~torchcomm.staleness.measure.CalibrationStats` reduced to
``z_std``, ``coverage_1sigma``, ... per staleness ``τ``, merged across trial sets, and plotted.

Shape letters (DESIGN §4): ``R`` robots, ``B`` staleness bins (any leading batch ``...``).
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

from torchcomm.staleness.measure import CalibrationStats

__all__ = ["calibration_summary", "calibration_record", "merge_calibration_records", "plot_calibration",
           "summary_of_totals", "summary_of_sums"]


def summary_of_totals(n, n_pos, sum_z, sum_z2, covered, zero_surprise, sum_e2, sum_s2) -> dict:
    """The report numbers (``n``, ``z_std``, ``coverage_1sigma``, ...) of one set of summed statistics."""
    n, n_pos = float(n), float(n_pos)
    out = {"n": int(round(n)), "n_sigma_positive": int(round(n_pos))}
    if n_pos > 0:
        m = float(sum_z) / n_pos
        m2 = float(sum_z2) / n_pos
        out.update(z_mean=m, z_rms=math.sqrt(m2), z_std=math.sqrt(max(m2 - m * m, 0.0)))
    else:
        out.update(z_mean=None, z_rms=None, z_std=None)
    if n > 0:
        out.update(coverage_1sigma=float(covered) / n, share_sigma0_e_nonzero=float(zero_surprise) / n,
                   share_sigma0=1.0 - n_pos / n, rms_e=math.sqrt(float(sum_e2) / n), rms_sigma=math.sqrt(float(sum_s2) / n))
    else:
        out.update(coverage_1sigma=None, share_sigma0_e_nonzero=None, share_sigma0=None, rms_e=None, rms_sigma=None)
    return out


def calibration_summary(stats: CalibrationStats, select: Tensor | None = None) -> dict:
    """Reduce statistics to the report: totals and ``by_tau``.

    Args:
        stats: fields ``[..., R, R, B]``.
        select: optional bool mask broadcastable to ``[..., R, R]`` (e.g. the trials of one θ).

    Returns:
        ``{"n", "n_sigma_positive", "z_mean", "z_rms", "z_std", "coverage_1sigma",
        "share_sigma0", "share_sigma0_e_nonzero", "rms_e", "rms_sigma", "by_tau": [{"tau", ...}]}``
        (``z_*`` over the replies with ``σ > 0``; ``None`` where there is nothing to average).
    """
    fields = []
    for f in stats:
        x = f.detach().double().cpu()
        if select is not None:
            x = x * select.detach().cpu().to(x.dtype).unsqueeze(-1)
        fields.append(x.reshape(-1, x.shape[-1]).sum(0))  # [B]
    out = summary_of_totals(*(f.sum() for f in fields))
    B = fields[0].shape[0]
    out["by_tau"] = [dict(tau=b + 1, last_bin_open=(b == B - 1), **summary_of_totals(*(f[b] for f in fields))) for b in range(B)
                     if float(fields[0][b]) > 0]
    return out


def calibration_record(stats: CalibrationStats, select: Tensor | None = None) -> dict:
    """:func:`calibration_summary` plus the summed statistics per staleness bin (``"sums"``), so
    that records of disjoint trial sets merge exactly (:func:`merge_calibration_records`).

    Args:
        stats: fields ``[..., R, R, B]``.
        select: optional bool mask broadcastable to ``[..., R, R]``.

    Returns:
        the summary dict with ``"sums": {field: [B floats]}`` added (JSON-ready), and
        ``"planner"`` when ``stats`` is a :class:`~torchcomm.staleness.measure.RecordedStats`
        with a record (e.g. a budget planner's first-action counts).
    """
    sums = {}
    for name, f in zip(CalibrationStats._fields, stats):
        x = f.detach().double().cpu()
        if select is not None:
            x = x * select.detach().cpu().to(x.dtype).unsqueeze(-1)
        sums[name] = x.reshape(-1, x.shape[-1]).sum(0).tolist()
    out = {**summary_of_sums(sums), "sums": sums}
    planner = getattr(stats, "planner", None)  # RecordedStats: the planner's own record
    if planner is not None:
        out["planner"] = planner
    return out


def summary_of_sums(sums: dict) -> dict:
    """:func:`calibration_summary` of the per-bin sums of a record (``{field: [B floats]}``)."""
    fields = [torch.tensor(sums[k], dtype=torch.float64) for k in CalibrationStats._fields]
    out = summary_of_totals(*(f.sum() for f in fields))
    B = fields[0].shape[0]
    out["by_tau"] = [dict(tau=b + 1, last_bin_open=(b == B - 1), **summary_of_totals(*(f[b] for f in fields))) for b in range(B)
                     if float(fields[0][b]) > 0]
    return out


def merge_calibration_records(records: Sequence[dict]) -> dict:
    """Merge :func:`calibration_record` dicts of disjoint trial sets: sums add, the summary is
    recomputed from them (the same as one record of all trials).

    Raises:
        ValueError: a record without ``"sums"``, or records with different numbers of bins.
    """
    if not records:
        raise ValueError("records: expected at least one calibration record, got none")
    for k, r in enumerate(records):
        if not isinstance(r, dict) or "sums" not in r:
            raise ValueError(f"records[{k}]: expected a calibration_record dict with 'sums', got {type(r).__name__}")
    B = {len(r["sums"]["n"]) for r in records}
    if len(B) != 1:
        raise ValueError(f"records: expected the same number of staleness bins, got {sorted(B)}")
    sums = {k: [sum(v) for v in zip(*(r["sums"][k] for r in records))] for k in CalibrationStats._fields}
    out = {**summary_of_sums(sums), "sums": sums}
    planners = [r.get("planner") for r in records]
    if any(p is not None for p in planners):
        if any(p is None for p in planners):
            raise ValueError("records: expected a 'planner' record in all of them or in none")
        fa = [p.get("budget_first_action") or {} for p in planners]
        d, n = sum(f.get("n_differ", 0) for f in fa), sum(f.get("n_pair_iterations", 0) for f in fa)
        out["planner"] = {**planners[0], "budget_first_action": {"n_differ": d, "n_pair_iterations": n,
                                                                 "rate": d / n if n else None}}
    return out


def plot_calibration(summaries: dict, *, title: str = ""):
    """Calibration by staleness τ: std of ``z = e / σ`` and the share ``|e| <= σ``, one line per
    summary (``{label: calibration_summary(...)}``), with the target bands of issue #9: a
    matplotlib ``Figure``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), dpi=100)
    a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for k, (label, sm) in enumerate(summaries.items()):
        color = colormaps["viridis"](k / max(1, len(summaries) - 1) * 0.9)
        bt = [b for b in sm["by_tau"] if b["n"] > 0]
        zs = [(b["tau"], b["z_std"]) for b in bt if b["z_std"] is not None and b["z_std"] > 0]
        if zs:
            a1.plot(*zip(*zs), marker="o", color=color,
                    label=f"{label} (all: {sm['z_std']:.2f})" if sm["z_std"] is not None else label)
        a2.plot([b["tau"] for b in bt], [b["coverage_1sigma"] for b in bt], marker="o", color=color,
                label=f"{label} (all: {sm['coverage_1sigma']:.2f})" if sm["coverage_1sigma"] is not None else label)
    a1.axhspan(0.8, 1.25, color="tab:green", alpha=0.15)
    a2.axhspan(0.6, 0.76, color="tab:green", alpha=0.15)
    if a1.lines:
        a1.set_yscale("log")
    a1.set_xlabel("staleness τ of the reply (iterations)")
    a1.set_ylabel("std of z = e / σ (σ > 0)")
    a2.set_xlabel("staleness τ of the reply (iterations)")
    a2.set_ylabel("share of replies with |e| ≤ σ")
    a2.set_ylim(0, 1)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        if a.lines:
            a.legend(fontsize=6)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
