"""The Dec-MCTS planner's config fields, shared by every experiment that runs
:class:`torchcomm.decmcts.DecMCTS` (information gathering, the budget experiment's Dec-MCTS
part): one dataclass, :class:`DecMCTSConfig`, that their configs inherit.

The fields keep their names, so the JSON keys, the ``--set`` / CLI keys and the config hash
of the inheriting configs are what they were when each config declared them itself (the hash
is over the sorted JSON, so field order does not enter it). An experiment whose defaults
differ redeclares the field with its own default (the budget experiment: ``reinit="values"``,
``max_depth=10``).

One default moved on purpose since (session 16): ``reinit`` is ``"carry_keep"``, not ``"carry"``.
``reinit`` is a plain field, so the information-gathering default config's hash moved with it
(``c440c3e0`` -> ``de00da82``); ``--set reinit=carry`` has the old hash, and a run folder written
under the old default is refused as another config unless run with it (never resumed as
``"carry_keep"``).

Example:
    >>> import dataclasses
    >>> @dataclasses.dataclass(frozen=True)
    ... class Run(DecMCTSConfig):
    ...     trials: int = 2
    ...     reinit: str = "values"
    >>> cfg = Run(sims_per_iteration=4)
    >>> cfg.decmcts_kwargs(depth=6)["sims_per_iteration"], cfg.decmcts_kwargs(depth=6)["reinit"]
    (4, 'values')
    >>> Run(num_candidates=0)
    Traceback (most recent call last):
    ...
    torchcomm.experiment.config.ConfigError: num_candidates: expected an int >= 1, got 0
"""

from __future__ import annotations

import dataclasses

from torchcomm.decmcts import REINIT
from torchcomm.experiment.config import require

__all__ = ["DecMCTSConfig", "DECMCTS_FIELDS"]


@dataclasses.dataclass(frozen=True)
class DecMCTSConfig:
    """Dec-MCTS search fields (:class:`torchcomm.decmcts.DecMCTS`).

    Attributes:
        sims_per_iteration: MCTS simulations per robot per lock-step iteration.
        num_candidates: ``K``, the candidate paths per robot (the support of ``q``).
        reselect_every: re-select ``X̂`` every this many iterations (``τ_n`` = that times
            ``sims_per_iteration`` simulations).
        reinit: re-initialisation of ``q`` on a changed candidate set, one of
            :data:`~torchcomm.decmcts.REINIT`: ``"carry_keep"`` (default since session 16:
            ``"carry"`` that never drops the robot's plan, its candidate of largest ``q``, in a
            re-selection; it removes the all-to-all collapses of stronger searches,
            ``docs/info_gathering_strength.md``), ``"carry"`` (kept candidates keep their
            probability, new ones enter with ``1/K``; the default before session 16),
            ``"values"`` (Boltzmann of the conditional utilities at β, the paper's and the
            :class:`~torchcomm.decmcts.DecMCTS` class default) or ``"uniform"``.
        max_depth: max edges per path (``None`` where the experiment allows it: derived from
            the budget).
        duct_gamma: D-UCT discount γ.
        c_p: D-UCT exploration constant (rewards are fractions of the total weight).
    """

    sims_per_iteration: int = 16
    num_candidates: int = 10
    reselect_every: int = 1
    reinit: str = "carry_keep"  # "carry" before session 16 (a deliberate change; the fixture was re-recorded)
    max_depth: int | None = None
    duct_gamma: float = 0.9
    c_p: float = 0.1

    def __post_init__(self):
        self.check_decmcts()

    def check_decmcts(self) -> None:
        """Validate the Dec-MCTS fields (a subclass with its own ``__post_init__`` calls it).

        Raises:
            ConfigError: a field out of range, naming it.
        """
        for name in ("sims_per_iteration", "num_candidates", "reselect_every"):
            v = getattr(self, name)
            require(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{name}: expected an int >= 1, got {v!r}")
        v = self.max_depth
        require(v is None or (isinstance(v, int) and not isinstance(v, bool) and v >= 1),
                f"max_depth: expected None or an int >= 1, got {v!r}")
        require(self.reinit in REINIT, f"reinit: expected one of {REINIT}, got {self.reinit!r}")
        require(0.5 < self.duct_gamma <= 1, f"duct_gamma: expected a number in (0.5, 1], got {self.duct_gamma!r}")
        require(self.c_p >= 0, f"c_p: expected >= 0, got {self.c_p!r}")

    def decmcts_kwargs(self, depth: int | None = None) -> dict:
        """The :class:`~torchcomm.decmcts.DecMCTS` keywords of these fields (``max_depth`` is
        ``depth`` when given: the experiment's resolved depth)."""
        return {"sims_per_iteration": self.sims_per_iteration, "num_candidates": self.num_candidates,
                "reselect_every": self.reselect_every, "reinit": self.reinit,
                "max_depth": self.max_depth if depth is None else depth, "gamma": self.duct_gamma, "c_p": self.c_p}


#: the shared field names (the keys every inheriting config has)
DECMCTS_FIELDS = tuple(f.name for f in dataclasses.fields(DecMCTSConfig))
