"""The chain game's figures: utility curves, request matrices, requests per iteration and the
calibration of σ by staleness — each a matplotlib ``Figure`` (no pyplot state)."""

from __future__ import annotations

from torchcomm.experiment import logging as _log
from torchcomm.experiment.chain_game.config import theta_label as _theta_label
from torchcomm.experiment.chain_game.results import ChainGameResults, PolicyResult
from torchcomm.staleness import plot_calibration  # one calibration figure for both experiments (re-exported)

__all__ = ["plot_utility", "plot_requests", "plot_calibration", "plot_requests_per_iteration", "row_label",
           "pct_label"]


def pct_label(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def row_label(r: PolicyResult) -> str:
    if r.policy == "planned":
        name = f"share={r.share:g}" if r.share is not None else f"θ={_theta_label(r.theta)}"
    else:
        name = r.name
    base = "share=max" if r.share is not None else "θ=0"
    rel = "" if r.comm_rate_rel_theta0 is None else f", {pct_label(r.comm_rate_rel_theta0)} of {base}"
    return f"{name}: comm {pct_label(r.comm_rate)}{rel}"


def plot_utility(results: ChainGameResults, *, band: bool = False):
    """``E_q[g]`` vs iteration per θ and reference, comm rates in the legend: a ``Figure``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5), dpi=100)
    ax = fig.add_subplot()
    sweep = results.sweep
    cmap = colormaps["viridis"]
    styles = {"all-to-all": ("black", "--"), "random": ("tab:red", ":"), "none": ("tab:gray", "-.")}
    for k, r in enumerate(results.rows):
        x = range(1, len(r.utility_mean) + 1)
        if r.policy == "planned":
            color, ls = cmap(k / max(1, len(sweep) - 1) * 0.9), "-"
        else:
            color, ls = styles.get(r.policy, ("tab:blue", "--"))
        ax.plot(x, r.utility_mean, color=color, ls=ls, lw=1.5, label=row_label(r))
        if band:
            lo = [m - s for m, s in zip(r.utility_mean, r.utility_std)]
            hi = [m + s for m, s in zip(r.utility_mean, r.utility_std)]
            ax.fill_between(x, lo, hi, color=color, alpha=0.1)
    cfg = results.config
    ax.axhline(cfg.robots - 1, color="k", lw=0.5)
    ax.set_xlabel("iteration")
    ax.set_ylabel(r"expected global utility $E_q[g]$")
    ax.set_title(f"Chain game, R={cfg.robots}, A={cfg.actions}, planned(T={cfg.horizon}), "
                 f"{cfg.trials} trials", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_requests(results: ChainGameResults, row: PolicyResult | None = None):
    """Heat map of the mean request counts per trial (requester x replier): a ``Figure``."""
    row = row or results.report_row() or results.rows[0]
    return _log.matrix_figure(row.requests, title=f"requests per trial, {row_label(row)}")


def plot_requests_per_iteration(results: ChainGameResults):
    """Mean requests per trial at each iteration, per θ: a ``Figure``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 4), dpi=100)
    ax = fig.add_subplot()
    sweep = results.sweep
    for k, r in enumerate(sweep):
        ax.plot(range(1, len(r.requests_per_iteration) + 1), r.requests_per_iteration,
                color=colormaps["viridis"](k / max(1, len(sweep) - 1) * 0.9), label=row_label(r).split(":")[0])
    R = results.config.robots
    ax.set_ylim(-0.2, R * (R - 1) + 0.2)
    ax.set_xlabel("iteration")
    ax.set_ylabel("requests per trial")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
