"""The budget experiment's run-folder outputs: the markdown tables, ``results.csv``, the
figures, TensorBoard, and ``results.json`` last (:func:`write_outputs`)."""

from __future__ import annotations

from pathlib import Path

from torchcomm.experiment.outputs import write_run_outputs
from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.budget.config import EXPERIMENT
from torchcomm.experiment.budget.plots import plot_budget
from torchcomm.experiment.budget.results import BudgetResults

__all__ = ["markdown_tables", "write_outputs", "write_tensorboard", "row_label"]


def row_label(r: dict) -> str:
    b = "" if r["budget"] is None else f" b={r['budget']:g}"
    return f"{r['policy']}{b}"


def markdown_tables(res: BudgetResults) -> str:
    """Utility against budget per environment and channel, with paired differences, and the gap table."""
    lines = []
    unit = {"chain": "E[g] (max R-1)", "info": "reward % of total"}
    for env in res.config.experiments:
        part = res.config.chain if env == "chain" else res.config.info
        for ch in part.channels:
            lines += [f"### {env}, channel `{ch}` — utility {unit[env]}", "",
                      "| policy | b | requests/robot/it | replies/robot/it | messages/robot/it | final ± SE | "
                      "AUC ± SE | final − budgeted (paired) | AUC − budgeted (paired) |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for r in res.select(experiment=env, channel=ch):
                b = "—" if r["budget"] is None else f"{r['budget']:g}"
                pol = r["policy"] + (f" (θ={r['theta']:.3g})" if r["theta"] is not None else "")

                def d(x):
                    return "—" if x is None else f"{x['mean']:+.4f} ± {x['se']:.4f}"

                lines.append(f"| {pol} | {b} | {r['requests_per_robot']:.3f} | {r['replies_per_robot']:.3f} | "
                             f"{r['messages']:.3f} | {r['utility_final_mean']:.4f} ± {r['utility_final_se']:.4f} | "
                             f"{r['utility_auc_mean']:.4f} ± {r['utility_auc_se']:.4f} | "
                             f"{d(r['diff_vs_budgeted_final'])} | {d(r['diff_vs_budgeted_auc'])} |")
            lines.append("")
    lines += ["### kernel gap (Lagrangian): relative gap (total − bound) / total", "",
              "| source | J | T | budget | tables | gap mean | median | p90 | max | closed | excess over exact (mean / max) | optimal | Lagrangian s | exact s |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for g in res.kernel_gap:
        q, e = g["gap"], g["excess_over_exact"]
        ex = "—" if e is None else f"{e['mean']:.2e} / {e['max']:.2e}"
        opt = "—" if e is None else f"{100 * e['optimal']:.1f}%"
        es = "—" if g["exact_s"] is None else f"{g['exact_s']:.3f}"
        lines.append(f"| {g['source']} | {g['J']} | {g['T']} | {g['budget']} | {g['tables']} | {q['mean']:.2e} | "
                     f"{q['median']:.2e} | {q['p90']:.2e} | {q['max']:.2e} | {100 * q['closed']:.1f}% | {ex} | {opt} | "
                     f"{g['lagrangian_s']:.3f} | {es} |")
    return "\n".join(lines) + "\n"


def write_outputs(res: BudgetResults, out) -> Path:
    """``results.csv``, ``tables.md``, figures, TensorBoard, and ``results.json`` (=
    ``res.to_dict()``) last: a folder without it is unfinished.

    Returns:
        the run folder.
    """

    def make_figures() -> dict:
        figs = {}
        for env in res.config.experiments:
            figs[f"budget_{env}"] = plot_budget(res, env, "final")
            figs[f"budget_{env}_auc"] = plot_budget(res, env, "auc")
        return figs

    return write_run_outputs(out, res.config, EXPERIMENT, res.run_name, res.to_dict(),
                             csvs={"results.csv": res.summary_rows()}, texts={"tables.md": markdown_tables(res)},
                             make_figures=make_figures,
                             tensorboard=lambda o, figs: write_tensorboard(res, o / "tensorboard", figs))


def write_tensorboard(res: BudgetResults, logdir: Path, figs: dict) -> None:
    """One TensorBoard run in ``logdir``: every row's utility curve, the figures, and the hparams
    with the budgeted rows' final utility and requests per robot as metrics."""
    w = _log.open_writer(logdir)
    try:
        for r in res.rows:
            tag = f"utility/{r['experiment']}/{r['channel']}/{row_label(r).replace(' ', '_')}"
            _log.log_curve(w, tag, r["utility_curve_mean"])
        for name, fig in figs.items():
            _log.log_figure(w, f"figures/{name}", fig)
        metrics = {}
        for r in res.rows:
            if r["policy"] == "budgeted":
                key = f"{r['experiment']}/{r['channel']}/b={r['budget']:g}"
                metrics[f"utility_final/{key}"] = r["utility_final_mean"]
                metrics[f"comm/requests_per_robot/{key}"] = r["requests_per_robot"]
        _log.log_hparams(w, _config.to_dict(res.config), metrics)
    finally:
        w.close()
