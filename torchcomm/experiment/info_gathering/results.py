"""The information-gathering results: :class:`ScenarioResult` (one scenario's numbers) and
:class:`InfoGatheringResults` (the content of ``results.json``, its paper-style table)."""

from __future__ import annotations

import dataclasses

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.info_gathering.config import ALL_SCENARIOS, EXPERIMENT, InfoGatheringConfig

__all__ = ["ScenarioResult", "InfoGatheringResults"]


@dataclasses.dataclass
class ScenarioResult:
    """The measured numbers of one scenario (lists of plain floats, as in results.json)."""

    name: str
    theta: float | None
    comm_rate: float  # delivered / (R I), over all trials
    reward_percent_mean: list  # [len(counts)] at the reported robot-iteration counts
    reward_percent_std: list  # sample std over trials
    reward_percent_curve_mean: list  # [I] after every lock-step iteration
    reward_percent_curve_std: list
    request_rates: list  # [R][R] fraction of iterations i requested j (requester x replier)
    delivered_rates: list  # [R][R]
    requests_per_iteration: list  # [I] mean requests per trial (all pairs)
    request_rates_by_trial: list  # [E][R][R]
    reward_percent_final_by_trial: list  # [E]
    reward_percent_by_trial: list  # [len(counts)][E] at the reported counts (for paired comparisons)
    example_paths: list  # [R][H] argmax plans of the example trial at the end
    time_s: dict  # run_s, search_s, planner_s
    # planned / greedy: calibration of σ at delivered replies (torchcomm.staleness.calibration_record:
    # z_std, coverage_1sigma, n, share_sigma0_e_nonzero, by_tau, sums) and "first_action" (how often
    # the horizon-T DP's first action differs from the T = 1 DP on the same table); None otherwise
    sigma_calibration: dict | None = None

    @classmethod
    def from_dict(cls, d: dict) -> "ScenarioResult":
        return cls(**d)


@dataclasses.dataclass
class InfoGatheringResults:
    """Everything :func:`run_info_gathering` measured — the content of ``results.json``."""

    run_name: str
    config: InfoGatheringConfig
    counts: list
    count_iterations: list
    scenarios: dict  # name -> ScenarioResult
    calibration: dict  # policy -> {theta, rate, history: [[theta, rate], ..]}
    overlap: list  # [E][R][R] Jaccard overlap of reachable vertex sets
    claims: dict
    timing: dict
    environment: dict
    experiment: str = EXPERIMENT

    def to_dict(self) -> dict:
        return {"experiment": self.experiment, "run_name": self.run_name, "config": _config.to_dict(self.config),
                "counts": self.counts, "count_iterations": self.count_iterations,
                "scenarios": {k: dataclasses.asdict(v) for k, v in self.scenarios.items()},
                "calibration": self.calibration, "overlap": self.overlap, "claims": self.claims,
                "timing": self.timing, "environment": self.environment}

    @classmethod
    def from_dict(cls, d: dict) -> "InfoGatheringResults":
        return cls(run_name=d["run_name"], config=_config.from_dict(InfoGatheringConfig, d["config"]),
                   counts=d["counts"], count_iterations=d["count_iterations"],
                   scenarios={k: ScenarioResult.from_dict(v) for k, v in d["scenarios"].items()},
                   calibration=d["calibration"], overlap=d["overlap"], claims=d["claims"], timing=d["timing"],
                   environment=d["environment"], experiment=d.get("experiment", EXPERIMENT))

    @classmethod
    def load(cls, path) -> "InfoGatheringResults":
        """Read ``results.json`` (a file, or a run folder holding one)."""
        return cls.from_dict(_log.read_results(path))

    def table(self) -> str:
        """Markdown table like the paper's: rows = robot-iteration counts, columns = scenarios."""
        names = [s for s in ALL_SCENARIOS if s in self.scenarios]
        head = "| robot-iterations (lock-step n) | " + " | ".join(names) + " |"
        lines = [head, "|" + "---|" * (len(names) + 1)]
        for j, (c, n) in enumerate(zip(self.counts, self.count_iterations)):
            cells = [f"{self.scenarios[s].reward_percent_mean[j]:.1f} ± {self.scenarios[s].reward_percent_std[j]:.1f}"
                     for s in names]
            lines.append(f"| {c} ({n}) | " + " | ".join(cells) + " |")
        rates = ["—" if self.scenarios[s].comm_rate is None else f"{100 * self.scenarios[s].comm_rate:.1f}%"
                 for s in names]
        lines.append("| comm rate | " + " | ".join(rates) + " |")
        thetas = ["" if self.scenarios[s].theta is None else f"{self.scenarios[s].theta:.3g}" for s in names]
        lines.append("| θ | " + " | ".join(thetas) + " |")
        return "\n".join(lines)
