"""The budget experiment's config: :class:`BudgetConfig` with its parts
:class:`ChainBudgetConfig`, :class:`InfoBudgetConfig` and :class:`GapConfig`.

The β schedules (``chain.beta``, ``info.beta``) are the shared
:class:`torchcomm.experiment.beta.BetaConfig` (``Beta`` is its old name here).

Example:
    >>> cfg = BudgetConfig(experiments=("chain",), budgets=(1.0, 2.0))
    >>> cfg.scenario, cfg.chain.beta, cfg.info.beta.beta0
    ('chain', BetaConfig(beta0=1.0, gamma=0.95, beta_min=0.05), 0.05)
    >>> BudgetConfig(budgets=(1.0, 1.0))
    Traceback (most recent call last):
    ...
    torchcomm.experiment.config.ConfigError: budgets: duplicates in (1.0, 1.0)
"""

from __future__ import annotations

import dataclasses
import math

from sims.info_world import WorldConfig
from torchcomm.budgeted import BUDGET_CHANNELS, BUDGET_POLICIES
from torchcomm.experiment.beta import BetaConfig
from torchcomm.experiment.comm_config import CommPlannerConfig
from torchcomm.experiment.config import require as _require
from torchcomm.experiment.runtime import subseed
from torchcomm.experiment.planner_config import DecMCTSConfig

__all__ = ["EXPERIMENT", "ENVIRONMENTS", "REFERENCES", "Beta", "BetaConfig", "ChainBudgetConfig", "InfoBudgetConfig",
           "GapConfig", "BudgetConfig", "subseed", "total_trials"]

EXPERIMENT = "budget"
ENVIRONMENTS = ("chain", "info")
REFERENCES = ("all-to-all", "none")

Beta = BetaConfig  # old name of the β-schedule config of this experiment


@dataclasses.dataclass(frozen=True)
class ChainBudgetConfig(CommPlannerConfig):
    """The chain-game part (defaults: the chain-game experiment's setup, R = 4, A = 4, T = 3, P = 10).

    ``horizon``, ``particles``, ``alpha``, ``noise_scale``, ``beta`` are the comm-planner fields of
    :class:`~torchcomm.experiment.comm_config.CommPlannerConfig` (inherited, at its defaults).

    Attributes:
        robots, actions, iterations, trials, horizon, particles, alpha, noise_scale, beta,
        init: as :class:`torchcomm.experiment.chain_game.ChainGameConfig`.
        channels: channels of :data:`torchcomm.budgeted.BUDGET_CHANNELS` to run.
        capacity: contention capacity, replies (or broadcast messages) per iteration of the
            team that get through without loss.
        theta_grid: θ values of the calibration of ``planned`` to the budgeted traffic.
        calibration_trials: calibration trials (initial distributions from another seed).
        references: reference policies (subset of ``("all-to-all", "none")``), per channel.
        dtype: ``"float64"`` (as the chain-game experiment).
    """

    robots: int = 4
    actions: int = 4
    iterations: int = 100
    trials: int = 100
    init: str = "random"
    channels: tuple[str, ...] = ("perfect", "contention", "broadcast-contention")
    capacity: float = 4.0
    theta_grid: tuple[float, ...] = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1)
    calibration_trials: int = 20
    references: tuple[str, ...] = REFERENCES
    dtype: str = "float64"


@dataclasses.dataclass(frozen=True)
class InfoBudgetConfig(CommPlannerConfig, DecMCTSConfig):
    """The Dec-MCTS information-gathering part, reduced (defaults: 10 worlds, 20 lock-step iterations).

    ``horizon``, ``particles``, ``alpha``, ``noise_scale``, ``beta`` are the comm-planner fields of
    :class:`~torchcomm.experiment.comm_config.CommPlannerConfig` (inherited; here the
    information-gathering defaults ``horizon=4``, ``noise_scale=0.01``, ``beta=BetaConfig(0.05, 0.9, 0.002)``).

    Attributes:
        world: the world generator's choices (the information-gathering defaults: R = 8, V = 1000).
        trials: evaluation worlds (world ``t`` from ``subseed(seed, "info/world", t)``);
            calibration worlds ``subseed(seed, "info/calibration_world", c)``.
        iterations: lock-step iterations (``R`` robot-iterations each).
        sims_per_iteration, num_candidates, reselect_every, reinit, max_depth, duct_gamma,
        c_p: the Dec-MCTS fields of :class:`~torchcomm.experiment.planner_config.DecMCTSConfig`
            (inherited; here ``reinit="values"``, ``max_depth=10``).
        alpha, beta, noise_scale, particles, horizon: as the information-gathering config.
        unheard_sigma: σ of a never-heard teammate for the σ-based budget policies.
        channels, capacity, theta_grid, calibration_trials, references: as the chain part.
        dual_iterations: rounds of the Lagrangian kernel (J = R - 1 = 7, T = 4: not exact).
        dtype: ``"float32"``.
    """

    world: WorldConfig = WorldConfig()
    trials: int = 10
    iterations: int = 20
    reinit: str = "values"  # the Dec-MCTS fields' defaults of this experiment
    max_depth: int = 10
    beta: BetaConfig = BetaConfig(0.05, 0.9, 0.002)  # the comm-planner fields' defaults of this part
    noise_scale: float = 0.01
    horizon: int = 4
    unheard_sigma: float = 1.0
    channels: tuple[str, ...] = ("perfect", "contention")
    capacity: float = 8.0
    theta_grid: tuple[float, ...] = (1e-7, 1e-6, 1e-5, 1e-4, 1e-3)
    calibration_trials: int = 4
    references: tuple[str, ...] = REFERENCES
    dual_iterations: int = 30
    dtype: str = "float32"


@dataclasses.dataclass(frozen=True)
class GapConfig:
    """Kernel gap table on random tables: ``sizes`` of ``(J, T)``, ``tables`` each, budgets 1 and 2."""

    sizes: tuple[tuple[int, ...], ...] = ((3, 3), (4, 4), (7, 4), (15, 8), (31, 8))
    tables: int = 200
    dual_iterations: int = 40


@dataclasses.dataclass(frozen=True)
class BudgetConfig:
    """Config of the bandwidth-budget experiment.

    Attributes:
        experiments: which of :data:`ENVIRONMENTS` to run.
        budgets: requests per robot per iteration (fractional: alternating).
        policies: budget policies (subset of :data:`torchcomm.budgeted.BUDGET_POLICIES`);
            ``budgeted`` must be in it (the paired differences are against it).
        planned: run ``planned`` at the measured traffic of ``budgeted``.
        method: kernel method of ``budgeted`` in the chain game (``"auto"``: exact there).
        seed: base seed (every stream: a hash of the seed and its purpose).
        chain, info: the two environments.
        gap: the kernel gap table.
    """

    experiments: tuple[str, ...] = ENVIRONMENTS
    budgets: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 3.0)
    policies: tuple[str, ...] = BUDGET_POLICIES
    planned: bool = True
    method: str = "auto"
    seed: int = 0
    chain: ChainBudgetConfig = ChainBudgetConfig()
    info: InfoBudgetConfig = InfoBudgetConfig()
    gap: GapConfig = GapConfig()

    def __post_init__(self):
        _require(self.experiments and all(e in ENVIRONMENTS for e in self.experiments),
                 f"experiments: expected a non-empty subset of {ENVIRONMENTS}, got {self.experiments!r}")
        _require(self.budgets and all(isinstance(b, (int, float)) and math.isfinite(b) and b >= 0
                                      for b in self.budgets),
                 f"budgets: expected finite numbers >= 0, got {self.budgets!r}")
        _require(len(set(self.budgets)) == len(self.budgets), f"budgets: duplicates in {self.budgets!r}")
        _require(all(p in BUDGET_POLICIES for p in self.policies) and "budgeted" in self.policies,
                 f"policies: expected a subset of {BUDGET_POLICIES} containing 'budgeted', got {self.policies!r}")
        _require(isinstance(self.seed, int) and self.seed >= 0, f"seed: expected an int >= 0, got {self.seed!r}")
        _require(self.method in ("auto", "exact", "lagrangian"), f"method: expected auto/exact/lagrangian, got {self.method!r}")
        for part in (self.chain, self.info):
            _require(all(c in BUDGET_CHANNELS for c in part.channels) and part.channels,
                     f"channels: expected a non-empty subset of {BUDGET_CHANNELS}, got {part.channels!r}")
            _require(part.capacity > 0, f"capacity: expected > 0, got {part.capacity!r}")
            _require(all(r in REFERENCES for r in part.references), f"references: expected a subset of {REFERENCES}")
            _require(part.theta_grid and all(t > 0 for t in part.theta_grid) and list(part.theta_grid) == sorted(part.theta_grid),
                     f"theta_grid: expected increasing θ > 0, got {part.theta_grid!r}")
            for name in ("trials", "iterations", "calibration_trials"):  # horizon, particles: CommPlannerConfig
                v = getattr(part, name)
                _require(isinstance(v, int) and not isinstance(v, bool) and v >= 1,
                         f"{name}: expected an int >= 1, got {v!r}")
            _require(part.dtype in ("float32", "float64"), f"dtype: expected float32/float64, got {part.dtype!r}")
        _require(all(len(s) == 2 and s[0] >= 1 and s[1] >= 1 for s in self.gap.sizes),
                 f"gap.sizes: expected (J, T) pairs >= 1, got {self.gap.sizes!r}")

    @property
    def scenario(self) -> str:
        return "+".join(self.experiments)


def total_trials(cfg: BudgetConfig) -> int:
    """Evaluation trials of a run, over its environments (what a sweep counts)."""
    return sum((cfg.chain if e == "chain" else cfg.info).trials for e in cfg.experiments)
