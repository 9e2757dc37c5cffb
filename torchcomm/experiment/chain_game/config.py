"""The chain game's config: :class:`ChainGameConfig` and the names it draws on.

Every field is written with every run (``config.json``); the defaults are the full DESIGN
§3 A sweep. The β schedule is the shared :class:`torchcomm.experiment.beta.BetaConfig`
(``beta.beta0``, ``beta.gamma``, ``beta.beta_min``).

Example:
    >>> cfg = ChainGameConfig(trials=3, thetas=(0.0, 1e-3))
    >>> cfg.scenario, cfg.beta
    ('R4A4', BetaConfig(beta0=1.0, gamma=0.95, beta_min=0.05))
    >>> ChainGameConfig(thetas=(1e-3, 1e-3))
    Traceback (most recent call last):
    ...
    torchcomm.experiment.config.ConfigError: thetas: expected distinct values, got (0.001, 0.001)
"""

from __future__ import annotations

import dataclasses
import math

import torch

from torchcomm.experiment.beta import BetaConfig
from torchcomm.experiment.comm_config import CommPlannerConfig
from torchcomm.experiment.config import added_field
from torchcomm.experiment.config import require as _require
from torchcomm.experiment.runtime import subseed

__all__ = ["EXPERIMENT", "REFERENCES", "CHANNELS", "DTYPES", "BUDGET_SHARES", "BetaConfig", "ChainGameConfig", "subseed",
           "theta_label"]

EXPERIMENT = "chain_game"
#: Reference policies, in the order their seeds are assigned.
REFERENCES = ("all-to-all", "random", "none")
CHANNELS = ("perfect", "bernoulli", "none")
DTYPES = {"float32": torch.float32, "float64": torch.float64}
#: The default sweep of a budget variant: request shares (1 = ask whenever σ > 0, the role of θ = 0;
#: 0.2 = the random reference's traffic; 0.125 = a 75% cut of share 1's traffic on the 4-robot chain).
BUDGET_SHARES = (1.0, 0.5, 0.3, 0.2, 0.125, 0.1, 0.05)


@dataclasses.dataclass(frozen=True)
class ChainGameConfig(CommPlannerConfig):
    """Config of the chain-game experiment (defaults: the full DESIGN §3 A sweep).

    ``horizon``, ``particles``, ``alpha``, ``noise_scale`` and ``beta`` are the comm-planner
    fields of :class:`~torchcomm.experiment.comm_config.CommPlannerConfig` (inherited, at its
    defaults: those of this experiment).

    Attributes:
        robots: ``R``.
        actions: ``A`` (= ``K``).
        iterations: planning iterations per trial.
        trials: trials per θ (and per reference policy).
        seed: base seed (see the module docstring for how it is split).
        thetas: the swept uncertainty bounds θ of ``planned(horizon, θ)``.
        horizon: ``T`` of the planner.
        particles: ``P`` particles per belief / noisy node.
        alpha: step size of the distribution update.
        noise_scale: std of the belief noise on conditional utilities.
        beta: temperature schedule.
        init: initial distributions, ``"random"`` (uniform on the simplex) or ``"uniform"``.
        references: reference policies run beside the sweep (subset of :data:`REFERENCES`).
        random_p: request probability of the ``random`` reference.
        channel: ``"perfect"``, ``"bernoulli"`` (loss ``channel_loss``) or ``"none"``.
        channel_loss: loss probability of the Bernoulli channel.
        report_theta: the θ whose request matrix heads ``requests.md`` / ``requests.png``
            (the nearest swept θ is used).
        belief: ``"particles"`` (today's) or another belief of the planner (passed as ``belief=``).
        calibration: measure the calibration of σ (``sigma_calibration`` in results.json).
        calibrated: run :class:`torchcomm.staleness.CalibratedPlanner` instead of today's planner.
        calibrated_variant: which version of it (with ``calibrated``): a name of
            :data:`torchcomm.staleness.CALIBRATED_VARIANTS` — ``"calibrated_v1"`` (the first
            version, default), ``"calibrated"`` (the second) or one of its ablations. The chain
            game has no candidate sets and no never-heard teammates, so only the noise fit
            (``noise_fit``, ``fit_noise``) and ``forget`` act here: ``calibrated``,
            ``calibrated_no_change``, ``calibrated_no_prior``, ``calibrated_no_prior_scale`` and
            ``calibrated_hazard`` run the same planner; ``calibrated_first_contact`` is refused
            (the rule belongs to the information-gathering experiment).
            A **budget variant** (a row with ``budget_share``: ``calibrated_budget``,
            ``particles_budget``, ``calibrated_budget_first_contact``, ...) asks a fixed share of its
            teammates per iteration instead of "where σ > θ", so θ means nothing to it: its sweep runs
            over ``budget_shares`` instead of ``thetas`` (rows ``planned_share=<s>``, ``theta`` None,
            ``share`` s; the report row is the share nearest ``random_p``, the random reference's
            traffic). Every chain-game copy starts at the true ``q0`` (no never-heard teammate), so
            the never-heard keywords ``unheard_sigma`` / ``unheard_floor`` are dropped there (for
            every variant, θ-rule rows such as ``particles_floor`` too): the ``_first_contact`` /
            ``_floor`` budget rows run as their base row (tested). A
            front-loaded row's ``budget_iterations`` is this config's ``iterations``.
        budget_shares: the request shares of a budget variant's sweep, each in ``(0, 1]``
            (``b = share · (R - 1)`` requests per requester per iteration; 1 = ask every teammate
            whose σ is positive, the role of θ = 0). Only with a budget variant.
        paired: also record what the paired claims need (``docs/belief_calibration.md`` §12):
            every row's per-trial utility curves (``utility_trials`` ``[I][E]``) and, per planned
            row, how often the horizon-``T`` first action differs from the one-step rule's
            (``first_action``). Changes no decision and no random draw.
        device: torch device of the batch (``"cpu"``, ``"cuda"``).
        dtype: ``"float32"`` or ``"float64"``.
        trial_offset: the index of this run's first trial in a larger run (a sweep chunk of
            trials ``trial_offset .. trial_offset + trials - 1``; 0: a plain run). The chunk's
            ``q0`` are exactly the larger run's (rows ``trial_offset ..`` of the ``"q0"``
            stream); its planner and reference streams, drawn for the whole batch, are its own
            (:func:`~torchcomm.experiment.runtime.batch_subseed`). Part of the config's identity
            only when not 0 (:func:`~torchcomm.experiment.config.added_field`).
    """

    robots: int = 4
    actions: int = 4
    iterations: int = 100
    trials: int = 100
    seed: int = 0
    thetas: tuple[float, ...] = (0.0, 1e-4, 3e-4, 1e-3, 3e-3, 5e-3, 7e-3, 1e-2, 3e-2, 1e-1)
    init: str = "random"
    references: tuple[str, ...] = REFERENCES
    random_p: float = 0.2
    channel: str = "perfect"
    channel_loss: float = 0.0
    report_theta: float = 1e-3
    belief: str = "particles"
    calibration: bool = False
    calibrated: bool = False
    calibrated_variant: str = "calibrated_v1"
    device: str = "cpu"
    dtype: str = "float64"  # theta = 0 means "any sigma > 0": float64 keeps sigma ~1e-12 near convergence
    trial_offset: int = added_field(0)
    budget_shares: tuple[float, ...] = added_field(BUDGET_SHARES)
    paired: bool = added_field(False)

    def __post_init__(self):
        self.check_comm()  # the shared comm-planner fields: horizon, particles, alpha, noise_scale, beta
        for name, lo in (("robots", 2), ("actions", 1), ("iterations", 1), ("trials", 1)):
            v = getattr(self, name)
            _require(isinstance(v, int) and not isinstance(v, bool) and v >= lo,
                  f"{name}: expected an int >= {lo}, got {v!r}")
        _require(isinstance(self.seed, int) and self.seed >= 0, f"seed: expected an int >= 0, got {self.seed!r}")
        _require(isinstance(self.trial_offset, int) and not isinstance(self.trial_offset, bool) and self.trial_offset >= 0,
                 f"trial_offset: expected an int >= 0, got {self.trial_offset!r}")
        _require(all(isinstance(t, (int, float)) and not math.isnan(t) and t >= 0 for t in self.thetas),
              f"thetas: expected numbers >= 0, got {self.thetas!r}")
        _require(len(set(self.thetas)) == len(self.thetas), f"thetas: expected distinct values, got {self.thetas!r}")
        from sims.chain import INITS

        _require(self.init in INITS, f"init: expected one of {INITS}, got {self.init!r}")
        bad = [r for r in self.references if r not in REFERENCES]
        _require(not bad, f"references: expected a subset of {REFERENCES}, got {self.references!r}")
        _require(len(set(self.references)) == len(self.references), f"references: duplicates in {self.references!r}")
        _require(self.thetas or self.references, "thetas and references: expected at least one policy to run")
        _require(0 <= self.random_p <= 1, f"random_p: expected a probability in [0, 1], got {self.random_p!r}")
        _require(self.channel in CHANNELS, f"channel: expected one of {CHANNELS}, got {self.channel!r}")
        _require(0 <= self.channel_loss <= 1, f"channel_loss: expected a probability in [0, 1], got {self.channel_loss!r}")
        _require(self.report_theta >= 0, f"report_theta: expected >= 0, got {self.report_theta!r}")
        _require(isinstance(self.belief, str) and self.belief, f"belief: expected a belief name, got {self.belief!r}")
        _require(not (self.calibrated and self.belief != "particles"),
                 f"belief: the calibrated planner uses the particle table, got belief={self.belief!r} with calibrated=True")
        from torchcomm.staleness import CALIBRATED_VARIANTS

        variants = tuple(v for v in CALIBRATED_VARIANTS if v != "calibrated_first_contact")
        _require(self.calibrated_variant in variants,
                 f"calibrated_variant: expected one of {variants}, got {self.calibrated_variant!r}")
        _require(self.calibrated or self.calibrated_variant == "calibrated_v1",
                 f"calibrated_variant: a calibrated-planner version needs calibrated=True, got "
                 f"calibrated_variant={self.calibrated_variant!r} with calibrated=False")
        budget = self.budget_variant
        _require(all(isinstance(x, (int, float)) and not isinstance(x, bool) and 0 < x <= 1 for x in self.budget_shares)
                 and len(self.budget_shares) > 0 and len(set(self.budget_shares)) == len(self.budget_shares),
                 f"budget_shares: expected distinct numbers in (0, 1], got {self.budget_shares!r}")
        _require(budget or self.budget_shares == BUDGET_SHARES,
                 f"budget_shares: a share sweep needs a budget calibrated_variant, got "
                 f"calibrated_variant={self.calibrated_variant!r}")
        _require(isinstance(self.paired, bool), f"paired: expected a bool, got {self.paired!r}")
        _require(self.dtype in DTYPES, f"dtype: expected one of {tuple(DTYPES)}, got {self.dtype!r}")
        _require(isinstance(self.device, str) and self.device, f"device: expected a device string, got {self.device!r}")

    @property
    def budget_variant(self) -> bool:
        """Whether the sweep runs a per-step request budget (``calibrated_variant`` with ``budget_share``)."""
        from torchcomm.staleness import CALIBRATED_VARIANTS

        return self.calibrated and "budget_share" in CALIBRATED_VARIANTS.get(self.calibrated_variant, {})

    @property
    def scenario(self) -> str:
        """Short scenario label for run names, e.g. ``R4A4``."""
        return f"R{self.robots}A{self.actions}"


def theta_label(theta: float) -> str:
    """How a θ is written in row names (``planned_theta=0.001``) and tables."""
    return f"{theta:g}"
