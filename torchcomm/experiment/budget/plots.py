"""The budget experiment's figure: utility (final or AUC) against budget per channel, with
the paired differences to ``budgeted`` below — a matplotlib ``Figure`` (no pyplot state)."""

from __future__ import annotations

from torchcomm.experiment.budget.results import BudgetResults

__all__ = ["plot_budget"]


def plot_budget(res: BudgetResults, env: str, key: str = "final"):
    """Utility (final or AUC) against budget, one column per channel.

    Top row: mean ± SE over trials, a line per policy (all-to-all / none as horizontal lines).
    Bottom row: the paired difference to ``budgeted`` at the same budget, mean ± paired SE
    (the comparison the trials are designed for: common random numbers).
    """
    from matplotlib.figure import Figure

    part = res.config.chain if env == "chain" else res.config.info
    chans = list(part.channels)
    fig = Figure(figsize=(4.6 * len(chans), 7.0), dpi=90)
    top = [fig.add_subplot(2, len(chans), k + 1) for k in range(len(chans))]
    bot = [fig.add_subplot(2, len(chans), len(chans) + k + 1) for k in range(len(chans))]
    ylab = {"chain": "E[g]", "info": "reward (% of total)"}[env] + (" final" if key == "final" else " AUC")
    for ax, ax2, ch in zip(top, bot, chans):
        rows = res.select(experiment=env, channel=ch)
        pols = [p for p in [*res.config.policies, "planned"] if any(r["policy"] == p for r in rows)]
        for c, p in enumerate(pols):
            rr = [r for r in rows if r["policy"] == p]
            x = [r["budget"] for r in rr]
            lab = p + (" (θ at budgeted traffic)" if p == "planned" else "")
            ax.errorbar(x, [r[f"utility_{key}_mean"] for r in rr], yerr=[r[f"utility_{key}_se"] for r in rr],
                        marker="o", ms=4, capsize=2, label=lab, color=f"C{c}")
            d = [r[f"diff_vs_budgeted_{key}"] for r in rr]
            if p != "budgeted":
                ax2.errorbar(x, [v["mean"] for v in d], yerr=[v["se"] for v in d], marker="o", ms=4, capsize=2,
                             label=lab, color=f"C{c}")
        ax2.axhline(0.0, color="C0", lw=1)
        rr = [r for r in rows if r["policy"] == "all-to-all"]
        if rr:
            ax.axhline(rr[0][f"utility_{key}_mean"], ls="--", color="gray", lw=1, label="all-to-all")
        none = [r for r in rows if r["policy"] == "none"]  # far below: in the title, not the axes
        extra = f" (none: {none[0][f'utility_{key}_mean']:.3g})" if none else ""
        ax.set_ylabel(ylab)
        ax.set_title(f"{env}: {ch}{extra}", fontsize=10)
        ax2.set_xlabel("budget b (requests per robot per iteration)")
        ax2.set_ylabel("minus budgeted (paired, ± SE)")
        for a in (ax, ax2):
            a.grid(alpha=0.3)
    top[0].legend(fontsize=7)
    fig.tight_layout()
    return fig
