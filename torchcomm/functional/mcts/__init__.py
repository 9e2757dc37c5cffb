"""Unchecked D-UCT tree-search kernels (package; the split into one module per job follows).

Every name of the former module ``torchcomm/functional/mcts.py`` is re-exported here as the
same object (issue #10).
"""

from torchcomm.functional.mcts.context import *  # noqa: F401,F403
from torchcomm.functional.mcts.context import (  # noqa: F401
    _NIB_SHIFT, _SMALL, Callable, NamedTuple, Tensor, __all__, _compare_count, _pick, _put, _searchsorted_count,
    _take, math, torch,
)
