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
stream). ``protocol="worlds"``: one generated world per trial (world ``t`` from
``subseed(seed, "world", t)``), a generalisation table.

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
trials disjoint from the evaluation: for the worlds protocol, worlds ``subseed(seed,
"calibration_world", c)``; for the paper protocol, ``C`` trials of the same environment whose
tree-search and policy streams (``subseed(seed, "calibration", name, "search")``,
``subseed(seed, "calibration", name, "round", r)``) are not the evaluation's. Each round evaluates ``G`` log-spaced θ strictly inside the current
bracket (one batched run), keeps the adjacent pair whose rates straddle the target, and the
final θ interpolates the rate linearly in ``log θ`` inside the last bracket; it is then
verified by one more run on the ``C`` calibration worlds (``verified_rate``). Within a round,
the ``G`` copies of a world share their tree-search random numbers (``share_draws``), so the
rates of neighbouring θ differ by their communication, not by search luck.

**Seeds** (the hashed sub-seeds of :mod:`torchcomm.experiment.runtime`, common random
numbers): evaluation world ``t`` is ``subseed(seed, "world", trial_offset + t)`` (paper: the
one world ``paper_seed``, the environment's identity); the tree searches of every scenario
use one stream ``batch_subseed(seed, "search")`` (so per-trial differences are paired); the
policy and channel of a scenario use ``batch_subseed(seed, "policy", name)``, keyed by its
name (adding a scenario moves no other); the calibrated beliefs' prior
``batch_subseed(seed, "prior")``; the calibration the streams above. A sweep chunk
(``trial_offset = o``) holds the whole run's worlds and θ calibration exactly; its batched
streams are its own (:func:`~torchcomm.experiment.runtime.batch_subseed`). Until commit
13fee86 the seeds were sums (``seed + t``, ``seed + 1``, ``seed + 2 + k``, ``seed + 50000 +
round``, ``seed + 100000 + c``, ``seed + 7``).


Modules, one job each (everything public, and the private names other code uses, is
re-exported here):

- :mod:`~torchcomm.experiment.info_gathering.config` — :class:`InfoGatheringConfig`, the
  scenarios, references, protocols, beliefs, :data:`TINY_WORLD`.
- :mod:`~torchcomm.experiment.info_gathering.worlds` — worlds (generated, cached), the trials'
  batch, :func:`reachable_overlap`, :func:`prior_cover`.
- :mod:`~torchcomm.experiment.info_gathering.policies` — a scenario's communication policy and
  its measuring wrappers; the Dec-MCTS search options.
- :mod:`~torchcomm.experiment.info_gathering.scenario` — one scenario over a batch (``run_scenario``),
  its rates and :class:`ScenarioResult`.
- :mod:`~torchcomm.experiment.info_gathering.calibration` — :func:`calibrate` (θ to the target rate).
- :mod:`~torchcomm.experiment.info_gathering.references` — the ``centralised`` / ``independent`` rows.
- :mod:`~torchcomm.experiment.info_gathering.own_view` — :func:`own_view_measures`: ``none``'s plans
  against the best path under each robot's own never-heard view (and that view's ceiling).
- :mod:`~torchcomm.experiment.info_gathering.claims` — :func:`compute_claims` and the targets.
- :mod:`~torchcomm.experiment.info_gathering.results` — :class:`ScenarioResult`,
  :class:`InfoGatheringResults`.
- :mod:`~torchcomm.experiment.info_gathering.merge` — :func:`merge_info_gathering` (the sweep's
  chunks of a point), :func:`ig_name`.
- :mod:`~torchcomm.experiment.info_gathering.run` — :func:`run_info_gathering` in the shared run folder.
- :mod:`~torchcomm.experiment.info_gathering.plots`, :mod:`~torchcomm.experiment.info_gathering.report` —
  figures; the run-folder outputs (:func:`write_outputs`, :func:`calibration_table`).
- :mod:`~torchcomm.experiment.info_gathering.registration` — registers ``info_gathering`` with
  :mod:`torchcomm.experiment.registry` on import (the sweep finds it there).

Example:
    >>> from sims.info_world import WorldConfig
    >>> cfg = InfoGatheringConfig(world=TINY_WORLD, trials=2, robot_iterations=8, report_every=4,
    ...                           sims_per_iteration=4, scenarios=("all-to-all", "none", "centralised"))
    >>> res = run_info_gathering(cfg, progress=False)
    >>> sorted(res.scenarios), res.counts
    (['all-to-all', 'centralised', 'none'], [4, 8])
"""

# the names the experiment's single module imported (importable from it before the split;
# ``DecMCTS`` is also the hook scripts/info_ablation.py sets, see scenario._planner_class)
from torchcomm.comm import make_policy  # noqa: E402,F401
from torchcomm.decmcts import (  # noqa: E402,F401
    CANDIDATES,
    REINIT,
    ROLLOUTS,
    DecMCTS,
    FirstContact,
    TrialCoverage,
    plan_reward,
    stack_graphs,
)
from torchcomm.experiment.config import ConfigError  # noqa: E402,F401
from torchcomm.experiment.records import read_file  # noqa: E402,F401
from torchcomm.experiment.runtime import open_run  # noqa: E402,F401
from torchcomm.mcts import Graph  # noqa: E402,F401
from torchcomm.staleness import (  # noqa: E402,F401
    CalibratedPlanner,
    MeasuredPolicy,
    calibration_record,
    plot_calibration,
    random_walk_cover,
)
from torchcomm.team import run_team  # noqa: E402,F401
from sims.info_world import WorldConfig  # noqa: E402,F401

from torchcomm.experiment.info_gathering.config import (  # noqa: E402
    ALL_SCENARIOS,
    BELIEFS,
    CALIBRATED_BELIEFS,
    CALIBRATED_VARIANTS,
    CALIBRATION_OFFSET,
    EXPERIMENT,
    PAPER_SEED,
    PAPER_WORLD,
    PROTOCOLS,
    REFERENCES,
    SCENARIOS,
    TINY_WORLD,
    BetaConfig,
    InfoGatheringConfig,
)
from torchcomm.experiment.info_gathering.results import InfoGatheringResults, ScenarioResult  # noqa: E402
from torchcomm.experiment.info_gathering.worlds import (  # noqa: E402
    TrialBatch,
    load_worlds,
    prior_cover,
    reachable_overlap,
)
from torchcomm.experiment.info_gathering.policies import (  # noqa: E402
    FirstActionProbe,
    TimedPolicy,
    make_scenario_policy,
    search_options,
)
from torchcomm.experiment.info_gathering.scenario import (  # noqa: E402
    plan_solo,
    run_scenario,
    scenario_result,
    trial_rates,
)
from torchcomm.experiment.info_gathering.calibration import calibrate  # noqa: E402
from torchcomm.experiment.info_gathering.references import run_references  # noqa: E402
from torchcomm.experiment.info_gathering.own_view import (  # noqa: E402
    OWN_VIEW_TARGET,
    own_view_measures,
    own_view_summary,
)
from torchcomm.experiment.info_gathering.claims import (  # noqa: E402
    CALIBRATION_TARGETS,
    FIRST_ACTION_TARGET,
    correlations,
    ratio_summary,
    strength_measures,
    within,
    compute_claims,
)
from torchcomm.experiment.info_gathering.plots import plot_paths, plot_reward  # noqa: E402
from torchcomm.experiment.info_gathering.report import (  # noqa: E402
    calibrations,
    fmt,
    write_tensorboard,
    calibration_table,
    write_outputs,
)
from torchcomm.experiment.info_gathering.run import (  # noqa: E402
    environment_info,
    progress_bar,
    run_all,
    run_info_gathering,
)
from torchcomm.experiment.info_gathering.merge import ig_name, merge_info_gathering  # noqa: E402
from torchcomm.experiment.info_gathering import registration  # noqa: E402,F401  (registers "info_gathering")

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
    "plot_reward",
    "plot_paths",
    "merge_info_gathering",
    "ig_name",
    "own_view_measures",
    "own_view_summary",
    "OWN_VIEW_TARGET",
]
