"""The chain game's results: one :class:`PolicyResult` per θ / reference policy and
:class:`ChainGameResults`, the content of ``results.json`` (``to_dict`` / ``from_dict`` /
``load``, the summary rows and table).

Example:
    >>> from torchcomm.experiment.chain_game.run import run_chain_game
    >>> res = run_chain_game(ChainGameConfig(trials=2, iterations=2, thetas=(0.0,), references=("none",)),
    ...                      progress=False, run_name="doc")
    >>> ChainGameResults.from_dict(res.to_dict()) == res, [s["name"] for s in res.summary_rows()]
    (True, ['planned_theta=0', 'none'])
"""

from __future__ import annotations

import dataclasses
import math

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.chain_game.config import EXPERIMENT, ChainGameConfig
from torchcomm.experiment.chain_game.config import theta_label as _theta_label

__all__ = ["PolicyResult", "ChainGameResults"]


@dataclasses.dataclass
class PolicyResult:
    """The measured numbers of one θ (policy ``planned``) or one reference policy.

    ``I`` iterations, ``R`` robots. Lists are plain Python floats (exactly what results.json holds).
    """

    name: str  # "planned_theta=0.001", "all-to-all", "random_p=0.2", "none"
    policy: str  # "planned", "all-to-all", "random", "none"
    theta: float | None  # θ for planned rows, None for references
    comm_rate: float  # delivered / (R I), averaged over trials
    comm_rate_rel_theta0: float | None  # comm_rate / comm_rate(θ = 0); None without a θ = 0 row
    utility_mean: list  # [I]  mean over trials of E_q[g] after iteration n
    utility_std: list  # [I]  sample std over trials
    utility_final: float  # utility_mean[-1]
    utility_auc: float  # mean of utility_mean over iterations (area under the curve / I)
    requests: list  # [R][R]  mean request count per trial, requester x replier
    requests_per_iteration: list  # [I]  mean requests per trial at iteration n (all pairs)
    comm_rate_per_iteration: list  # [I]  delivered / (R) at iteration n
    requests_by_iteration: list  # [I][R][R]  mean requests per trial at iteration n, per pair
    confidence: list  # [I][R]  mean over trials of max_k q^i[k] after iteration n (convergence)
    # optional (absent from results.json when None, so the rows of earlier configs are as before):
    share: float | None = None  # the request share of a budget variant's row (theta is then None)
    utility_trials: list | None = None  # [I][E]  per-trial E_q[g] (config ``paired``)
    first_action: dict | None = None  # horizon-T first action vs the one-step rule (``paired``, planned rows)

    #: the optional fields, written only when set
    OPTIONAL = ("share", "utility_trials", "first_action")

    @property
    def sweep_label(self) -> str:
        """``"0.001"`` for a θ row, ``"share=0.2"`` for a budget share row (the sweep's keys)."""
        return f"share={self.share:g}" if self.share is not None else _theta_label(self.theta)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        for k in self.OPTIONAL:
            if d[k] is None:
                del d[k]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "PolicyResult":
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"PolicyResult: unknown keys {sorted(unknown)}")
        return cls(**d)


@dataclasses.dataclass
class ChainGameResults:
    """Everything :func:`run_chain_game` measured — the content of ``results.json``."""

    run_name: str
    config: ChainGameConfig
    rows: list  # [PolicyResult]: the θ sweep in config order, then the references
    timing: dict  # seconds: sweep_s, sweep_iteration_s [I], references_s {name: s}, total_s
    environment: dict  # torch version, device, threads, cpu count, platform

    experiment: str = EXPERIMENT
    #: calibration of σ (``config.calibration`` or ``config.calibrated``): the report θ's
    #: summary (``z_std``, ``coverage_1sigma``, ``n``, ``by_tau``, ...) plus ``rows`` per θ; else None
    sigma_calibration: dict | None = None

    def row(self, theta: float | None = None, policy: str | None = None) -> PolicyResult:
        """The row of θ (planned) or of a reference ``policy``."""
        for r in self.rows:
            if theta is not None and r.theta is not None and r.theta == theta:
                return r
            if theta is None and policy is not None and r.policy == policy:
                return r
        raise KeyError(f"no row with theta={theta!r} policy={policy!r}; have {[r.name for r in self.rows]}")

    @property
    def sweep(self) -> list:
        """The planned rows (θ sweep), in config order."""
        return [r for r in self.rows if r.policy == "planned"]

    @property
    def references(self) -> list:
        return [r for r in self.rows if r.policy != "planned"]

    def report_row(self) -> PolicyResult | None:
        """The swept θ nearest to ``config.report_theta`` (log distance; θ = 0 only if asked)."""
        sweep = self.sweep
        if not sweep:
            return None
        if sweep[0].share is not None:  # a budget sweep: the share nearest the random reference's traffic
            return min(sweep, key=lambda r: abs(r.share - self.config.random_p))
        t0 = self.config.report_theta

        def dist(r):
            if t0 == 0 or r.theta == 0:
                return 0.0 if r.theta == t0 else math.inf
            return abs(math.log(r.theta) - math.log(t0))

        best = min(sweep, key=dist)
        return best if dist(best) < math.inf else sweep[0]

    def to_dict(self) -> dict:
        d = {
            "experiment": self.experiment,
            "run_name": self.run_name,
            "config": _config.to_dict(self.config),
            "timing": self.timing,
            "environment": self.environment,
            "results": [r.to_dict() for r in self.rows],
        }
        if self.sigma_calibration is not None:  # absent by default: results.json as before
            d["sigma_calibration"] = self.sigma_calibration
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "ChainGameResults":
        return cls(
            run_name=d["run_name"],
            config=_config.from_dict(ChainGameConfig, d["config"]),
            rows=[PolicyResult.from_dict(r) for r in d["results"]],
            timing=d["timing"],
            environment=d["environment"],
            experiment=d.get("experiment", EXPERIMENT),
            sigma_calibration=d.get("sigma_calibration"),
        )

    @classmethod
    def load(cls, path) -> "ChainGameResults":
        """Read ``results.json`` (a file, or a run folder holding one)."""
        return cls.from_dict(_log.read_results(path))

    def summary_rows(self) -> list:
        """One flat dict per row (the CSV / printed table)."""
        return [
            {"name": r.name, "policy": r.policy, "theta": r.theta, "comm_rate": r.comm_rate,
             "comm_rate_rel_theta0": r.comm_rate_rel_theta0, "utility_final": r.utility_final,
             "utility_final_std": r.utility_std[-1], "utility_auc": r.utility_auc}
            for r in self.rows
        ]

    def table(self) -> str:
        """A plain-text summary table."""
        lines = [f"{'policy':<22} {'comm rate':>9} {'vs θ=0':>7} {'E[g] final':>10} {'AUC':>6}"]
        for s in self.summary_rows():
            rel = "" if s["comm_rate_rel_theta0"] is None else f"{100 * s['comm_rate_rel_theta0']:.1f}%"
            lines.append(f"{s['name']:<22} {100 * s['comm_rate']:>8.2f}% {rel:>7} "
                         f"{s['utility_final']:>10.3f} {s['utility_auc']:>6.3f}")
        return "\n".join(lines)
