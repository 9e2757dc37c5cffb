"""The one order every experiment writes its run folder's outputs in (issue #10).

:func:`write_run_outputs`: the folder and its ``config.json`` (:func:`~torchcomm.experiment.runtime.begin_outputs`,
which also removes a stale ``results.json``), the experiment's tables (text and CSV), its
figures (built once, shared by the PNG files and TensorBoard), its TensorBoard runs, and
``results.json`` **last**, so a folder that lacks it is unfinished and a killed writer never
leaves a run that looks finished. Each experiment's ``report.write_outputs`` passes only what
differs: file contents, a figure builder and a TensorBoard writer.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping

from torchcomm.experiment import logging as _log
from torchcomm.experiment.runtime import RESULTS_FILE, begin_outputs

__all__ = ["write_run_outputs"]


def write_run_outputs(out, config, experiment: str, run_name: str, results: Mapping[str, Any], *,
                      texts: Mapping[str, str] | None = None, csvs: Mapping[str, list] | None = None,
                      make_figures: Callable[[], dict] | None = None, figures: bool = True,
                      tensorboard: Callable[[Path, dict], None] | None = None) -> Path:
    """Write a run folder's outputs in the shared order, ``results.json`` last.

    Args:
        out: the run folder (created when missing).
        config: the experiment's config dataclass (its ``config.json`` when the folder has none).
        experiment: the experiment's registered name.
        run_name: the run's name (in ``config.json``).
        results: the JSON object written to ``results.json`` (``Results.to_dict()``).
        texts: file name -> text (``results.md``, ``tables.md``, ...).
        csvs: file name -> rows (a list of dicts, :func:`torchcomm.experiment.logging.write_csv`).
        make_figures: builds ``{name: figure}``; called only when figures or TensorBoard are
            written, once for both.
        figures: write the figures as ``<name>.png``.
        tensorboard: ``(out, figs) -> None`` writes the TensorBoard runs (``None``: none).

    Returns:
        ``out`` as a :class:`~pathlib.Path`.

    Example:
        >>> import dataclasses, json, tempfile
        >>> @dataclasses.dataclass(frozen=True)
        ... class Toy:
        ...     seed: int = 0
        >>> with tempfile.TemporaryDirectory() as d:
        ...     out = write_run_outputs(Path(d) / "run", Toy(), "toy", "toy_run", {"answer": 42},
        ...                             texts={"results.md": "# toy"})
        ...     sorted(p.name for p in out.iterdir()), json.loads((out / "results.json").read_text())
        (['config.json', 'results.json', 'results.md'], {'answer': 42})
    """
    out = begin_outputs(out, config, experiment, run_name)  # no results.json until the end
    for name, rows in (csvs or {}).items():
        _log.write_csv(out / name, rows)
    for name, text in (texts or {}).items():
        _log.write_text(out / name, text)
    figs = make_figures() if make_figures is not None and (figures or tensorboard is not None) else {}
    if figures:
        _log.write_figures(out, figs)
    if tensorboard is not None:
        tensorboard(out, figs)
    _log.write_json(out / RESULTS_FILE, results)
    return out
