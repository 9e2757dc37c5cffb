"""The sweep plan: a grid over config fields expanded into points, each split into chunks
of trials with their seeds, and the hash that names the whole plan.

``--grid key=v1,v2 --grid seed=0:4`` is the cartesian product of the values (last key
fastest), each point the base config with ``key=value`` applied by
:func:`torchcomm.experiment.config.apply_overrides` (strict: unknown keys and wrong types are
errors). A list-valued field takes one value per point: ``--grid thetas=1e-4,1e-3`` gives
``thetas=(1e-4,)`` and ``thetas=(1e-3,)`` (JSON ``[[0, 1e-3], [1e-2]]`` for whole lists); an
experiment's ``aliases`` add grid keys (the chain game's ``theta`` for ``thetas``). Every
point of ``N`` trials is split into chunks of ``chunk_trials`` (the last one smaller;
``None``: one chunk). Chunk ``k`` is the point's config with ``trials = its size`` and
``trial_offset = its first trial``, the seed unchanged (``seeds="offset"``, every built-in
experiment): its per-trial streams are the whole run's (hashed sub-seeds keyed by the
trial's index, :mod:`torchcomm.experiment.runtime`), its batched streams its own; a
one-chunk point *is* the plain run of its config. Legacy experiments without a
``trial_offset`` field shift the seed instead (``seeds="stride"``: ``seed + k *
seed_stride``; ``seeds="trials"``: ``seed + first trial``). The plan knows experiments only
through the registry.

Example:
    >>> from torchcomm.experiment.chain_game import ChainGameConfig
    >>> base = ChainGameConfig(trials=3, iterations=2, references=("none",))
    >>> plan = plan_sweep("chain_game", base, grid=[("theta", ["0", "1e-2"])], chunk_trials=2)
    >>> [(p.name, [(c.seed, c.offset, c.trials) for c in p.chunks]) for p in plan.points]
    [('theta=0', [(0, 0, 2), (0, 2, 1)]), ('theta=1e-2', [(0, 0, 2), (0, 2, 1)])]
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import re
from typing import Any, Iterable, Mapping

from torchcomm.experiment import config as _config
from torchcomm.experiment import runtime as _runtime
from torchcomm.experiment.config import ConfigError
from torchcomm.experiment.errors import SweepError
from torchcomm.experiment.registry import SEED_STRIDE, Experiment, get_experiment

__all__ = ["FORMAT", "SEED_STRIDE", "Chunk", "Point", "SweepPlan", "parse_grid", "plan_sweep", "check_int"]

#: Version tag of the files a sweep writes; part of the sweep hash.
FORMAT = "torchcomm.sweep/1"
_RANGE = re.compile(r"^(-?\d+):(-?\d+)(?::(-?\d+))?$")


@dataclasses.dataclass(frozen=True)
class Chunk:
    """One unit of work and of recording: a point's config with its own trials and seed."""

    point: int
    index: int
    config: Any
    trials: int
    seed: int
    hash: str  # config_hash(config, 16)
    offset: int = 0  # the chunk's first trial in its point (``seeds="offset"``: its trial_offset)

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
                            "chunks": [{"key": c.key, "trials": c.trials, "seed": c.seed, "trial_offset": c.offset,
                                        "chunk_hash": c.hash}
                                       for c in p.chunks]} for p in self.points]}

    def describe(self) -> str:
        lines = [f"sweep {self.hash}: {self.experiment.name}, {len(self.points)} points, {len(self.chunks)} chunks, "
                 f"{sum(p.trials for p in self.points)} trials, threads={self.threads}"]
        for p in self.points:
            lines.append(f"  [{p.index}] {p.name}: {p.trials} trials in {len(p.chunks)} chunks "
                         f"(trials from {', '.join(str(c.offset) for c in p.chunks)}; seeds "
                         f"{', '.join(str(c.seed) for c in p.chunks)})")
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
        torchcomm.experiment.errors.SweepError: --grid seed: empty list of values (expected e.g. seed=a,b or seed=0:4)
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


def check_int(name: str, v, lo: int, allow_none: bool = False):
    """Raise :class:`SweepError` unless ``v`` is an int ``>= lo`` (or ``None`` if allowed)."""
    if v is None and allow_none:
        return
    if not isinstance(v, int) or isinstance(v, bool) or v < lo:
        raise SweepError(f"{name}: expected an int >= {lo}{' or None' if allow_none else ''}, got {v!r}")


_check_int = check_int


def _split(exp: Experiment, point: int, cfg, chunk_trials: int | None) -> tuple:
    n = exp.trials_of(cfg) if exp.trials_of is not None else cfg.trials
    if not exp.splittable and chunk_trials is not None and chunk_trials < n:
        raise SweepError(f"chunk_trials: {exp.name} runs are not split into chunks (their numbers span all trials "
                         f"of a run); got chunk_trials={chunk_trials} for a point of {n} trials — leave it unset")
    size = n if chunk_trials is None else min(chunk_trials, n)
    sizes = [size] * (n // size) + ([n % size] if n % size else [])
    chunks = []
    for k, m in enumerate(sizes):
        start = sum(sizes[:k])
        if exp.seeds == "offset":
            seed, offset = cfg.seed, cfg.trial_offset + start
        else:  # legacy: a shifted seed
            seed, offset = cfg.seed + (k * exp.seed_stride if exp.seeds == "stride" else start), 0
        c = cfg
        if k or m != n:
            if exp.chunk_config is not None:
                c = exp.chunk_config(cfg, m, seed, start)
            elif exp.seeds == "offset":
                c = dataclasses.replace(cfg, trials=m, trial_offset=offset)
            else:
                c = dataclasses.replace(cfg, trials=m, seed=seed)
        chunks.append(Chunk(point, k, c, m, seed, _config.config_hash(c, 16), offset))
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
    scheme = _runtime.seed_scheme_of(exp.name)
    if scheme is not None:  # an experiment whose numbers moved with the hashed sub-seeds: a new sweep
        blob["seeds"] = scheme
    h = hashlib.sha1(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]
    return SweepPlan(exp, base, tuple((k, v) for k, _, v in resolved), chunk_trials, threads, tuple(points), h)

