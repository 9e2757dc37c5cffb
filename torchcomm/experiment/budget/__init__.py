"""Bandwidth-budget experiment (issue #12): utility against a hard per-robot request budget.

Every robot may send at most ``b_n`` requests per iteration (fractional budgets by
alternating, :func:`torchcomm.budgeted.step_budgets`). At each budget ``b`` the four budget
policies of :mod:`torchcomm.budgeted` — ``budgeted`` (the kernel
:func:`torchcomm.schedule.plan_budget` over the horizon, first step executed), ``top-b``
(largest one-step σ), ``random-b``, ``round-robin`` — run on the same trials (common random
numbers), on each channel of the config; ``planned`` (θ, unbudgeted) runs at the **same
measured request rate** as ``budgeted`` (θ found on calibration trials disjoint from the
evaluation, per channel, by log-linear interpolation of the request rate over a θ grid);
``all-to-all`` and ``none`` bound them. Two environments:

- **chain** — the chain game (DESIGN §3 A): :func:`torchcomm.team.run_team` with
  :class:`~torchcomm.objectives.Chain` and :func:`~torchcomm.team.gradient_step`; utility =
  ``E_q[g]`` (max ``R - 1``).
- **info** — information gathering with batched Dec-MCTS (DESIGN §3 B) on a reduced setting
  (see :class:`InfoBudgetConfig`): one generated world per trial, stacked into one graph;
  utility = reward of the team's argmax plans in % of the total weight. The σ-based
  policies use ``first_contact`` (a never-heard teammate counts as uncertain, asked first
  within the budget); ``planned`` is wrapped in :class:`~torchcomm.decmcts.FirstContact` as
  in the information-gathering experiment (its first requests are counted as traffic).

**Batching.** All budgets of one policy and channel are one ``run_team`` call over
``E = len(budgets) * trials`` (trial ``e = k * trials + t`` has budget ``budgets[k]`` and
the initial state / world of trial ``t``), with a per-trial budget ``[E, 1]``; the Dec-MCTS
copies of a world share their search draws (``share_draws``).

**Seeds** (the hashed sub-seeds of :mod:`torchcomm.experiment.runtime`): every part draws from
``subseed(seed, "<env>/<channel>/<policy>")`` (its calibration ``".../calibration"``), the chain
game's initial distributions from ``"chain/eval"`` / ``"chain/cal"``, the Dec-MCTS searches from
``"info/search"``, world ``t`` from ``subseed(seed, "info/world", t)`` and calibration world ``c``
from ``subseed(seed, "info/calibration_world", c)`` (until commit 6e6cc27 the worlds were
``seed + t`` / ``seed + 100000 + c``: run folders of then are refused, never resumed).

**Metrics** per row (policy x budget x channel): request rate (requests / (R (R-1) I)),
delivered-reply rate, replies and messages per robot per iteration (a broadcast channel
sends one message per replier with ``>= 1`` delivered request; unicast: message = reply),
final utility and AUC (mean over iterations) per trial, mean ± SE, and the **paired
difference** to ``budgeted`` at the same budget and channel (mean ± SE over trials). For
``budgeted``, the kernel's relative gap ``(total - bound) / total`` over every decision.
``kernel_gap``: the gap of the Lagrangian method on random tables of several sizes and on
the realistic tables recorded from the chain runs (compared with the exact optimum there).

Modules, one job each (everything public is re-exported here):

- :mod:`~torchcomm.experiment.budget.config` — :class:`BudgetConfig` and its parts (β
  schedules: the shared :class:`~torchcomm.experiment.beta.BetaConfig`).
- :mod:`~torchcomm.experiment.budget.envs` — the chain-game and Dec-MCTS runners.
- :mod:`~torchcomm.experiment.budget.run` — :func:`run_budget` in the shared run folder
  (lock, checksummed checkpoints per environment x channel, resume, ``results.json`` last).
- :mod:`~torchcomm.experiment.budget.stats` — :func:`paired`, mean ± SE, gap summaries, θ calibration.
- :mod:`~torchcomm.experiment.budget.gap` — :func:`kernel_gap`.
- :mod:`~torchcomm.experiment.budget.results` — :class:`BudgetResults`, :func:`replace_rows`.
- :mod:`~torchcomm.experiment.budget.plots`, :mod:`~torchcomm.experiment.budget.report` —
  :func:`plot_budget`; :func:`markdown_tables`, :func:`write_outputs`.
- :mod:`~torchcomm.experiment.budget.registration` — registers ``budget`` with the registry.

Example:
    >>> cfg = BudgetConfig(experiments=("chain",), budgets=(1.0,), policies=("budgeted", "random-b"),
    ...                    chain=ChainBudgetConfig(trials=2, iterations=4, channels=("perfect",), theta_grid=(1e-3,),
    ...                                            calibration_trials=2, references=()),
    ...                    gap=GapConfig(sizes=((3, 2),), tables=4))
    >>> res = run_budget(cfg, progress=False)
    >>> [r["policy"] for r in res.rows]
    ['budgeted', 'random-b', 'planned']
"""

from torchcomm.experiment.budget.config import (
    ENVIRONMENTS,
    EXPERIMENT,
    REFERENCES,
    Beta,
    BetaConfig,
    BudgetConfig,
    ChainBudgetConfig,
    GapConfig,
    InfoBudgetConfig,
    subseed,
    total_trials,
)
from torchcomm.experiment.budget.envs import Env, Recorder, Env, Recorder
from torchcomm.experiment.budget.gap import kernel_gap
from torchcomm.experiment.budget.plots import plot_budget
from torchcomm.experiment.budget.report import row_label, markdown_tables, write_outputs
from torchcomm.experiment.budget.results import BudgetResults, replace_rows
from torchcomm.experiment.budget.run import environment_info, load_average, make_row, run_budget
from torchcomm.experiment.budget.stats import gap_summary, mean_se, theta_for, paired
from torchcomm.experiment.budget import registration  # noqa: E402,F401  (registers "budget")

__all__ = [
    "EXPERIMENT",
    "ENVIRONMENTS",
    "Beta",
    "BetaConfig",
    "ChainBudgetConfig",
    "InfoBudgetConfig",
    "GapConfig",
    "BudgetConfig",
    "BudgetResults",
    "run_budget",
    "kernel_gap",
    "paired",
    "write_outputs",
    "plot_budget",
    "markdown_tables",
    "replace_rows",
]
