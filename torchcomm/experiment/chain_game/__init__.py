"""The chain-game experiment (DESIGN §3 A) as a Python API, one package.

``R`` robots each pick one of ``A`` actions; every robot runs only the distribution update
(:func:`torchcomm.team.gradient_step`) against its copies of the others, and a
communication policy decides who asks whom for a fresh copy. The whole θ sweep
(``len(thetas) x trials`` teams) is **one** batched :func:`torchcomm.team.run_team` call
with a per-trial ``theta`` tensor ``[E, 1, 1]``; each reference policy (all-to-all,
random, none) is one more call on the same initial distributions.

Choices (config fields, written with every run):

- ``alpha = 0.5``, ``beta = BetaSchedule(1.0, 0.95, 0.05)``: with these all-to-all reaches
  ``E[g] = R - 1 = 3`` by iteration 100.
- ``noise_scale = 0.1``: std of the noise on the teammates' conditional utilities in the
  planner's beliefs; ``particles = 10``, ``horizon = 3``.
- ``init = "random"``: every robot's ``q0`` is drawn uniformly on the simplex from the seed,
  so trials differ (``"uniform"`` makes every all-to-all trial identical). The same ``q0``
  are used for every θ and every reference policy (common random numbers).
- Seeds: every random stream has its own seed ``subseed(seed, purpose)`` (a hash of both):
  ``"q0"`` draws ``q0``; ``"planned"`` drives the sweep's planner noise and channel; the
  reference's name its policy — so adding or removing a reference does not change the other
  rows, and runs with neighbouring base seeds (a sweep's ``--grid seed=0:8``) share no stream.
  A sweep chunk of trials ``o ..`` (``trial_offset = o``) holds the whole run's ``q0`` (rows
  ``o ..`` of the ``"q0"`` stream) and draws its planner and references from streams of its
  own (:func:`~torchcomm.experiment.runtime.batch_subseed`; offset 0 is the plain run).
- Channel perfect (every request answered), so request counts equal delivered counts.
- ``belief = "particles"`` (today's particle table); another value (e.g. ``"gaussian"``) is
  passed to the planner as ``belief=`` and only then.
- ``calibration = False``: with ``True`` the planned policy is wrapped in
  :class:`torchcomm.staleness.MeasuredPolicy` (no decision changes) and ``results.json`` gains
  ``sigma_calibration`` (``z = e / σ`` at every delivered reply, per θ and per staleness τ).
- ``calibrated = False``: with ``True`` the θ sweep runs
  :class:`torchcomm.staleness.CalibratedPlanner` (issue #9: noise scale fitted online per pair;
  the chain game has no candidate sets, so no change model and no prior apply) and is always
  measured; ``calibrated_variant = "calibrated_v1"`` picks the version by its name in
  :data:`torchcomm.staleness.CALIBRATED_VARIANTS` (``"calibrated"``: the second version).

Measured per θ and per reference policy (:class:`PolicyResult`): ``E_q[g]`` per iteration
(mean and sample std over trials), the communication rate ``delivered / (R (R-1) I)``
and relative to θ = 0, the ``R x R`` mean request counts per trial (requester rows,
replier columns), requests per iteration.


Modules, one job each (everything public is re-exported here):

- :mod:`~torchcomm.experiment.chain_game.config` — :class:`ChainGameConfig` (β schedule:
  the shared :class:`~torchcomm.experiment.beta.BetaConfig`).
- :mod:`~torchcomm.experiment.chain_game.run` — :func:`run_chain_game` in the shared run folder.
- :mod:`~torchcomm.experiment.chain_game.results` — :class:`PolicyResult`, :class:`ChainGameResults`.
- :mod:`~torchcomm.experiment.chain_game.merge` — :func:`merge_chain_game` (the sweep's chunks of a point).
- :mod:`~torchcomm.experiment.chain_game.claims` — :func:`claims` (DESIGN §3 A).
- :mod:`~torchcomm.experiment.chain_game.plots`, :mod:`~torchcomm.experiment.chain_game.report` —
  figures; the run-folder outputs (:func:`write_outputs`).
- :mod:`~torchcomm.experiment.chain_game.registration` — registers ``chain_game`` with
  :mod:`torchcomm.experiment.registry` on import (the sweep finds it there).

Example:
    >>> cfg = ChainGameConfig(trials=2, iterations=3, thetas=(0.0, 1e-2), references=("none",))
    >>> res = run_chain_game(cfg, progress=False)
    >>> [r.name for r in res.rows]
    ['planned_theta=0', 'planned_theta=0.01', 'none']
    >>> len(res.row(theta=0.0).utility_mean)
    3
"""

from torchcomm.experiment.chain_game.claims import first_reach, claims
from torchcomm.experiment.chain_game.config import (
    CHANNELS,
    DTYPES,
    EXPERIMENT,
    REFERENCES,
    BetaConfig,
    ChainGameConfig,
    subseed,
    theta_label,
)
from torchcomm.experiment.chain_game.merge import chain_name, merge_chain_game
from torchcomm.experiment.chain_game.plots import (
    row_label,
    pct_label,
    plot_calibration,
    plot_requests,
    plot_requests_per_iteration,
    plot_utility,
)
from torchcomm.experiment.chain_game.report import md_matrix, write_tensorboard, requests_markdown, write_outputs
from torchcomm.experiment.chain_game.results import ChainGameResults, PolicyResult
from torchcomm.experiment.chain_game.run import (
    calibration_summary,
    environment_info,
    planned_policy,
    progress_bar,
    rows_from,
    run_body,
    check_device,
    run_chain_game,
)
from torchcomm.experiment.chain_game import registration  # noqa: E402,F401  (registers "chain_game")

__all__ = [
    "EXPERIMENT",
    "REFERENCES",
    "CHANNELS",
    "DTYPES",
    "BetaConfig",
    "ChainGameConfig",
    "PolicyResult",
    "ChainGameResults",
    "run_chain_game",
    "write_outputs",
    "plot_utility",
    "plot_requests",
    "plot_requests_per_iteration",
    "plot_calibration",
    "requests_markdown",
    "claims",
    "check_device",
    "merge_chain_game",
    "chain_name",
    "subseed",
    "theta_label",
    "rows_from",
]
