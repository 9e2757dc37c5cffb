"""The experiment's figures: reward vs robot-iterations, the example world's final paths."""

from __future__ import annotations

import torch

from torchcomm.experiment.info_gathering.config import ALL_SCENARIOS, REFERENCES
from torchcomm.experiment.info_gathering.results import InfoGatheringResults

__all__ = ["plot_reward", "plot_paths"]


def plot_reward(results: InfoGatheringResults):
    """Reward (% of total) vs robot-iterations per scenario, mean ± std band."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 4.2), dpi=100)
    ax = fig.add_subplot()
    R = results.config.robots
    for s in ALL_SCENARIOS:
        if s not in results.scenarios:
            continue
        r = results.scenarios[s]
        x = [R * (n + 1) for n in range(len(r.reward_percent_curve_mean))]
        m = torch.tensor(r.reward_percent_curve_mean)
        sd = torch.tensor(r.reward_percent_curve_std)
        if s in REFERENCES:
            ax.plot(x, m, "--", color="k" if s == "centralised" else "0.5", lw=1, label=f"{s} (reference)")
            continue
        ax.plot(x, m, label=f"{s} ({100 * r.comm_rate:.0f}%)")
        ax.fill_between(x, m - sd, m + sd, alpha=0.12)
    ax.set_xlabel("robot-iterations (summed over the team)")
    ax.set_ylabel("reward collected (% of total)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_paths(results: InfoGatheringResults, world):
    """The example world with the team's final argmax paths, all-to-all vs none (those present)."""
    from matplotlib.figure import Figure

    from sims.info_world import plot_world

    names = [s for s in ("all-to-all", "none", "centralised") if s in results.scenarios] or list(results.scenarios)[:1]
    fig = Figure(figsize=(6.5 * len(names), 6.5), dpi=90)
    for k, s in enumerate(names):
        ax = fig.add_subplot(1, len(names), k + 1)
        r = results.scenarios[s]
        plot_world(world, r.example_paths, ax=ax,
                   title=f"{s}: {r.reward_percent_final_by_trial[results.config.example_trial]:.1f}% collected")
    fig.tight_layout()
    return fig
