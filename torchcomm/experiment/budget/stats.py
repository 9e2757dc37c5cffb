"""Statistics of the budget experiment: mean ± SE, the paired difference over trials, the
kernel's relative gap, and θ at a target request rate (calibration of ``planned``).

Example:
    >>> paired([1.0, 2.0, 3.0], [0.0, 2.0, 2.0])["n"]
    3
    >>> round(theta_for([0.5, 0.2, 0.1], [1e-3, 1e-2, 1e-1], 0.2), 6)
    0.01
"""

from __future__ import annotations

import math

import torch

__all__ = ["paired", "mean_se", "gap_summary", "theta_for"]


def mean_se(x: torch.Tensor) -> tuple[float, float]:
    x = x.double()
    n = x.numel()
    m = float(x.mean()) if n else float("nan")
    se = float(x.std() / math.sqrt(n)) if n > 1 else 0.0
    return m, se


def paired(a, b) -> dict:
    """Paired difference ``a - b`` over trials: ``{"mean", "se", "n"}`` (SE = sample std / sqrt(n))."""
    d = torch.as_tensor(a, dtype=torch.float64) - torch.as_tensor(b, dtype=torch.float64)
    m, se = mean_se(d)
    return {"mean": m, "se": se, "n": int(d.numel())}


def gap_summary(tot: torch.Tensor, lb: torch.Tensor) -> dict:
    pos = tot > 1e-12
    rel = ((tot - lb) / tot.clamp_min(1e-300))[pos]
    if rel.numel() == 0:
        return {"problems": int(tot.numel()), "nonzero": 0, "mean": 0.0, "median": 0.0, "p90": 0.0, "max": 0.0,
                "closed": 1.0}
    return {"problems": int(tot.numel()), "nonzero": int(pos.sum()), "mean": float(rel.mean()),
            "median": float(rel.median()), "p90": float(rel.quantile(0.9)), "max": float(rel.max()),
            "closed": float((rel <= 1e-9).double().mean())}


def theta_for(rates: list, thetas: list, target: float) -> float:
    """θ whose request rate is ``target``, log-linear interpolation on the (monotone-ised) curve."""
    pts = sorted(zip(thetas, rates))
    # rate should fall with θ: enforce it (running min) so the interpolation is well defined
    xs, ys, run = [], [], float("inf")
    for t, r in pts:
        run = min(run, r)
        xs.append(math.log(t))
        ys.append(run)
    if target >= ys[0]:
        return math.exp(xs[0])
    if target <= ys[-1]:
        return math.exp(xs[-1])
    for k in range(len(xs) - 1):
        if ys[k] >= target >= ys[k + 1]:
            if ys[k] == ys[k + 1]:
                return math.exp(xs[k])
            w = (ys[k] - target) / (ys[k] - ys[k + 1])
            return math.exp(xs[k] + w * (xs[k + 1] - xs[k]))
    return math.exp(xs[-1])
