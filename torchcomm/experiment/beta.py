"""The β-schedule config shared by the experiments: ``beta_n = max(beta_min, beta0 * gamma**n)``.

One frozen dataclass, :class:`BetaConfig`, for every experiment config that holds a
temperature schedule (the chain game's ``beta``, the budget experiment's ``chain.beta`` and
``info.beta``). Its three fields are the arguments of :class:`torchcomm.team.BetaSchedule`,
in that order, so an experiment builds its schedule with :meth:`BetaConfig.schedule`. An
experiment with other defaults writes them at the field (``beta: BetaConfig =
BetaConfig(0.05, 0.9, 0.002)``); the JSON of a config (``{"beta0", "gamma", "beta_min"}``),
its hash and its ``--set beta.gamma=...`` keys do not depend on which class holds the values.

Example:
    >>> BetaConfig()
    BetaConfig(beta0=1.0, gamma=0.95, beta_min=0.05)
    >>> round(float(BetaConfig(0.05, 0.9, 0.002).schedule()(2)[0]), 6)  # max(0.002, 0.05 * 0.9**2)
    0.0405
    >>> BetaConfig(gamma=1.5)
    Traceback (most recent call last):
    ...
    torchcomm.experiment.config.ConfigError: beta: expected beta0 > 0, beta_min > 0, gamma in (0, 1], got BetaConfig(beta0=1.0, gamma=1.5, beta_min=0.05)
"""

from __future__ import annotations

import dataclasses
import math

from torchcomm.experiment.config import require

__all__ = ["BetaConfig"]


@dataclasses.dataclass(frozen=True)
class BetaConfig:
    """Temperature schedule ``beta_n = max(beta_min, beta0 * gamma**n)`` of the distribution update.

    Attributes:
        beta0: temperature at iteration 0.
        gamma: geometric cooling factor per iteration, in ``(0, 1]``.
        beta_min: floor of the temperature.
    """

    beta0: float = 1.0
    gamma: float = 0.95
    beta_min: float = 0.05

    def __post_init__(self):
        ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                 for v in (self.beta0, self.gamma, self.beta_min))
        require(ok and self.beta0 > 0 and self.beta_min > 0 and 0 < self.gamma <= 1,
                f"beta: expected beta0 > 0, beta_min > 0, gamma in (0, 1], got {self!r}")

    def schedule(self):
        """The :class:`torchcomm.team.BetaSchedule` of these values."""
        from torchcomm.team import BetaSchedule

        return BetaSchedule(self.beta0, self.gamma, self.beta_min)
