"""Sweeps: a grid over config fields, split into chunks of trials, run locally or on Ray,
recorded chunk by chunk so that a killed sweep resumes where it stopped.

DESIGN §5 ("a killed sweep resumes without redoing or losing finished trials"; "sweeps scale
past one machine with Ray"). Any experiment plugs in as an :class:`Experiment`: its config
dataclass (with integer ``seed`` and ``trials`` fields), a run function ``cfg -> results``
(an object with ``to_dict()``) and a merge of chunk results.

**Plan.** ``--grid key=v1,v2 --grid seed=0:4`` is the cartesian product of the values (last
key fastest), each point the base config with ``key=value`` applied by
:func:`torchcomm.experiment.config.apply_overrides` (strict: unknown keys and wrong types are
errors). A list-valued field takes one value per point: ``--grid thetas=1e-4,1e-3`` gives
``thetas=(1e-4,)`` and ``thetas=(1e-3,)`` (JSON ``[[0, 1e-3], [1e-2]]`` for whole lists); the
chain game also accepts ``theta`` for ``thetas``. Every point of ``N`` trials is split into
chunks of ``chunk_trials`` (the last one smaller; ``None``: one chunk). Chunk ``k`` is the
point's config with ``trials = its size`` and ``seed = seed + k * seed_stride`` (chunk 0 keeps
the point's seed, so a one-chunk point *is* the plain run of its config).

**Merge.** The experiments draw all trials of a run from one generator (the chain game's
``q0`` and planner noise), so ``K`` chunks with their own seeds are ``K`` independent runs and
cannot equal one big run bit for bit. The merged result of a point is therefore *defined*
as the deterministic combination of its chunk results in chunk order (for the chain game:
trial-weighted means, pooled sample standard deviations, rates recomputed; see
:func:`merge_chain_game`). Each chunk is deterministic given its config and the torch thread
count (``threads``, fixed per chunk on every backend), the merge reads the chunk records
back from disk on every run (so a fresh and a resumed run merge the very same JSON), and
floats survive the JSON round trip exactly: the merged numbers are the same on every backend
and whether or not the sweep was interrupted. The information-gathering experiment seeds
world ``t`` with ``seed + t``, so its chunks take trial-range seeds (``seed + first trial``)
and evaluate exactly the big run's worlds (:func:`merge_info_gathering`).

**Records.** ``<out>/sweep.json`` (the plan and its hash) is written first; every finished
chunk is then written to ``<out>/chunks/p<point>_c<chunk>.json`` atomically (temp file +
rename) with the sweep's hash, the chunk's config hash and a SHA-1 of its result. A re-run
skips the recorded chunks. A record that does not parse, belongs to another sweep, has
another config or a wrong checksum is an error naming the file, never merged. ``<out>`` of
another sweep (or any non-empty folder that is not a sweep) is refused before anything is
written. At the end ``<out>/results.json`` (and ``results.csv``) hold the merged numbers.

Example:
    >>> import tempfile
    >>> from torchcomm.experiment.chain_game import ChainGameConfig
    >>> base = ChainGameConfig(trials=3, iterations=2, references=("none",))
    >>> plan = plan_sweep("chain_game", base, grid=[("theta", ["0", "1e-2"])], chunk_trials=2)
    >>> [(p.name, [(c.seed, c.trials) for c in p.chunks]) for p in plan.points]
    [('theta=0', [(0, 2), (1000000, 1)]), ('theta=1e-2', [(0, 2), (1000000, 1)])]
    >>> with tempfile.TemporaryDirectory() as d:
    ...     res = run_sweep(plan, d, progress=False, log=False)
    ...     again = run_sweep(plan, d, progress=False, log=False)  # everything recorded: nothing reruns
    >>> again.timing["chunks_run"], again.numbers() == res.numbers()
    (0, True)
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.config import ConfigError

__all__ = [
    "SweepError",
    "Experiment",
    "Chunk",
    "Point",
    "SweepPlan",
    "SweepResults",
    "BACKENDS",
    "register",
    "get_experiment",
    "experiments",
    "parse_grid",
    "plan_sweep",
    "run_sweep",
    "summary",
    "execute_chunk",
    "check_device",
    "merge_chain_game",
    "merge_info_gathering",
    "merge_stacked",
]

#: Version tag of the files this module writes; part of the sweep hash.
FORMAT = "torchcomm.sweep/1"
BACKENDS = ("local", "ray")
#: Default seed step between the chunks of a point: the chain game uses seeds ``seed ..
#: seed + 4`` inside one run, and grids over ``seed`` use small steps, so a large step keeps
#: every chunk's generators apart from every other chunk's and point's.
SEED_STRIDE = 1_000_000
_RECORD = re.compile(r"^p(\d{4,})_c(\d{4,})\.json$")
_RANGE = re.compile(r"^(-?\d+):(-?\d+)(?::(-?\d+))?$")
_IGNORED_NAMES = (".sweep.lock", ".ray")  # ours, inside the run folder


class SweepError(ValueError):
    """Bad sweep input, or a run folder / chunk record that does not belong to this sweep."""


# ----------------------------------------------------------------------------- registry


@dataclasses.dataclass(frozen=True)
class Experiment:
    """How the sweep runner drives one experiment.

    Attributes:
        name: registry name (``chain_game``).
        config_cls: the frozen config dataclass; needs integer ``seed`` and ``trials`` fields
            (and a ``device`` field for ``--device``).
        run: ``cfg -> results``; ``results.to_dict()`` must be JSON-able and deterministic
            given ``cfg`` and the torch thread count (timing entries excepted).
        merge: ``(chunk result dicts in chunk order, their trial counts, point config) ->
            merged dict``; default :func:`merge_stacked`.
        aliases: grid keys that stand for config keys (``{"theta": "thetas"}``).
        seed_stride: seed step between chunks of a point (``seeds="stride"``).
        seeds: ``"stride"`` — chunk ``k`` runs ``seed + k * seed_stride`` (for experiments
            that draw all trials from one generator); ``"trials"`` — chunk ``k`` runs
            ``seed + (trials of the chunks before it)``, for experiments whose trial ``t``
            is seeded ``seed + t`` (the chunks then hold exactly the big run's trials).
        chunk_config: optional ``(point config, trials, seed, first trial) -> chunk config``
            when more than ``trials`` and ``seed`` change (fields that index trials, like the
            info-gathering ``example_trial``).
        summary_rows: optional ``merged dict -> [flat dict]`` for ``results.csv``.
        volatile: keys of a result dict that vary from run to run (wall times) and are left
            out of :meth:`SweepResults.numbers`.
    """

    name: str
    config_cls: type
    run: Callable[[Any], Any]
    merge: Callable[[list, list, Any], dict] | None = None
    aliases: Mapping[str, str] = dataclasses.field(default_factory=dict)
    seed_stride: int = SEED_STRIDE
    seeds: str = "stride"
    chunk_config: Callable[[Any, int, int, int], Any] | None = None
    summary_rows: Callable[[dict], list] | None = None
    volatile: tuple = ("timing", "environment")

    def __post_init__(self):
        keys = set(_config.flat_keys(self.config_cls))
        if self.seeds not in ("stride", "trials"):
            raise SweepError(f"experiment {self.name!r}: seeds: expected 'stride' or 'trials', got {self.seeds!r}")
        missing = [k for k in ("seed", "trials") if k not in keys]
        if missing:
            raise SweepError(f"experiment {self.name!r}: config {self.config_cls.__name__} lacks the "
                             f"fields {missing} a sweep splits trials by")


_REGISTRY: dict = {}
_BUILTIN: dict = {}  # name -> factory, imported on first use


def register(experiment: Experiment, *, replace: bool = False) -> Experiment:
    """Add an experiment to the registry (``replace=True`` to overwrite a name)."""
    if experiment.name in _REGISTRY and not replace:
        raise SweepError(f"experiment {experiment.name!r} is already registered")
    _REGISTRY[experiment.name] = experiment
    return experiment


def get_experiment(name: str | Experiment) -> Experiment:
    """The registered experiment ``name`` (built-ins are imported on first use)."""
    if isinstance(name, Experiment):
        return name
    if name not in _REGISTRY and name in _BUILTIN:
        try:
            _REGISTRY[name] = _BUILTIN[name]()
        except ImportError as e:
            raise SweepError(f"experiment {name!r} is not available here: {e}") from None
    if name not in _REGISTRY:
        raise SweepError(f"unknown experiment {name!r} (known: {', '.join(experiments())})")
    return _REGISTRY[name]


def experiments() -> list:
    """Names of the registered and built-in experiments, sorted."""
    return sorted(set(_REGISTRY) | set(_BUILTIN))


# ----------------------------------------------------------------------------- merging


def _wmean(values: Sequence, weights: Sequence[int]):
    """Trial-weighted mean of numbers or of equally shaped nested lists (``None`` stays None)."""
    first = values[0]
    if isinstance(first, list):
        if any(not isinstance(v, list) or len(v) != len(first) for v in values):
            raise SweepError(f"cannot merge lists of different shapes: {[len(v) if isinstance(v, list) else v for v in values]}")
        return [_wmean([v[i] for v in values], weights) for i in range(len(first))]
    if any(v is None for v in values):
        return None
    return math.fsum(w * v for w, v in zip(weights, values)) / sum(weights)


def _pooled_std(means: Sequence[list], stds: Sequence[list], weights: Sequence[int]) -> list:
    """Sample std of the union of groups from each group's (size, mean, sample std), per element."""
    n = sum(weights)
    out = []
    for i in range(len(means[0])):
        ms, ss = [m[i] for m in means], [s[i] for s in stds]
        if any(v is None for v in ms + ss):
            out.append(None)
            continue
        mu = math.fsum(w * m for w, m in zip(weights, ms)) / n
        sq = math.fsum((w - 1) * s * s + w * (m - mu) ** 2 for w, m, s in zip(weights, ms, ss))
        out.append(math.sqrt(sq / (n - 1)) if n > 1 else 0.0)
    return out


def _sum_or_none(values):
    vals = [v for v in values if v is not None]
    return math.fsum(vals) if vals else None


def merge_stacked(results: list, trials: list, cfg) -> dict:
    """Generic merge: the chunk results side by side (for experiments without a merge).

    Returns:
        ``{"chunks": [result, ...], "trials": [n, ...]}`` — one result unchanged.
    """
    if len(results) == 1:
        return results[0]
    return {"chunks": results, "trials": list(trials)}


def merge_chain_game(results: list, trials: list, cfg) -> dict:
    """Merge chain-game chunk results (``ChainGameResults.to_dict()``) into one of the same form.

    Per row (θ / reference policy, matched by name): every per-trial mean (utility curve,
    rates, request matrices, confidence) becomes the trial-weighted mean, ``utility_std`` the
    pooled sample std of all trials, ``utility_final`` / ``utility_auc`` are recomputed from
    the merged curve and ``comm_rate_rel_theta0`` from the merged rates. Sums use
    ``math.fsum`` in chunk order, so the result depends only on the chunk results. Timing is
    summed over chunks; ``config`` is the point's config. One chunk is returned unchanged.

    Args:
        results: chunk result dicts, in chunk order.
        trials: trials of each chunk.
        cfg: the point's :class:`~torchcomm.experiment.chain_game.ChainGameConfig`.
    """
    if len(results) == 1:
        return results[0]
    names = [[r["name"] for r in res["results"]] for res in results]
    if any(n != names[0] for n in names):
        raise SweepError(f"chain_game merge: chunks have different rows: {names}")
    rows = []
    for k in range(len(names[0])):
        parts = [res["results"][k] for res in results]
        for key in ("name", "policy", "theta"):
            if any(p[key] != parts[0][key] for p in parts):
                raise SweepError(f"chain_game merge: row {k} differs in {key!r} across chunks")
        mean = _wmean([p["utility_mean"] for p in parts], trials)
        row = {"name": parts[0]["name"], "policy": parts[0]["policy"], "theta": parts[0]["theta"],
               "comm_rate": _wmean([p["comm_rate"] for p in parts], trials),
               "comm_rate_rel_theta0": None,
               "utility_mean": mean,
               "utility_std": _pooled_std([p["utility_mean"] for p in parts], [p["utility_std"] for p in parts],
                                          trials),
               "utility_final": mean[-1],
               "utility_auc": None if None in mean else math.fsum(mean) / len(mean)}
        for key in ("requests", "requests_per_iteration", "comm_rate_per_iteration", "requests_by_iteration",
                    "confidence"):
            row[key] = _wmean([p[key] for p in parts], trials)
        extra = set(parts[0]) - set(row)
        if extra:  # a field this merge does not know: refuse rather than drop it
            raise SweepError(f"chain_game merge: unknown row fields {sorted(extra)}")
        rows.append(row)
    base = next((r for r in rows if r["theta"] == 0.0), None)
    if base is not None and base["comm_rate"]:
        for r in rows:
            r["comm_rate_rel_theta0"] = r["comm_rate"] / base["comm_rate"]
    timings = [res.get("timing", {}) for res in results]
    its = [t.get("sweep_iteration_s") or [] for t in timings]
    refs = sorted({k for t in timings for k in (t.get("references_s") or {})})
    timing = {"sweep_s": _sum_or_none([t.get("sweep_s") for t in timings]),
              "sweep_iteration_s": [math.fsum(x) for x in zip(*its)] if all(its) else [],
              "references_s": {k: _sum_or_none([(t.get("references_s") or {}).get(k) for t in timings])
                               for k in refs},
              "total_s": _sum_or_none([t.get("total_s") for t in timings]),
              "chunks": len(results)}
    first = results[0]
    extra = set(first) - {"experiment", "run_name", "config", "timing", "environment", "results"}
    if extra:
        raise SweepError(f"chain_game merge: unknown result fields {sorted(extra)}")
    return {"experiment": first.get("experiment", "chain_game"), "run_name": _chain_name(cfg),
            "config": _config.to_dict(cfg), "timing": timing, "environment": first.get("environment", {}),
            "results": rows}


def _chain_name(cfg) -> str:
    # deterministic (no date): the same chunk config always yields the same record
    return f"chain_game_{cfg.scenario}_{_config.config_hash(cfg)}"


def _run_chain_game(cfg):
    from torchcomm.experiment.chain_game import run_chain_game

    return run_chain_game(cfg, progress=False, run_name=_chain_name(cfg))


def _chain_summary(merged: dict) -> list:
    from torchcomm.experiment.chain_game import ChainGameResults

    return ChainGameResults.from_dict(merged).summary_rows()


def _chain_game() -> Experiment:
    from torchcomm.experiment.chain_game import ChainGameConfig

    return Experiment("chain_game", ChainGameConfig, _run_chain_game, merge_chain_game,
                      aliases={"theta": "thetas"}, summary_rows=_chain_summary)


_BUILTIN["chain_game"] = _chain_game


def _sum_tree(values: list):
    """Sum numbers leaf by leaf over equally shaped dicts (wall times); other leaves from the first."""
    first = values[0]
    if isinstance(first, dict):
        keys = list(dict.fromkeys(k for v in values if isinstance(v, dict) for k in v))
        return {k: _sum_tree([v.get(k) for v in values if isinstance(v, dict) and k in v]) for k in keys}
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return math.fsum(values)
    return first


def _pooled_std_n1(means, stds, weights):
    # a one-trial chunk reports std 0 (or None): its (n - 1) s^2 term is 0 either way
    stds = [[0.0 if w == 1 else x for x in st] for st, w in zip(stds, weights)]
    return _pooled_std(means, stds, weights)


def merge_info_gathering(results: list, trials: list, cfg) -> dict:
    """Merge information-gathering chunk results (``InfoGatheringResults.to_dict()``).

    Chunks hold consecutive trial ranges (chunk seeds ``seed + first trial``: the big run's
    worlds). Per scenario: curves and rates are trial-weighted means, ``*_std`` pooled
    sample stds, the ``*_by_trial`` lists and ``overlap`` are concatenated in trial order,
    ``example_paths`` come from the chunk holding ``example_trial``, times are summed. Each
    chunk calibrates its own θ on its own calibration worlds unless ``planned_theta`` /
    ``greedy_theta`` are set: the merged ``theta`` is then the trial-weighted mean and
    ``calibration[s]["chunks"]`` keeps every chunk's calibration — fix θ for a sweep whose
    chunks must share one. The claims are recomputed on the merged numbers.
    """
    if len(results) == 1:
        return results[0]
    from torchcomm.experiment import info_gathering as ig
    import torch

    first = results[0]
    for key in ("counts", "count_iterations"):
        if any(r[key] != first[key] for r in results):
            raise SweepError(f"info_gathering merge: chunks differ in {key!r}")
    names = [list(r["scenarios"]) for r in results]
    if any(n != names[0] for n in names):
        raise SweepError(f"info_gathering merge: chunks have different scenarios: {names}")
    starts = [sum(trials[:k]) for k in range(len(trials))]
    holder = next(k for k, (a, n) in enumerate(zip(starts, trials)) if a <= cfg.example_trial < a + n)
    scen = {}
    for s in names[0]:
        parts = [r["scenarios"][s] for r in results]
        row = {"name": s}
        thetas = [p["theta"] for p in parts]
        row["theta"] = None if None in thetas else (thetas[0] if len(set(thetas)) == 1 else _wmean(thetas, trials))
        row["comm_rate"] = _wmean([p["comm_rate"] for p in parts], trials)
        for m in ("reward_percent", "reward_percent_curve"):
            row[f"{m}_mean"] = _wmean([p[f"{m}_mean"] for p in parts], trials)
            row[f"{m}_std"] = _pooled_std_n1([p[f"{m}_mean"] for p in parts], [p[f"{m}_std"] for p in parts], trials)
        for key in ("request_rates", "delivered_rates", "requests_per_iteration"):
            row[key] = _wmean([p[key] for p in parts], trials)
        for key in ("request_rates_by_trial", "reward_percent_final_by_trial"):  # [E, ...]: trials first
            row[key] = [x for p in parts for x in p[key]]
        if "reward_percent_by_trial" in parts[0]:  # [counts][E]: trials second
            row["reward_percent_by_trial"] = [[x for p in parts for x in p["reward_percent_by_trial"][j]]
                                              for j in range(len(parts[0]["reward_percent_by_trial"]))]
        row["example_paths"] = parts[holder]["example_paths"]
        row["time_s"] = _sum_tree([p["time_s"] for p in parts])
        extra = set(parts[0]) - set(row)
        if extra:
            raise SweepError(f"info_gathering merge: unknown scenario fields {sorted(extra)}")
        scen[s] = {k: row[k] for k in parts[0]}  # the field order of ScenarioResult
    calibration = {}
    for s in dict.fromkeys(k for r in results for k in r["calibration"]):
        chunks = [r["calibration"].get(s) for r in results]
        calibration[s] = {"theta": scen[s]["theta"] if s in scen else None, "chunks": chunks}
        if s in scen:
            calibration[s]["evaluation_rate"] = scen[s]["comm_rate"]
            calibration[s]["within_tolerance"] = abs(scen[s]["comm_rate"] - cfg.target_rate) <= cfg.rate_tolerance
    overlap = [x for r in results for x in r["overlap"]]
    try:
        objs = {k: ig.ScenarioResult.from_dict(v) for k, v in scen.items()}
        claims = _log.to_jsonable(ig._claims(cfg, objs, torch.tensor(overlap, dtype=torch.float64)))
        claims = json.loads(json.dumps(claims, allow_nan=False))
    except (AttributeError, TypeError, KeyError, ValueError):  # the claims helper changed: keep the chunks'
        claims = {"chunks": [r["claims"] for r in results]}
    extra = set(first) - {"experiment", "run_name", "config", "counts", "count_iterations", "scenarios",
                          "calibration", "overlap", "claims", "timing", "environment"}
    if extra:
        raise SweepError(f"info_gathering merge: unknown result fields {sorted(extra)}")
    timing = _sum_tree([r.get("timing", {}) for r in results])
    timing["chunks"] = len(results)
    return {"experiment": first.get("experiment", "info_gathering"), "run_name": _ig_name(cfg),
            "config": _config.to_dict(cfg), "counts": first["counts"], "count_iterations": first["count_iterations"],
            "scenarios": scen, "calibration": calibration, "overlap": overlap, "claims": claims, "timing": timing,
            "environment": first.get("environment", {})}


def _ig_name(cfg) -> str:
    return f"info_gathering_{cfg.scenario}_{_config.config_hash(cfg)}"


def _run_info_gathering(cfg):
    from torchcomm.experiment.info_gathering import run_info_gathering

    return run_info_gathering(cfg, progress=False, run_name=_ig_name(cfg))


def _ig_chunk_config(point_cfg, trials: int, seed: int, start: int):
    ex = point_cfg.example_trial - start
    return dataclasses.replace(point_cfg, trials=trials, seed=seed, example_trial=ex if 0 <= ex < trials else 0)


def _ig_summary(merged: dict) -> list:
    return [{"scenario": k, "theta": v["theta"], "comm_rate": v["comm_rate"],
             "reward_percent_final": v["reward_percent_mean"][-1], "reward_percent_final_std": v["reward_percent_std"][-1]}
            for k, v in merged["scenarios"].items()]


def _info_gathering() -> Experiment:
    from torchcomm.experiment.info_gathering import InfoGatheringConfig

    return Experiment("info_gathering", InfoGatheringConfig, _run_info_gathering, merge_info_gathering,
                      seeds="trials", chunk_config=_ig_chunk_config, summary_rows=_ig_summary)


_BUILTIN["info_gathering"] = _info_gathering


# ----------------------------------------------------------------------------- devices


def check_device(device: str) -> str:
    """Raise :class:`ConfigError` unless ``device`` names a torch device usable here.

    Example:
        >>> check_device("cpu")
        'cpu'
        >>> check_device("gpu")
        Traceback (most recent call last):
        ...
        torchcomm.experiment.config.ConfigError: device: 'gpu' is not a torch device (expected cpu, cuda or cuda:N)
    """
    import torch

    try:
        d = torch.device(device)
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"device: {device!r} is not a torch device (expected cpu, cuda or cuda:N)") from None
    if d.type == "cpu":
        return device
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device: {device!r} requested but CUDA is not available here (torch "
                              f"{torch.__version__}, CUDA build {torch.version.cuda or 'none'}, "
                              f"{torch.cuda.device_count()} GPUs); use --device cpu")
        if d.index is not None and d.index >= torch.cuda.device_count():
            raise ConfigError(f"device: {device!r} requested but only {torch.cuda.device_count()} CUDA devices exist")
        return device
    raise ConfigError(f"device: {device!r} is not supported (expected cpu, cuda or cuda:N)")


# ----------------------------------------------------------------------------- plan


@dataclasses.dataclass(frozen=True)
class Chunk:
    """One unit of work and of recording: a point's config with its own trials and seed."""

    point: int
    index: int
    config: Any
    trials: int
    seed: int
    hash: str  # config_hash(config, 16)

    @property
    def key(self) -> str:
        """Record name stem, ``p0003_c0001``."""
        return f"p{self.point:04d}_c{self.index:04d}"


@dataclasses.dataclass(frozen=True)
class Point:
    """One grid point: its assignments, full config and chunks."""

    index: int
    name: str  # "theta=1e-3,seed=2" ("base" without a grid)
    assignments: tuple  # ((grid key, value string), ...)
    config: Any
    chunks: tuple

    @property
    def trials(self) -> int:
        return sum(c.trials for c in self.chunks)


@dataclasses.dataclass(frozen=True)
class SweepPlan:
    """Everything that determines a sweep's numbers; ``hash`` names it in every record."""

    experiment: Experiment
    base: Any
    grid: tuple  # ((grid key, (value strings...)), ...)
    chunk_trials: int | None
    threads: int
    points: tuple
    hash: str

    @property
    def chunks(self) -> list:
        return [c for p in self.points for c in p.chunks]

    def manifest(self) -> dict:
        """The content of ``sweep.json``."""
        return {"format": FORMAT, "experiment": self.experiment.name, "sweep_hash": self.hash,
                "grid": [[k, list(v)] for k, v in self.grid], "chunk_trials": self.chunk_trials,
                "threads": self.threads, "seeds": self.experiment.seeds, "seed_stride": self.experiment.seed_stride,
                "base": _config.to_dict(self.base),
                "points": [{"index": p.index, "name": p.name, "trials": p.trials,
                            "chunks": [{"key": c.key, "trials": c.trials, "seed": c.seed, "chunk_hash": c.hash}
                                       for c in p.chunks]} for p in self.points]}

    def describe(self) -> str:
        lines = [f"sweep {self.hash}: {self.experiment.name}, {len(self.points)} points, {len(self.chunks)} chunks, "
                 f"{sum(p.trials for p in self.points)} trials, threads={self.threads}"]
        for p in self.points:
            lines.append(f"  [{p.index}] {p.name}: {p.trials} trials in {len(p.chunks)} chunks "
                         f"(seeds {', '.join(str(c.seed) for c in p.chunks)})")
        return "\n".join(lines)


def _parse_values(key: str, text: str) -> tuple:
    s = text.strip()
    if not s:
        raise SweepError(f"--grid {key}: empty list of values (expected e.g. {key}=a,b or {key}=0:4)")
    if s.startswith("["):
        try:
            items = json.loads(s)
        except json.JSONDecodeError as e:
            raise SweepError(f"--grid {key}: bad JSON list {s!r} ({e.msg})") from None
        if not isinstance(items, list):
            raise SweepError(f"--grid {key}: expected a JSON list, got {s!r}")
        vals = tuple(_config.format_value(x) for x in items)
    elif m := _RANGE.match(s.replace(" ", "")):
        start, stop = int(m.group(1)), int(m.group(2))
        step = int(m.group(3)) if m.group(3) is not None else 1
        if step == 0:
            raise SweepError(f"--grid {key}: range {s!r} has step 0")
        vals = tuple(str(x) for x in range(start, stop, step))
        if not vals:
            raise SweepError(f"--grid {key}: range {s!r} is empty (start:stop is stop-exclusive)")
    else:
        vals = tuple(x.strip() for x in s.split(","))
        if any(not x for x in vals):
            raise SweepError(f"--grid {key}: empty value in {s!r}")
    if not vals:
        raise SweepError(f"--grid {key}: empty list of values")
    dup = sorted({v for v in vals if vals.count(v) > 1})
    if dup:
        raise SweepError(f"--grid {key}: duplicate values {dup}")
    return vals


def parse_grid(items: Iterable[str]) -> list:
    """``["theta=1e-4,1e-3", "seed=0:4"]`` -> ``[("theta", ("1e-4", "1e-3")), ("seed", ("0", "1", "2", "3"))]``.

    Values: ``a,b,c``; an integer range ``start:stop[:step]`` (stop excluded); or a JSON list.

    Example:
        >>> parse_grid(["noise_scale=0.05,0.1", "seed=0:6:2"])
        [('noise_scale', ('0.05', '0.1')), ('seed', ('0', '2', '4'))]
        >>> parse_grid(["seed="])
        Traceback (most recent call last):
        ...
        torchcomm.experiment.sweep.SweepError: --grid seed: empty list of values (expected e.g. seed=a,b or seed=0:4)
    """
    out = []
    for item in items:
        if not isinstance(item, str) or "=" not in item:
            raise SweepError(f"--grid {item!r}: expected key=values")
        key, text = item.split("=", 1)
        key = key.strip()
        if not key:
            raise SweepError(f"--grid {item!r}: empty key")
        out.append((key, _parse_values(key, text)))
    return out


def _normalize_grid(grid) -> list:
    if grid is None:
        return []
    if isinstance(grid, Mapping):
        grid = list(grid.items())
    out = []
    for entry in grid:
        if isinstance(entry, str):
            out += parse_grid([entry])
            continue
        key, values = entry
        if isinstance(values, str):
            vals = _parse_values(key, values)
        else:
            vals = tuple(_config.format_value(v) for v in values)
            if not vals:
                raise SweepError(f"grid {key}: empty list of values")
            if len(set(vals)) != len(vals):
                raise SweepError(f"grid {key}: duplicate values in {list(vals)}")
        out.append((str(key), vals))
    return out


def _check_int(name: str, v, lo: int, allow_none: bool = False):
    if v is None and allow_none:
        return
    if not isinstance(v, int) or isinstance(v, bool) or v < lo:
        raise SweepError(f"{name}: expected an int >= {lo}{' or None' if allow_none else ''}, got {v!r}")


def _split(exp: Experiment, point: int, cfg, chunk_trials: int | None) -> tuple:
    n = cfg.trials
    size = n if chunk_trials is None else min(chunk_trials, n)
    sizes = [size] * (n // size) + ([n % size] if n % size else [])
    chunks = []
    for k, m in enumerate(sizes):
        seed = cfg.seed + (k * exp.seed_stride if exp.seeds == "stride" else sum(sizes[:k]))
        c = cfg
        if k or m != n:
            if exp.chunk_config is not None:
                c = exp.chunk_config(cfg, m, seed, sum(sizes[:k]))
            else:
                c = dataclasses.replace(cfg, trials=m, seed=seed)
        chunks.append(Chunk(point, k, c, m, seed, _config.config_hash(c, 16)))
    return tuple(chunks)


def plan_sweep(experiment: str | Experiment, base=None, grid=None, *, chunk_trials: int | None = None,
               threads: int = 1) -> SweepPlan:
    """Expand a grid over ``base`` into points and chunks.

    Args:
        experiment: a registered name or an :class:`Experiment`.
        base: the base config (default: the experiment's defaults).
        grid: ``[(key, values), ...]``, ``{key: values}`` or ``["key=values", ...]``; values a
            list (of strings as on the CLI, or Python values) or a CLI string (``"0:8"``).
        chunk_trials: trials per chunk (``None``: one chunk per point).
        threads: torch intra-op threads inside every chunk, on every backend (results can
            depend on it in the last bits, so it is part of the sweep hash).

    Returns:
        :class:`SweepPlan`.

    Raises:
        SweepError, ConfigError: bad grid, key, value or count.
    """
    exp = get_experiment(experiment)
    base = exp.config_cls() if base is None else base
    if not isinstance(base, exp.config_cls):
        raise SweepError(f"base: expected a {exp.config_cls.__name__}, got {type(base).__name__}")
    _check_int("chunk_trials", chunk_trials, 1, allow_none=True)
    _check_int("threads", threads, 1)
    items = _normalize_grid(grid)
    keys = _config.flat_keys(exp.config_cls)
    seen = set()
    resolved = []
    for key, vals in items:
        target = exp.aliases.get(key, key)
        if target not in keys:
            alias = f"; aliases: {', '.join(f'{a}->{b}' for a, b in exp.aliases.items())}" if exp.aliases else ""
            raise SweepError(f"--grid: unknown config key {key!r} for {exp.name} (valid keys: {', '.join(keys)}{alias})")
        if target in seen:
            raise SweepError(f"--grid: key {key!r} ({target}) given twice")
        seen.add(target)
        resolved.append((key, target, vals))
    points = []
    for i, combo in enumerate(itertools.product(*[v for _, _, v in resolved])):
        assignments = tuple((key, val) for (key, _, _), val in zip(resolved, combo))
        overrides = [f"{target}={val}" for (_, target, _), val in zip(resolved, combo)]
        name = ",".join(f"{k}={v}" for k, v in assignments) or "base"
        try:
            cfg = _config.apply_overrides(base, overrides)
        except ConfigError as e:
            raise ConfigError(f"grid point {name}: {e}") from None
        points.append(Point(i, name, assignments, cfg, _split(exp, i, cfg, chunk_trials)))
    blob = {"format": FORMAT, "experiment": exp.name, "threads": threads,
            "points": [[c.hash for c in p.chunks] for p in points]}  # not the names: spelling-independent
    h = hashlib.sha1(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]
    return SweepPlan(exp, base, tuple((k, v) for k, _, v in resolved), chunk_trials, threads, tuple(points), h)


# ----------------------------------------------------------------------------- records


def _sha(obj) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, allow_nan=False).encode()).hexdigest()


def execute_chunk(experiment: str | Experiment, config: dict, threads: int) -> dict:
    """Run one chunk (also the body of a Ray task): rebuild the config, fix the torch
    thread count, run, return the JSON-able result and its wall time."""
    import platform

    import torch

    exp = get_experiment(experiment)
    cfg = _config.from_dict(exp.config_cls, config)
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        t0 = time.perf_counter()
        res = exp.run(cfg)
        seconds = time.perf_counter() - t0
    finally:
        torch.set_num_threads(old)
    result = json.loads(json.dumps(_log.to_jsonable(res.to_dict()), allow_nan=False))
    return {"result": result, "seconds": seconds, "host": platform.node(), "pid": os.getpid()}


def _record(plan: SweepPlan, chunk: Chunk, payload: dict, backend: str) -> dict:
    return {"format": FORMAT, "experiment": plan.experiment.name, "sweep_hash": plan.hash,
            "point": chunk.point, "chunk": chunk.index, "chunk_hash": chunk.hash,
            "trials": chunk.trials, "seed": chunk.seed, "threads": plan.threads, "backend": backend,
            "seconds": payload["seconds"], "host": payload.get("host"), "pid": payload.get("pid"),
            "config": _config.to_dict(chunk.config), "result_sha1": _sha(payload["result"]),
            "result": payload["result"]}


def _load_record(path: Path, plan: SweepPlan, chunk: Chunk) -> dict:
    hint = "delete that file to recompute the chunk, or use another --out"
    try:
        rec = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SweepError(f"chunk record {path} is corrupted or truncated ({e}); {hint}") from None
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        raise SweepError(f"chunk record {path} is not a {FORMAT} record; {hint}")
    if rec.get("sweep_hash") != plan.hash:
        raise SweepError(f"chunk record {path} belongs to another sweep (sweep hash {rec.get('sweep_hash')!r}, "
                         f"this sweep {plan.hash!r}); {hint}")
    if (rec.get("point"), rec.get("chunk"), rec.get("chunk_hash")) != (chunk.point, chunk.index, chunk.hash) \
            or rec.get("config") != _config.to_dict(chunk.config):
        raise SweepError(f"chunk record {path} is for another chunk config (chunk hash {rec.get('chunk_hash')!r}, "
                         f"expected {chunk.hash!r}); {hint}")
    if "result" not in rec or rec.get("result_sha1") != _sha(rec["result"]):
        raise SweepError(f"chunk record {path} fails its checksum (result edited or damaged); {hint}")
    return rec


def _scan(out: Path, plan: SweepPlan, log) -> dict:
    """Validated records by chunk key; temp leftovers of a killed write are removed."""
    folder = out / "chunks"
    if not folder.exists():
        return {}
    by_key = {c.key: c for c in plan.chunks}
    done = {}
    for path in sorted(folder.iterdir()):
        if path.name.startswith(".") and path.name.endswith(".tmp"):
            path.unlink(missing_ok=True)  # half-written by a killed process: never renamed, never a record
            log(f"removed an unfinished write {path.name}")
            continue
        m = _RECORD.match(path.name)
        key = path.name[:-5] if m else None
        if key not in by_key:
            raise SweepError(f"{path} is not a chunk record of this sweep ({len(by_key)} chunks, p0000_c0000.json .. "
                             f"{plan.chunks[-1].key}.json); remove it or use another --out")
        done[key] = _load_record(path, plan, by_key[key])
    return done


def _diff(old: dict, new: dict) -> str:
    parts = []
    for k in ("experiment", "threads", "chunk_trials", "seed_stride"):
        if old.get(k) != new.get(k):
            parts.append(f"{k}: {old.get(k)!r} -> {new.get(k)!r}")
    if old.get("grid") != new.get("grid"):
        parts.append(f"grid: {old.get('grid')!r} -> {new.get('grid')!r}")
    ob, nb = _log.flatten(old.get("base") or {}), _log.flatten(new.get("base") or {})
    for k in sorted(set(ob) | set(nb)):
        if ob.get(k) != nb.get(k):
            parts.append(f"{k}: {ob.get(k)!r} -> {nb.get(k)!r}")
    return "; ".join(parts[:6]) or "the resolved points differ"


def _check_folder(out: Path, plan: SweepPlan) -> bool:
    """Refuse a folder that is not this sweep's, before writing anything. True if it is new."""
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out} is a file, not a folder")
    manifest = out / "sweep.json"
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise SweepError(f"{manifest} is corrupted ({e}); nothing was written") from None
        if not isinstance(old, dict) or old.get("format") != FORMAT:
            raise SweepError(f"{manifest} is not a {FORMAT} manifest; nothing was written")
        if old.get("sweep_hash") != plan.hash:
            raise SweepError(
                f"--out {out} holds another sweep (hash {old.get('sweep_hash')}, {old.get('experiment')}, "
                f"{len(old.get('points') or [])} points) than this command's (hash {plan.hash}): "
                f"{_diff(old, plan.manifest())}. Use another --out, or delete the folder to start over; "
                "nothing was written")
        return False
    if out.exists():
        other = sorted(p.name for p in out.iterdir() if p.name not in _IGNORED_NAMES)
        if other:
            raise SweepError(f"--out {out} is not empty and holds no sweep.json (found {', '.join(other[:5])}"
                             f"{', ...' if len(other) > 5 else ''}); use a new or empty folder; nothing was written")
    return True


@contextlib.contextmanager
def _locked(out: Path):
    import fcntl

    f = open(out / ".sweep.lock", "a+")
    try:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepError(f"another sweep process is running on {out} (lock {out / '.sweep.lock'})") from None
        yield
    finally:
        f.close()  # releases the lock; a killed process releases it too


# ----------------------------------------------------------------------------- results


@dataclasses.dataclass
class SweepResults:
    """The merged numbers of a sweep — the content of ``<out>/results.json``.

    ``points[i]``: ``{"index", "name", "grid": {key: value}, "config", "trials", "chunks",
    "results"}`` where ``results`` is the experiment's merged result dict (for the chain
    game, the form of ``ChainGameResults.to_dict()``).
    """

    experiment: str
    sweep_hash: str
    points: list
    timing: dict
    backend: str
    volatile: tuple = ("timing", "environment")

    def to_dict(self) -> dict:
        return {"format": FORMAT, "experiment": self.experiment, "sweep_hash": self.sweep_hash,
                "backend": self.backend, "timing": self.timing, "volatile": list(self.volatile),
                "points": self.points}

    @classmethod
    def from_dict(cls, d: dict) -> "SweepResults":
        if d.get("format") != FORMAT:
            raise SweepError(f"not a {FORMAT} results file")
        return cls(d["experiment"], d["sweep_hash"], d["points"], d["timing"], d["backend"],
                   tuple(d.get("volatile", ("timing", "environment"))))

    @classmethod
    def load(cls, path) -> "SweepResults":
        """Read ``results.json`` (a file, or a sweep folder holding one)."""
        return cls.from_dict(_log.read_results(path))

    def numbers(self) -> list:
        """``[(point name, merged results without wall-time entries)]``: what must be equal
        between backends and between interrupted and uninterrupted runs."""
        return [(p["name"], {k: v for k, v in p["results"].items() if k not in self.volatile})
                for p in self.points]

    def point(self, name: str) -> dict:
        for p in self.points:
            if p["name"] == name:
                return p
        raise KeyError(f"no point {name!r}; have {[p['name'] for p in self.points]}")

    def summary_rows(self) -> list:
        """One flat row per point and experiment summary row (grid values as ``grid.<key>``)."""
        exp = get_experiment(self.experiment)
        rows = []
        for p in self.points:
            head = {"point": p["name"], **{f"grid.{k}": v for k, v in p["grid"].items()}, "trials": p["trials"],
                    "chunks": p["chunks"]}
            sub = exp.summary_rows(p["results"]) if exp.summary_rows else [{}]
            rows += [{**head, **r} for r in sub]
        return rows


def _merge_point(plan: SweepPlan, point: Point, records: dict) -> dict:
    results = [records[c.key]["result"] for c in point.chunks]
    merge = plan.experiment.merge or merge_stacked
    merged = merge(results, [c.trials for c in point.chunks], point.config)
    return {"index": point.index, "name": point.name, "grid": dict(point.assignments),
            "config": _config.to_dict(point.config), "trials": point.trials, "chunks": len(point.chunks),
            "results": merged}


# ----------------------------------------------------------------------------- progress


class _Progress:
    """A tqdm bar over chunks on a TTY (or when forced), else one log line per chunk."""

    def __init__(self, total: int, done: int, progress, log):
        self.total, self.done, self.log, self.t0 = total, done, log, time.perf_counter()
        self.bar = None
        self.lines = False
        if progress is True or (progress is None and sys.stderr.isatty()):
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=done, unit="chunk", desc="sweep", leave=True, file=sys.stderr)
        elif progress is None:
            self.lines = True

    def update(self, chunk: Chunk, point: Point, seconds: float, trials_run: int):
        self.done += 1
        if self.bar is not None:
            self.bar.set_postfix_str(f"{point.name} c{chunk.index} {seconds:.1f}s", refresh=False)
            self.bar.update(1)
        elif self.lines:
            el = time.perf_counter() - self.t0
            self.log(f"chunk {self.done}/{self.total} {chunk.key} ({point.name}, chunk {chunk.index + 1}/"
                     f"{len(point.chunks)}, {chunk.trials} trials) {seconds:.2f} s; {trials_run / el:.2f} trials/s")

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _stderr_log(msg: str) -> None:
    print(f"[sweep] {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- backends


def _run_local(plan: SweepPlan, todo: list, **_) -> Iterator:
    for c in todo:
        yield c, execute_chunk(plan.experiment.name, _config.to_dict(c.config), plan.threads)


def _import_ray(local: bool):
    if local:
        # Loopback only: with this off, Ray binds its services to 127.0.0.1 (it is read at import).
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise SweepError("backend 'ray' needs Ray: pip install -e '.[ray]'") from None
    if local and os.environ.get("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER") == "0":
        import ray._private.ray_constants as rc

        rc.ENABLE_RAY_CLUSTER = False  # ray was imported before the variable was set
    return ray


def _ray_temp_dir(out: Path) -> tuple:
    # Ray puts unix sockets under <temp>/session_<date>_<pid>/sockets/ (~70 more characters);
    # AF_UNIX paths stop at 107 bytes, so a deep run folder falls back to a short /tmp folder.
    want = (out / ".ray").resolve()
    if len(str(want)) <= 36:
        want.mkdir(parents=True, exist_ok=True)
        return str(want), False
    return tempfile.mkdtemp(prefix="tcray-", dir="/tmp"), True


def _run_ray(plan: SweepPlan, todo: list, *, out: Path, address: str | None, num_cpus: int,
             gpus_per_chunk: float | None, log, **_) -> Iterator:
    ray = _import_ray(local=address is None)

    def gpus(c: Chunk) -> float:
        if gpus_per_chunk is not None:
            return float(gpus_per_chunk)
        return 1.0 if str(getattr(c.config, "device", "cpu")).startswith("cuda") else 0.0

    owned, tmp = False, None
    if not ray.is_initialized():
        if address is None:
            tmp, _ = _ray_temp_dir(out)
            log(f"starting a local Ray on 127.0.0.1 ({num_cpus} CPUs, temp {tmp})")
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, _node_ip_address="127.0.0.1",
                     _temp_dir=tmp, object_store_memory=200 * 1024 ** 2, log_to_driver=False,
                     configure_logging=False)
        else:
            log(f"connecting to the Ray cluster at {address}")
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        owned = True
    refs = {}
    try:
        have = ray.cluster_resources().get("GPU", 0.0)
        need = max((gpus(c) for c in todo), default=0.0)
        if need > have:  # such a task would wait for a GPU forever
            dev = next(getattr(c.config, "device", "cpu") for c in todo if gpus(c) == need)
            raise SweepError(f"device {dev!r}: each chunk asks for {need:g} GPU but the Ray cluster has {have:g}")
        task = ray.remote(execute_chunk)
        # the Experiment itself travels (its functions by reference), so experiments registered
        # at run time in an importable module work on workers that never registered them
        refs = {task.options(num_cpus=1, num_gpus=gpus(c), max_retries=0).remote(
            plan.experiment, _config.to_dict(c.config), plan.threads): c for c in todo}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for r in ready:
                c = refs.pop(r)
                yield c, ray.get(r)
    finally:
        for r in refs:
            with contextlib.suppress(Exception):
                ray.cancel(r, force=True)
        if owned:
            ray.shutdown()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


_BACKEND_FNS = {"local": _run_local, "ray": _run_ray}


# ----------------------------------------------------------------------------- run


def run_sweep(plan: SweepPlan, out, *, backend: str = "local", address: str | None = None, num_cpus: int = 2,
              gpus_per_chunk: float | None = None, progress=None, log=None) -> SweepResults:
    """Run (or resume) a sweep into the folder ``out``; return the merged results.

    Args:
        plan: from :func:`plan_sweep`.
        out: the run folder: new, empty, or holding this very sweep (resumed).
        backend: ``"local"`` (in this process, chunk after chunk, each chunk's trials batched
            on the config's device) or ``"ray"`` (one Ray task per chunk).
        address: Ray cluster address (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``);
            ``None`` starts a local Ray on 127.0.0.1 (unless one is already initialised in
            this process, which is then used and left running).
        num_cpus: CPUs of the local Ray (each chunk takes one).
        gpus_per_chunk: GPUs each Ray task asks for (default 1 for a cuda config, else 0).
        progress: ``None`` — tqdm on a TTY, log lines otherwise; ``True`` tqdm; ``False`` none.
        log: ``str -> None`` for status lines (default: stderr); ``False`` for silence.

    Returns:
        :class:`SweepResults` (also written to ``out/results.json`` and ``out/results.csv``).

    Raises:
        SweepError: ``out`` belongs to another sweep, or holds a foreign / damaged record.
        ConfigError: an unavailable device.
    """
    if backend not in BACKENDS:
        raise SweepError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    _check_int("num_cpus", num_cpus, 1)
    if gpus_per_chunk is not None and not (isinstance(gpus_per_chunk, (int, float)) and gpus_per_chunk >= 0):
        raise SweepError(f"gpus_per_chunk: expected a number >= 0, got {gpus_per_chunk!r}")
    log = (lambda msg: None) if log is False else (log or _stderr_log)
    out = Path(out)
    if backend == "ray":
        _import_ray(local=address is None)  # a missing Ray is an error before anything is written
    if not (backend == "ray" and address is not None):  # a remote cluster checks its own devices
        for dev in sorted({getattr(p.config, "device", "cpu") for p in plan.points}):
            check_device(dev)
    new = _check_folder(out, plan)
    out.mkdir(parents=True, exist_ok=True)
    with _locked(out):
        new = _check_folder(out, plan)  # again, under the lock
        if new:
            _log.write_json(out / "sweep.json", plan.manifest())
        records = _scan(out, plan, log)
        chunks = plan.chunks
        todo = [c for c in chunks if c.key not in records]
        points = {p.index: p for p in plan.points}
        log(f"{plan.experiment.name} sweep {plan.hash} in {out}: {len(plan.points)} points, {len(chunks)} chunks; "
            f"{len(records)} already recorded, {len(todo)} to run on {backend}")
        bar = _Progress(len(chunks), len(records), progress, log)
        t0, secs, trials_run = time.perf_counter(), [], 0
        gen = _BACKEND_FNS[backend](plan, todo, out=out, address=address, num_cpus=num_cpus,
                                    gpus_per_chunk=gpus_per_chunk, log=log)
        try:
            for c, payload in gen:
                rec = _record(plan, c, payload, backend)
                _log.write_json(out / "chunks" / f"{c.key}.json", rec)
                secs.append(payload["seconds"])
                trials_run += c.trials
                bar.update(c, points[c.point], payload["seconds"], trials_run)
        finally:
            gen.close()  # on an error or Ctrl-C: cancel pending Ray tasks, stop a Ray we started
            bar.close()
        wall = time.perf_counter() - t0
        records = _scan(out, plan, log)  # merge exactly what is on disk, on every run
        missing = [c.key for c in chunks if c.key not in records]
        if missing:
            raise SweepError(f"chunks {missing[:5]} have no record after the run")
        merged = [_merge_point(plan, p, records) for p in plan.points]
        all_secs = [records[c.key]["seconds"] for c in chunks]
        timing = {"backend": backend, "chunks_total": len(chunks), "chunks_skipped": len(chunks) - len(todo),
                  "chunks_run": len(todo), "trials_run": trials_run, "wall_s": wall,
                  "trials_per_s": trials_run / wall if trials_run and wall > 0 else None,
                  "chunk_s_run": {"mean": sum(secs) / len(secs), "min": min(secs), "max": max(secs)} if secs else None,
                  "chunk_s_all": {"mean": sum(all_secs) / len(all_secs), "min": min(all_secs), "max": max(all_secs),
                                  "total": math.fsum(all_secs)},
                  "chunk_s": {c.key: records[c.key]["seconds"] for c in chunks}}
        res = SweepResults(plan.experiment.name, plan.hash, merged, timing, backend, plan.experiment.volatile)
        _log.write_json(out / "results.json", res.to_dict())
        rows = res.summary_rows()
        if rows:
            _log.write_csv(out / "results.csv", rows)
        log(summary(res))
    return res


def summary(res: SweepResults) -> str:
    """One-paragraph summary: chunks run / skipped, time per chunk, throughput."""
    t = res.timing
    s = (f"done: {t['chunks_total']} chunks ({t['chunks_skipped']} already recorded, {t['chunks_run']} run now on "
         f"{t['backend']}) in {t['wall_s']:.2f} s")
    if t.get("chunk_s_run"):
        c = t["chunk_s_run"]
        s += (f"; time per chunk {c['mean']:.2f} s (min {c['min']:.2f}, max {c['max']:.2f}); "
              f"{t['trials_run']} trials at {t['trials_per_s']:.2f} trials/s")
    return s
