"""The records of a sweep folder: the manifest ``sweep.json``, one checksummed record per
finished chunk, the folder check and the lock.

``<out>/sweep.json`` (the plan and its hash) is written first; every finished chunk is then
written to ``<out>/chunks/p<point>_c<chunk>.json`` atomically (temp file + rename) with the
sweep's hash, the chunk's config hash and a SHA-1 of its result (the ``torchcomm.sweep/1``
envelope, kept so that existing sweep folders resume). A record that does not parse,
belongs to another sweep, has another config or a wrong checksum is a
:class:`~torchcomm.experiment.errors.SweepError` naming the file, never merged. ``<out>`` of
another sweep (or any non-empty folder that is not a sweep) is refused before anything is
written. The lock is :func:`torchcomm.experiment.runtime.folder_lock` (``filelock``) on
``<out>/.sweep.lock``.
"""

from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

from torchcomm.experiment import config as _config
from torchcomm.experiment import records as _records
from torchcomm.experiment import runtime as _runtime
from torchcomm.experiment.errors import SweepError
from torchcomm.experiment.plan import FORMAT, Chunk, SweepPlan

__all__ = ["MANIFEST", "LOCK", "make_record", "load_record", "scan", "check_folder", "locked", "manifest_diff"]

MANIFEST = "sweep.json"
LOCK = ".sweep.lock"
_RECORD = re.compile(r"^p(\d{4,})_c(\d{4,})\.json$")
_IGNORED_NAMES = (LOCK, ".ray", _runtime.LOCK_FILE)  # ours, inside the run folder


def _sha(obj) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, allow_nan=False).encode()).hexdigest()


def make_record(plan: SweepPlan, chunk: Chunk, payload: dict, backend: str) -> dict:
    """The record of a finished chunk (``payload`` from ``execute_chunk``)."""
    return {"format": FORMAT, "experiment": plan.experiment.name, "sweep_hash": plan.hash,
            "point": chunk.point, "chunk": chunk.index, "chunk_hash": chunk.hash,
            "trials": chunk.trials, "seed": chunk.seed, "threads": plan.threads, "backend": backend,
            "seconds": payload["seconds"], "host": payload.get("host"), "pid": payload.get("pid"),
            "config": _config.to_dict(chunk.config), "result_sha1": _sha(payload["result"]),
            "result": payload["result"]}


def load_record(path: Path, plan: SweepPlan, chunk: Chunk) -> dict:
    """The checked record of ``chunk`` at ``path``; any mismatch is a SweepError naming the file."""
    hint = "delete that file to recompute the chunk, or use another --out"
    try:
        rec = _records.read_json(path, what="chunk record", error=SweepError)
    except SweepError as e:
        raise SweepError(f"{e}; {hint}") from None
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        raise SweepError(f"chunk record {path} is not a {FORMAT} record; {hint}")
    if rec.get("sweep_hash") != plan.hash:
        raise SweepError(f"chunk record {path} belongs to another sweep (sweep hash {rec.get('sweep_hash')!r}, "
                         f"this sweep {plan.hash!r}); {hint}")
    if (rec.get("point"), rec.get("chunk"), rec.get("chunk_hash")) != (chunk.point, chunk.index, chunk.hash) \
            or rec.get("config") != _records.normalize(_config.to_dict(chunk.config)):  # JSON form: nested tuples are lists
        raise SweepError(f"chunk record {path} is for another chunk config (chunk hash {rec.get('chunk_hash')!r}, "
                         f"expected {chunk.hash!r}); {hint}")
    if "result" not in rec or rec.get("result_sha1") != _sha(rec["result"]):
        raise SweepError(f"chunk record {path} fails its checksum (result edited or damaged); {hint}")
    return rec


def scan(out: Path, plan: SweepPlan, log) -> dict:
    """Validated records by chunk key; temp leftovers of a killed write are removed."""
    folder = out / "chunks"
    if not folder.exists():
        return {}
    for name in _records.remove_leftovers(folder):  # half-written by a killed process: never a record
        log(f"removed an unfinished write {name}")
    by_key = {c.key: c for c in plan.chunks}
    done = {}
    for path in sorted(folder.iterdir()):
        m = _RECORD.match(path.name)
        key = path.name[:-5] if m else None
        if key not in by_key:
            raise SweepError(f"{path} is not a chunk record of this sweep ({len(by_key)} chunks, p0000_c0000.json .. "
                             f"{plan.chunks[-1].key}.json); remove it or use another --out")
        done[key] = load_record(path, plan, by_key[key])
    return done


def manifest_diff(old: dict, new: dict) -> str:
    """What differs between two ``sweep.json`` manifests, for the refusal message."""
    parts = []
    for k in ("experiment", "threads", "chunk_trials", "seed_stride"):
        if old.get(k) != new.get(k):
            parts.append(f"{k}: {old.get(k)!r} -> {new.get(k)!r}")
    if old.get("grid") != new.get("grid"):
        parts.append(f"grid: {old.get('grid')!r} -> {new.get('grid')!r}")
    diff = _runtime.config_diff(old.get("base") or {}, new.get("base") or {}, limit=6)
    if diff != "the configs differ":
        parts.append(diff)
    return "; ".join(parts[:6]) or "the resolved points differ"


def check_folder(out: Path, plan: SweepPlan) -> bool:
    """Refuse a folder that is not this sweep's, before writing anything. True if it is new."""
    _runtime.check_writable(out, error=SweepError)
    manifest = out / MANIFEST
    if manifest.exists():
        try:
            old = _records.read_json(manifest, what="sweep manifest", error=SweepError)
        except SweepError as e:
            raise SweepError(f"{e}; nothing was written") from None
        if not isinstance(old, dict) or old.get("format") != FORMAT:
            raise SweepError(f"{manifest} is not a {FORMAT} manifest; nothing was written")
        if old.get("sweep_hash") != plan.hash:
            raise SweepError(
                f"--out {out} holds another sweep (hash {old.get('sweep_hash')}, {old.get('experiment')}, "
                f"{len(old.get('points') or [])} points) than this command's (hash {plan.hash}): "
                f"{manifest_diff(old, plan.manifest())}. Use another --out, or delete the folder to start over; "
                "nothing was written")
        return False
    if out.exists():
        other = sorted(p.name for p in out.iterdir() if p.name not in _IGNORED_NAMES)
        if other:
            raise SweepError(f"--out {out} is not empty and holds no sweep.json (found {', '.join(other[:5])}"
                             f"{', ...' if len(other) > 5 else ''}); use a new or empty folder; nothing was written")
    return True


def locked(out: Path):
    """The sweep folder's lock (``filelock``, non-blocking): a second process gets a SweepError."""
    return _runtime.folder_lock(out, name=LOCK, error=SweepError)
