"""Checksummed JSON records and strict JSON reading: the checkpoint format of every run.

A *record* is one JSON file holding a payload (any JSON value) in an envelope that names
what it belongs to::

    {"format": "torchcomm.record/1", "experiment": "info_gathering", "config_hash": "1a2b...",
     "key": "scenario_planned", "sha256": "<of the payload>", "meta": {...}, "payload": ...}

:func:`read_record` returns the payload only when the file parses, is a record of this
format, of this experiment, of this config hash, of this key, and the payload's SHA-256
matches; anything else raises :class:`~torchcomm.experiment.errors.RecordError` naming the
file — so an edited, truncated or foreign checkpoint is never merged. Records are written
atomically (temp file + rename, :func:`torchcomm.experiment.logging.write_json`), so a
killed writer leaves either the old file or a ``.<name>.*.tmp`` leftover that
:func:`remove_leftovers` deletes.

The checksum is over the canonical JSON of the payload (sorted keys, no NaN), computed
after the payload's JSON round trip, so what is checked is exactly what was written.

Example:
    >>> import tempfile, pathlib
    >>> with tempfile.TemporaryDirectory() as d:
    ...     p = write_record(pathlib.Path(d) / "a.json", {"x": [1.0, 2.5]}, experiment="toy",
    ...                      config_hash="abc", key="a")
    ...     read_record(p, experiment="toy", config_hash="abc", key="a")
    {'x': [1.0, 2.5]}
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from torchcomm.experiment.errors import RecordError

__all__ = ["FORMAT", "read_json", "read_file", "canonical_json", "checksum", "normalize", "make_record", "check_record",
           "write_record", "read_record", "remove_leftovers"]

#: Version tag of a record envelope.
FORMAT = "torchcomm.record/1"
_HINT = "delete that file to recompute its part, or use another --out"


def read_json(path, *, what: str = "file", error: type = RecordError) -> Any:
    """Parse the JSON file ``path``; any failure is ``error`` naming the file.

    Args:
        path: the file.
        what: how the message calls it (``"results file"``, ``"config file"``).
        error: the exception type raised (a ``ValueError`` subclass).

    Raises:
        error: the file is missing or unreadable, not UTF-8, or not complete JSON
            (e.g. truncated).

    Example:
        >>> import tempfile, pathlib
        >>> with tempfile.TemporaryDirectory() as d:
        ...     p = pathlib.Path(d) / "r.json"
        ...     _ = p.write_text('{"a": [1, 2')
        ...     try:
        ...         read_json(p)
        ...     except RecordError as e:
        ...         print(str(e).replace(d, "D"))
        file D/r.json is corrupted or truncated (not valid JSON: Expecting ',' delimiter at line 1 column 12)
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist") from None
    except UnicodeDecodeError as e:
        raise error(f"{what} {path} is corrupted (not UTF-8 text: {e.reason} at byte {e.start})") from None
    except OSError as e:
        raise error(f"{what} {path} cannot be read ({e.strerror or e})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise error(f"{what} {path} is corrupted or truncated (not valid JSON: {e.msg} at line {e.lineno} "
                    f"column {e.colno})") from None


def read_file(path, loader, *, what: str = "file", error: type = RecordError,
              hint: str = "delete it to recompute it, or use another --out") -> Any:
    """``loader(path)`` for a non-JSON file (a ``torch.save`` world, a checkpoint); any
    failure to read or decode it is ``error`` naming the file.

    Example:
        >>> try:
        ...     read_file("/nonexistent/world_3.pt", open, what="world file")
        ... except RecordError as e:
        ...     print(str(e).split(";")[0])
        world file /nonexistent/world_3.pt cannot be read (FileNotFoundError: No such file or directory)
    """
    path = Path(path)
    try:
        return loader(path)
    except (OSError, EOFError, RuntimeError, ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        detail = getattr(e, "strerror", None) or (str(e).splitlines() or [""])[0]
        raise error(f"{what} {path} cannot be read ({type(e).__name__}: {detail}); {hint}") from None


def normalize(obj: Any) -> Any:
    """``obj`` as it reads back from a JSON file (tuples -> lists, tensors -> lists, NaN -> None)."""
    from torchcomm.experiment.logging import to_jsonable

    return json.loads(json.dumps(to_jsonable(obj), allow_nan=False))


def canonical_json(obj: Any) -> bytes:
    """Sorted-key, compact, NaN-free JSON bytes of ``obj`` (what checksums are taken of)."""
    return json.dumps(obj, sort_keys=True, allow_nan=False, separators=(",", ":")).encode()


def checksum(obj: Any, algorithm: str = "sha256") -> str:
    """Hex digest of :func:`canonical_json` of ``obj``.

    Example:
        >>> checksum({"b": 1, "a": [1.5]}) == checksum({"a": [1.5], "b": 1})
        True
    """
    return hashlib.new(algorithm, canonical_json(obj)).hexdigest()


def make_record(payload: Any, *, experiment: str, config_hash: str, key: str, **meta) -> dict:
    """The record envelope of ``payload`` (normalised to its JSON form first)."""
    payload = normalize(payload)
    return {"format": FORMAT, "experiment": experiment, "config_hash": config_hash, "key": key,
            "sha256": checksum(payload), "meta": normalize(meta), "payload": payload}


def check_record(rec: Any, path, *, experiment: str, config_hash: str, key: str | None = None,
                 error: type = RecordError) -> Any:
    """The payload of the parsed record ``rec`` (read from ``path``), or ``error`` naming the file.

    Checks, in order: the envelope format, the experiment, the config hash, the key (when
    given) and the payload checksum.
    """
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        got = rec.get("format") if isinstance(rec, dict) else type(rec).__name__
        raise error(f"record {path} is not a {FORMAT} record (format {got!r}); {_HINT}")
    if rec.get("experiment") != experiment:
        raise error(f"record {path} belongs to experiment {rec.get('experiment')!r}, not {experiment!r}; {_HINT}")
    if rec.get("config_hash") != config_hash:
        raise error(f"record {path} belongs to another config (config hash {rec.get('config_hash')!r}, this run "
                    f"{config_hash!r}); {_HINT}")
    if key is not None and rec.get("key") != key:
        raise error(f"record {path} holds part {rec.get('key')!r}, not {key!r}; {_HINT}")
    if "payload" not in rec or rec.get("sha256") != checksum(rec["payload"]):
        raise error(f"record {path} fails its checksum (payload edited or damaged); {_HINT}")
    return rec["payload"]


def write_record(path, payload: Any, *, experiment: str, config_hash: str, key: str | None = None, **meta) -> Path:
    """Write ``payload`` as a record to ``path`` atomically (``key`` defaults to the file stem)."""
    from torchcomm.experiment.logging import write_json

    path = Path(path)
    return write_json(path, make_record(payload, experiment=experiment, config_hash=config_hash,
                                        key=path.stem if key is None else key, **meta))


def read_record(path, *, experiment: str, config_hash: str, key: str | None = None,
                error: type = RecordError) -> Any:
    """The checked payload of the record file ``path`` (``key`` defaults to the file stem).

    Raises:
        error: the file is missing, truncated, not a record, of another experiment or
            config or key, or its payload fails the checksum.
    """
    path = Path(path)
    rec = read_json(path, what="record", error=error)
    return check_record(rec, path, experiment=experiment, config_hash=config_hash,
                        key=path.stem if key is None else key, error=error)


def remove_leftovers(folder) -> list:
    """Delete the ``.<name>.*.tmp`` files a killed atomic write leaves in ``folder``; their names."""
    folder = Path(folder)
    gone = []
    if folder.is_dir():
        for p in sorted(folder.iterdir()):
            if p.name.startswith(".") and p.name.endswith(".tmp") and p.is_file():
                p.unlink(missing_ok=True)
                gone.append(p.name)
    return gone
