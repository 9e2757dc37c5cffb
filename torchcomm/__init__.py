"""torchcomm: planning-aware communication for decentralised multi-robot coordination.

Batched PyTorch kernels (DESIGN.md): the distribution update ``Q``, objectives with exact
expectations, particle beliefs and the uncertainty table ``σ``, the request-schedule DP,
communication policies and channels, the lock-step team runner, and batched Dec-MCTS.

:mod:`torchcomm.functional` holds the same kernels unchecked, as plain composable functions
(autograd, ``torch.func.vmap`` and ``torch.compile`` friendly); the names here are the
checked API on top of them.
"""

from torchcomm import budgeted, centralised, dubins, functional, gaussian, mcts, staleness
from torchcomm.belief import Prediction, UncertaintyTable, point_belief, predict, uncertainty_table
from torchcomm.comm import (
    AllToAll,
    BeliefPlanner,
    BernoulliChannel,
    Channel,
    CommPolicy,
    ContentionChannel,
    Decision,
    NoChannel,
    NoComm,
    PerfectChannel,
    RandomRequests,
    greedy,
    make_channel,
    make_policy,
)
from torchcomm.decmcts import DecMCTS, FirstContact, TrialCoverage, plan_reward, stack_graphs
from torchcomm.objectives import Chain, Coverage, Objective, Sampled, exclusive_prod
from torchcomm.schedule import evaluate, plan, plan_budget
from torchcomm.team import BetaSchedule, TeamResult, TeamState, apply_delivery, gradient_step, init_team, run_team
from torchcomm.update import FLOOR, entropy, noisy_q_update, q_update, uniform

__version__ = "0.1.0"

__all__ = [
    "AllToAll",
    "BeliefPlanner",
    "BernoulliChannel",
    "BetaSchedule",
    "Chain",
    "Channel",
    "CommPolicy",
    "ContentionChannel",
    "DecMCTS",
    "FirstContact",
    "TrialCoverage",
    "Coverage",
    "Decision",
    "FLOOR",
    "NoChannel",
    "NoComm",
    "Objective",
    "PerfectChannel",
    "Prediction",
    "RandomRequests",
    "Sampled",
    "TeamResult",
    "TeamState",
    "UncertaintyTable",
    "apply_delivery",
    "budgeted",
    "centralised",
    "dubins",
    "functional",
    "gaussian",
    "staleness",
    "plan_budget",
    "mcts",
    "plan_reward",
    "stack_graphs",
    "entropy",
    "evaluate",
    "exclusive_prod",
    "gradient_step",
    "greedy",
    "init_team",
    "make_channel",
    "make_policy",
    "noisy_q_update",
    "plan",
    "point_belief",
    "predict",
    "q_update",
    "run_team",
    "uncertainty_table",
    "uniform",
]
