"""Sweeps: a grid over config fields, split into chunks of trials, run locally or on Ray,
recorded chunk by chunk so that a killed sweep resumes where it stopped.

DESIGN §5 ("a killed sweep resumes without redoing or losing finished trials"; "sweeps scale
past one machine with Ray"). This module only runs a sweep (:func:`run_sweep`) and holds
its merged results (:class:`SweepResults`); each other job lives in its own module and is
re-exported here under its old name:

- :mod:`~torchcomm.experiment.registry` — :class:`Experiment`, :func:`register`,
  :func:`get_experiment`: the sweep knows no experiment; experiments register themselves.
- :mod:`~torchcomm.experiment.plan` — :func:`parse_grid`, :func:`plan_sweep`, points,
  chunks, seeds and the sweep hash.
- :mod:`~torchcomm.experiment.stats` — merge statistics (weighted means, pooled stds) and
  :func:`merge_stacked`.
- :mod:`~torchcomm.experiment.chunk_records` — ``sweep.json``, the checksummed chunk
  records, the folder check and the lock.
- :mod:`~torchcomm.experiment.backends` — :func:`execute_chunk`, the local and Ray backends.
- :mod:`~torchcomm.experiment.progress` — the progress bar / log lines.

**Merge.** A chunk carries a trial offset (hashed sub-seeds, :mod:`~torchcomm.experiment.runtime`):
its per-trial draws (the chain game's ``q0``, the information-gathering worlds, the θ
calibration) are exactly the big run's, but the draws that one generator makes for a whole
batch (planner noise, tree searches, random policies) are the chunk's own, so ``K`` chunks
cannot equal one big run bit for bit. The merged result of a point is therefore *defined*
as the deterministic combination of its chunk results in chunk order (the experiment's
``merge``). Each chunk is deterministic given its config and the torch thread count
(``threads``, fixed per chunk on every backend), the merge reads the chunk records back from
disk on every run (so a fresh and a resumed run merge the very same JSON), and floats
survive the JSON round trip exactly: the merged numbers are the same on every backend and
whether or not the sweep was interrupted. At the end ``<out>/results.json`` (and
``results.csv``) hold the merged numbers; ``results.json`` is written last.

Example:
    >>> import tempfile
    >>> from torchcomm.experiment.chain_game import ChainGameConfig
    >>> base = ChainGameConfig(trials=3, iterations=2, references=("none",))
    >>> plan = plan_sweep("chain_game", base, grid=[("theta", ["0", "1e-2"])], chunk_trials=2)
    >>> [(p.name, [(c.offset, c.trials) for c in p.chunks]) for p in plan.points]
    [('theta=0', [(0, 2), (2, 1)]), ('theta=1e-2', [(0, 2), (2, 1)])]
    >>> with tempfile.TemporaryDirectory() as d:
    ...     res = run_sweep(plan, d, progress=False, log=False)
    ...     again = run_sweep(plan, d, progress=False, log=False)  # everything recorded: nothing reruns
    >>> again.timing["chunks_run"], again.numbers() == res.numbers()
    (0, True)
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.backends import BACKEND_FNS, BACKENDS, execute_chunk
from torchcomm.experiment.backends import import_ray
from torchcomm.experiment.chunk_records import check_folder as _check_folder
from torchcomm.experiment.chunk_records import locked as _locked
from torchcomm.experiment.chunk_records import make_record as _record
from torchcomm.experiment.chunk_records import scan as _scan
from torchcomm.experiment.config import ConfigError  # noqa: F401
from torchcomm.experiment.devices import check_device
from torchcomm.experiment.errors import SweepError
from torchcomm.experiment.plan import FORMAT, Chunk, Point, SweepPlan, check_int, parse_grid, plan_sweep
from torchcomm.experiment.progress import Progress, stderr_log
from torchcomm.experiment.registry import SEED_STRIDE, Experiment, experiments, get_experiment, register
from torchcomm.experiment.stats import merge_stacked

__all__ = [
    "SweepError",
    "Experiment",
    "Chunk",
    "Point",
    "SweepPlan",
    "SweepResults",
    "BACKENDS",
    "FORMAT",
    "SEED_STRIDE",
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

# Old names of the experiments' merge code, now in the experiments' own packages / adapters:
# resolved on first access so that importing the sweep imports no experiment.
_MOVED = {
    "merge_chain_game": ("torchcomm.experiment.chain_game.merge", "merge_chain_game"),
    "merge_info_gathering": ("torchcomm.experiment.info_gathering.merge", "merge_info_gathering"),
}


def __getattr__(name):
    if name in _MOVED:
        import importlib

        mod, attr = _MOVED[name]
        return getattr(importlib.import_module(mod), attr)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
    check_int("num_cpus", num_cpus, 1)
    if gpus_per_chunk is not None and not (isinstance(gpus_per_chunk, (int, float)) and gpus_per_chunk >= 0):
        raise SweepError(f"gpus_per_chunk: expected a number >= 0, got {gpus_per_chunk!r}")
    log = (lambda msg: None) if log is False else (log or stderr_log)
    out = Path(out)
    if backend == "ray":
        import_ray(local=address is None)  # a missing Ray is an error before anything is written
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
        if todo:  # chunks will run: until the new merge is written the folder must not look finished
            (out / "results.json").unlink(missing_ok=True)
        points = {p.index: p for p in plan.points}
        log(f"{plan.experiment.name} sweep {plan.hash} in {out}: {len(plan.points)} points, {len(chunks)} chunks; "
            f"{len(records)} already recorded, {len(todo)} to run on {backend}")
        bar = Progress(len(chunks), len(records), progress, log)
        t0, secs, trials_run = time.perf_counter(), [], 0
        gen = BACKEND_FNS[backend](plan, todo, out=out, address=address, num_cpus=num_cpus,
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
        rows = res.summary_rows()
        if rows:
            _log.write_csv(out / "results.csv", rows)
        _log.write_json(out / "results.json", res.to_dict())  # last: its presence marks the sweep finished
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
