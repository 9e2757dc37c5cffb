"""The information-gathering experiment's config: :class:`InfoGatheringConfig` and the names it
draws on (scenarios, references, protocols, beliefs, the tiny test world)."""

from __future__ import annotations

import dataclasses
import math

from torchcomm.decmcts import CANDIDATES, ROLLOUTS
from torchcomm.experiment.beta import BetaConfig
from torchcomm.experiment.comm_config import CommPlannerConfig
from torchcomm.experiment.config import added_field
from torchcomm.experiment.config import require as _require
from torchcomm.experiment.planner_config import DecMCTSConfig
from torchcomm.experiment.runtime import batch_subseed, subseed
from torchcomm.staleness import CALIBRATED_BELIEFS, CALIBRATED_VARIANTS
from sims.info_world import WorldConfig

try:  # the paper protocol's environment (sims/info_world.py)
    from sims.info_world import PAPER_SEED, PAPER_WORLD
except ImportError:  # pragma: no cover - until the world module ships it
    PAPER_WORLD, PAPER_SEED = WorldConfig(start_spread=0.15, budget=120.0), 0

__all__ = ["EXPERIMENT", "SCENARIOS", "REFERENCES", "ALL_SCENARIOS", "PROTOCOLS", "TINY_WORLD", "CALIBRATION_OFFSET",
           "CALIBRATED_VARIANTS", "CALIBRATED_BELIEFS", "BELIEFS", "PAPER_WORLD", "PAPER_SEED", "BetaConfig",
           "InfoGatheringConfig"]

EXPERIMENT = "info_gathering"
SCENARIOS = ("all-to-all", "random", "planned", "greedy", "none")
#: Centralised references (not communication policies): rows of every table beside the five.
REFERENCES = ("centralised", "independent")
ALL_SCENARIOS = SCENARIOS + REFERENCES
#: ``paper``: one fixed environment, trials = planner seeds; ``worlds``: one generated world per trial.
PROTOCOLS = ("paper", "worlds")
#: A small world for tests and quick looks (``--set`` overrides build on the full defaults).
TINY_WORLD = WorldConfig(width=40.0, height=40.0, num_obstacles=2, num_vertices=120, num_disks=15,
                         num_robots=3, budget=25.0, min_reachable=8)
#: Former calibration world seeds ``seed + CALIBRATION_OFFSET + c`` (before the hashed
#: sub-seeds; kept for scripts that read old runs). Today: ``subseed(seed, "calibration_world", c)``.
CALIBRATION_OFFSET = 100000
# Issue #9's calibrated belief and its ablations (:data:`torchcomm.staleness.CALIBRATED_VARIANTS`,
# keyword arguments of :class:`~torchcomm.staleness.CalibratedPlanner`; docs/belief_calibration.md).
#: The planned / greedy policies' belief models (config field ``belief``): the paper's particles
#: (the default until session 16) and the Gaussian belief, both with the first-contact rule, and
#: :data:`CALIBRATED_BELIEFS`, among them the default ``"calibrated_budget_stale_first_learned"``
#: (no first-contact rule; chosen by measurement, docs/default_belief.md).
BELIEFS = ("particles", "gaussian") + CALIBRATED_BELIEFS


@dataclasses.dataclass(frozen=True)
class InfoGatheringConfig(CommPlannerConfig, DecMCTSConfig):
    """Config of the information-gathering experiment (defaults: the full DESIGN §3 B run).

    The Dec-MCTS fields are :class:`~torchcomm.experiment.planner_config.DecMCTSConfig`'s and
    ``alpha``, ``beta``, ``noise_scale``, ``particles``, ``horizon`` the comm-planner fields of
    :class:`~torchcomm.experiment.comm_config.CommPlannerConfig` (inherited; here ``horizon=4``,
    ``noise_scale=0.01``, ``beta=BetaConfig(0.05, 0.9, 0.002)``).

    Attributes:
        protocol: ``"paper"`` (default): one fixed environment ``make_world(world, paper_seed)``
            and ``trials`` planner seeds (the paper's Fig. 3 protocol; scenarios compared by
            paired per-seed differences); ``"worlds"``: one generated world per trial
            (world ``t`` generated from ``subseed(seed, "world", t)``), a generalisation table.
        world: the world generator's choices (``world.num_robots`` is ``R``); the default is
            the paper environment's config (``sims.info_world.PAPER_WORLD``).
        paper_seed: the seed of the paper protocol's one environment (``PAPER_SEED``).
        trials: evaluation trials (planner seeds, or worlds for ``protocol="worlds"``).
        seed: base seed; every random stream is a hashed sub-seed of it (the package
            docstring lists them).
        trial_offset: the index of this run's first trial in a larger run (a sweep chunk of
            trials ``trial_offset .. trial_offset + trials - 1``; 0: a plain run). Trial
            ``t``'s world is the larger run's; the batched streams (tree search, policies) are
            the chunk's own (:func:`~torchcomm.experiment.runtime.batch_subseed`). Part of the
            config's identity only when not 0 (:func:`~torchcomm.experiment.config.added_field`).
        scenarios: which of :data:`ALL_SCENARIOS` to run (the five policies and the two
            centralised references of :data:`REFERENCES`).
        robot_iterations: iterations summed over the robots (``R`` per lock-step iteration).
        report_every: report the reward every this many robot-iterations.
        sims_per_iteration, num_candidates, reselect_every, reinit, duct_gamma, c_p: the
            Dec-MCTS fields of :class:`~torchcomm.experiment.planner_config.DecMCTSConfig`
            (inherited, documented there; defaults 16, 10, 1, ``"carry_keep"``, 0.9, 0.1).
        max_depth: max edges per path; ``None``: ``ceil(budget / (0.6 * connection_radius))``
            (budget 60 -> 10, 120 -> 20: 95% of the PRM's edges are longer than 6).
        alpha: step size of Eq. 2 (robots and the planner's model of them).
        beta: temperature schedule.
        noise_scale: std of the belief noise on the conditional utilities (utilities are
            fractions of the total weight, a robot's candidates differ by ~0.01).
        particles: ``P``.
        horizon: ``T`` of ``planned`` (``greedy`` is ``T = 1``).
        random_p: delivery probability of ``random``.
        target_rate: communication rate θ is calibrated to.
        planned_theta / greedy_theta: fixed θ (skip the calibration) or ``None``. Not used by a
            budgeted belief (:attr:`budgeted_belief`: no calibration, θ recorded as ``None``).
        calibration_trials: ``C`` calibration worlds (disjoint seeds).
        calibration_grid: ``G`` θ values per calibration round (one batched run).
        calibration_rounds: rounds of the G-ary search.
        theta_range: initial bracket ``(lo, hi)`` of θ (the default brackets 20%; a target of
            5% needs ``hi ~ 1e-1``; ``at_range_edge`` in the calibration record flags it).
        rate_tolerance: |calibrated rate - target| above this is flagged in the results.
        example_trial: trial drawn in ``paths.png``.
        belief: the planned/greedy policies' belief model, one of :data:`BELIEFS`. The default
            ``"calibrated_budget_stale_first_learned"`` (since session 17; issue #9 deliver 4,
            chosen by measurement in ``docs/default_belief.md``) is the calibrated belief (a
            staleness curve learned from the replies, the noise fitted by moments, forgetting)
            under a per-step request budget of ``target_rate`` (no θ, no θ calibration). A
            never-heard teammate's copy is its start plan, aged like a heard copy and priced by
            the mean squared move of the observer's utility over the teammate's direct paths,
            with disk covers from a model learned from the heard teammates' copies
            (:mod:`torchcomm.staleness.plans`; every direct path before any reply) and the
            prior's scale learned from first replies. There is no first-contact rule: an
            isolated teammate is not asked for being unheard. ``"particles"`` (the paper's, the
            default until session 16: ``--set belief=particles`` reproduces those runs) and
            ``"gaussian"`` use the first-contact rule (:class:`~torchcomm.decmcts.FirstContact`),
            kept as ablations like ``"calibrated_budget_first_contact"``. ``"calibrated"``
            (issue #9, :class:`~torchcomm.staleness.CalibratedPlanner`: a staleness curve learned
            from the replies, noise fitted online, a never-heard prior from ``prior_walks``
            random walks with a learned scale, forgetting; no first-contact rule) and its
            variants / ablations of :data:`CALIBRATED_VARIANTS` (one part off each) are the others.
            Whatever the belief, ``planned`` and ``greedy`` are measured
            (:class:`~torchcomm.staleness.MeasuredPolicy`, no decision changes):
            ``results.json`` → ``scenarios[s]["sigma_calibration"]``.
        prior_walks: random walks per robot of the calibrated beliefs' never-heard prior.
        calibrated_theta_range: initial θ bracket of the calibrated beliefs (their σ are in the
            same units, but larger: ~1e-3–1e-2); ``theta_range`` is the other beliefs'.
        reference_beam_width: beam width of the ``centralised`` / ``independent`` references
            (``torchcomm.centralised``; converged when doubling it moves the reward < 0.3 points).
        reference_check: also run the references at twice the beam width and record the
            difference (``results.json["references"]["convergence"]``).
        rollout / rollout_temperature / rollout_epsilon / normalise_uct / candidates:
            Dec-MCTS search-strength options of :class:`~torchcomm.decmcts.DecMCTS` (see there;
            the ablation is in ``docs/info_gathering_strength.md``). The defaults (issue #8):
            the ratio rollout, 16 simulations, ``candidates="beam"`` (the top ``K - 1`` nodes by
            discounted mean plus a champion path, challenged every 5 iterations by a width-16
            beam search under the robot's own view) with ``reinit="carry_keep"`` (``"carry"``
            before session 16); the paper's Dec-MCTS is ``--set rollout=uniform --set
            candidates=mean --set reinit=values``.
        device: torch device.
        dtype: ``"float32"`` or ``"float64"``.
        cache_worlds: keep generated worlds in ``out/worlds`` (resumed runs reuse them).
    """

    protocol: str = "paper"
    world: WorldConfig = PAPER_WORLD
    paper_seed: int = PAPER_SEED
    trials: int = 50
    seed: int = 0
    scenarios: tuple[str, ...] = ALL_SCENARIOS
    robot_iterations: int = 400
    report_every: int = 50
    beta: BetaConfig = BetaConfig(0.05, 0.9, 0.002)  # the comm-planner fields' defaults of this experiment
    noise_scale: float = 0.01
    horizon: int = 4
    random_p: float = 0.2
    target_rate: float = 0.2
    planned_theta: float | None = None
    greedy_theta: float | None = None
    calibration_trials: int = 8
    calibration_grid: int = 4
    calibration_rounds: int = 2
    theta_range: tuple[float, ...] = (1e-7, 1e-3)
    rate_tolerance: float = 0.03
    example_trial: int = 0
    device: str = "cpu"
    dtype: str = "float32"
    cache_worlds: bool = True
    belief: str = "calibrated_budget_stale_first_learned"  # issue #9 deliver 4 (session 17): docs/default_belief.md
    prior_walks: int = 64
    calibrated_theta_range: tuple[float, ...] = (1e-5, 1.0)
    reference_beam_width: int = 2048
    reference_check: bool = True
    rollout: str = "ratio"
    rollout_temperature: float = 1.0
    rollout_epsilon: float = 0.0
    normalise_uct: bool = False
    candidates: str = "beam"
    trial_offset: int = added_field(0)

    def __post_init__(self):
        self.check_decmcts()  # the shared Dec-MCTS fields
        self.check_comm()  # the shared comm-planner fields
        for name, lo in (("trials", 1), ("robot_iterations", 1), ("report_every", 1),
                         ("calibration_trials", 1), ("calibration_grid", 1),
                         ("calibration_rounds", 1), ("seed", 0), ("example_trial", 0), ("paper_seed", 0), ("trial_offset", 0),
                         ("reference_beam_width", 1), ("prior_walks", 1)):
            v = getattr(self, name)
            _require(isinstance(v, int) and not isinstance(v, bool) and v >= lo, f"{name}: expected an int >= {lo}, got {v!r}")
        _require(self.protocol in PROTOCOLS, f"protocol: expected one of {PROTOCOLS}, got {self.protocol!r}")
        _require(self.belief in BELIEFS, f"belief: expected one of {BELIEFS}, got {self.belief!r}")
        bad = [s for s in self.scenarios if s not in ALL_SCENARIOS]
        _require(not bad and self.scenarios, f"scenarios: expected a non-empty subset of {ALL_SCENARIOS}, got {self.scenarios!r}")
        _require(len(set(self.scenarios)) == len(self.scenarios), f"scenarios: duplicates in {self.scenarios!r}")
        _require(self.rollout in ROLLOUTS, f"rollout: expected one of {ROLLOUTS}, got {self.rollout!r}")
        _require(self.candidates in CANDIDATES, f"candidates: expected one of {CANDIDATES}, got {self.candidates!r}")
        _require(self.rollout_temperature > 0 and 0 <= self.rollout_epsilon <= 1,
                 f"rollout_temperature > 0 and rollout_epsilon in [0, 1] expected, got {self.rollout_temperature}, "
                 f"{self.rollout_epsilon}")
        _require(0 <= self.random_p <= 1 and 0 < self.target_rate < 1, f"random_p in [0, 1], target_rate in (0, 1) expected, got {self.random_p}, {self.target_rate}")
        for name in ("planned_theta", "greedy_theta"):
            v = getattr(self, name)
            _require(v is None or v >= 0, f"{name}: expected None or >= 0, got {v!r}")
        for name in ("theta_range", "calibrated_theta_range"):
            v = getattr(self, name)
            _require(len(v) == 2 and 0 < v[0] < v[1], f"{name}: expected (lo, hi) with 0 < lo < hi, got {v!r}")
        _require(self.example_trial < self.trials, f"example_trial: expected < trials ({self.trials}), got {self.example_trial}")
        _require(self.report_every <= self.robot_iterations,
                 f"report_every: expected <= robot_iterations ({self.robot_iterations}) so that at least one count is "
                 f"reported, got {self.report_every}")
        _require(self.dtype in ("float32", "float64"), f"dtype: expected float32 or float64, got {self.dtype!r}")

    @property
    def robots(self) -> int:
        return self.world.num_robots

    @property
    def theta_bracket(self) -> tuple:
        """The initial θ bracket of the calibration: ``calibrated_theta_range`` for the
        calibrated beliefs, else ``theta_range``."""
        return tuple(self.calibrated_theta_range if self.belief in CALIBRATED_BELIEFS else self.theta_range)

    @property
    def iterations(self) -> int:
        """Lock-step iterations: ``ceil(robot_iterations / R)``."""
        return -(-self.robot_iterations // self.robots)

    @property
    def counts(self) -> list:
        """Reported robot-iteration counts ``report_every, 2 * report_every, ..``."""
        return list(range(self.report_every, self.robot_iterations + 1, self.report_every))

    @property
    def count_iterations(self) -> list:
        """The lock-step iteration (1-based) each reported count is measured after."""
        return [-(-c // self.robots) for c in self.counts]

    @property
    def scenario(self) -> str:
        return f"R{self.robots}V{self.world.num_vertices}" + ("" if self.protocol == "paper" else "_worlds")

    @property
    def depth(self) -> int:
        """The max edges per path in use (``max_depth``, or its default from the budget)."""
        if self.max_depth is not None:
            return self.max_depth
        return max(1, math.ceil(self.world.budget / (0.6 * self.world.connection_radius)))

    @property
    def policies(self) -> tuple:
        """The communication scenarios of :attr:`scenarios` (those in :data:`SCENARIOS`)."""
        return tuple(s for s in SCENARIOS if s in self.scenarios)

    @property
    def budgeted_belief(self) -> bool:
        """Whether :attr:`belief` spends a per-step request budget (a ``budget_share`` row of
        :data:`CALIBRATED_VARIANTS`): its traffic is :attr:`target_rate` by construction, so
        ``planned`` / ``greedy`` need no θ calibration (θ is unused and recorded as ``None``)."""
        return "budget_share" in CALIBRATED_VARIANTS.get(self.belief, {})

    @property
    def references(self) -> tuple:
        """The reference scenarios of :attr:`scenarios` (those in :data:`REFERENCES`)."""
        return tuple(s for s in REFERENCES if s in self.scenarios)

    def world_seed(self, t: int) -> int:
        """The seed of trial ``t``'s world (``t`` counts from this run's first trial):
        ``paper_seed`` (paper protocol: the environment's identity, one world for every trial),
        else ``subseed(seed, "world", trial_offset + t)``."""
        if self.protocol == "paper":
            return self.paper_seed
        return subseed(self.seed, "world", self.trial_offset + t)

    def world_seeds(self) -> list:
        """Evaluation world seeds: ``[paper_seed]`` (paper) or one :meth:`world_seed` per trial."""
        if self.protocol == "paper":
            return [self.paper_seed]
        return [self.world_seed(k) for k in range(self.trials)]

    def calibration_seeds(self) -> list:
        """Calibration world seeds: the paper world (its planner streams differ), else
        ``subseed(seed, "calibration_world", c)`` (disjoint from the evaluation worlds; the same
        in every chunk of a sweep, so every chunk calibrates θ as the whole run does)."""
        if self.protocol == "paper":
            return [self.paper_seed]
        return [subseed(self.seed, "calibration_world", c) for c in range(self.calibration_trials)]

    def search_seed(self) -> int:
        """The tree searches' stream of the evaluation (one for every scenario: per-trial
        differences between scenarios are paired): ``batch_subseed(seed, "search")``."""
        return batch_subseed(self.seed, "search", offset=self.trial_offset)

    def policy_seed(self, name: str) -> int:
        """Scenario ``name``'s policy and channel stream, keyed by its name (adding a scenario
        moves no other): ``batch_subseed(seed, "policy", name)``."""
        return batch_subseed(self.seed, "policy", name, offset=self.trial_offset)

    def calibration_search_seed(self, name: str) -> int:
        """The tree searches of ``name``'s θ calibration: ``subseed(seed, "calibration", name, "search")``."""
        return subseed(self.seed, "calibration", name, "search")

    def calibration_policy_seed(self, name: str, round: int) -> int:
        """Round ``round``'s policy stream of ``name``'s θ calibration (the verification run is
        round ``calibration_rounds``): ``subseed(seed, "calibration", name, "round", round)``."""
        return subseed(self.seed, "calibration", name, "round", round)

    def prior_seed(self) -> int:
        """The calibrated beliefs' never-heard prior (random walks over the batch):
        ``batch_subseed(seed, "prior")``."""
        return batch_subseed(self.seed, "prior", offset=self.trial_offset)
