"""The chain game's run-folder outputs: ``results.csv``, ``requests.md``, the figures,
TensorBoard runs, and ``results.json`` last (:func:`write_outputs`)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from torchcomm.experiment.outputs import write_run_outputs
from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.chain_game.config import EXPERIMENT
from torchcomm.experiment.chain_game.plots import (
    row_label,
    pct_label,
    plot_calibration,
    plot_requests,
    plot_requests_per_iteration,
    plot_utility,
)
from torchcomm.experiment.chain_game.results import ChainGameResults

__all__ = ["write_outputs", "requests_markdown", "md_matrix", "write_tensorboard"]


def md_matrix(m: Sequence[Sequence[float]]) -> list:
    R = len(m)
    lines = ["| i \\ j | " + " | ".join(str(j) for j in range(R)) + " | row sum |",
             "|---" * (R + 2) + "|"]
    for i, row in enumerate(m):
        lines.append(f"| **{i}** | " + " | ".join(f"{x:.2f}" for x in row) + f" | {sum(row):.2f} |")
    lines.append("| col sum | " + " | ".join(f"{sum(m[i][j] for i in range(R)):.2f}" for j in range(R)) + " | |")
    return lines


def requests_markdown(results: ChainGameResults) -> str:
    """Markdown tables of the request matrices (report θ first, then every row)."""
    cfg = results.config
    lines = [f"# Chain game: requests per trial ({results.run_name})", "",
             f"Mean number of requests per trial over {cfg.iterations} iterations and {cfg.trials} trials; "
             "row i = requesting robot, column j = replying robot.", ""]
    report = results.report_row()
    ordered = ([report] if report else []) + [r for r in results.rows if r is not report]
    for r in ordered:
        base = "the largest share" if r.share is not None or (report is not None and report.share is not None) else "θ = 0"
        lines += [f"## {r.name} — comm rate {pct_label(r.comm_rate)}, {pct_label(r.comm_rate_rel_theta0)} of {base}", ""]
        lines += md_matrix(r.requests) + [""]
    return "\n".join(lines)


def write_outputs(results: ChainGameResults, out, *, tensorboard: bool = True, figures: bool = True) -> Path:
    """Write a run folder: ``config.json``, ``results.json``, ``results.csv``, ``requests.md``,
    ``utility.png``, ``requests.png``, ``requests_per_iteration.png`` and TensorBoard runs
    ``tb/<row name>/`` (one per θ / reference: curves, request-matrix image, hparams) plus
    ``tb/summary/`` (the figures as images).

    Returns:
        the run folder.
    """
    def make_figures() -> dict:
        figs = {"utility": plot_utility(results), "requests": plot_requests(results),
                "requests_per_iteration": plot_requests_per_iteration(results)}
        if results.sigma_calibration is not None:
            sc = results.sigma_calibration
            figs["calibration"] = plot_calibration(
                {name: v for name, v in sc["rows"].items() if v["n"] > 0},
                title=f"Chain game, {sc['planner']}: z = e / σ at delivered replies")
        return figs

    tb = (lambda o, figs: write_tensorboard(results, o / "tb", figs)) if tensorboard else None
    return write_run_outputs(out, results.config, EXPERIMENT, results.run_name, results.to_dict(),
                             csvs={"results.csv": results.summary_rows()},
                             texts={"requests.md": requests_markdown(results)}, make_figures=make_figures,
                             figures=figures, tensorboard=tb)


def write_tensorboard(results: ChainGameResults, logdir: Path, figs: dict) -> None:
    cfg = results.config
    R = cfg.robots
    hp = _config.to_dict(cfg)
    for r in results.rows:
        w = _log.open_writer(logdir / r.name)
        try:
            _log.log_curve(w, "utility/mean", r.utility_mean)
            _log.log_curve(w, "utility/std", r.utility_std)
            _log.log_curve(w, "comm/rate", r.comm_rate_per_iteration)
            _log.log_curve(w, "comm/requests_per_iteration", r.requests_per_iteration)
            for i in range(R):
                for j in range(R):
                    if i != j:
                        _log.log_curve(w, f"comm/requests/{i}_{j}", [m[i][j] for m in r.requests_by_iteration])
            its = results.timing["sweep_iteration_s"] if r.policy == "planned" else []
            _log.log_curve(w, "time/iteration_s", its)
            run_s = results.timing["sweep_s"] if r.policy == "planned" else results.timing["references_s"].get(r.policy)
            if run_s is not None:
                w.add_scalar("time/run_s", run_s, 0)
            fig = _log.matrix_figure(r.requests, title=f"requests per trial, {row_label(r)}")
            _log.log_figure(w, "requests/matrix", fig)
            sc = (results.sigma_calibration or {}).get("rows", {}).get(r.name)
            if sc is not None:
                for key in ("z_std", "z_rms", "coverage_1sigma", "share_sigma0_e_nonzero", "n"):
                    if sc.get(key) is not None:
                        w.add_scalar(f"calibration/{key}", sc[key], 0)
                for b in sc["by_tau"]:
                    if b["z_std"] is not None:
                        w.add_scalar("calibration/z_std_by_tau", b["z_std"], b["tau"])
                    w.add_scalar("calibration/coverage_1sigma_by_tau", b["coverage_1sigma"], b["tau"])
            metrics = {"utility/final": r.utility_final, "utility/auc": r.utility_auc, "comm/rate_overall": r.comm_rate}
            if r.comm_rate_rel_theta0 is not None:
                metrics["comm/rate_rel_theta0"] = r.comm_rate_rel_theta0
            _log.log_hparams(w, {**hp, "policy": r.policy, "theta": -1.0 if r.theta is None else r.theta,
                                 "run_name": results.run_name}, metrics)
        finally:
            w.close()
    if figs:
        w = _log.open_writer(logdir / "summary")
        try:
            for k, fig in figs.items():
                _log.log_figure(w, f"figures/{k}", fig)
        finally:
            w.close()
