"""The budget experiment's results: :class:`BudgetResults`, the content of ``results.json``,
and :func:`replace_rows`, the one merge this experiment has (a rerun's rows of one policy in
place of a run's, checked against the shared ``budgeted`` rows).
"""

from __future__ import annotations

import dataclasses

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.budget.config import EXPERIMENT, BudgetConfig

__all__ = ["BudgetResults", "replace_rows", "summary_rows"]


@dataclasses.dataclass
class BudgetResults:
    """Everything :func:`run_budget` measured — the content of ``results.json``."""

    run_name: str
    config: BudgetConfig
    rows: list  # dicts, see the module docstring
    kernel_gap: list
    calibration: dict  # env -> channel -> {theta_grid, request_rate, targets, thetas}
    timing: dict
    environment: dict
    experiment: str = EXPERIMENT

    def to_dict(self) -> dict:
        return _log.to_jsonable({"experiment": self.experiment, "run_name": self.run_name,
                                 "config": _config.to_dict(self.config), "rows": self.rows,
                                 "kernel_gap": self.kernel_gap, "calibration": self.calibration,
                                 "timing": self.timing, "environment": self.environment})

    @classmethod
    def from_dict(cls, d: dict) -> "BudgetResults":
        return cls(d["run_name"], _config.from_dict(BudgetConfig, d["config"]), d["rows"], d["kernel_gap"],
                   d["calibration"], d["timing"], d["environment"], d.get("experiment", EXPERIMENT))

    @classmethod
    def load(cls, path) -> "BudgetResults":
        return cls.from_dict(_log.read_results(path))

    def select(self, **kw) -> list:
        return [r for r in self.rows if all(r.get(k) == v for k, v in kw.items())]

    def summary_rows(self) -> list:
        """One flat dict per row (``results.csv``)."""
        return summary_rows(self.rows)


def summary_rows(rows: list) -> list:
    """Flat rows (no lists or dicts; the paired differences as ``diff_*_mean`` / ``diff_*_se``)."""
    return [{k: v for k, v in r.items() if not isinstance(v, (list, dict))} |
            {"diff_final_mean": (r["diff_vs_budgeted_final"] or {}).get("mean"),
             "diff_final_se": (r["diff_vs_budgeted_final"] or {}).get("se"),
             "diff_auc_mean": (r["diff_vs_budgeted_auc"] or {}).get("mean"),
             "diff_auc_se": (r["diff_vs_budgeted_auc"] or {}).get("se")} for r in rows]


def replace_rows(res: BudgetResults, other: BudgetResults, policy: str = "planned") -> BudgetResults:
    """``res`` with its ``policy`` rows replaced by ``other``'s (e.g. a rerun of ``planned`` on a
    wider θ grid), environment by environment and channel by channel.

    The paired differences of the new rows are against ``other``'s ``budgeted`` rows, so those
    must equal ``res``'s (same seeds): checked on the per-trial utilities, else ``ValueError``.
    """
    keys = {(r["experiment"], r["channel"]) for r in other.rows if r["policy"] == policy}
    for r in other.rows:
        if r["policy"] == "budgeted" and (r["experiment"], r["channel"]) in keys:
            mine = [m for m in res.rows if m["policy"] == "budgeted" and m["experiment"] == r["experiment"]
                    and m["channel"] == r["channel"] and m["budget"] == r["budget"]]
            if not mine or mine[0]["utility_auc"] != r["utility_auc"] or mine[0]["utility_final"] != r["utility_final"]:
                raise ValueError(f"other: budgeted rows differ from res's at {r['experiment']}/{r['channel']}/b={r['budget']}")
    rows, done = [], set()
    for r in res.rows:
        k = (r["experiment"], r["channel"])
        if r["policy"] == policy and k in keys:
            if k not in done:
                rows += [o for o in other.rows if o["policy"] == policy and (o["experiment"], o["channel"]) == k]
                done.add(k)
            continue
        rows.append(r)
    calibration = {e: {**res.calibration.get(e, {}), **other.calibration.get(e, {})} for e in res.calibration}
    return dataclasses.replace(res, rows=rows, calibration=calibration,
                               timing={**res.timing, "replaced": {"policy": policy, "from": other.run_name,
                                                                 "timing": other.timing}})
