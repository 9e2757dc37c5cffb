"""The information-gathering experiment (DESIGN §3 B) as a Python API.

``R = 8`` Dubins robots plan paths on a PRM of ``V = 1000`` configurations with batched
Dec-MCTS (:class:`torchcomm.decmcts.DecMCTS`); a communication policy decides who asks whom
for a fresh copy of ``(X̂^j, q^j)``. Five scenarios: ``all-to-all``, ``random`` (each pair
with ``p = 0.2``), ``planned`` (``T = 4``), ``greedy`` (``T = 1``) — both with ``θ``
calibrated to a target communication rate — and ``none``. Two **references** bound them
(:data:`REFERENCES`, :mod:`torchcomm.centralised`, beyond the paper): ``centralised``
(sequential greedy with full knowledge, a beam search per robot) and ``independent`` (every
robot's best solo path); their gap is the coordination potential.

**Protocols.** ``protocol="paper"`` (default, the paper's Fig. 3): one environment,
``make_world(cfg.world, cfg.paper_seed)`` (``sims.info_world.PAPER_WORLD`` / ``PAPER_SEED``),
and ``trials`` trials that differ only by their planner draws (scenarios are compared by
paired per-trial differences: trial ``t`` of every scenario reads the same tree-search
stream). ``protocol="worlds"``: one generated world per trial (seeds ``seed + t``), a
generalisation table.

**Batching.** The ``trials`` of the worlds protocol are stacked into one disjoint graph
(:func:`torchcomm.decmcts.stack_graphs`: vertex ids offset by ``e * V``); the paper
protocol's trials all index the one world's graph. Either way one scenario is one
:func:`torchcomm.team.run_team` call over ``E = trials`` with ``B = E * R`` trees. The
calibration runs ``G`` values of θ × ``C`` calibration trials as one batch of ``G * C``
trials with a per-trial ``θ`` tensor ``[G*C, 1, 1]``.

**Iteration counts.** The paper counts iterations summed over the robots. One lock-step
iteration is ``R`` robot-iterations (every robot grows its tree by ``sims_per_iteration``
simulations, re-selects, updates ``q``), so a run of ``robot_iterations = 400`` is
``400 / R = 50`` lock-step iterations. The reward reported at count ``c`` (``c = 50, 100,
..., 400``) is measured after lock-step iteration ``n = ceil(c / R)``, the first at which the
team has done at least ``c`` robot-iterations (``R = 8``: ``n = 7, 13, 19, 25, 32, 38, 44,
50``, i.e. ``56, 104, ..., 400``). The full per-lock-step curve is in ``results.json`` too.

**Reward.** Total weight of the disks covered by the union of the robots' current argmax
plans (:func:`torchcomm.decmcts.plan_reward`), in % of the world's total weight.

**θ calibration** (:func:`calibrate`): a batched G-ary search in ``log θ`` on calibration
trials disjoint from the evaluation: for the worlds protocol, worlds with seeds
``seed + 100000 + c`` (evaluation: ``seed + t``); for the paper protocol, ``C`` trials of
the same environment whose planner seeds (``seed + 50000 + round``) differ from the
evaluation's (``seed + 1``). Each round evaluates ``G`` log-spaced θ strictly inside the current
bracket (one batched run), keeps the adjacent pair whose rates straddle the target, and the
final θ interpolates the rate linearly in ``log θ`` inside the last bracket; it is then
verified by one more run on the ``C`` calibration worlds (``verified_rate``). Within a round,
the ``G`` copies of a world share their tree-search random numbers (``share_draws``), so the
rates of neighbouring θ differ by their communication, not by search luck.

**Seeds** (common random numbers): evaluation world ``t`` uses seed ``seed + t`` (paper:
the one world ``paper_seed``); the tree searches of every scenario use ``seed + 1`` (trial
``t`` reads rows ``t`` of that stream); the policy/channel of scenario ``k`` (index in
:data:`SCENARIOS`) use ``seed + 2 + k``. Calibration runs use ``seed + 50000 + round``.

Example:
    >>> from sims.info_world import WorldConfig
    >>> cfg = InfoGatheringConfig(world=TINY_WORLD, trials=2, robot_iterations=8, report_every=4,
    ...                           sims_per_iteration=4, scenarios=("all-to-all", "none", "centralised"))
    >>> res = run_info_gathering(cfg, progress=False)
    >>> sorted(res.scenarios), res.counts
    (['all-to-all', 'centralised', 'none'], [4, 8])
"""

from __future__ import annotations

import dataclasses
import math
import os
import platform
import time
from pathlib import Path

import torch

from torchcomm.comm import make_policy
from torchcomm.decmcts import CANDIDATES, REINIT, ROLLOUTS, DecMCTS, FirstContact, TrialCoverage, plan_reward, stack_graphs
from torchcomm.mcts import Graph
from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.beta import BetaConfig
from torchcomm.experiment.config import ConfigError
from torchcomm.experiment.config import require as _require
from torchcomm.experiment.records import read_file
from torchcomm.experiment.runtime import open_run
from torchcomm.schedule import plan as _plan_schedule
from torchcomm.staleness import (CalibratedPlanner, MeasuredPolicy, calibration_record, plot_calibration,
                                 random_walk_cover)
from torchcomm.team import run_team
from sims.info_world import WorldConfig

try:  # the paper protocol's environment (sims/info_world.py)
    from sims.info_world import PAPER_SEED, PAPER_WORLD
except ImportError:  # pragma: no cover - until the world module ships it
    PAPER_WORLD, PAPER_SEED = WorldConfig(start_spread=0.15, budget=120.0), 0

__all__ = [
    "EXPERIMENT",
    "SCENARIOS",
    "REFERENCES",
    "ALL_SCENARIOS",
    "PROTOCOLS",
    "TINY_WORLD",
    "BetaConfig",
    "InfoGatheringConfig",
    "ScenarioResult",
    "InfoGatheringResults",
    "run_info_gathering",
    "calibrate",
    "compute_claims",
    "write_outputs",
    "reachable_overlap",
    "BELIEFS",
    "CALIBRATED_BELIEFS",
    "CALIBRATED_VARIANTS",
    "CALIBRATION_TARGETS",
    "calibration_table",
    "prior_cover",
]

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
CALIBRATION_OFFSET = 100000  # calibration world seeds: seed + CALIBRATION_OFFSET + c
#: Issue #9's calibrated belief (:class:`torchcomm.staleness.CalibratedPlanner`, keyword arguments)
#: and its ablations, one part off each (``docs/belief_calibration.md``). ``calibrated``: the
#: staleness curve learned from the replies, the noise scale fitted by moments, the never-heard
#: prior with a learned scale, exponential forgetting; ``calibrated_v1``: the first version (a
#: candidate-change hazard times a change size, the noise by the mean of z², the raw prior, no
#: forgetting); ``calibrated_first_contact``: every part plus the first-contact rule.
CALIBRATED_VARIANTS = {
    "calibrated": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95),
    "calibrated_no_change": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95, change=False),
    "calibrated_no_fit": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95, fit_noise=False),
    "calibrated_no_prior": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95, prior=False),
    "calibrated_no_prior_scale": dict(staleness="curve", noise_fit="moment", prior_scale=False, forget=0.95),
    "calibrated_no_forget": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=1.0),
    "calibrated_hazard": dict(staleness="hazard", noise_fit="moment", prior_scale=True, forget=0.95),
    "calibrated_first_contact": dict(staleness="curve", noise_fit="moment", prior_scale=True, forget=0.95),
    "calibrated_v1": dict(),
}
CALIBRATED_BELIEFS = tuple(CALIBRATED_VARIANTS)
#: The planned / greedy policies' belief models (config field ``belief``): today's particles
#: (the paper's, default) and the Gaussian belief, both with the first-contact rule, and
#: :data:`CALIBRATED_BELIEFS`.
BELIEFS = ("particles", "gaussian") + CALIBRATED_BELIEFS


@dataclasses.dataclass(frozen=True)
class InfoGatheringConfig:
    """Config of the information-gathering experiment (defaults: the full DESIGN §3 B run).

    Attributes:
        protocol: ``"paper"`` (default): one fixed environment ``make_world(world, paper_seed)``
            and ``trials`` planner seeds (the paper's Fig. 3 protocol; scenarios compared by
            paired per-seed differences); ``"worlds"``: one generated world per trial
            (seeds ``seed .. seed + trials - 1``), a generalisation table.
        world: the world generator's choices (``world.num_robots`` is ``R``); the default is
            the paper environment's config (``sims.info_world.PAPER_WORLD``).
        paper_seed: the seed of the paper protocol's one environment (``PAPER_SEED``).
        trials: evaluation trials (planner seeds, or worlds for ``protocol="worlds"``).
        seed: base seed (see the module docstring for how it is split).
        scenarios: which of :data:`ALL_SCENARIOS` to run (the five policies and the two
            centralised references of :data:`REFERENCES`).
        robot_iterations: iterations summed over the robots (``R`` per lock-step iteration).
        report_every: report the reward every this many robot-iterations.
        sims_per_iteration: MCTS simulations per robot per lock-step iteration.
        num_candidates: ``K``.
        reselect_every: re-select ``X̂`` every this many iterations (``τ_n`` = that times
            ``sims_per_iteration`` simulations).
        reinit: re-initialisation of ``q`` on a changed candidate set, one of
            :data:`~torchcomm.decmcts.REINIT`: ``"carry"`` (default: kept candidates keep their
            probability, new ones enter with ``1/K``), ``"values"`` (Boltzmann of the
            conditional utilities at β, the paper's) or ``"uniform"``.
        max_depth: max edges per path; ``None``: ``ceil(budget / (0.6 * connection_radius))``
            (budget 60 -> 10, 120 -> 20: 95% of the PRM's edges are longer than 6).
        duct_gamma: D-UCT discount γ.
        c_p: D-UCT exploration constant (rewards are fractions of the total weight).
        alpha: step size of Eq. 2 (robots and the planner's model of them).
        beta: temperature schedule.
        noise_scale: std of the belief noise on the conditional utilities (utilities are
            fractions of the total weight, a robot's candidates differ by ~0.01).
        particles: ``P``.
        horizon: ``T`` of ``planned`` (``greedy`` is ``T = 1``).
        random_p: delivery probability of ``random``.
        target_rate: communication rate θ is calibrated to.
        planned_theta / greedy_theta: fixed θ (skip the calibration) or ``None``.
        calibration_trials: ``C`` calibration worlds (disjoint seeds).
        calibration_grid: ``G`` θ values per calibration round (one batched run).
        calibration_rounds: rounds of the G-ary search.
        theta_range: initial bracket ``(lo, hi)`` of θ (the default brackets 20%; a target of
            5% needs ``hi ~ 1e-1``; ``at_range_edge`` in the calibration record flags it).
        rate_tolerance: |calibrated rate - target| above this is flagged in the results.
        example_trial: trial drawn in ``paths.png``.
        belief: the planned/greedy policies' belief model, one of :data:`BELIEFS`:
            ``"particles"`` (the paper's, default) or ``"gaussian"`` — today's belief, with the
            first-contact rule (:class:`~torchcomm.decmcts.FirstContact`) — or ``"calibrated"``
            (issue #9, :class:`~torchcomm.staleness.CalibratedPlanner`: a staleness curve learned
            from the replies, noise fitted online, a never-heard prior from ``prior_walks``
            random walks with a learned scale, forgetting; no first-contact rule) and its
            variants / ablations of :data:`CALIBRATED_VARIANTS` (one part off each).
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
            beam search under the robot's own view) with ``reinit="carry"``; the paper's
            Dec-MCTS is ``--set rollout=uniform --set candidates=mean --set reinit=values``.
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
    sims_per_iteration: int = 16
    num_candidates: int = 10
    reselect_every: int = 1
    reinit: str = "carry"
    max_depth: int | None = None
    duct_gamma: float = 0.9
    c_p: float = 0.1
    alpha: float = 0.5
    beta: BetaConfig = BetaConfig(0.05, 0.9, 0.002)
    noise_scale: float = 0.01
    particles: int = 10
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
    belief: str = "particles"
    prior_walks: int = 64
    calibrated_theta_range: tuple[float, ...] = (1e-5, 1.0)
    reference_beam_width: int = 2048
    reference_check: bool = True
    rollout: str = "ratio"
    rollout_temperature: float = 1.0
    rollout_epsilon: float = 0.0
    normalise_uct: bool = False
    candidates: str = "beam"

    def __post_init__(self):
        for name, lo in (("trials", 1), ("robot_iterations", 1), ("report_every", 1), ("sims_per_iteration", 1),
                         ("num_candidates", 1), ("reselect_every", 1), ("particles", 1),
                         ("horizon", 1), ("calibration_trials", 1), ("calibration_grid", 1),
                         ("calibration_rounds", 1), ("seed", 0), ("example_trial", 0), ("paper_seed", 0),
                         ("reference_beam_width", 1), ("prior_walks", 1)):
            v = getattr(self, name)
            _require(isinstance(v, int) and not isinstance(v, bool) and v >= lo, f"{name}: expected an int >= {lo}, got {v!r}")
        v = self.max_depth
        _require(v is None or (isinstance(v, int) and not isinstance(v, bool) and v >= 1),
                 f"max_depth: expected None or an int >= 1, got {v!r}")
        _require(self.protocol in PROTOCOLS, f"protocol: expected one of {PROTOCOLS}, got {self.protocol!r}")
        _require(self.belief in BELIEFS, f"belief: expected one of {BELIEFS}, got {self.belief!r}")
        bad = [s for s in self.scenarios if s not in ALL_SCENARIOS]
        _require(not bad and self.scenarios, f"scenarios: expected a non-empty subset of {ALL_SCENARIOS}, got {self.scenarios!r}")
        _require(len(set(self.scenarios)) == len(self.scenarios), f"scenarios: duplicates in {self.scenarios!r}")
        _require(self.reinit in REINIT, f"reinit: expected one of {REINIT}, got {self.reinit!r}")
        _require(self.rollout in ROLLOUTS, f"rollout: expected one of {ROLLOUTS}, got {self.rollout!r}")
        _require(self.candidates in CANDIDATES, f"candidates: expected one of {CANDIDATES}, got {self.candidates!r}")
        _require(self.rollout_temperature > 0 and 0 <= self.rollout_epsilon <= 1,
                 f"rollout_temperature > 0 and rollout_epsilon in [0, 1] expected, got {self.rollout_temperature}, "
                 f"{self.rollout_epsilon}")
        _require(0.5 < self.duct_gamma <= 1, f"duct_gamma: expected a number in (0.5, 1], got {self.duct_gamma!r}")
        _require(self.c_p >= 0 and self.alpha > 0 and self.noise_scale >= 0,
              f"c_p >= 0, alpha > 0, noise_scale >= 0 expected, got {self.c_p}, {self.alpha}, {self.noise_scale}")
        b = self.beta
        _require(b.beta0 > 0 and b.beta_min > 0 and 0 < b.gamma <= 1, f"beta: expected beta0 > 0, beta_min > 0, gamma in (0, 1], got {b!r}")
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
    def references(self) -> tuple:
        """The reference scenarios of :attr:`scenarios` (those in :data:`REFERENCES`)."""
        return tuple(s for s in REFERENCES if s in self.scenarios)

    def world_seeds(self) -> list:
        """Evaluation world seeds: ``[paper_seed]`` (paper) or ``seed .. seed + trials - 1``."""
        if self.protocol == "paper":
            return [self.paper_seed]
        return [self.seed + k for k in range(self.trials)]

    def calibration_seeds(self) -> list:
        """Calibration world seeds: the paper world (its planner seeds differ), else disjoint worlds."""
        if self.protocol == "paper":
            return [self.paper_seed]
        return [self.seed + CALIBRATION_OFFSET + c for c in range(self.calibration_trials)]


@dataclasses.dataclass
class ScenarioResult:
    """The measured numbers of one scenario (lists of plain floats, as in results.json)."""

    name: str
    theta: float | None
    comm_rate: float  # delivered / (R (R-1) I), over all trials
    reward_percent_mean: list  # [len(counts)] at the reported robot-iteration counts
    reward_percent_std: list  # sample std over trials
    reward_percent_curve_mean: list  # [I] after every lock-step iteration
    reward_percent_curve_std: list
    request_rates: list  # [R][R] fraction of iterations i requested j (requester x replier)
    delivered_rates: list  # [R][R]
    requests_per_iteration: list  # [I] mean requests per trial (all pairs)
    request_rates_by_trial: list  # [E][R][R]
    reward_percent_final_by_trial: list  # [E]
    reward_percent_by_trial: list  # [len(counts)][E] at the reported counts (for paired comparisons)
    example_paths: list  # [R][H] argmax plans of the example trial at the end
    time_s: dict  # run_s, search_s, planner_s
    # planned / greedy: calibration of σ at delivered replies (torchcomm.staleness.calibration_record:
    # z_std, coverage_1sigma, n, share_sigma0_e_nonzero, by_tau, sums) and "first_action" (how often
    # the horizon-T DP's first action differs from the T = 1 DP on the same table); None otherwise
    sigma_calibration: dict | None = None

    @classmethod
    def from_dict(cls, d: dict) -> "ScenarioResult":
        return cls(**d)


@dataclasses.dataclass
class InfoGatheringResults:
    """Everything :func:`run_info_gathering` measured — the content of ``results.json``."""

    run_name: str
    config: InfoGatheringConfig
    counts: list
    count_iterations: list
    scenarios: dict  # name -> ScenarioResult
    calibration: dict  # policy -> {theta, rate, history: [[theta, rate], ..]}
    overlap: list  # [E][R][R] Jaccard overlap of reachable vertex sets
    claims: dict
    timing: dict
    environment: dict
    experiment: str = EXPERIMENT

    def to_dict(self) -> dict:
        return {"experiment": self.experiment, "run_name": self.run_name, "config": _config.to_dict(self.config),
                "counts": self.counts, "count_iterations": self.count_iterations,
                "scenarios": {k: dataclasses.asdict(v) for k, v in self.scenarios.items()},
                "calibration": self.calibration, "overlap": self.overlap, "claims": self.claims,
                "timing": self.timing, "environment": self.environment}

    @classmethod
    def from_dict(cls, d: dict) -> "InfoGatheringResults":
        return cls(run_name=d["run_name"], config=_config.from_dict(InfoGatheringConfig, d["config"]),
                   counts=d["counts"], count_iterations=d["count_iterations"],
                   scenarios={k: ScenarioResult.from_dict(v) for k, v in d["scenarios"].items()},
                   calibration=d["calibration"], overlap=d["overlap"], claims=d["claims"], timing=d["timing"],
                   environment=d["environment"], experiment=d.get("experiment", EXPERIMENT))

    @classmethod
    def load(cls, path) -> "InfoGatheringResults":
        """Read ``results.json`` (a file, or a run folder holding one)."""
        return cls.from_dict(_log.read_results(path))

    def table(self) -> str:
        """Markdown table like the paper's: rows = robot-iteration counts, columns = scenarios."""
        names = [s for s in ALL_SCENARIOS if s in self.scenarios]
        head = "| robot-iterations (lock-step n) | " + " | ".join(names) + " |"
        lines = [head, "|" + "---|" * (len(names) + 1)]
        for j, (c, n) in enumerate(zip(self.counts, self.count_iterations)):
            cells = [f"{self.scenarios[s].reward_percent_mean[j]:.1f} ± {self.scenarios[s].reward_percent_std[j]:.1f}"
                     for s in names]
            lines.append(f"| {c} ({n}) | " + " | ".join(cells) + " |")
        rates = ["—" if self.scenarios[s].comm_rate is None else f"{100 * self.scenarios[s].comm_rate:.1f}%"
                 for s in names]
        lines.append("| comm rate | " + " | ".join(rates) + " |")
        thetas = ["" if self.scenarios[s].theta is None else f"{self.scenarios[s].theta:.3g}" for s in names]
        lines.append("| θ | " + " | ".join(thetas) + " |")
        return "\n".join(lines)


# ----------------------------------------------------------------------------- worlds


def _worlds(cfg: InfoGatheringConfig, seeds, cache: Path | None):
    """The worlds of ``seeds`` (generated from ``cfg.world``, cached under ``cache``)."""
    from sims.info_world import load_world, make_world, save_world

    out = []
    for s in seeds:
        path = None if cache is None else cache / f"world_{s}_{_config.config_hash(cfg.world)}.pt"
        if path is not None and path.exists():
            w = read_file(path, load_world, what="world file")
            if w.config == cfg.world:
                out.append(w)
                continue
        w = make_world(cfg.world, s)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            save_world(w, tmp)
            os.replace(tmp, path)
        out.append(w)
    return out


class _Batch:
    """The trials of one run: graph, roots ``[E, R]``, weights ``[E, D]``, budget ``[E, R]``.

    Different worlds are stacked into one disjoint graph (trial ``e``'s vertex ``v`` is
    ``offset[e] + v``); ``E`` trials of one world (``shared``: the paper protocol, or copies of
    one calibration world) all index that world's own graph (``offset = 0``): no stacking.
    """

    def __init__(self, worlds, repeat: int, dtype, device, *, trials: int | None = None):
        ws = [w for _ in range(repeat) for w in worlds]
        if trials is not None:  # one world, `trials` trials of it
            ws = ws * trials
        self.shared = all(w is ws[0] for w in ws)
        if self.shared:
            w = ws[0]
            g = Graph(w.succ, w.edge_len.to(dtype), w.vertex_cover)
            self.offset = [0] * len(ws)
        else:
            g, V = stack_graphs([w.succ for w in ws], [w.edge_len.to(dtype) for w in ws], [w.vertex_cover for w in ws])
            self.offset = [e * V for e in range(len(ws))]
        self.graph = type(g)(*(x.to(device) for x in g))
        self.roots = torch.stack([w.starts + o for o, w in zip(self.offset, ws)]).to(device)
        self.weights = torch.stack([w.weights for w in ws]).to(dtype=dtype, device=device)
        self.budget = torch.tensor([[w.budget] * w.starts.numel() for w in ws], dtype=dtype, device=device)
        self.E = len(ws)
        self.worlds = ws


def reachable_overlap(worlds) -> torch.Tensor:
    """``[E, R, R]`` Jaccard overlap ``|A_i ∩ A_j| / |A_i ∪ A_j|`` of the vertex sets each robot
    reaches within its budget (diagonal 1)."""
    import networkx as nx

    out = []
    for w in worlds:
        sets = [set(nx.single_source_dijkstra_path_length(w.graph, int(s), cutoff=w.budget, weight="length"))
                for s in w.starts.tolist()]
        R = len(sets)
        m = torch.ones(R, R, dtype=torch.float64)
        for i in range(R):
            for j in range(R):
                if i != j:
                    m[i, j] = len(sets[i] & sets[j]) / max(1, len(sets[i] | sets[j]))
        out.append(m)
    return torch.stack(out)


# ----------------------------------------------------------------------------- running


def prior_cover(cfg: InfoGatheringConfig, batch: "_Batch") -> torch.Tensor:
    """``[E, R, D]``: the calibrated beliefs' never-heard prior, the mean cover of
    ``cfg.prior_walks`` random walks of every robot within its budget
    (:func:`torchcomm.staleness.random_walk_cover`; its own generator, seed ``seed + 7``, so no
    other random stream moves)."""
    g = batch.graph
    return random_walk_cover(g.succ, g.edge_len, g.vertex_cover, batch.roots, batch.budget, walks=cfg.prior_walks,
                             max_depth=cfg.depth,
                             generator=torch.Generator(device=batch.weights.device).manual_seed(cfg.seed + 7))


def _policy(name: str, cfg: InfoGatheringConfig, objective, theta, batch: "_Batch | None" = None):
    if name == "random":
        return make_policy("random", p=cfg.random_p)
    if name in ("planned", "greedy"):
        T = cfg.horizon if name == "planned" else 1
        if cfg.belief in CALIBRATED_BELIEFS:
            if batch is None:
                raise ValueError(f"batch: the {cfg.belief!r} belief needs the trials' batch for its prior, got None")
            p0 = prior_cover(cfg, batch)  # [E, R, D] -> every prior candidate covers p0: [E, R, K, D]
            pctx = (p0.unsqueeze(2).expand(*p0.shape[:2], cfg.num_candidates, p0.shape[-1]).contiguous(),)
            b = cfg.belief
            pol = CalibratedPlanner(objective, T, theta, num_particles=cfg.particles, alpha=cfg.alpha,
                                    noise_scale=cfg.noise_scale, prior_ctx=pctx, **CALIBRATED_VARIANTS[b])
            return FirstContact(pol) if b == "calibrated_first_contact" else pol
        kw = dict(objective=objective, theta=theta, num_particles=cfg.particles, alpha=cfg.alpha,
                  noise_scale=cfg.noise_scale)
        if cfg.belief != "particles":  # the option is new: pass it only when asked for
            kw["belief"] = cfg.belief
        if name == "planned":
            kw["horizon"] = cfg.horizon
        return FirstContact(make_policy(name, **kw))
    return make_policy(name)


class _FirstAction:
    """Pass-through: counts, over off-diagonal pair-iterations, how often the horizon-``T`` DP's
    first action differs from the ``T = 1`` DP (greedy) on the first row of the same σ table."""

    def __init__(self, policy, theta):
        self.policy, self.theta = policy, theta
        self.differ, self.pairs = 0, 0
        self.horizon = getattr(policy, "horizon", None)

    def init(self, views):
        return self.policy.init(views)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        d = self.policy.decide(state, views, *ctx, betas=betas, generator=generator)
        if d.sigma is not None and d.schedule is not None:
            R = views.shape[-2]
            off = ~torch.eye(R, dtype=torch.bool, device=views.device)
            if d.sigma.shape[-2] > 1:
                g, _ = _plan_schedule(d.sigma[..., :1, :2], self.theta)
                self.differ += int(((g[..., 0] != d.schedule[..., 0]) & off).sum())
            self.pairs += int(off.sum()) * (d.requests.numel() // (R * R))
        return d

    def observe(self, state, decision, delivered, views):
        return self.policy.observe(state, decision, delivered, views)

    def record(self) -> dict:
        return {"n_differ": self.differ, "n_pair_iterations": self.pairs,
                "rate": self.differ / self.pairs if self.pairs else None}


class _Timed:
    """Adds the time of ``decide`` to ``self.seconds`` (the comm planner's share)."""

    def __init__(self, policy):
        self.policy, self.seconds = policy, 0.0

    def __getattr__(self, k):
        return getattr(self.policy, k)

    def init(self, views):
        return self.policy.init(views)

    def decide(self, *a, **k):
        t = time.perf_counter()
        try:
            return self.policy.decide(*a, **k)
        finally:
            self.seconds += time.perf_counter() - t

    def observe(self, *a, **k):
        return self.policy.observe(*a, **k)


def _search_options(cfg: InfoGatheringConfig) -> dict:
    """The Dec-MCTS search-strength keyword arguments of ``cfg`` (only those it sets)."""
    out = {}
    if cfg.rollout != "uniform":
        out.update(rollout=cfg.rollout, rollout_temperature=cfg.rollout_temperature, rollout_epsilon=cfg.rollout_epsilon)
    if cfg.normalise_uct:
        out["normalise_uct"] = True
    if cfg.candidates != "mean":
        out["candidates"] = cfg.candidates
    return out


def _run(cfg: InfoGatheringConfig, batch: _Batch, name: str, theta, policy_seed: int, bar=None, share: int = 1,
         measure: dict | None = None):
    """One scenario over a batch of trials: (reward [I, E] fraction, TeamResult, planner, timing).

    ``measure``: a dict to fill with ``"sigma_calibration"`` — planned / greedy are then run
    inside :class:`~torchcomm.staleness.MeasuredPolicy` and a first-action counter, which
    change no decision and no random draw (tested)."""
    dev = batch.weights.device
    objective = TrialCoverage(batch.weights)
    planner = DecMCTS(batch.graph, batch.roots, batch.budget, objective, iterations=cfg.iterations,
                      sims_per_iteration=cfg.sims_per_iteration, num_candidates=cfg.num_candidates,
                      alpha=cfg.alpha, reselect_every=cfg.reselect_every, reinit=cfg.reinit,
                      max_depth=cfg.depth, gamma=cfg.duct_gamma, c_p=cfg.c_p, share_draws=share,
                      generator=torch.Generator(device=dev).manual_seed(cfg.seed + 1), **_search_options(cfg))
    timed = policy = _Timed(_policy(name, cfg, objective, theta, batch))
    measured = probe = None
    if measure is not None and name in ("planned", "greedy"):
        measured = MeasuredPolicy(timed, objective, cfg.alpha)
        policy = probe = _FirstAction(measured, theta)
    T = cfg.horizon if name == "planned" else 1
    q0, ctx = planner.initial()
    rewards = []

    def cb(n, state, u, req, dl):
        rewards.append(plan_reward(state.q, state.own_ctx[0], batch.weights))

    t0 = time.perf_counter()
    res = run_team(objective, q0, policy, iterations=cfg.iterations, local_step=planner.local_step,
                   beta_schedule=cfg.beta.schedule(), horizon=T,
                   own_ctx=ctx, callback=cb, progress=bar,
                   generator=torch.Generator(device=dev).manual_seed(policy_seed))
    timing = {"run_s": time.perf_counter() - t0, "search_s": planner.timing["search_s"],
              "select_update_s": planner.timing["select_s"] + planner.timing["update_s"], "planner_s": timed.seconds}
    if measured is not None:
        rec = calibration_record(measured.stats(res.final.comm))
        rec["first_action"] = probe.record()
        measure["sigma_calibration"] = rec
    return torch.stack(rewards), res, planner, timing


def _fmt(x, spec: str = ".3f") -> str:
    return "—" if x is None else format(x, spec)


def _rates(res, mask=None):
    """Delivered rate per trial ``[E]``."""
    I, E, R, _ = res.delivered.shape
    return res.delivered.double().sum((0, 2, 3)) / (R * (R - 1) * I)


def calibrate(cfg: InfoGatheringConfig, name: str, worlds, *, bar=None, log=None) -> dict:
    """Calibrate θ of ``planned`` / ``greedy`` to ``cfg.target_rate`` on ``worlds``.

    Batched G-ary search in ``log θ`` (module docstring). Returns ``{"theta", "rate",
    "history": [[theta, rate], ...], "time_s"}`` where ``rate`` is the interpolated
    estimate at ``theta``.
    """
    t_start = time.perf_counter()
    dtype, dev = getattr(torch, cfg.dtype), torch.device(cfg.device)
    # the paper protocol calibrates on its one environment, C trials with planner seeds disjoint
    # from the evaluation's; the worlds protocol on C worlds disjoint from the evaluation worlds
    per = cfg.calibration_trials if cfg.protocol == "paper" else None
    G, C = cfg.calibration_grid, len(worlds) * (per or 1)
    batch = _Batch(worlds, G, dtype, dev, trials=per)
    lo, hi = math.log(cfg.theta_bracket[0]), math.log(cfg.theta_bracket[1])
    history = []
    target = cfg.target_rate
    r_lo, r_hi = None, None  # rates at the bracket ends (unknown for the initial bracket)
    for rnd in range(cfg.calibration_rounds):
        logs = [lo + (hi - lo) * (g + 1) / (G + 1) for g in range(G)]
        thetas = torch.tensor([math.exp(x) for x in logs], dtype=dtype, device=dev)
        theta = thetas.repeat_interleave(C).view(G * C, 1, 1)
        _, res, _, _ = _run(cfg, batch, name, theta, cfg.seed + 50000 + rnd, bar=bar, share=G)
        rates = _rates(res).view(G, C).mean(1).tolist()
        for x, r in zip(logs, rates):
            history.append([math.exp(x), r])
        if log is not None:
            log(f"calibration {name} round {rnd}: " + ", ".join(f"θ={math.exp(x):.3g}→{r:.3f}" for x, r in zip(logs, rates)))
        pts = [(lo, r_lo)] + list(zip(logs, rates)) + [(hi, r_hi)]
        # rate decreases with θ: first adjacent pair with rate(left) >= target >= rate(right)
        k = next((k for k in range(len(pts) - 1)
                  if (pts[k][1] is None or pts[k][1] >= target) and (pts[k + 1][1] is None or pts[k + 1][1] <= target)
                  and (pts[k][1] is not None or pts[k + 1][1] is not None)), None)
        if k is None:  # not monotone on this grid: take the point nearest the target
            best = min(zip(logs, rates), key=lambda p: abs(p[1] - target))
            k = pts.index(best)
            k = min(k, len(pts) - 2)
        (lo, r_lo), (hi, r_hi) = pts[k], pts[k + 1]
    if r_lo is not None and r_hi is not None and r_lo != r_hi:
        x = lo + (hi - lo) * (r_lo - target) / (r_lo - r_hi)
        rate = target
    elif r_lo is None:
        x, rate = hi, r_hi
    elif r_hi is None:
        x, rate = lo, r_lo
    else:
        x, rate = 0.5 * (lo + hi), r_lo
    theta = math.exp(x)
    # an end of the initial bracket never evaluated: the target lies outside theta_range
    at_edge = r_lo is None or r_hi is None
    if at_edge and log is not None:
        log(f"calibration {name}: target {target} not bracketed inside the θ range {cfg.theta_bracket}; widen it")
    # verify: the calibrated θ on the calibration worlds alone (C trials, cheap)
    _, res, _, _ = _run(cfg, _Batch(worlds, 1, dtype, dev, trials=per), name, theta,
                        cfg.seed + 50000 + cfg.calibration_rounds, bar=bar)
    verified = float(_rates(res).mean())
    if log is not None:
        log(f"calibration {name}: θ = {theta:.3g}, interpolated rate {rate:.3f}, verified {verified:.3f}")
    return {"theta": theta, "rate": rate, "verified_rate": verified, "at_range_edge": at_edge, "history": history,
            "calibration_seeds": [w.seed for w in worlds],
            "calibration_planner_seeds": [cfg.seed + 50000 + r for r in range(cfg.calibration_rounds + 1)],
            "evaluation_planner_seed": cfg.seed + 1, "protocol": cfg.protocol, "trials": C,
            "time_s": time.perf_counter() - t_start}


def _environment(cfg) -> dict:
    return {"torch": torch.__version__, "device": cfg.device, "threads": torch.get_num_threads(),
            "cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "processor": platform.processor()}


def _progress(progress, total: int):
    if progress is False:
        return None, False
    if progress is None or progress is True:
        from tqdm.auto import tqdm

        return tqdm(total=total, desc=EXPERIMENT, unit="it", disable=None if progress is None else False,
                    leave=False), True
    return progress, False


def _plan_solo(planner: DecMCTS, q: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``[E, R]`` fraction of the total weight robot ``i``'s argmax plan covers alone."""
    k = q.argmax(-1)  # [E, R]
    cover = planner.state.cover.view(planner.E, planner.R, planner.K, -1)
    c = cover.gather(2, k[..., None, None].expand(*k.shape, 1, cover.shape[-1])).squeeze(2).to(weights.dtype)
    return ((c * weights[:, None, :]).sum(-1) / weights.sum(-1, keepdim=True)).double().cpu()


def _references(cfg: InfoGatheringConfig, batch: _Batch, *, log=None) -> dict:
    """The ``centralised`` / ``independent`` rows (:mod:`torchcomm.centralised`) of ``batch``.

    A reference plans once with full knowledge: its reward is the same after every iteration
    (a flat row), its communication rate is not defined (``None``). With ``reference_check``
    the references are recomputed at twice the beam width (``convergence``: the reward
    change in points; converged when < 0.3).

    Returns:
        ``{"scenarios": {name: ScenarioResult dict}, "solo_fraction": [E][R] (independent's
        best solo values), "beam_width", "max_depth", "convergence": {...}}``.
    """
    from torchcomm import centralised as C

    # the paper protocol's trials share one world: plan it once and repeat the rows
    one = batch.shared
    E = 1 if one else batch.E
    roots, budget, weights = batch.roots[:E], batch.budget[:E], batch.weights[:E]
    out = {"scenarios": {}, "beam_width": cfg.reference_beam_width, "max_depth": cfg.depth}
    fns = {"centralised": C.centralised, "independent": C.independent}
    conv = {}
    I = cfg.iterations
    idx = [n - 1 for n in cfg.count_iterations]
    R = cfg.robots
    for name in cfg.references:
        t = time.perf_counter()
        plan = fns[name](batch.graph, roots, budget, weights, beam_width=cfg.reference_beam_width, max_depth=cfg.depth)
        dt = time.perf_counter() - t
        pct = (100 * plan.reward.double().cpu()).expand(batch.E) if one else 100 * plan.reward.double().cpu()
        if cfg.reference_check:
            t2 = time.perf_counter()
            p2 = fns[name](batch.graph, roots, budget, weights, beam_width=2 * cfg.reference_beam_width,
                           max_depth=cfg.depth)
            d = 100 * (p2.reward.double().cpu() - plan.reward.double().cpu())
            conv[name] = {"beam_width_2x": 2 * cfg.reference_beam_width, "mean_change_points": float(d.mean()),
                          "max_abs_change_points": float(d.abs().max()),
                          "reward_percent_2x_mean": float(100 * p2.reward.double().mean()),
                          "converged": bool(abs(float(d.mean())) < 0.3), "time_s": time.perf_counter() - t2}
        if name == "independent":
            so = plan.solo.double().cpu()
            out["solo_fraction"] = (so.expand(batch.E, -1) if one else so).tolist()
        ex = plan.paths[0 if one else cfg.example_trial].cpu()
        off = batch.offset[cfg.example_trial]
        ex = torch.where(ex >= 0, ex - off, ex)
        m, sd = float(pct.mean()), float(pct.std()) if batch.E > 1 else 0.0
        zeros = [[0.0] * R for _ in range(R)]
        out["scenarios"][name] = dataclasses.asdict(ScenarioResult(
            name=name, theta=None, comm_rate=None,
            reward_percent_mean=[m] * len(idx), reward_percent_std=[sd] * len(idx),
            reward_percent_curve_mean=[m] * I, reward_percent_curve_std=[sd] * I,
            request_rates=zeros, delivered_rates=zeros, requests_per_iteration=[0.0] * I,
            request_rates_by_trial=[zeros] * batch.E, reward_percent_final_by_trial=pct.tolist(),
            reward_percent_by_trial=[pct.tolist()] * len(idx),
            example_paths=[[v for v in p if v >= 0] for p in ex.tolist()],
            time_s={"run_s": dt, "search_s": 0.0, "select_update_s": 0.0, "planner_s": 0.0}))
        if log is not None:
            log(f"{name}: {m:.1f}% (beam width {cfg.reference_beam_width}) in {dt:.1f} s"
                + (f"; 2x beam: {conv[name]['mean_change_points']:+.2f} points" if name in conv else ""))
    out["convergence"] = conv
    return out


def _scenario_result(cfg, name, theta, reward, res, planner, timing, batch=None) -> ScenarioResult:
    pct = 100 * reward.double().cpu()  # [I, E]
    I, E = pct.shape
    std = pct.std(1) if E > 1 else torch.zeros(I, dtype=torch.float64)
    idx = [n - 1 for n in cfg.count_iterations]
    req = res.requests.double().cpu()
    dl = res.delivered.double().cpu()
    plans = planner.plans(res.final.q)[cfg.example_trial]
    if batch is not None:
        off = batch.offset[cfg.example_trial]
    else:
        off = cfg.example_trial * (planner.graph.succ.shape[0] // planner.E)
    plans = torch.where(plans >= 0, plans - off, plans)
    return ScenarioResult(
        name=name, theta=None if theta is None else float(theta),
        comm_rate=float(res.comm_rate),
        reward_percent_mean=pct.mean(1)[idx].tolist(), reward_percent_std=std[idx].tolist(),
        reward_percent_curve_mean=pct.mean(1).tolist(), reward_percent_curve_std=std.tolist(),
        request_rates=req.mean((0, 1)).tolist(), delivered_rates=dl.mean((0, 1)).tolist(),
        requests_per_iteration=req.sum((-1, -2)).mean(1).tolist(),
        request_rates_by_trial=req.mean(0).tolist(),
        reward_percent_final_by_trial=pct[-1].tolist(),
        reward_percent_by_trial=pct[idx].tolist(),
        example_paths=[[v for v in p if v >= 0] for p in plans.tolist()],
        time_s=timing)


def _corr(x: torch.Tensor, y: torch.Tensor) -> dict:
    x, y = x.double().flatten(), y.double().flatten()
    if x.numel() < 3 or float(x.std()) == 0 or float(y.std()) == 0:
        return {"pearson": None, "spearman": None, "n": int(x.numel())}

    def rank(v):
        return v.argsort().argsort().double()

    pear = float(torch.corrcoef(torch.stack([x, y]))[0, 1])
    spear = float(torch.corrcoef(torch.stack([rank(x), rank(y)]))[0, 1])
    return {"pearson": pear, "spearman": spear, "n": int(x.numel())}


def _ratio(a: list, b: list) -> dict:
    """Mean and SE over trials of the per-trial ratio ``a / b`` (trials with ``b = 0`` skipped)."""
    x = torch.tensor(a, dtype=torch.float64)
    y = torch.tensor(b, dtype=torch.float64)
    ok = y > 0
    r = x[ok] / y[ok]
    n = int(r.numel())
    return {"mean": float(r.mean()) if n else None,
            "se": float(r.std() / math.sqrt(n)) if n > 1 else 0.0, "n": n}


def _strength(cfg, scen: dict, solo=None, reference_solo=None) -> dict:
    """The issue #8 strength measures of the Dec-MCTS team against the references."""
    out = {}
    if "centralised" in scen and "independent" in scen:
        c = torch.tensor(scen["centralised"].reward_percent_final_by_trial, dtype=torch.float64)
        i = torch.tensor(scen["independent"].reward_percent_final_by_trial, dtype=torch.float64)
        out["coordination_potential_points"] = {"mean": float((c - i).mean()),
                                                "centralised": float(c.mean()), "independent": float(i.mean())}
    if "centralised" in scen:
        for s in cfg.policies:
            if s in scen:
                r = _ratio(scen[s].reward_percent_final_by_trial, scen["centralised"].reward_percent_final_by_trial)
                out[f"{s}_over_centralised"] = r
        if "all-to-all_over_centralised" in out:
            r = out["all-to-all_over_centralised"]
            out["all_to_all_target"] = {"ratio": r["mean"], "target": 0.97,
                                        "holds": r["mean"] is not None and r["mean"] >= 0.97}
    if solo and reference_solo is not None:
        ref = torch.tensor(reference_solo, dtype=torch.float64)  # [E, R]
        for s, v in solo.items():
            x = torch.tensor(v, dtype=torch.float64)
            ok = ref > 0
            r = x[ok] / ref[ok]
            out[f"{s}_solo_ratio"] = {"mean": float(r.mean()), "min": float(r.min()), "n": int(r.numel())}
        if "none" in solo:
            r = out["none_solo_ratio"]["mean"]
            out["none_solo_target"] = {"ratio": r, "target": 0.95, "holds": r >= 0.95}
    if "all-to-all" in scen and len(cfg.counts) > 1:
        by = torch.tensor(scen["all-to-all"].reward_percent_by_trial, dtype=torch.float64)  # [counts, E]
        d = by[-1] - by[0]
        E = d.numel()
        se = float(d.std() / math.sqrt(E)) if E > 1 else 0.0
        out["all_to_all_curve_rises"] = {"first_count": cfg.counts[0], "first_percent": float(by[0].mean()),
                                         "final_percent": float(by[-1].mean()), "rise_points": float(d.mean()),
                                         "rise_se": se, "holds": float(d.mean()) > max(1.0, 3 * se)}
    return out


def compute_claims(cfg, scen: dict, overlap: torch.Tensor, *, solo=None, reference_solo=None) -> dict:
    """The DESIGN §3 B claims, each with its numbers and a true/false verdict.

    The comparisons among policies use the five communication scenarios only; the references
    enter the ``strength`` measures (``solo``: ``{scenario: [E][R]}`` fraction each robot's
    plan covers alone; ``reference_solo``: ``[E][R]`` each robot's best solo path).
    """
    out = {"final_reward_percent": {k: v.reward_percent_mean[-1] for k, v in scen.items()}}
    out["strength"] = _strength(cfg, scen, solo, reference_solo)
    scen = {k: v for k, v in scen.items() if k in SCENARIOS}
    fin = {k: v.reward_percent_mean[-1] for k, v in scen.items()}
    if len(fin) > 1:
        out["all_to_all_best"] = {"holds": "all-to-all" in fin and fin["all-to-all"] >= max(fin.values())}
        out["none_worst"] = {"holds": "none" in fin and fin["none"] <= min(fin.values())}
    if "planned" in fin and "all-to-all" in fin:
        gap = fin["all-to-all"] - fin["planned"]
        out["planned_near_all_to_all"] = {"gap_points": gap, "planned_rate": scen["planned"].comm_rate,
                                          "holds": gap <= 3.0}
    if "planned" in fin and "random" in fin:
        out["planned_above_random"] = {"diff_points": fin["planned"] - fin["random"],
                                       "planned_rate": scen["planned"].comm_rate, "random_rate": scen["random"].comm_rate,
                                       "holds": fin["planned"] > fin["random"]}
    if "planned" in fin and "greedy" in fin:
        out["horizon_ge_greedy"] = {"diff_points": fin["planned"] - fin["greedy"], "holds": fin["planned"] >= fin["greedy"]}
    # paired differences (same worlds, same search draws): mean and standard error per count
    paired = {}
    for a, b in (("all-to-all", "planned"), ("planned", "random"), ("planned", "greedy"), ("greedy", "random"),
                 ("random", "none"), ("planned", "none"), ("all-to-all", "random")):
        if a in scen and b in scen:
            d = (torch.tensor(scen[a].reward_percent_by_trial, dtype=torch.float64)
                 - torch.tensor(scen[b].reward_percent_by_trial, dtype=torch.float64))  # [counts, E]
            E = d.shape[1]
            se = d.std(1) / math.sqrt(E) if E > 1 else torch.zeros(d.shape[0], dtype=torch.float64)
            paired[f"{a} - {b}"] = {"mean": d.mean(1).tolist(), "se": se.tolist()}
    out["paired_differences_points"] = paired
    R = overlap.shape[-1]
    off = ~torch.eye(R, dtype=torch.bool)
    for name in ("planned", "greedy", "random"):
        if name not in scen:
            continue
        rq = torch.tensor(scen[name].request_rates_by_trial, dtype=torch.float64)  # [E, R, R]
        pair = _corr(overlap[:, off], rq[:, off])
        ov_mean = (overlap * off).sum(-1) / (R - 1)  # [E, R] mean overlap of robot j with the others
        asked = (rq * off).sum(-2) / (R - 1)  # [E, R] how often robot j is asked
        iso = ov_mean.argmin(-1)
        asked_iso = asked.gather(1, iso[:, None]).squeeze(1)
        I = len(scen[name].requests_per_iteration)
        rpi = scen[name].requests_per_iteration
        h = max(1, I // 2)
        early, late = sum(rpi[1:h]) / max(1, len(rpi[1:h])), sum(rpi[h:]) / max(1, len(rpi[h:]))
        out[f"{name}_overlap_vs_requests"] = {
            "pair_corr": pair, "asked_corr": _corr(ov_mean, asked),
            "asked_rate_most_isolated": float(asked_iso.mean()), "asked_rate_mean": float(asked.mean()),
            "holds": bool(pair["pearson"] is not None and pair["pearson"] > 0 and float(asked_iso.mean()) < float(asked.mean())),
        }
        out[f"{name}_more_requests_early"] = {
            "requests_per_iteration_first_half_excl_iteration0": early, "requests_per_iteration_second_half": late,
            "holds": early > late}
    # issue #9: calibration of σ at the delivered replies, and horizon T vs greedy's first actions
    for name in ("planned", "greedy"):
        sc = getattr(scen.get(name), "sigma_calibration", None)
        if not sc:
            continue
        z, cov = sc.get("z_std"), sc.get("coverage_1sigma")
        out[f"{name}_sigma_calibrated"] = {
            "z_std": z, "coverage_1sigma": cov, "z_rms": sc.get("z_rms"), "n": sc.get("n"),
            "share_sigma0": sc.get("share_sigma0"), "share_sigma0_e_nonzero": sc.get("share_sigma0_e_nonzero"),
            "targets": {"z_std": list(CALIBRATION_TARGETS["z_std"]),
                        "coverage_1sigma": list(CALIBRATION_TARGETS["coverage_1sigma"])},
            "holds": bool(z is not None and cov is not None and _within(z, CALIBRATION_TARGETS["z_std"])
                          and _within(cov, CALIBRATION_TARGETS["coverage_1sigma"]))}
        fa = sc.get("first_action") or {}
        if name == "planned" and fa.get("rate") is not None:
            out["planned_first_action_differs_from_greedy"] = {
                **fa, "target": FIRST_ACTION_TARGET, "holds": fa["rate"] >= FIRST_ACTION_TARGET}
    return out


#: Issue #9's calibration targets for the planned scenario: ``z_std`` and ``coverage_1sigma`` ranges.
CALIBRATION_TARGETS = {"z_std": (0.8, 1.25), "coverage_1sigma": (0.6, 0.76)}
#: Issue #9: the horizon DP's first action should differ from greedy's on at least this share.
FIRST_ACTION_TARGET = 0.05


def _within(x, lohi) -> bool:
    return lohi[0] <= x <= lohi[1]


def run_info_gathering(cfg: InfoGatheringConfig | None = None, out=None, progress=None, *,
                       run_name: str | None = None, log=None) -> InfoGatheringResults:
    """Run the information-gathering experiment; write the run folder if ``out`` is given.

    A killed run resumes: finished calibrations, references and scenarios are kept in
    ``out/partial`` as checksummed records (:mod:`torchcomm.experiment.runtime`) and are not
    redone. The folder is locked while the run holds it; a folder of another experiment or
    config is refused before anything is written; an edited, truncated or foreign record, or
    a damaged cached world, raises an error naming the file; ``results.json`` is written last.

    Args:
        cfg: the config (default: the full experiment).
        out: run folder (``config.json``, ``results.json``, ``results.md``, PNGs, ``tb/``).
        progress: ``None`` (tqdm on a TTY), ``True``/``False``, or a tqdm-like object.
        run_name: override the generated run name.
        log: optional ``print``-like callable for progress lines.

    Returns:
        :class:`InfoGatheringResults` (the same numbers as ``out/results.json``).
    """
    cfg = cfg or InfoGatheringConfig()
    if not isinstance(cfg, InfoGatheringConfig):
        raise ConfigError(f"cfg: expected an InfoGatheringConfig, got {type(cfg).__name__}")
    name = run_name or _config.run_name(EXPERIMENT, cfg.scenario, cfg)
    out = None if out is None else Path(out)
    # The shared run-folder runtime: a lock; a folder of another experiment or config refused
    # before anything is written; config.json first, results.json last; checksummed
    # checkpoint records (an edited, truncated or foreign one is an error naming the file).
    with open_run(out, EXPERIMENT, cfg, run_name=name) as run:
        results, worlds = _run_all(cfg, name, out, run, progress, log)
        if out is not None:
            write_outputs(results, out, worlds=worlds)
    return results


def _run_all(cfg: InfoGatheringConfig, name: str, out, run, progress, log):
    """The body of :func:`run_info_gathering` inside its open run folder ``run``."""
    cache = (out / "worlds") if (out is not None and cfg.cache_worlds) else None
    t_start = time.perf_counter()
    timing = {"worlds_s": 0.0, "calibration_s": {}, "scenarios_s": {}}
    dtype, dev = getattr(torch, cfg.dtype), torch.device(cfg.device)
    load_partial, save_partial = run.read_record, run.write_record

    t = time.perf_counter()
    eval_seeds = cfg.world_seeds()
    worlds = _worlds(cfg, eval_seeds, cache)
    timing["worlds_s"] += time.perf_counter() - t
    calib_seeds = cfg.calibration_seeds()
    # paper: the same environment, planner seeds seed + 50000 + round (evaluation: seed + 1)
    assert cfg.protocol == "paper" or not set(calib_seeds) & set(eval_seeds)
    need_cal = [s for s in ("planned", "greedy") if s in cfg.scenarios and getattr(cfg, f"{s}_theta") is None]
    n_runs = len(cfg.policies) + len(need_cal) * (cfg.calibration_rounds + 1)
    bar, owned = _progress(progress, total=cfg.iterations * n_runs)
    calibration, scen, solo = {}, {}, {}
    references = {}
    try:
        if need_cal:
            t = time.perf_counter()
            cal_worlds = _worlds(cfg, calib_seeds, cache)
            timing["worlds_s"] += time.perf_counter() - t
            for s in need_cal:
                got = load_partial(f"calibration_{s}")
                if got is None:
                    if bar is not None and hasattr(bar, "set_description"):
                        bar.set_description(f"{EXPERIMENT} calibrate {s}")
                    got = calibrate(cfg, s, cal_worlds, bar=bar, log=log)
                    save_partial(f"calibration_{s}", got)
                elif bar is not None:
                    bar.update(cfg.iterations * (cfg.calibration_rounds + 1))
                calibration[s] = got
                timing["calibration_s"][s] = got["time_s"]
        batch = _Batch(worlds, 1, dtype, dev, trials=cfg.trials if cfg.protocol == "paper" else None)
        if cfg.references:
            got = load_partial("references")
            if got is None:
                if bar is not None and hasattr(bar, "set_description"):
                    bar.set_description(f"{EXPERIMENT} references")
                got = _references(cfg, batch, log=log)
                save_partial("references", got)
            references = got
            for s in cfg.references:
                scen[s] = ScenarioResult.from_dict(got["scenarios"][s])
                timing["scenarios_s"][s] = scen[s].time_s
        for k, s in enumerate(SCENARIOS):
            if s not in cfg.scenarios:
                continue
            got = load_partial(f"scenario_{s}")
            if got is not None and ("plan_solo_fraction" not in got
                                    or (s in ("planned", "greedy") and not got.get("sigma_calibration"))):
                got = None  # a record of an older version: redo it
            if got is None:
                theta = None
                if s in ("planned", "greedy"):
                    theta = getattr(cfg, f"{s}_theta")
                    theta = calibration[s]["theta"] if theta is None else theta
                if bar is not None and hasattr(bar, "set_description"):
                    bar.set_description(f"{EXPERIMENT} {s}")
                measured = {} if s in ("planned", "greedy") else None
                reward, res, planner, tm = _run(cfg, batch, s, theta, cfg.seed + 2 + k, bar=bar, measure=measured)
                got = dataclasses.asdict(_scenario_result(cfg, s, theta, reward, res, planner, tm, batch))
                if measured:
                    got["sigma_calibration"] = measured["sigma_calibration"]
                got["plan_solo_fraction"] = _plan_solo(planner, res.final.q, batch.weights).tolist()
                save_partial(f"scenario_{s}", got)
                if log is not None:
                    sc = got.get("sigma_calibration") or {}
                    extra = "" if not sc else (f"; σ calibration z_std {_fmt(sc.get('z_std'))} coverage "
                                               f"{_fmt(sc.get('coverage_1sigma'))} n {sc.get('n')}")
                    log(f"{s}: final {got['reward_percent_mean'][-1]:.1f}% rate {100 * got['comm_rate']:.1f}% "
                        f"in {tm['run_s']:.0f} s{extra}")
            elif bar is not None:
                bar.update(cfg.iterations)
            got = dict(got)
            solo[s] = got.pop("plan_solo_fraction")
            scen[s] = ScenarioResult.from_dict(got)
            timing["scenarios_s"][s] = scen[s].time_s
    finally:
        if owned and bar is not None:
            bar.close()
    for s in calibration:
        calibration[s]["evaluation_rate"] = scen[s].comm_rate
        calibration[s]["within_tolerance"] = abs(scen[s].comm_rate - cfg.target_rate) <= cfg.rate_tolerance
    t = time.perf_counter()
    overlap = reachable_overlap(worlds)
    if overlap.shape[0] != cfg.trials:  # paper protocol: every trial has the one world's overlaps
        overlap = overlap.expand(cfg.trials, -1, -1)
    timing["overlap_s"] = time.perf_counter() - t
    ref_solo = references.get("solo_fraction") if references else None
    claims = compute_claims(cfg, scen, overlap, solo=solo, reference_solo=ref_solo)
    if references:
        claims["references"] = {k: v for k, v in references.items() if k != "scenarios"}
    sc = timing["scenarios_s"].values()
    timing["breakdown_s"] = {
        "worlds": timing["worlds_s"],
        "calibration": sum(timing["calibration_s"].values()),
        "tree_search": sum(v["search_s"] for v in sc),
        "candidates_and_q_update": sum(v["select_update_s"] for v in sc),
        "comm_planner": sum(v["planner_s"] for v in sc),
        "scenario_runs": sum(v["run_s"] for v in sc),
        "references": sum(timing["scenarios_s"][s]["run_s"] for s in cfg.references),
    }
    timing["total_s"] = time.perf_counter() - t_start
    results = InfoGatheringResults(name, cfg, cfg.counts, cfg.count_iterations, scen, calibration,
                                   overlap.tolist(), claims, timing, _environment(cfg))
    return results, worlds


# ----------------------------------------------------------------------------- outputs


def plot_reward(results: InfoGatheringResults):
    """Reward (% of total) vs robot-iterations per scenario, mean ± std band."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5, 4.2), dpi=100)
    ax = fig.add_subplot()
    R = results.config.robots
    for s in ALL_SCENARIOS:
        if s not in results.scenarios:
            continue
        r = results.scenarios[s]
        x = [R * (n + 1) for n in range(len(r.reward_percent_curve_mean))]
        m = torch.tensor(r.reward_percent_curve_mean)
        sd = torch.tensor(r.reward_percent_curve_std)
        if s in REFERENCES:
            ax.plot(x, m, "--", color="k" if s == "centralised" else "0.5", lw=1, label=f"{s} (reference)")
            continue
        ax.plot(x, m, label=f"{s} ({100 * r.comm_rate:.0f}%)")
        ax.fill_between(x, m - sd, m + sd, alpha=0.12)
    ax.set_xlabel("robot-iterations (summed over the team)")
    ax.set_ylabel("reward collected (% of total)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_paths(results: InfoGatheringResults, world):
    """The example world with the team's final argmax paths, all-to-all vs none (those present)."""
    from matplotlib.figure import Figure

    from sims.info_world import plot_world

    names = [s for s in ("all-to-all", "none", "centralised") if s in results.scenarios] or list(results.scenarios)[:1]
    fig = Figure(figsize=(6.5 * len(names), 6.5), dpi=90)
    for k, s in enumerate(names):
        ax = fig.add_subplot(1, len(names), k + 1)
        r = results.scenarios[s]
        plot_world(world, r.example_paths, ax=ax,
                   title=f"{s}: {r.reward_percent_final_by_trial[results.config.example_trial]:.1f}% collected")
    fig.tight_layout()
    return fig


def write_outputs(results: InfoGatheringResults, out, *, worlds=None, tensorboard: bool = True,
                  figures: bool = True) -> Path:
    """Write ``config.json``, ``results.json``, ``results.md``, ``reward.png``, ``paths.png``,
    ``requests_<scenario>.png``, ``calibration.png`` (σ calibration of planned / greedy) and
    TensorBoard runs ``tb/<scenario>/`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = results.config
    if not (out / "config.json").exists():  # a run folder has it from the start
        _config.save_config(cfg, out / "config.json", experiment=EXPERIMENT, run_name=results.run_name)
    (out / "results.json").unlink(missing_ok=True)  # written last: a folder without it is unfinished
    md = [f"# {results.run_name}", "", "Reward collected (% of total, mean ± std over "
          f"{cfg.trials} trials) after each count of robot-iterations.", "", results.table(), ""]
    cal = _calibrations(results)
    if cal:
        md += [f"Calibration of σ at the delivered replies (belief `{cfg.belief}`; targets: z_std in "
               f"{list(CALIBRATION_TARGETS['z_std'])}, coverage in {list(CALIBRATION_TARGETS['coverage_1sigma'])}).",
               "", calibration_table(results), ""]
    _log.write_text(out / "results.md", "\n".join(md))
    figs = {}
    if figures or tensorboard:
        figs["reward"] = plot_reward(results)
        if worlds is None:
            from sims.info_world import make_world

            worlds = {cfg.example_trial: make_world(cfg.world, cfg.seed + cfg.example_trial)}
        figs["paths"] = plot_paths(results, worlds[cfg.example_trial])
        for s, r in results.scenarios.items():
            if s != "none" and s not in REFERENCES:
                figs[f"requests_{s}"] = _log.matrix_figure(r.request_rates, fmt="{:.2f}",
                                                           title=f"{s}: request rate (requester x replier)")
        cal = _calibrations(results)
        if cal:
            figs["calibration"] = plot_calibration(
                cal, title=f"{results.run_name}: z = e / σ at delivered replies (belief {cfg.belief!r})")
    if figures:
        _log.write_figures(out, figs)
    if tensorboard:
        _write_tensorboard(results, out / "tb", figs)
    _log.write_json(out / "results.json", results.to_dict())
    return out


def _calibrations(results: InfoGatheringResults) -> dict:
    """``{scenario: sigma_calibration}`` of the scenarios that measured at least one reply."""
    return {s: r.sigma_calibration for s, r in results.scenarios.items()
            if getattr(r, "sigma_calibration", None) and r.sigma_calibration.get("n")}


def calibration_table(results: InfoGatheringResults, taus: int = 8) -> str:
    """Markdown: per measured scenario the calibration totals and ``z_std / coverage / n`` by τ."""
    cal = _calibrations(results)
    head = ("| scenario | z_std | z_rms | coverage | share σ=0 | σ=0, e≠0 | n | first action ≠ greedy | "
            + " | ".join(f"τ={t}" for t in range(1, taus + 1)) + " |")
    lines = [head, "|" + "---|" * (8 + taus)]
    for s, c in cal.items():
        bt = {b["tau"]: b for b in c["by_tau"]}
        fa = (c.get("first_action") or {}).get("rate")
        cells = ["—" if t not in bt else f"{_fmt(bt[t]['z_std'], '.2f')} / {_fmt(bt[t]['coverage_1sigma'], '.2f')} / "
                 f"{bt[t]['n']}" for t in range(1, taus + 1)]
        lines.append(f"| {s} | {_fmt(c['z_std'], '.2f')} | {_fmt(c['z_rms'], '.2f')} | {_fmt(c['coverage_1sigma'], '.2f')} | "
                     f"{_fmt(c['share_sigma0'], '.3f')} | {_fmt(c['share_sigma0_e_nonzero'], '.3f')} | {c['n']} | "
                     f"{'—' if fa is None else format(fa, '.2%')} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _write_tensorboard(results: InfoGatheringResults, logdir: Path, figs: dict) -> None:
    cfg = results.config
    R = cfg.robots
    hp = _config.to_dict(cfg)
    for s, r in results.scenarios.items():
        w = _log.open_writer(logdir / s)
        try:
            for n, (m, sd) in enumerate(zip(r.reward_percent_curve_mean, r.reward_percent_curve_std)):
                w.add_scalar("reward/percent", m, R * (n + 1))
                w.add_scalar("reward/percent_std", sd, R * (n + 1))
                if r.comm_rate is not None:  # step = robot-iterations; perfect channel: delivered = requested
                    w.add_scalar("comm/rate", r.requests_per_iteration[n] / (R * (R - 1)), R * (n + 1))
            for i in range(R):
                for j in range(R):
                    if i != j and r.comm_rate is not None:
                        w.add_scalar(f"comm/requests/{i}_{j}", r.request_rates[i][j], 0)
            for k, v in r.time_s.items():
                w.add_scalar(f"time/{k}", v, 0)
            sc = getattr(r, "sigma_calibration", None)
            if sc and sc.get("n"):  # step 0: the totals; step tau: the staleness bins
                for k in ("z_std", "z_rms", "z_mean", "coverage_1sigma", "share_sigma0", "share_sigma0_e_nonzero"):
                    if sc.get(k) is not None:
                        w.add_scalar(f"calibration/{k}", sc[k], 0)
                w.add_scalar("calibration/n", sc["n"], 0)
                for b in sc["by_tau"]:
                    for k in ("z_std", "coverage_1sigma"):
                        if b.get(k) is not None:
                            w.add_scalar(f"calibration/{k}_by_tau", b[k], b["tau"])
                    w.add_scalar("calibration/n_by_tau", b["n"], b["tau"])
                fa = (sc.get("first_action") or {}).get("rate")
                if fa is not None:
                    w.add_scalar("calibration/first_action_differs_from_greedy", fa, 0)
            if f"requests_{s}" in figs:
                _log.log_figure(w, "requests/matrix", figs[f"requests_{s}"])
            metrics = {"reward/final_percent": r.reward_percent_mean[-1]}
            if r.comm_rate is not None:
                metrics["comm/rate_overall"] = r.comm_rate
            _log.log_hparams(w, {**hp, "policy": s, "theta": -1.0 if r.theta is None else r.theta,
                                 "run_name": results.run_name}, metrics)
        finally:
            w.close()
    if figs:
        w = _log.open_writer(logdir / "summary")
        try:
            for k in ("reward", "paths", "calibration"):
                if k in figs:
                    _log.log_figure(w, f"figures/{k}", figs[k])
        finally:
            w.close()
