"""The communication planner's config fields, shared by every experiment that runs the planned
policy (:class:`torchcomm.comm.PlannedPolicy` and its calibrated / budgeted variants): one
dataclass, :class:`CommPlannerConfig`, that their configs inherit — the chain game's
:class:`~torchcomm.experiment.chain_game.ChainGameConfig`, the information-gathering
:class:`~torchcomm.experiment.info_gathering.InfoGatheringConfig` and the budget experiment's
two parts.

The fields keep their names, so the JSON keys, the ``--set`` / CLI keys and the config hash of
the inheriting configs are what they were when each config declared them itself (the hash is
over the sorted JSON, so field order does not enter it; the printed and saved JSON list the
inherited fields before a config's own). The defaults are the chain game's; an experiment whose
defaults differ redeclares the field with its own default (information gathering: ``horizon=4``,
``noise_scale=0.01``, ``beta=BetaConfig(0.05, 0.9, 0.002)``), as with
:class:`~torchcomm.experiment.planner_config.DecMCTSConfig`.

Example:
    >>> import dataclasses
    >>> @dataclasses.dataclass(frozen=True)
    ... class Run(CommPlannerConfig):
    ...     trials: int = 2
    ...     horizon: int = 4
    >>> cfg = Run(particles=5)
    >>> [f.name for f in dataclasses.fields(cfg)]
    ['horizon', 'particles', 'alpha', 'noise_scale', 'beta', 'trials']
    >>> cfg.horizon, cfg.belief_kwargs()
    (4, {'num_particles': 5, 'alpha': 0.5, 'noise_scale': 0.1})
    >>> Run(alpha=0.0)
    Traceback (most recent call last):
    ...
    torchcomm.experiment.config.ConfigError: alpha: expected > 0, got 0.0
"""

from __future__ import annotations

import dataclasses
import math

from torchcomm.experiment.beta import BetaConfig
from torchcomm.experiment.config import require

__all__ = ["CommPlannerConfig", "COMM_FIELDS"]


@dataclasses.dataclass(frozen=True)
class CommPlannerConfig:
    """The planned policy's fields and the team update it models.

    Attributes:
        horizon: ``T``, the planning horizon of ``planned`` (iterations ahead).
        particles: ``P``, particles per belief / noisy node.
        alpha: step size of the distribution update (Eq. 2), of the robots and of the
            planner's model of them.
        noise_scale: std of the belief noise on the conditional utilities.
        beta: temperature schedule of the distribution update
            (:class:`~torchcomm.experiment.beta.BetaConfig`).
    """

    horizon: int = 3
    particles: int = 10
    alpha: float = 0.5
    noise_scale: float = 0.1
    beta: BetaConfig = BetaConfig()

    def __post_init__(self):
        self.check_comm()
        parent = getattr(super(), "__post_init__", None)  # a config that also inherits DecMCTSConfig
        if parent is not None:
            parent()

    def check_comm(self) -> None:
        """Validate the comm-planner fields (a subclass with its own ``__post_init__`` calls it).

        Raises:
            ConfigError: a field out of range, naming it.
        """
        for name in ("horizon", "particles"):
            v = getattr(self, name)
            require(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{name}: expected an int >= 1, got {v!r}")
        for name, ok, want in (("alpha", lambda x: x > 0, "> 0"), ("noise_scale", lambda x: x >= 0, ">= 0")):
            v = getattr(self, name)
            require(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and ok(v),
                    f"{name}: expected {want}, got {v!r}")
        b = self.beta  # a BetaConfig, or any object with its three numbers (the JSON and hash are the same)
        nums = [getattr(b, k, None) for k in ("beta0", "gamma", "beta_min")]
        require(all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in nums),
                f"beta: expected a BetaConfig, got {b!r}")
        require(b.beta0 > 0 and b.beta_min > 0 and 0 < b.gamma <= 1,
                f"beta: expected beta0 > 0, beta_min > 0, gamma in (0, 1], got {b!r}")

    def belief_kwargs(self) -> dict:
        """The keywords every planned-policy constructor takes from these fields
        (``num_particles``, ``alpha``, ``noise_scale``; the horizon is passed on its own)."""
        return {"num_particles": self.particles, "alpha": self.alpha, "noise_scale": self.noise_scale}


#: the shared field names (the keys every inheriting config has)
COMM_FIELDS = tuple(f.name for f in dataclasses.fields(CommPlannerConfig))
