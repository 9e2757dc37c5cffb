"""The gap of the Lagrangian budget kernel (:func:`torchcomm.functional.budget.plan_budget_lagrangian`)
on random σ tables and on the tables recorded from the chain-game runs, against the exact DP
where that is affordable.

Example:
    >>> from torchcomm.experiment.budget.config import GapConfig
    >>> rows = kernel_gap(GapConfig(sizes=((2, 2),), tables=3, dual_iterations=3), seed=0)
    >>> [(r["source"], r["J"], r["T"], r["budget"]) for r in rows]
    [('random', 2, 2, 1), ('random', 2, 2, 2)]
"""

from __future__ import annotations

import time

import torch

from torchcomm.experiment.budget.config import GapConfig, subseed
from torchcomm.experiment.budget.stats import gap_summary
from torchcomm.functional import budget as FB

__all__ = ["kernel_gap", "random_cases", "gap_row", "recorded_gap_row"]


def random_cases(gcfg: GapConfig, seed: int) -> list:
    """The random tables: ``[(source, J, T, budget, sigma [N, J, T, T+1], budgets int64 [N, T])]``.

    ``sigma = cumsum`` of uniforms along ``tau`` (σ grows with the time since the last
    reply), column 0 zero; budgets 1 and 2 at every step; one generator seeded
    ``subseed(seed, "gap")``, sizes in config order.
    """
    gen = torch.Generator().manual_seed(subseed(seed, "gap"))
    cases = []
    for J, T in gcfg.sizes:
        s = torch.rand(gcfg.tables, J, T, T + 1, generator=gen, dtype=torch.float64).cumsum(-1)
        s[..., 0] = 0.0
        for b in (1, 2):
            cases.append(("random", J, T, b, s, torch.full((gcfg.tables, T), b, dtype=torch.int64)))
    return cases


def gap_row(gcfg: GapConfig, source: str, J: int, T: int, b, s: torch.Tensor, bud: torch.Tensor) -> dict:
    """The gap row of one set of tables ``s: [N, J, T, T+1]`` with budgets ``bud: [N, T]``."""
    t0 = time.perf_counter()
    lg = FB.plan_budget_lagrangian(s, bud, iterations=gcfg.dual_iterations)
    tl = time.perf_counter() - t0
    row = {"source": source, "J": J, "T": T, "budget": b, "tables": int(s.shape[0]),
           "gap": gap_summary(lg.total_sigma, lg.lower_bound), "excess_over_exact": None,
           "lagrangian_s": tl, "exact_s": None}
    if FB.exact_size(J, T) <= 20000:
        t0 = time.perf_counter()
        ex = FB.plan_budget_exact(s, bud)
        row["exact_s"] = time.perf_counter() - t0
        pos = ex.total_sigma > 1e-12
        exc = ((lg.total_sigma - ex.total_sigma) / ex.total_sigma.clamp_min(1e-300))[pos]
        lbg = ((ex.total_sigma - lg.lower_bound) / ex.total_sigma.clamp_min(1e-300))[pos]
        row["excess_over_exact"] = {
            "mean": float(exc.mean()) if exc.numel() else 0.0, "max": float(exc.max()) if exc.numel() else 0.0,
            "optimal": float((exc <= 1e-9).double().mean()) if exc.numel() else 1.0,
            "bound_below_optimum_max": float(lbg.max()) if lbg.numel() else 0.0,
            "bound_valid": bool((lg.lower_bound <= ex.total_sigma + 1e-9).all())}
    return row


def recorded_gap_row(gcfg: GapConfig, realistic) -> dict:
    """The ``chain-recorded`` row of the tables ``(sigma [N, J, T, T+1], budgets [N, T])``
    that the chain game's ``budgeted`` runs recorded."""
    s, bud = realistic
    J, T = s.shape[-3], s.shape[-2]
    return gap_row(gcfg, "chain-recorded", J, T, "as run", s.double(), bud)


def kernel_gap(gcfg: GapConfig, seed: int, realistic=None) -> list:
    """Gap of the Lagrangian kernel on random tables (and on recorded ``realistic`` ones).

    Random tables: see :func:`random_cases`. Where the exact DP is affordable
    (``(2T+1)^J <= 20000``) the Lagrangian total is compared with the optimum.

    Returns:
        rows ``{"source", "J", "T", "budget", "tables", "gap": {...}, "excess_over_exact": {...} | None,
        "lagrangian_s", "exact_s"}``: the random cases, then the recorded one.
    """
    out = [gap_row(gcfg, *case) for case in random_cases(gcfg, seed)]
    if realistic is not None:
        out.append(recorded_gap_row(gcfg, realistic))
    return out
