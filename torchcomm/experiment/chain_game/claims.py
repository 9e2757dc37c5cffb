"""The DESIGN §3 A claims, evaluated on measured chain-game results.

Example:
    >>> from torchcomm.experiment.chain_game.run import run_chain_game
    >>> from torchcomm.experiment.chain_game.config import ChainGameConfig
    >>> res = run_chain_game(ChainGameConfig(trials=2, iterations=4, thetas=(0.0, 1e-2)), progress=False)
    >>> [c["id"] for c in claims(res)]
    ['non_neighbours_zero', 'neighbours_ends_asked_more', 'fewer_late', 'cut_keeps_utility', 'sweep_time']
"""

from __future__ import annotations

from typing import Sequence

from torchcomm.experiment.chain_game.config import theta_label as _theta_label
from torchcomm.experiment.chain_game.results import ChainGameResults

__all__ = ["claims", "first_reach", "sweep_base"]


def first_reach(curve: Sequence[float], level: float) -> int | None:
    """1-based iteration where ``curve`` first reaches ``level`` (None if never)."""
    return next((n + 1 for n, v in enumerate(curve) if v >= level), None)


def sweep_base(sweep: list):
    """The sweep's most-talking row, the base of ``comm_rate_rel_theta0``: θ = 0, or the largest
    share of a budget sweep (share 1 asks every teammate whose σ is positive, as θ = 0 does); None
    if the sweep has no θ = 0 row."""
    if sweep and sweep[0].share is not None:
        return max(sweep, key=lambda r: r.share)
    return next((r for r in sweep if r.theta == 0.0), None)


def claims(results: ChainGameResults, *, target_cut: float = 0.75, most: float = 0.9,
           confident: float = 0.9, time_budget_s: float = 60.0) -> list:
    """Evaluate the DESIGN §3 A claims on measured results.

    Args:
        results: a run.
        target_cut: the communication cut to look at (the θ with ``comm_rate_rel_theta0``
            nearest ``1 - target_cut`` among θ > 0).
        most: "keeps most of the utility" means final ``E[g]`` ratio ``>= most``.
        confident: a robot has converged when the mean of ``max_k q^i[k]`` reaches this.
        time_budget_s: the sweep-time target.

    Returns:
        a list of ``{"id", "claim", "holds", "numbers"}`` dicts (``holds`` is a bool, or
        None when the run lacks the rows to decide).
    """
    out = []
    R = results.config.robots
    sweep = results.sweep
    far = [(i, j) for i in range(R) for j in range(R) if abs(i - j) > 1]
    worst = max((r.requests[i][j] for r in sweep for i, j in far), default=0.0)
    out.append({"id": "non_neighbours_zero", "claim": "non-neighbours never request each other (|i-j| > 1: exactly 0)",
                "holds": worst == 0.0, "numbers": {"max_non_neighbour_requests": worst, "rows": len(sweep)}})

    rep = results.report_row()
    if rep is not None and R >= 3:
        M = rep.requests
        ends = [M[1][0], M[R - 2][R - 1]]  # the end robots asked by their single neighbour
        mids = [M[i][j] for i in range(R) for j in range(1, R - 1) if abs(i - j) == 1]
        ref = next((r for r in results.rows if r.policy == "all-to-all"), rep)
        conv = [first_reach([c[i] for c in ref.confidence], confident) for i in range(R)]
        end_c = [conv[0], conv[-1]]
        mid_c = conv[1:-1]
        slower = None if None in conv else (sum(end_c) / 2 > sum(mid_c) / len(mid_c))
        nb_pos = all(M[i][j] > 0 for i in range(R) for j in range(R) if abs(i - j) == 1)
        out.append({"id": "neighbours_ends_asked_more",
                    "claim": "requests go to neighbours; end robots, which converge slower, are asked more",
                    "holds": bool(nb_pos and sum(ends) / 2 > sum(mids) / len(mids) and slower is not False),
                    "numbers": {"theta": rep.theta, "end_asked_per_neighbour": sum(ends) / 2,
                                "middle_asked_per_neighbour": sum(mids) / len(mids),
                                "asked_total_by_robot": [sum(M[i][j] for i in range(R)) for j in range(R)],
                                "asks_total_by_robot": [sum(M[i]) for i in range(R)],
                                "convergence_policy": ref.name, "convergence_level": confident,
                                "iteration_converged_by_robot": conv, "ends_converge_slower": slower}})
        half = len(rep.requests_per_iteration) // 2
        per = {}
        for r in sweep:
            e, l = sum(r.requests_per_iteration[:half]), sum(r.requests_per_iteration[half:])
            per[r.sweep_label] = {"early": e, "late": l}
        e, l = per[rep.sweep_label]["early"], per[rep.sweep_label]["late"]
        out.append({"id": "fewer_late", "claim": "fewer requests in the second half of the iterations than the first",
                    "holds": l < e, "numbers": {"theta": rep.theta, "early": e, "late": l, "per_theta": per,
                                                 "all_theta_hold": all(v["late"] < v["early"] for v in per.values()
                                                                       if v["early"] > 0)}})
    base = sweep_base(sweep)
    cands = [r for r in sweep if r is not base and r.comm_rate_rel_theta0 is not None]
    if base is not None and cands:
        r = min(cands, key=lambda r: abs(r.comm_rate_rel_theta0 - (1 - target_cut)))
        fr = r.utility_final / base.utility_final if base.utility_final else None
        ar = r.utility_auc / base.utility_auc if base.utility_auc else None
        out.append({"id": "cut_keeps_utility",
                    "claim": f"a θ that cuts communication by ~{100 * target_cut:.0f}% keeps most (>= {100 * most:.0f}%) "
                             "of the θ = 0 final utility",
                    "holds": fr is not None and fr >= most,
                    "numbers": {"theta": r.theta, **({} if r.share is None else {"share": r.share, "base_share": base.share}),
                                "comm_rate": r.comm_rate, "comm_cut": 1 - r.comm_rate_rel_theta0,
                                "utility_final": r.utility_final, "utility_final_theta0": base.utility_final,
                                "utility_final_ratio": fr, "utility_auc": r.utility_auc,
                                "utility_auc_theta0": base.utility_auc, "utility_auc_ratio": ar}})
    if results.timing.get("sweep_s") is not None:
        cfg = results.config
        full = cfg.trials >= 100 and cfg.iterations >= 100
        out.append({"id": "sweep_time", "claim": f"the sweep runs in under {time_budget_s:g} s",
                    "holds": results.timing["sweep_s"] < time_budget_s,
                    "numbers": {"sweep_s": results.timing["sweep_s"], "total_s": results.timing["total_s"],
                                "trials": cfg.trials, "thetas": len(cfg.thetas), "iterations": cfg.iterations,
                                "full_size": full}})
    return out
