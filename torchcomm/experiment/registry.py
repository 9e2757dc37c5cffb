"""The experiment registry: how the sweep (and any generic runner) finds an experiment by
name without importing any experiment itself.

An experiment registers itself from its own package with
``register(Experiment(name, ConfigClass, run, merge, ...))``, run when the package is
imported. A name ``x`` is looked up as the module ``torchcomm.experiment.x`` (an experiment
package: ``chain_game``, ``budget``), imported on first use, which registers ``x`` — so a new
experiment needs no edit here; :func:`experiments` lists the registered names and the
experiment packages found beside this module (``budget``, ``chain_game``, ``info_gathering``).
:data:`BUILTIN` names experiments whose registering module has another name: none today (kept
for an experiment that lives elsewhere).

Example:
    >>> "chain_game" in experiments()
    True
    >>> get_experiment("nope")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    torchcomm.experiment.errors.SweepError: unknown experiment 'nope' (known: budget, chain_game, info_gathering...)
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
from typing import Any, Callable, Mapping

from torchcomm.experiment import config as _config
from torchcomm.experiment.errors import SweepError

__all__ = ["SEED_STRIDE", "SEED_MODES", "BUILTIN", "Experiment", "register", "get_experiment", "experiments", "unregister"]

#: Seed step between the chunks of a point of a legacy experiment (``seeds="stride"``, a config
#: without ``trial_offset``): grids over ``seed`` use small steps, so a large step keeps every
#: chunk's generators apart from every other chunk's and point's. The built-in experiments
#: carry a trial offset instead (``seeds="offset"``).
SEED_STRIDE = 1_000_000

#: How the chunks of a sweep point are told apart (:attr:`Experiment.seeds`).
SEED_MODES = ("offset", "stride", "trials")

#: name -> module whose import registers that experiment, where it is not the package
#: ``torchcomm.experiment.<name>`` itself (imported on first use).
BUILTIN: dict = {}


@dataclasses.dataclass(frozen=True)
class Experiment:
    """How a generic runner drives one experiment.

    Attributes:
        name: registry name (``chain_game``).
        config_cls: the frozen config dataclass; needs integer ``seed`` and ``trials`` fields
            (``trials`` unless ``trials_of`` is given; a ``device`` field for ``--device``).
        run: ``cfg -> results``; ``results.to_dict()`` must be JSON-able and deterministic
            given ``cfg`` and the torch thread count (timing entries excepted).
        merge: ``(chunk result dicts in chunk order, their trial counts, point config) ->
            merged dict``; default :func:`torchcomm.experiment.stats.merge_stacked`.
        aliases: grid keys that stand for config keys (``{"theta": "thetas"}``).
        seed_stride: seed step between chunks of a point (legacy ``seeds="stride"`` only).
        seeds: how a chunk's trials are told apart. ``"offset"`` (the default when the config
            has a ``trial_offset`` field; every built-in experiment): chunk ``k`` keeps the
            point's ``seed`` and gets ``trial_offset`` = its first trial, so its per-trial
            streams (hashed sub-seeds keyed by the trial's index) are the whole run's and its
            batched streams its own (:func:`~torchcomm.experiment.runtime.batch_subseed`).
            Legacy, for configs without ``trial_offset``: ``"stride"`` — chunk ``k`` runs
            ``seed + k * seed_stride``; ``"trials"`` — chunk ``k`` runs ``seed + (trials of
            the chunks before it)``.
        chunk_config: optional ``(point config, trials, seed, first trial) -> chunk config``
            when more than ``trials`` and ``trial_offset`` (or ``seed``) change (fields that
            index trials, like the info-gathering ``example_trial``).
        summary_rows: optional ``merged dict -> [flat dict]`` for ``results.csv``.
        volatile: keys of a result dict that vary from run to run (wall times) and are left
            out of ``SweepResults.numbers``.
        trials_of: optional ``config -> trials`` for configs without a top-level ``trials``
            field (the budget experiment counts its environments' trials).
        splittable: ``False`` for experiments whose numbers span all trials of a run (paired
            differences, a calibration): a sweep then runs one chunk per point and refuses a
            ``chunk_trials`` below a point's trials.
    """

    name: str
    config_cls: type
    run: Callable[[Any], Any]
    merge: Callable[[list, list, Any], dict] | None = None
    aliases: Mapping[str, str] = dataclasses.field(default_factory=dict)
    seed_stride: int = SEED_STRIDE
    seeds: str | None = None
    chunk_config: Callable[[Any, int, int, int], Any] | None = None
    summary_rows: Callable[[dict], list] | None = None
    volatile: tuple = ("timing", "environment")
    trials_of: Callable[[Any], int] | None = None
    splittable: bool = True

    def __post_init__(self):
        keys = set(_config.flat_keys(self.config_cls))
        if self.seeds is None:
            object.__setattr__(self, "seeds", "offset" if "trial_offset" in keys else "stride")
        if self.seeds not in SEED_MODES:
            raise SweepError(f"experiment {self.name!r}: seeds: expected one of {SEED_MODES}, got {self.seeds!r}")
        if self.seeds == "offset" and "trial_offset" not in keys:
            raise SweepError(f"experiment {self.name!r}: seeds='offset' needs a trial_offset field in "
                             f"{self.config_cls.__name__}")
        if self.splittable and self.trials_of is not None and self.chunk_config is None:
            raise SweepError(f"experiment {self.name!r}: a splittable experiment with trials_of needs a chunk_config "
                             "(how a chunk's trials and seed are set)")
        need = ("seed",) if self.trials_of is not None else ("seed", "trials")
        missing = [k for k in need if k not in keys]
        if missing:
            raise SweepError(f"experiment {self.name!r}: config {self.config_cls.__name__} lacks the "
                             f"fields {missing} a sweep splits trials by")


_REGISTRY: dict = {}


def register(experiment: Experiment, *, replace: bool = False) -> Experiment:
    """Add an experiment to the registry; registering an equal experiment again is a no-op.

    Raises:
        SweepError: another experiment has that name (pass ``replace=True`` to overwrite).
    """
    if not isinstance(experiment, Experiment):
        raise SweepError(f"register: expected an Experiment, got {type(experiment).__name__}")
    old = _REGISTRY.get(experiment.name)
    if old is not None and old != experiment and not replace:
        raise SweepError(f"experiment {experiment.name!r} is already registered")
    _REGISTRY[experiment.name] = experiment
    return experiment


def unregister(name: str) -> None:
    """Remove ``name`` from the registry (a built-in comes back on its next use)."""
    _REGISTRY.pop(name, None)


def get_experiment(name: "str | Experiment") -> Experiment:
    """The registered experiment ``name`` (built-ins are imported on first use)."""
    if isinstance(name, Experiment):
        return name
    if not isinstance(name, str):
        raise SweepError(f"experiment: expected a name or an Experiment, got {name!r}")
    module = BUILTIN.get(name)
    if module is None and name not in _REGISTRY and name.isidentifier() and not name.startswith("_"):
        # an experiment module of this package that registers itself on import
        candidate = f"{__package__}.{name}"
        if importlib.util.find_spec(candidate) is not None:
            module = candidate
    if name not in _REGISTRY and module is not None:
        try:
            importlib.import_module(module)
        except ImportError as e:
            raise SweepError(f"experiment {name!r} is not available here: {e}") from None
        if name not in _REGISTRY:
            raise SweepError(f"experiment {name!r}: importing {module} did not register it "
                             f"(known: {', '.join(experiments())})")
    if name not in _REGISTRY:
        raise SweepError(f"unknown experiment {name!r} (known: {', '.join(experiments())})")
    return _REGISTRY[name]


def _packages() -> set:
    """Names of the experiment packages beside this module (subpackages of ``torchcomm.experiment``)."""
    import pkgutil

    here = importlib.import_module(__package__)
    return {m.name for m in pkgutil.iter_modules(here.__path__) if m.ispkg and not m.name.startswith("_")}


def experiments() -> list:
    """Names of the registered experiments, the built-in ones and the experiment packages, sorted."""
    return sorted(set(_REGISTRY) | set(BUILTIN) | _packages())
