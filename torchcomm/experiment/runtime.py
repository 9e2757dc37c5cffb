"""One run-folder runtime for every experiment: lock, ownership check, config first,
checksummed checkpoints, results last.

A run folder belongs to one experiment and one config. :class:`RunFolder` (or
:func:`open_run`) enforces that:

1. **Before anything is written** the folder is checked: a file, an unwritable place, a
   non-empty folder that holds no ``config.json``, or a ``config.json`` of another
   experiment or another config is refused with a
   :class:`~torchcomm.experiment.errors.RunFolderError` (a ``ValueError``; the CLI layer
   exits 2 with its message).
2. A ``filelock`` lock (``<out>/.lock``, non-blocking) keeps a second process out; the
   check is repeated under the lock.
3. ``config.json`` is written first (``{"format", "experiment", "config_hash", "run_name",
   "config"}``), a stale ``results.json`` of an earlier run of the same config is removed —
   so a killed run never looks finished — and ``results.json`` is written last
   (:meth:`RunFolder.write_results`), atomically.
4. Checkpoints go to ``<out>/partial/<key>.json`` as :mod:`~torchcomm.experiment.records`
   records (experiment, config hash and SHA-256 of the payload): an edited, truncated or
   foreign one raises a :class:`~torchcomm.experiment.errors.RecordError` naming the file,
   never merged.

Seeds: the one scheme of every experiment is :mod:`torchcomm.experiment.seeding` (re-exported here).

Example:
    >>> import dataclasses, tempfile, pathlib
    >>> @dataclasses.dataclass(frozen=True)
    ... class Toy:
    ...     trials: int = 2
    ...     seed: int = 0
    >>> with tempfile.TemporaryDirectory() as d:
    ...     with open_run(pathlib.Path(d) / "run", "toy", Toy()) as run:
    ...         _ = run.write_record("part_0", {"sum": 1.5})
    ...         _ = run.write_results({"sum": run.records()["part_0"]["sum"]})
    ...     print(sorted(p.name for p in run.path.iterdir()))
    ...     try:
    ...         open_run(run.path, "toy", Toy(trials=3)).open()
    ...     except RunFolderError as e:
    ...         print(str(e).split(":")[0].replace(d, "D"))
    ['.lock', 'config.json', 'partial', 'results.json']
    --out D/run holds another config of toy (trials
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterable

from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment import records as _records
from torchcomm.experiment.errors import RecordError, RunError, RunFolderError
from torchcomm.experiment.seeding import (SEED_SCHEME, batch_subseed, require_seed_scheme, seed_scheme_of,  # noqa: F401
                                         subseed)  # re-exported: the run folder records the scheme

__all__ = ["RUN_FORMAT", "CONFIG_FILE", "RESULTS_FILE", "LOCK_FILE", "PARTIAL_DIR", "RunError",
           "RunFolderError", "RecordError", "SEED_SCHEME", "subseed", "batch_subseed", "require_seed_scheme",
           "seed_scheme_of", "folder_lock", "check_writable", "check_run_folder", "RunFolder", "NoRunFolder",
           "open_run", "run_in_folder", "begin_outputs", "read_run_config", "config_diff"]

RUN_FORMAT = "torchcomm.run/1"
CONFIG_FILE = "config.json"
RESULTS_FILE = "results.json"
LOCK_FILE = ".lock"
PARTIAL_DIR = "partial"
#: names inside a run folder that do not make it "non-empty" (the runtime's own)
IGNORED = (LOCK_FILE, ".sweep.lock", ".ray")
@contextlib.contextmanager
def folder_lock(folder, *, name: str = LOCK_FILE, error: type = RunFolderError):
    """Hold an exclusive ``filelock`` lock on ``folder/name`` (non-blocking) for the block.

    Raises:
        error: another process holds it (the message names the folder and the lock file).
    """
    import filelock

    folder = Path(folder)
    lock = filelock.FileLock(str(folder / name), timeout=0)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise error(f"another process is running on {folder} (lock {folder / name}); wait for it or use "
                    "another --out") from None
    try:
        yield lock
    finally:
        lock.release()  # a killed process releases it too (the OS drops its lock)


def check_writable(path, *, flag: str = "--out", error: type = RunFolderError) -> Path:
    """Refuse a run-folder path that is a file or cannot be written; leaves nothing behind.

    The nearest existing folder on the path is probed by creating and removing a temporary
    entry (permission bits alone do not tell, e.g. for root or read-only mounts).

    Raises:
        error: ``path`` (or a parent) is a file, or the folder cannot be created / written.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise error(f"{flag} {path} is a file, not a folder")
    probe = path
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise error(f"{flag} {path}: {probe} is a file, so the folder cannot be created")
    try:
        tmp = tempfile.mkdtemp(prefix=".tc-probe-", dir=probe)
        os.rmdir(tmp)
    except OSError as e:
        what = "is not writable" if probe == path else f"cannot be created ({probe} is not writable)"
        raise error(f"{flag} {path} {what}: {e.strerror or e}") from None
    return path


def config_diff(old: dict, new: dict, limit: int = 6) -> str:
    """``"key: old -> new; ..."`` over the flattened dotted keys of two config dicts."""
    ob, nb = _log.flatten(old or {}), _log.flatten(new or {})

    def show(d, k):
        return repr(d[k]) if k in d else "(absent)"

    parts = [f"{k}: {show(ob, k)} -> {show(nb, k)}" for k in sorted(set(ob) | set(nb))
             if k not in ob or k not in nb or ob[k] != nb[k]]
    more = f"; ... ({len(parts) - limit} more)" if len(parts) > limit else ""
    return "; ".join(parts[:limit]) + more if parts else "the configs differ"


def read_run_config(path, *, error: type = RunFolderError) -> dict:
    """The parsed ``config.json`` of a run folder (or the file itself); errors name the file."""
    path = Path(path)
    if path.is_dir():
        path = path / CONFIG_FILE
    data = _records.read_json(path, what="config file", error=error)
    if not isinstance(data, dict) or not isinstance(data.get("config"), dict):
        raise error(f"config file {path} holds no run config (expected an object with a 'config' mapping)")
    return data


def check_run_folder(path, experiment: str, config, *, flag: str = "--out", ignored: Iterable[str] = IGNORED) -> bool:
    """Check, writing nothing, that ``path`` may hold a run of ``experiment`` with ``config``.

    Returns:
        ``True`` if the folder is new or empty, ``False`` if it holds this very run (resume).

    Raises:
        RunFolderError: a file, unwritable, non-empty without ``config.json``, or a
            ``config.json`` of another experiment or another config (message with the diff).
    """
    path = Path(path)
    check_writable(path, flag=flag)
    manifest = path / CONFIG_FILE
    if manifest.exists():
        old = read_run_config(manifest)
        if old.get("experiment") != experiment:
            raise RunFolderError(f"{flag} {path} holds a run of {old.get('experiment')!r}, not {experiment!r} "
                                 f"({manifest}); use another {flag}; nothing was written")
        scheme = seed_scheme_of(experiment)
        if scheme is not None and old.get("seeds") != scheme:
            made = (f"seed scheme {old['seeds']!r}" if old.get("seeds") else
                    "the additive seeds of before commit 6e6cc27 (no 'seeds' entry)")
            raise RunFolderError(f"{flag} {path} holds a run of {experiment} made with {made} ({manifest}); this "
                                 f"code draws with the seed scheme {scheme!r}, so its checkpoints cannot be resumed "
                                 f"or merged; use another {flag}, or delete the folder to start over; nothing was "
                                 "written")
        # the identity rule of torchcomm.experiment.config.added_field: a field added since the
        # folder was written, at its default, is no difference (old folders resume)
        want = _records.normalize(_config.identity_dict(config))
        have = _config.stored_identity(type(config), old["config"])
        if have != want:
            diff = config_diff(have, want)
            raise RunFolderError(f"{flag} {path} holds another config of {experiment} ({diff}); use another {flag}, "
                                 "or delete the folder to start over; nothing was written")
        return False
    if path.exists():
        other = sorted(p.name for p in path.iterdir() if p.name not in tuple(ignored))
        if other:
            found = ", ".join(other[:5]) + (", ..." if len(other) > 5 else "")
            raise RunFolderError(f"{flag} {path} is not empty and holds no {CONFIG_FILE} (found {found}); use a new "
                                 "or empty folder; nothing was written")
    return True


class RunFolder:
    """The run folder of one experiment and one config (see the module docstring).

    Args:
        path: the folder (created on :meth:`open`).
        experiment: the experiment's name (``"chain_game"``).
        config: the run's config dataclass instance.
        run_name: written into ``config.json`` (default ``<experiment>_<config hash>``).
        flag: how messages name the folder (``"--out"``).
        keep_results: keep an existing ``results.json`` on open (default: remove it, so
            the folder looks unfinished until :meth:`write_results`).

    Use as a context manager (``with RunFolder(...) as run:``) or :meth:`open` /
    :meth:`close`. ``run.new`` tells whether the folder was new (else a resume).
    """

    def __init__(self, path, experiment: str, config, *, run_name: str | None = None, flag: str = "--out",
                 keep_results: bool = False):
        if not isinstance(experiment, str) or not experiment:
            raise RunError(f"experiment: expected a non-empty name, got {experiment!r}")
        self.path = Path(path)
        self.experiment = experiment
        self.config = config
        self.config_hash = _config.config_hash(config, 16)
        self.run_name = run_name or f"{experiment}_{self.config_hash[:8]}"
        self.flag = flag
        self.keep_results = keep_results
        self.new: bool | None = None
        self._lock = None

    # -- lifecycle

    def check(self) -> bool:
        """:func:`check_run_folder` for this run (writes nothing)."""
        return check_run_folder(self.path, self.experiment, self.config, flag=self.flag)

    def open(self) -> "RunFolder":
        """Check, create, lock, check again, write ``config.json`` (new folder) and remove a
        stale ``results.json``. Idempotent while open."""
        if self._lock is not None:
            return self
        self.check()
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise RunFolderError(f"{self.flag} {self.path} cannot be created: {e.strerror or e}") from None
        stack = contextlib.ExitStack()
        stack.enter_context(folder_lock(self.path))
        try:
            self.new = self.check()
            if self.new:
                _log.write_json(self.path / CONFIG_FILE, {
                    "format": RUN_FORMAT, "experiment": self.experiment, "config_hash": self.config_hash,
                    "run_name": self.run_name, "seeds": SEED_SCHEME, "config": _config.to_dict(self.config)})
            elif not self.keep_results:
                (self.path / RESULTS_FILE).unlink(missing_ok=True)
            _records.remove_leftovers(self.path)
        except BaseException:
            stack.close()
            raise
        self._lock = stack
        return self

    def close(self) -> None:
        """Release the lock."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self) -> "RunFolder":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _need_open(self):
        if self._lock is None:
            raise RunError(f"run folder {self.path} is not open (use `with RunFolder(...)` or .open())")

    # -- checkpoints

    @property
    def partial(self) -> Path:
        """``<path>/partial``: the checkpoint records."""
        return self.path / PARTIAL_DIR

    def record_path(self, key: str) -> Path:
        if not isinstance(key, str) or not key or "/" in key or key.startswith("."):
            raise RunError(f"record key: expected a file-name stem, got {key!r}")
        return self.partial / f"{key}.json"

    def write_record(self, key: str, payload: Any, **meta) -> Path:
        """Checkpoint ``payload`` as ``partial/<key>.json`` (atomic, checksummed)."""
        self._need_open()
        return _records.write_record(self.record_path(key), payload, experiment=self.experiment,
                                     config_hash=self.config_hash, key=key, **meta)

    def read_record(self, key: str) -> Any:
        """The checked payload of ``partial/<key>.json``, or ``None`` if there is none.

        Raises:
            RecordError: the file is truncated, edited or of another experiment / config.
        """
        path = self.record_path(key)
        if not path.exists():
            return None
        return _records.read_record(path, experiment=self.experiment, config_hash=self.config_hash, key=key)

    def records(self) -> dict:
        """Every checkpoint as ``{key: payload}`` (sorted by key), each checked; leftovers of
        killed writes are removed.

        Raises:
            RecordError: any record (or any other file in ``partial/``) that does not check.
        """
        _records.remove_leftovers(self.partial)
        out = {}
        if self.partial.is_dir():
            for p in sorted(self.partial.iterdir()):
                if p.suffix != ".json":
                    raise RecordError(f"{p} is not a checkpoint record of this run; remove it or use another "
                                      f"{self.flag}")
                out[p.stem] = _records.read_record(p, experiment=self.experiment, config_hash=self.config_hash,
                                                   key=p.stem)
        return out

    # -- outputs

    def file(self, name: str) -> Path:
        """``<path>/<name>`` (for the experiment's own writers: figures, TensorBoard)."""
        return self.path / name

    def write_json(self, name: str, obj: Any) -> Path:
        self._need_open()
        return _log.write_json(self.path / name, obj)

    def write_text(self, name: str, text: str) -> Path:
        self._need_open()
        return _log.write_text(self.path / name, text)

    def write_csv(self, name: str, rows) -> Path:
        self._need_open()
        return _log.write_csv(self.path / name, rows)

    def write_results(self, obj: Any, name: str = RESULTS_FILE) -> Path:
        """Write the results file — call it last: its presence marks the run finished."""
        self._need_open()
        return _log.write_json(self.path / name, obj)

    @property
    def finished(self) -> bool:
        """Whether ``results.json`` exists."""
        return (self.path / RESULTS_FILE).exists()


class NoRunFolder:
    """The stand-in :func:`open_run` returns for ``path=None`` (an in-memory run): nothing is
    written, no checkpoint exists, so experiment code needs no ``if out is not None`` branches."""

    path = None
    new = True
    finished = False

    def __init__(self, experiment: str, config, **_):
        self.experiment, self.config = experiment, config
        self.config_hash = _config.config_hash(config, 16)

    def open(self) -> "NoRunFolder":
        return self

    def close(self) -> None:
        pass

    def __enter__(self) -> "NoRunFolder":
        return self

    def __exit__(self, *exc) -> None:
        pass

    def read_record(self, key: str):
        return None

    def records(self) -> dict:
        return {}

    def write_record(self, key: str, payload: Any, **meta) -> None:
        return None

    def write_json(self, name: str, obj: Any) -> None:
        return None

    def write_text(self, name: str, text: str) -> None:
        return None

    def write_csv(self, name: str, rows) -> None:
        return None

    def write_results(self, obj: Any, name: str = RESULTS_FILE) -> None:
        return None


def begin_outputs(out, config, experiment: str, run_name: str) -> Path:
    """Start writing an experiment's outputs into ``out``: the folder, its ``config.json`` (a run
    folder has it from the start; a bare folder gets it now) and no ``results.json`` until the
    caller writes it last, so a folder without it is unfinished.

    Returns:
        ``out`` as a :class:`~pathlib.Path`.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if not (out / CONFIG_FILE).exists():
        _config.save_config(config, out / CONFIG_FILE, experiment=experiment, run_name=run_name)
    (out / RESULTS_FILE).unlink(missing_ok=True)
    return out


def open_run(path, experiment: str, config, **kwargs) -> "RunFolder | NoRunFolder":
    """A :class:`RunFolder` on ``path`` (not yet open: use it in a ``with`` statement), or a
    :class:`NoRunFolder` that writes nothing when ``path`` is ``None``.

    Example:
        >>> import dataclasses
        >>> @dataclasses.dataclass(frozen=True)
        ... class Toy:
        ...     seed: int = 0
        >>> with open_run(None, "toy", Toy()) as run:
        ...     run.write_record("part", {"x": 1}), run.read_record("part"), run.records()
        (None, None, {})
    """
    if path is None:
        return NoRunFolder(experiment, config, **kwargs)
    return RunFolder(path, experiment, config, **kwargs)


def run_in_folder(out, experiment: str, config, body: Callable[[Any], Any],
                  write: Callable[[Any, Path], Any] | None = None, *, run_name: str | None = None) -> Any:
    """The tail of every experiment's run function: ``body(run)`` inside the run folder ``out``,
    then its outputs, ``results.json`` last.

    :func:`open_run` holds the folder for the whole call (a lock; a folder of another
    experiment or config refused before anything is written; ``config.json`` first; a stale
    ``results.json`` removed), ``body`` runs with the open folder (its checkpoints), and with
    ``out`` given ``write(result, out)`` writes the experiment's outputs (reports, figures,
    TensorBoard) under the same lock, ``results.json`` last. A killed run therefore never looks
    finished, and a run that returned always does: a ``write`` that leaves no ``results.json``
    is an error.

    Args:
        out: the run folder, or ``None``: nothing is written (``body`` gets a
            :class:`NoRunFolder`, ``write`` is not called).
        experiment: the experiment's name.
        config: the run's config dataclass instance (checked by the caller).
        body: ``run -> result``, the experiment's work.
        write: ``(result, out) -> Any``, the experiment's writer (its ``write_outputs``); ``None``:
            ``results.json`` is ``result.to_dict()``, written last.
        run_name: written into ``config.json``.

    Returns:
        ``body``'s result.

    Raises:
        RunFolderError: ``out`` cannot hold this run (nothing written).
        RunError: ``write`` returned without writing ``results.json``.

    Example:
        >>> import dataclasses, json, tempfile, pathlib
        >>> @dataclasses.dataclass(frozen=True)
        ... class Toy:
        ...     seed: int = 0
        >>> class Res:
        ...     def to_dict(self):
        ...         return {"sum": 3}
        >>> with tempfile.TemporaryDirectory() as d:
        ...     got = run_in_folder(pathlib.Path(d) / "run", "toy", Toy(), lambda run: Res())
        ...     json.loads((pathlib.Path(d) / "run" / RESULTS_FILE).read_text())
        {'sum': 3}
    """
    path = None if out is None else Path(out)
    with open_run(path, experiment, config, run_name=run_name) as run:
        result = body(run)
        if path is not None:
            if write is None:
                run.write_results(result.to_dict())
            else:
                write(result, path)
                if not (path / RESULTS_FILE).is_file():
                    raise RunError(f"{experiment}: its writer returned without writing {path / RESULTS_FILE}; a "
                                   "finished run must write its results last")
    return result
