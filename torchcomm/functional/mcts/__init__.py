"""Unchecked D-UCT tree-search kernels, shaped like mctx (``select`` / ``expand`` / ``rollout`` /
``backup``, composed by ``simulate``).

B denotes the batch dimension (``B = E*R`` trees). Shape letters follow DESIGN.md §4: ``N``
tree nodes, ``A`` max actions per vertex, ``H`` max sequence length (``max_depth + 1``
vertices, root included), ``D`` reward disks, ``V`` graph vertices, ``W`` int64 words of
packed disk nibbles, ``C`` max disks per vertex.

These functions trust their inputs (validate with :func:`torchcomm.mcts.search`, which calls
them). By default they have no host syncs and no data-dependent Python branches: every loop
over depth or rollout steps has a fixed trip count with masks, so one simulation is a fixed
graph of tensor ops (``torch.compile``-able). An eager caller may pass static bounds instead
(``levels``, ``steps``) and ``simulate(..., sync=True)``, which reads one small tensor per
simulation to drop the masks when every tree expands and to stop the walk at the deepest
start; the results are the same. They grow the tree *in place* (the ``[B, N, H]`` rollout
table is far too large to copy per simulation); :func:`torchcomm.mcts.search` works on a copy
unless asked otherwise.

Why eager CPU cost is what it is (issue #8, measured in ``benchmarks/results_mcts.md``): a
simulation is a few hundred small tensor ops (``~580`` aten dispatches at ``max_depth`` 29,
``~330`` of them the rollout's ``~11`` per step), each costing microseconds of dispatch at
400 trees and cache-missing gathers at 4000, so the exact sequential search is bounded near
the frozen baseline's speed, whatever the reshaping. The native backend
(:mod:`torchcomm.functional.mcts.native`, numba; ``search(backend="auto")`` picks it where it
supports the options) runs one compiled loop per tree instead and grows bit-identical trees,
about 6-9x faster than the frozen baseline at 400 and 4000 trees (measured 5.9-9.4x) (``benchmarks/results_mcts.md``). Its modules
``native`` / ``native_kernels`` are not re-exported here (they import numba).

The semantics (D-UCT, expansion order, rollout draws, reward) are those of
:mod:`torchcomm.mcts`; see its module docstring.

The package has one module per job (issue #10, DESIGN §6): ``tree`` (sentinels, Graph, Tree),
``graph`` (PreparedGraph), ``context`` (SearchContext, Scratch, SimOptions), ``indexing``
(flat-index helpers), ``selection`` (D-UCT choice, select), ``scratch`` (make_scratch,
tree_scratch), ``expansion`` (expand), ``policies`` (rollout policies), ``rollouts``
(rollout), ``reward`` (assemble_sequence, coverage_reward), ``backprop`` (backup) and
``simulation`` (simulate, walk_and_score). Every name of the former single module is
re-exported here as the same object.
"""

from __future__ import annotations

import math  # noqa: F401  (importable from the former single module)
from typing import Callable, NamedTuple  # noqa: F401

import torch  # noqa: F401
from torch import Tensor  # noqa: F401

from torchcomm.functional.mcts.tree import (  # noqa: F401
    NO_ACTION, NO_NODE, NO_PARENT, NO_VERTEX, ROOT_INDEX, UNKNOWN, UNVISITED, Graph, Tree,
)
from torchcomm.functional.mcts.graph import NIB_SHIFT, PreparedGraph, build_prepared_graph  # noqa: F401
from torchcomm.functional.mcts.context import Scratch, SearchContext, SimOptions, make_context  # noqa: F401
from torchcomm.functional.mcts.indexing import (  # noqa: F401
    SMALL_INDEX_COUNT, compare_count, flat_put, flat_take, pick_allowed, searchsorted_count,
)
from torchcomm.functional.mcts.selection import best_children, select  # noqa: F401
from torchcomm.functional.mcts.scratch import make_scratch, tree_scratch  # noqa: F401
from torchcomm.functional.mcts.expansion import expand  # noqa: F401
from torchcomm.functional.mcts.policies import (  # noqa: F401
    epsilon_greedy_policy, epsilon_mix, marginal_values, softmax_policy, uniform_policy,
)
from torchcomm.functional.mcts.rollouts import rollout  # noqa: F401
from torchcomm.functional.mcts.reward import assemble_sequence, coverage_reward  # noqa: F401
from torchcomm.functional.mcts.backprop import backup  # noqa: F401
from torchcomm.functional.mcts.simulation import simulate, walk_and_score  # noqa: F401

__all__ = [
    "ROOT_INDEX", "NO_NODE", "NO_PARENT", "NO_ACTION", "NO_VERTEX", "UNVISITED",
    "Graph", "PreparedGraph", "Tree", "SearchContext", "Scratch", "SimOptions",
    "UNKNOWN", "build_prepared_graph", "make_context", "make_scratch", "tree_scratch", "select", "expand", "rollout", "backup",
    "simulate", "walk_and_score", "best_children", "coverage_reward", "assemble_sequence", "marginal_values",
    "uniform_policy", "softmax_policy", "epsilon_greedy_policy", "epsilon_mix",
    "NIB_SHIFT", "SMALL_INDEX_COUNT", "flat_take", "flat_put", "pick_allowed", "searchsorted_count", "compare_count",
]
