"""Dec-MCTS (DESIGN.md §2), moving from the single module ``torchcomm/decmcts.py`` to a package.

This step only moves the module to :mod:`torchcomm.decmcts.planner` (so that its history
follows) and re-exports every name it has; the next commit splits it, one job per module.
"""

from torchcomm.decmcts import planner as _planner

globals().update({k: v for k, v in vars(_planner).items() if not (k.startswith("__") and k.endswith("__"))})
__all__ = list(_planner.__all__)
del _planner
