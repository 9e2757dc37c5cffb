"""Dataclass configs <-> CLI overrides <-> JSON, validated; run names.

One frozen dataclass per experiment (STYLE "Experiments, configs, logging"). Nested
dataclasses are addressed with dotted keys (``beta.gamma=0.9``). Unknown keys and values of
the wrong type are errors (:class:`ConfigError`, a ``ValueError``) naming the key, the
expected type and the value got — never a silent default.

Supported field types: ``int``, ``float``, ``bool``, ``str``, ``tuple[X, ...]`` /
``list[X]`` of those, ``X | None``, ``Literal[...]`` and nested dataclasses.

Example:
    >>> import dataclasses
    >>> @dataclasses.dataclass(frozen=True)
    ... class Opt:
    ...     lr: float = 0.1
    >>> @dataclasses.dataclass(frozen=True)
    ... class Cfg:
    ...     trials: int = 10
    ...     thetas: tuple[float, ...] = (0.0, 1e-3)
    ...     opt: Opt = Opt()
    >>> cfg = apply_overrides(Cfg(), ["trials=3", "opt.lr=0.5", "thetas=0,0.01"])
    >>> cfg
    Cfg(trials=3, thetas=(0.0, 0.01), opt=Opt(lr=0.5))
    >>> from_dict(Cfg, to_dict(cfg)) == cfg
    True
    >>> apply_overrides(Cfg(), ["trails=3"])
    Traceback (most recent call last):
    ...
    torchcomm.experiment.config.ConfigError: unknown config key 'trails' (valid keys: opt.lr, thetas, trials)
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import json
import types
import typing
from pathlib import Path
from typing import Any, Iterable, Mapping

__all__ = [
    "ConfigError",
    "to_dict",
    "from_dict",
    "flat_keys",
    "field_types",
    "parse_assignments",
    "apply_overrides",
    "to_overrides",
    "config_hash",
    "added_field",
    "ADDED",
    "identity_dict",
    "stored_identity",
    "run_name",
    "save_config",
    "load_config",
    "require",
    "format_value",
]


class ConfigError(ValueError):
    """A config key is unknown, or its value has the wrong type or is out of range."""


def require(cond: bool, msg: str) -> None:
    """Raise :class:`ConfigError` with ``msg`` unless ``cond`` (config validation)."""
    if not cond:
        raise ConfigError(msg)


def _is_dataclass_type(tp) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _hints(cls) -> dict:
    # Nested config classes defined in a local scope are not in the module globals: resolve
    # their (string) annotations from the types of the fields' defaults as well.
    local = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING and dataclasses.is_dataclass(f.default):
            local[type(f.default).__name__] = type(f.default)
    return typing.get_type_hints(cls, localns=local)


def field_types(cls) -> dict:
    """``{field name: resolved type}`` of a config dataclass (string annotations resolved,
    nested config classes defined in a local scope included)."""
    return _hints(cls)


def _fields(cls) -> list:
    return [f for f in dataclasses.fields(cls) if f.init]


def _type_name(tp) -> str:
    if tp is type(None):
        return "None"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def to_dict(cfg) -> dict:
    """A config as plain JSON-able values (tuples become lists), nested as the dataclass.

    Args:
        cfg: a dataclass instance.

    Returns:
        ``dict``.
    """
    return _as_dict(cfg, identity=False)


def _as_dict(cfg, identity: bool) -> dict:
    # to_dict (identity=False) and identity_dict (True: added fields at their default left out)
    out = {}
    for f in _fields(type(cfg)):
        v = getattr(cfg, f.name)
        if identity and f.metadata.get(ADDED) and f.default is not dataclasses.MISSING and v == f.default:
            continue
        if dataclasses.is_dataclass(v):
            out[f.name] = _as_dict(v, identity)
        elif isinstance(v, (tuple, list)):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def flat_keys(cls, prefix: str = "") -> list[str]:
    """All dotted keys of a config class, sorted."""
    hints = _hints(cls)
    keys = []
    for f in _fields(cls):
        tp = hints[f.name]
        if _is_dataclass_type(tp):
            keys += flat_keys(tp, f"{prefix}{f.name}.")
        else:
            keys.append(prefix + f.name)
    return sorted(keys)


def _convert(key: str, tp, value, *, from_string: bool):
    """Check (JSON value) or parse (CLI string) ``value`` as type ``tp``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)

    def bad(expected=None):
        return ConfigError(f"config key {key!r}: expected {expected or _type_name(tp)}, got {value!r}")

    if origin in (typing.Union, types.UnionType):
        if type(None) in args and (value is None or (from_string and str(value).lower() in ("none", "null"))):
            return None
        rest = [a for a in args if a is not type(None)]
        for a in rest:
            try:
                return _convert(key, a, value, from_string=from_string)
            except ConfigError:
                pass
        raise bad(" or ".join(_type_name(a) for a in args))
    if origin is typing.Literal:
        for a in args:
            if value == a or (from_string and str(a) == value):
                return a
        raise bad("one of " + ", ".join(repr(a) for a in args))
    if origin in (tuple, list):
        elem = args[0] if args else Any
        if from_string and isinstance(value, str):
            s = value.strip()
            if s.startswith("["):
                try:
                    items = json.loads(s)
                except json.JSONDecodeError:
                    raise bad(f"a comma-separated or JSON list of {_type_name(elem)}") from None
                parsed = [_convert(f"{key}[{i}]", elem, x, from_string=False) for i, x in enumerate(items)]
            else:
                items = [x.strip() for x in s.split(",")] if s else []
                parsed = [_convert(f"{key}[{i}]", elem, x, from_string=True) for i, x in enumerate(items)]
        elif isinstance(value, (list, tuple)):
            parsed = [_convert(f"{key}[{i}]", elem, x, from_string=from_string) for i, x in enumerate(value)]
        else:
            raise bad(f"a list of {_type_name(elem)}")
        return tuple(parsed) if origin is tuple else parsed
    if tp is Any:
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
        if from_string and isinstance(value, str):
            low = value.strip().lower()
            if low in ("true", "1", "yes", "on"):
                return True
            if low in ("false", "0", "no", "off"):
                return False
        raise bad("bool (true/false)")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if from_string and isinstance(value, str):
            try:
                return int(value.strip())
            except ValueError:
                raise bad() from None
        raise bad()
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if from_string and isinstance(value, str):
            try:
                return float(value.strip())
            except ValueError:
                raise bad() from None
        raise bad()
    if tp is str:
        if isinstance(value, str):
            return value
        raise bad()
    raise ConfigError(f"config key {key!r}: unsupported field type {_type_name(tp)}")


def _build(cls, values: Mapping, prefix: str, *, from_string: bool, base=None):
    if not isinstance(values, Mapping):
        raise ConfigError(f"config key {prefix.rstrip('.') or '<root>'!r}: expected a mapping, got {values!r}")
    hints = _hints(cls)
    names = {f.name for f in _fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"unknown config key {prefix + unknown[0]!r} (valid keys: {', '.join(flat_keys(cls, prefix))})")
    kwargs = {}
    for name in names:
        tp = hints[name]
        sub_base = getattr(base, name) if base is not None and not isinstance(base, type) else None
        if _is_dataclass_type(tp):
            start = sub_base if sub_base is not None else tp()
            if name in values:
                kwargs[name] = _build(tp, values[name], f"{prefix}{name}.", from_string=from_string, base=start)
            else:
                kwargs[name] = start
        elif name in values:
            kwargs[name] = _convert(prefix + name, tp, values[name], from_string=from_string)
    try:
        if base is not None and not isinstance(base, type):
            return dataclasses.replace(base, **kwargs)
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        raise ConfigError(f"invalid config{(' ' + prefix.rstrip('.')) if prefix else ''}: {e}") from None


def from_dict(cls, values: Mapping, *, base=None):
    """Build (or update ``base``) from nested JSON values, strictly.

    Args:
        cls: the config dataclass.
        values: nested mapping as written by :func:`to_dict` (missing keys keep defaults).
        base: optional instance to update instead of the defaults.

    Returns:
        a ``cls`` instance.

    Raises:
        ConfigError: unknown key, wrong type, or a value the dataclass rejects.
    """
    return _build(cls, values, "", from_string=False, base=base)


def parse_assignments(items: Iterable[str]) -> dict:
    """``["a.b=1", "c=x"]`` -> nested ``{"a": {"b": "1"}, "c": "x"}`` (values stay strings)."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected key=value")
        key, value = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"override {item!r}: empty key")
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r}: {p!r} is not a section")
        node[parts[-1]] = value
    return out


def apply_overrides(cfg, items: Iterable[str]):
    """Apply CLI overrides ``key=value`` (dotted keys for nested configs) to ``cfg``.

    Values are parsed by the field's type: ints, floats, ``true/false``, ``none``, lists
    as ``a,b,c`` or JSON ``[a, b, c]``.

    Returns:
        a new config.
    """
    return _build(type(cfg), parse_assignments(items), "", from_string=True, base=cfg)


def format_value(v) -> str:
    """A config value as written in a ``key=value`` override (parsed back by :func:`apply_overrides`)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if v is None:
        return "none"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return json.dumps([x for x in v])
    return str(v)


def to_overrides(cfg, prefix: str = "") -> list[str]:
    """The ``key=value`` overrides that rebuild ``cfg`` exactly from the defaults."""
    out = []
    for f in _fields(type(cfg)):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out += to_overrides(v, f"{prefix}{f.name}.")
        else:
            out.append(f"{prefix}{f.name}={format_value(v)}")
    return out


#: ``dataclasses.field`` metadata key of a field added to a config after its hash was fixed
#: (:func:`added_field`).
ADDED = "torchcomm.added_field"


def added_field(default, **kwargs):
    """A config field added after runs of the config exist: part of the config's identity
    (its hash, the run-folder check) only where its value differs from ``default``.

    **The identity rule.** A config's identity is :func:`identity_dict`: every field, except
    the fields declared with ``added_field`` whose value equals their default. A config whose
    added fields are all at their defaults therefore has exactly the hash it had before those
    fields existed — run folders and checkpoint records written before the field was added
    stay valid and resume — and a config that sets one to another value is another config.
    Declare every field added to a released config this way (plain fields of a new config
    need not be).

    Args:
        default: the field's default (an immutable value).
        **kwargs: passed to :func:`dataclasses.field`.

    Example:
        >>> @dataclasses.dataclass(frozen=True)
        ... class Old:
        ...     trials: int = 2
        >>> @dataclasses.dataclass(frozen=True)
        ... class New:
        ...     trials: int = 2
        ...     offset: int = added_field(0)
        >>> config_hash(New()) == config_hash(Old()) != config_hash(New(offset=1))
        True
    """
    meta = dict(kwargs.pop("metadata", None) or {})
    meta[ADDED] = True
    return dataclasses.field(default=default, metadata=meta, **kwargs)


def _json_value(v):
    if dataclasses.is_dataclass(v):
        return to_dict(v)
    if isinstance(v, (tuple, list)):
        return [_json_value(x) for x in v]
    return v


def identity_dict(cfg) -> dict:
    """:func:`to_dict` without the :func:`added_field` fields that are at their defaults:
    what :func:`config_hash` hashes and the run-folder check compares."""
    return _as_dict(cfg, identity=True)


def stored_identity(cls, values):
    """The identity (:func:`identity_dict`) of a stored config mapping of class ``cls``,
    without building it: the :func:`added_field` keys whose stored value equals the field's
    default are dropped (keys absent from the mapping stay absent). Anything else —
    unknown keys, missing plain keys, other values — is kept as stored, so a comparison
    with :func:`identity_dict` of a config shows it."""
    if not isinstance(values, Mapping) or not _is_dataclass_type(cls):
        return values
    hints = _hints(cls)
    by_name = {f.name: f for f in _fields(cls)}
    out = {}
    for k, v in values.items():
        f = by_name.get(k)
        if f is not None and f.metadata.get(ADDED) and f.default is not dataclasses.MISSING \
                and json.loads(json.dumps(_json_value(f.default), default=str)) == v:
            continue
        if f is not None and _is_dataclass_type(hints.get(k)):
            v = stored_identity(hints[k], v)
        out[k] = v
    return out


def config_hash(cfg, length: int = 8) -> str:
    """Short stable hash of a config's identity (:func:`identity_dict`) as JSON (sorted keys).

    For a config without :func:`added_field` fields (or with all of them at their defaults)
    this is the hash of the whole :func:`to_dict`, as it always was."""
    blob = json.dumps(identity_dict(cfg), sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:length]


def run_name(experiment: str, scenario: str, cfg, when: _dt.datetime | None = None) -> str:
    """``<experiment>_<scenario>_<short-hash>_<date>``, e.g. ``chain_game_R4A4_1a2b3c4d_20260101-120000``."""
    when = when or _dt.datetime.now(_dt.timezone.utc)
    return f"{experiment}_{scenario}_{config_hash(cfg)}_{when.strftime('%Y%m%d-%H%M%S')}"


def save_config(cfg, path, **extra) -> Path:
    """Write the resolved config (plus ``extra`` top-level entries) as JSON, atomically."""
    from torchcomm.experiment.logging import write_json

    return write_json(path, {**extra, "config": to_dict(cfg)})


def load_config(cls, path):
    """Read a config written by :func:`save_config` (or a bare config mapping).

    Raises:
        ConfigError: the file is missing, unreadable or truncated (the message names it),
            or its values do not fit ``cls``.
    """
    from torchcomm.experiment.records import read_json

    data = read_json(path, what="config file", error=ConfigError)
    if isinstance(data, dict) and "config" in data and isinstance(data["config"], dict):
        data = data["config"]
    return from_dict(cls, data)
