"""The Dec-MCTS robot team planner (DESIGN.md §2) on top of :mod:`torchcomm.mcts`, one job per module.

Shape letters (DESIGN.md §4): ``E`` trials, ``R`` robots, ``K`` candidates, ``D`` reward
disks, ``H`` max sequence length, ``V`` graph vertices, ``A`` max actions, ``B = E*R`` trees.

* :mod:`~torchcomm.decmcts.objective`: the trial-aware objective (:class:`TrialCoverage`,
  :func:`stack_graphs`, :func:`plan_reward`);
* :mod:`~torchcomm.decmcts.rollouts`: rollout policies (:func:`ratio_policy`,
  :func:`lookahead_policy`, the names :data:`ROLLOUTS`);
* :mod:`~torchcomm.decmcts.candidates`: candidate rules (top ``K``, best rollouts, the hybrid /
  beam champion, :func:`reinitialise_q`, the names :data:`CANDIDATES` and :data:`REINIT`);
* :mod:`~torchcomm.decmcts.planner`: the functional planner (the algorithm, step by step;
  :class:`DecMCTSParams`, :func:`make_params`, :class:`DecMCTSState`, :func:`init`,
  :func:`initial`, :func:`step`, :func:`team_step`, ...);
* :mod:`~torchcomm.decmcts.wrapper`: the stateful wrapper :class:`DecMCTS` (same results as the
  functions, bit for bit);
* :mod:`~torchcomm.decmcts.first_contact`: :class:`FirstContact`, a communication-policy
  wrapper (robots first ask every teammate they never heard from).

Every name the single module ``torchcomm/decmcts.py`` had is importable from here (private
ones and the module-level imports included), as the same object.

Example:
    >>> import torch
    >>> from torchcomm.mcts import Graph
    >>> succ = torch.tensor([[1, 2], [0, 2], [0, 1]])
    >>> g = Graph(succ, torch.ones(3, 2), torch.eye(3, dtype=torch.bool))
    >>> planner = DecMCTS(g, roots=torch.tensor([[0, 1]]), budget=2.0,
    ...                   objective=TrialCoverage(torch.ones(1, 3)), iterations=3,
    ...                   sims_per_iteration=4, num_candidates=3, max_depth=2,
    ...                   generator=torch.Generator().manual_seed(0))
    >>> q0, ctx0 = planner.initial()
    >>> q0.shape, ctx0[0].shape
    (torch.Size([1, 2, 3]), torch.Size([1, 2, 3, 3]))
"""

from __future__ import annotations

from torchcomm.decmcts.objective import TrialCoverage, plan_reward, stack_graphs
from torchcomm.decmcts.rollouts import _RATIO_POLICIES, ROLLOUTS, lookahead_policy, ratio_policy
from torchcomm.decmcts.candidates import CANDIDATES, REINIT, add_seconds, best_rollouts, reinitialise_q, with_champion
from torchcomm.decmcts.planner import (_UNCHECKED_OPTIONS, DecMCTSParams, DecMCTSState, _grow,
                                       candidate_costs, init, initial, make_params, own_value_weights, plans, step,
                                       team_step)
from torchcomm.decmcts.wrapper import DecMCTS
from torchcomm.decmcts.first_contact import FirstContact, _ContactState

# the module-level imports of the single module torchcomm/decmcts.py (importable from it before the split)
import dataclasses  # noqa: E402,F401
import math  # noqa: E402,F401
import time  # noqa: E402,F401
from typing import NamedTuple, Sequence  # noqa: E402,F401

import torch  # noqa: E402,F401
from torch import Tensor  # noqa: E402,F401

from torchcomm._checks import check_int, check_positive, check_tensor  # noqa: E402,F401
from torchcomm.comm import CommPolicy  # noqa: E402,F401
from torchcomm.functional import mcts as F  # noqa: E402,F401
from torchcomm.functional.update import q_update as functional_q_update  # noqa: E402,F401
from torchcomm.mcts import (Graph, PreparedGraph, Tree, init_tree, path_cost, prepare_graph,  # noqa: E402,F401
                            rollout_policy, search, top_candidates)
from torchcomm.objectives import Coverage, exclusive_prod  # noqa: E402,F401

__all__ = ["TrialCoverage", "DecMCTS", "FirstContact", "stack_graphs", "plan_reward", "ratio_policy",
           "lookahead_policy", "reinitialise_q", "REINIT", "CANDIDATES", "ROLLOUTS", "DecMCTSParams", "DecMCTSState",
           "make_params", "init", "initial", "step", "team_step", "own_value_weights", "plans", "candidate_costs"]
