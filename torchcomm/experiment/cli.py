"""One config and CLI layer for every experiment script: the command line generated from
the config dataclass, and every error one line on stderr with exit status 2.

:class:`ConfigCli` builds an ``argparse`` parser from a config dataclass:

- one flag per config key, nested keys dotted (``--trials 3``, ``--beta.gamma 0.9``; a key
  with ``_`` also answers to ``-``: ``--noise-scale``); list fields take ``a,b,c``, a JSON
  list or several words (``--thetas 0,1e-3`` = ``--thetas 0 1e-3``), and an empty list is
  an error;
- ``--config FILE`` (a JSON config, e.g. an earlier run's ``config.json``),
  ``--set key=value`` (repeatable, dotted keys), ``--print-config``, ``--out``,
  ``--threads``; precedence: defaults < ``--config`` < flags < ``--set``;
- validation once, before anything runs: unknown key, wrong type, a value the dataclass
  rejects, an unusable ``device`` (``meta``, CUDA without a GPU), ``--out`` that is a file or
  not writable (or, with ``experiment=``, a folder of another experiment or config),
  ``--threads -1``: each is ``<prog>: error: <message>`` and exit status 2.

Values are parsed by :func:`torchcomm.experiment.config.apply_overrides` (the same rules as
``--set`` and the sweep's ``--grid``). :func:`exit_on_error` gives the run itself the same
contract (a ``ValueError`` of the runtime — a damaged checkpoint, a locked folder — exits 2
with its one-line message).

Why argparse and not tyro (measured by ``benchmarks/bench_cli.py``, results in
``docs/results_sweep.md``): tyro 1.0.17 generates the same per-field flags (nested keys
dotted) and good help from the docstrings, but on the chain-game config an empty
``--thetas`` silently yields ``thetas=()``, the documented ``--thetas 0,1e-3,1e-2`` is
rejected, its errors are boxed panels of 5-11 lines rather than one line, it has no
``--set key=value``, and it costs ~0.4 s of imports (argparse: ~15 ms). Each is fixable only
by wrapping tyro in about as much code as this module; the device check and ``--set`` would
be ours either way.

Example:
    >>> import dataclasses
    >>> @dataclasses.dataclass(frozen=True)
    ... class Opt:
    ...     lr: float = 0.1
    >>> @dataclasses.dataclass(frozen=True)
    ... class Cfg:
    ...     trials: int = 10
    ...     seed: int = 0
    ...     thetas: tuple[float, ...] = (0.0,)
    ...     opt: Opt = Opt()
    >>> cli = ConfigCli(Cfg, prog="toy.py")
    >>> args, cfg = cli.parse(["--trials", "3", "--thetas", "0", "1e-3", "--set", "opt.lr=0.5"])
    >>> cfg
    Cfg(trials=3, seed=0, thetas=(0.0, 0.001), opt=Opt(lr=0.5))
    >>> cli.parse(["--thetas", ""])
    Traceback (most recent call last):
    ...
    SystemExit: 2
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import re
import sys
import types
import typing
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from torchcomm.experiment import config as _config
from torchcomm.experiment.config import ConfigError
from torchcomm.experiment.devices import check_device
from torchcomm.experiment.errors import RunError

__all__ = ["ArgumentParser", "ConfigCli", "add_config_options", "resolve_config", "check_threads", "check_out",
           "set_threads", "fail", "exit_on_error", "field_docs", "list_keys", "CLI_ERRORS"]

#: Exceptions that mean "bad input or a run folder that is not ours": one line, exit 2.
CLI_ERRORS = (ConfigError, RunError, OSError)


class ArgumentParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose errors are one line (``prog: error: msg``), exit 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        fail(self.prog, f"{message} (see --help)")


def fail(prog: str, message: str):
    """Print ``<prog>: error: <message>`` (one line) to stderr and exit with status 2."""
    one = " ".join(str(message).split())
    print(f"{prog}: error: {one}", file=sys.stderr, flush=True)
    raise SystemExit(2)


@contextlib.contextmanager
def exit_on_error(prog: str, errors: tuple = CLI_ERRORS):
    """Turn ``errors`` raised in the block into :func:`fail` (one line, exit 2)."""
    try:
        yield
    except errors as e:
        fail(prog, str(e))


# ----------------------------------------------------------------------------- field info


def _flat_fields(cls, prefix: str = "") -> list:
    """``[(dotted key, type, default, field doc)]`` of every leaf config field."""
    hints = _config.field_types(cls)
    docs = field_docs(cls)
    out = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        if isinstance(tp, type) and dataclasses.is_dataclass(tp):
            out += _flat_fields(tp, f"{prefix}{f.name}.")
        else:
            out.append((prefix + f.name, tp, default, docs.get(f.name, "")))
    return out


def field_docs(cls) -> dict:
    """``{field: description}`` from the ``Attributes:`` section of a Google-style class docstring.

    Example:
        >>> class C:
        ...     '''A config.
        ...
        ...     Attributes:
        ...         trials: trials per run,
        ...             and per policy.
        ...         seed: base seed.
        ...     '''
        >>> field_docs(C)
        {'trials': 'trials per run, and per policy.', 'seed': 'base seed.'}
    """
    strong, weak = {}, {}
    for base in reversed(getattr(cls, "__mro__", (cls,))):  # inherited fields (a shared base config) first
        if base is not object:
            own, shared = _own_field_docs(base)
            strong.update(own)
            weak.update(shared)
    return {**weak, **strong} if weak else strong


def _own_field_docs(cls) -> tuple:
    """``(docs of single entries, docs of entries naming several fields)`` of ``cls``'s own
    docstring; an entry ``a, b, c: text`` (possibly over two lines) documents each name only
    where no single entry (of the class or a base) does."""
    doc = (cls.__dict__.get("__doc__") if isinstance(cls, type) else cls.__doc__) or ""
    doc = doc.expandtabs()
    lines = doc.splitlines()
    out, shared, cur, indent, inside, pending = {}, {}, None, None, False, []
    for line in lines:
        if re.match(r"^\s*Attributes:\s*$", line):
            inside, cur, indent = True, None, None
            continue
        if not inside:
            continue
        if not line.strip():
            cur = None
            continue
        ind = len(line) - len(line.lstrip())
        m = re.match(r"^\s*((?:\w+\s*,\s*)*\w+)(?:\s*\([^)]*\))?:\s*(.*)$", line)
        lead = re.match(r"^\s*((?:\w+\s*,\s*)+)$", line)
        if lead and (indent is None or ind == indent):
            indent = ind
            pending += [x.strip() for x in lead.group(1).split(",") if x.strip()]
            cur = None
        elif m and (indent is None or ind == indent):
            indent = ind
            names = pending + [x.strip() for x in m.group(1).split(",")]
            pending = []
            cur = tuple(names)
            target = out if len(names) == 1 else shared
            for n in names:
                target[n] = m.group(2).strip()
        elif cur is not None and indent is not None and ind > indent:
            target = out if len(cur) == 1 else shared
            for n in cur:
                target[n] = (target[n] + " " + line.strip()).strip()
        elif indent is not None and ind < indent:
            inside = False
    return out, shared


def _is_list(tp) -> bool:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_is_list(a) for a in typing.get_args(tp) if a is not type(None))
    return origin in (tuple, list)


def list_keys(cls) -> list:
    """Dotted keys of the list-valued fields of a config class."""
    return [k for k, tp, _, _ in _flat_fields(cls) if _is_list(tp)]


def _type_label(tp) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Literal:
        return "{" + ",".join(str(a) for a in args) + "}"
    if origin in (tuple, list):
        return f"{_type_label(args[0]) if args else 'X'},..."
    if origin is not None and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        return "|".join(_type_label(a) for a in rest) + "|none"
    return getattr(tp, "__name__", str(tp)).upper()


# ----------------------------------------------------------------------------- pieces


def check_threads(n, *, lo: int = 0, flag: str = "--threads") -> int:
    """``n`` if it is an int ``>= lo``, else :class:`ConfigError` (``0``: torch's default)."""
    if not isinstance(n, int) or isinstance(n, bool) or n < lo:
        extra = " (0 keeps torch's default)" if lo == 0 else ""
        raise ConfigError(f"{flag}: expected an int >= {lo}{extra}, got {n!r}")
    return n


def set_threads(n: int) -> None:
    """``torch.set_num_threads(n)`` unless ``n`` is 0 (torch's default)."""
    if n:
        import torch

        torch.set_num_threads(n)


def check_out(out, *, experiment: str | None = None, config=None, flag: str = "--out") -> Path:
    """Refuse, writing nothing, an ``--out`` that is a file or not writable; with
    ``experiment`` and ``config``, also a folder of another experiment or config.

    Raises:
        RunFolderError: the folder cannot be this run's (message names it).
    """
    from torchcomm.experiment import runtime

    out = Path(out)
    if experiment is not None and config is not None:
        runtime.check_run_folder(out, experiment, config, flag=flag)
    else:
        runtime.check_writable(out, flag=flag)
    return out


def add_config_options(parser: argparse.ArgumentParser, *, config_help: str | None = None,
                       set_help: str | None = None, print_config: bool = True) -> argparse.ArgumentParser:
    """Add ``--config FILE``, ``--set KEY=VALUE`` (repeatable) and ``--print-config``."""
    parser.add_argument("--config", type=Path, default=None, metavar="FILE",
                        help=config_help or "JSON config (a config.json of an earlier run works)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help=set_help or "override any config key (dotted for nested: beta.gamma=0.9); repeatable")
    if print_config:
        parser.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    return parser


def _check_nonempty(items: Iterable[tuple], lists: set):
    for source, key, value in items:
        if key in lists and isinstance(value, str) and not value.strip():
            where = f"--{key}" if source == "flag" else f"--set {key}="
            raise ConfigError(f"{where}: expected at least one value, got an empty list"
                              + ("" if source == "flag" else f" (write {key}=[] for none)"))


def resolve_config(config_cls, args, *, flags: Mapping[str, str] | None = None, base=None):
    """Defaults (or ``base``) < ``--config`` < flags < ``--set``; raises :class:`ConfigError`.

    Args:
        config_cls: the config dataclass.
        args: parsed namespace with ``config`` (a path or None) and ``overrides``.
        flags: ``{namespace attribute: config key}`` of the generated flags (values are
            strings or lists of strings; ``None`` = not given).
        base: start from this config instead of the defaults (before ``--config``).
    """
    cfg = base if base is not None else config_cls()
    if getattr(args, "config", None) is not None:
        cfg = _config.load_config(config_cls, args.config)
    items = []
    for attr, key in (flags or {}).items():
        v = getattr(args, attr, None)
        if v is None:
            continue
        if isinstance(v, list):
            v = v[0] if len(v) == 1 else ",".join(v)
        items.append(("flag", key, v))
    for item in getattr(args, "overrides", None) or []:
        if "=" in item:
            k, v = item.split("=", 1)
            items.append(("set", k.strip(), v))
    _check_nonempty(items, set(list_keys(config_cls)))
    overrides = [f"{key}={v}" for src, key, v in items if src == "flag"] + list(getattr(args, "overrides", None) or [])
    cfg = _config.apply_overrides(cfg, overrides)
    if "device" in _config.flat_keys(config_cls):
        check_device(cfg.device)
    return cfg


# ----------------------------------------------------------------------------- the CLI


class ConfigCli:
    """A command line generated from a config dataclass (see the module docstring).

    Args:
        config_cls: the experiment's frozen config dataclass.
        prog: program name in messages (``"chain_game.py"``).
        description: help text head (a script's ``__doc__`` works: its first paragraph is
            the summary, the rest the epilog).
        fields: ``"all"`` (a flag per config key) or the keys that get a flag (the others
            through ``--set``).
        aliases: extra flag names, ``{"theta": "thetas"}``.
        experiment: the experiment's name; when given, ``--out`` of another experiment or
            another config is refused before the run (:func:`check_out`).
        out: add ``--out`` (default ``True``).
        threads: default of ``--threads`` (``None``: no ``--threads`` flag).
        threads_min: smallest ``--threads`` accepted (``0`` = torch's default allowed).
    """

    RESERVED = ("out", "config", "set", "print_config", "threads", "help", "no_progress", "quiet")

    def __init__(self, config_cls, *, prog: str, description: str = "", fields: str | Sequence[str] = "all",
                 aliases: Mapping[str, str] | None = None, experiment: str | None = None, out: bool = True,
                 threads: int | None = 1, threads_min: int = 0):
        if not (isinstance(config_cls, type) and dataclasses.is_dataclass(config_cls)):
            raise TypeError(f"config_cls: expected a dataclass type, got {config_cls!r}")
        self.config_cls = config_cls
        self.prog = prog
        self.description = description or ""
        keys = _config.flat_keys(config_cls)
        wanted = keys if fields == "all" else list(fields)
        unknown = [k for k in wanted if k not in keys]
        if unknown:
            raise ConfigError(f"fields: unknown config keys {unknown} (valid keys: {', '.join(keys)})")
        self.fields = [k for k in wanted if k not in self.RESERVED]
        self.aliases = dict(aliases or {})
        for a, k in self.aliases.items():
            if k not in keys:
                raise ConfigError(f"aliases: {a!r} -> unknown config key {k!r}")
        self.experiment = experiment
        self.out = out
        self.threads = threads
        self.threads_min = threads_min
        self._flags: dict = {}  # namespace attribute -> config key

    def build_parser(self, parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
        """The parser: common options, then one flag per selected config key."""
        head, _, rest = self.description.strip().partition("\n\n")
        if parser is None:
            parser = ArgumentParser(prog=self.prog, description=head or None, epilog=rest or None, allow_abbrev=False,
                                    formatter_class=argparse.RawDescriptionHelpFormatter)
        if self.out:
            parser.add_argument("--out", type=Path, default=None, help="run folder (default: runs/<run name>)")
        add_config_options(parser)
        if self.threads is not None:
            parser.add_argument("--threads", type=int, default=self.threads,
                                help=f"torch CPU threads (default {self.threads}"
                                     + ("; 0 keeps torch's default)" if self.threads_min == 0 else ")"))
        info = {k: (tp, d, doc) for k, tp, d, doc in _flat_fields(self.config_cls)}
        group = parser.add_argument_group("config keys (values parsed as in --set)")
        self._flags = {}
        names = [(k, k) for k in self.fields] + [(a, k) for a, k in self.aliases.items()]
        for name, key in names:
            tp, default, doc = info[key]
            opts = [f"--{name}"] + ([f"--{name.replace('_', '-')}"] if "_" in name else [])
            attr = "cfg__" + name.replace(".", "__")
            shown = _config.format_value(default)
            text = (doc + " " if doc and name == key else f"alias of --{key}. " if name != key else "")
            kw = {"nargs": "+"} if _is_list(tp) else {}
            group.add_argument(*opts, dest=attr, default=None, metavar=_type_label(tp),
                               help=f"{text}(default {shown})".replace("%", "%%"), **kw)
            self._flags[attr] = key
        return parser

    def resolve(self, args) -> Any:
        """The config of parsed ``args``; raises :class:`ConfigError` (no exit)."""
        if not self._flags and (self.fields or self.aliases):
            self.build_parser()
        return resolve_config(self.config_cls, args, flags=self._flags)

    def parse(self, argv: Sequence[str] | None = None, parser: argparse.ArgumentParser | None = None) -> tuple:
        """Parse and validate ``argv``: ``(args, config)``; any error exits 2 with one line.

        With ``--print-config`` the resolved config is printed as JSON (``args.print_config``
        tells the caller to stop). ``--out`` and ``--threads`` are checked here, before
        anything is written.
        """
        parser = parser or self.build_parser()
        args = parser.parse_args(argv)
        with exit_on_error(self.prog):
            cfg = self.resolve(args)
            if getattr(args, "print_config", False):
                print(json.dumps(_config.to_dict(cfg), indent=2))
                return args, cfg
            if self.threads is not None:
                check_threads(args.threads, lo=self.threads_min)
            if self.out and args.out is not None:
                check_out(args.out, experiment=self.experiment, config=cfg)
        return args, cfg
