"""TensorBoard helpers (hierarchical tags, hparams in the same run, figures) and atomic
JSON / CSV / text writers.

Tags keep their ``/`` sections (``utility/mean``, ``comm/rate``, ``comm/requests/i_j``,
``time/...``). :func:`log_hparams` writes the hparams summary into the writer's own event
file — ``SummaryWriter.add_hparams`` as shipped opens a second run folder and rejects
nested values; here nested dicts are flattened with ``.``.

Every file writer here writes a temporary file in the target folder and renames it over
the target (``os.replace``), so a reader never sees half a file.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

__all__ = [
    "flatten",
    "open_writer",
    "log_curve",
    "log_hparams",
    "log_figure",
    "matrix_figure",
    "write_text",
    "write_json",
    "write_csv",
    "write_figures",
    "read_results",
    "to_jsonable",
]


def flatten(d: Mapping, sep: str = ".", prefix: str = "") -> dict:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}``.

    Example:
        >>> flatten({"beta": {"beta0": 1.0, "gamma": 0.95}, "trials": 4})
        {'beta.beta0': 1.0, 'beta.gamma': 0.95, 'trials': 4}
    """
    out = {}
    for k, v in d.items():
        key = f"{prefix}{sep}{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten(v, sep, key))
        else:
            out[key] = v
    return out


def to_jsonable(x: Any) -> Any:
    """Tensors/arrays to lists, tuples to lists, non-finite floats to ``None``."""
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        x = x.tolist()
    if isinstance(x, Mapping):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temp file in the same folder + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file normal permissions
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def _is_flat(x) -> bool:
    # a list of numbers (or of such lists) goes on one line: matrices stay readable
    return isinstance(x, list) and all(
        v is None or isinstance(v, (int, float)) or (isinstance(v, list) and _is_flat(v)) for v in x)


def _dumps(x, indent: int, level: int = 0) -> str:
    pad, inner = " " * (indent * level), " " * (indent * (level + 1))
    if isinstance(x, dict):
        if not x:
            return "{}"
        items = [f"{inner}{json.dumps(k)}: {_dumps(v, indent, level + 1)}" for k, v in x.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(x, list) and x and not _is_flat(x):
        return "[\n" + ",\n".join(inner + _dumps(v, indent, level + 1) for v in x) + "\n" + pad + "]"
    return json.dumps(x, allow_nan=False, separators=(", ", ": "))


def write_json(path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (number lists on one line), atomically.

    NaN / inf become ``null``; tensors and tuples become lists.
    """
    return write_text(path, _dumps(to_jsonable(obj), 2) + "\n")


def read_results(path) -> Any:
    """The JSON of ``results.json``: ``path`` is the file, or a run folder holding one.

    Raises:
        torchcomm.experiment.errors.RecordError: (a ``ValueError``) the file is missing,
            unreadable or truncated; the message names it.
    """
    from torchcomm.experiment.records import read_json

    path = Path(path)
    if path.is_dir():
        path = path / "results.json"
    return read_json(path, what="results file")


def write_csv(path, rows: Sequence[Mapping], fieldnames: Sequence[str] | None = None) -> Path:
    """Write dict rows as CSV, atomically; the header is the union of keys in order."""
    if fieldnames is None:
        fieldnames = []
        for r in rows:
            fieldnames += [k for k in r if k not in fieldnames]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fieldnames), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in to_jsonable(dict(r)).items()})
    return write_text(path, buf.getvalue())


def write_figures(out, figs: Mapping) -> None:
    """Save each ``name -> matplotlib figure`` as ``out/name.png``, atomically (temp file + rename)."""
    out = Path(out)
    for name, fig in figs.items():
        tmp = out / f".{name}.tmp.png"
        fig.savefig(tmp)
        os.replace(tmp, out / f"{name}.png")


def open_writer(logdir, **kwargs):
    """A :class:`torch.utils.tensorboard.SummaryWriter` on ``logdir`` (created)."""
    from torch.utils.tensorboard import SummaryWriter

    Path(logdir).mkdir(parents=True, exist_ok=True)
    return SummaryWriter(log_dir=str(logdir), **kwargs)


def log_curve(writer, tag: str, values: Iterable[float], start: int = 1) -> None:
    """One scalar per step: ``values[n]`` at step ``start + n``."""
    for n, v in enumerate(values):
        writer.add_scalar(tag, float(v), start + n)


def _hparam_value(v):
    if isinstance(v, bool) or isinstance(v, (int, float, str)):
        return v
    if v is None:
        return "none"
    if isinstance(v, (list, tuple)):
        return ",".join(str(x) for x in v)
    return str(v)


def log_hparams(writer, hparams: Mapping, metrics: Mapping[str, float], step: int = 0) -> dict:
    """Write hparams and their metrics into the writer's own run (not a sub-run).

    Nested ``hparams`` are flattened with ``.``; lists become comma-joined strings, ``None``
    the string ``"none"``. Each metric is also written as a scalar under its own tag (the
    hparams dashboard reads metric values from the run's scalars).

    Args:
        writer: a ``SummaryWriter``.
        hparams: possibly nested mapping of hyperparameters.
        metrics: ``tag -> value`` (e.g. ``{"utility/final": 2.9}``).
        step: step of the metric scalars.

    Returns:
        the flat hparams dict written.
    """
    from torch.utils.tensorboard.summary import hparams as hparams_summary

    flat = {k: _hparam_value(v) for k, v in flatten(hparams).items()}
    exp, ssi, sei = hparams_summary(flat, {k: float(v) for k, v in metrics.items()})
    for k, v in metrics.items():
        writer.add_scalar(k, float(v), step)
    fw = writer.file_writer  # public attribute (no private TensorBoard API); None once the writer is closed
    if fw is None:
        raise ValueError("log_hparams: writer: expected an open SummaryWriter, got a closed one")
    fw.add_summary(exp)
    fw.add_summary(ssi)
    fw.add_summary(sei)
    return flat


def log_figure(writer, tag: str, fig, step: int = 0) -> None:
    """A matplotlib figure as an image (the figure is left open)."""
    writer.add_figure(tag, fig, step, close=False)


def matrix_figure(matrix, *, title: str = "", xlabel: str = "replier j", ylabel: str = "requester i",
                  fmt: str = "{:.1f}", cmap: str = "viridis"):
    """Annotated heat map of a square matrix (e.g. request counts): a matplotlib ``Figure``."""
    from matplotlib.figure import Figure

    m = [[float(x) for x in row] for row in to_jsonable(matrix)]
    n_rows, n_cols = len(m), len(m[0]) if m else 0
    fig = Figure(figsize=(1.1 * n_cols + 1.8, 1.1 * n_rows + 1.0), dpi=100)
    ax = fig.add_subplot()
    im = ax.imshow(m, cmap=cmap, vmin=0)
    vmax = max((max(r) for r in m), default=0.0) or 1.0
    for i in range(n_rows):
        for j in range(n_cols):
            ax.text(j, i, fmt.format(m[i][j]), ha="center", va="center",
                    color="white" if m[i][j] < 0.6 * vmax else "black", fontsize=9)
    ax.set_xticks(range(n_cols))
    ax.set_yticks(range(n_rows))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.tight_layout()
    return fig
