"""Experiment infrastructure: configs (dataclass <-> CLI <-> JSON), the run-folder runtime,
TensorBoard and results writers, the generic sweep, and the experiments themselves.

DESIGN.md §4 layer 5; imports the library and ``sims``, never the other way round.

Modules, one job each:

- :mod:`~torchcomm.experiment.config` — config dataclasses <-> ``key=value`` overrides <-> JSON, hashes
  (``added_field``: a field added later leaves the hash of configs at its default unchanged), run names.
- :mod:`~torchcomm.experiment.cli` — the command line generated from a config dataclass; every error exit 2.
- :mod:`~torchcomm.experiment.runtime` — :class:`RunFolder`: lock, ownership check, config first, results last;
  the one seeding scheme (``subseed``, ``batch_subseed``: hashed sub-seeds keyed by name).
- :mod:`~torchcomm.experiment.records` — checksummed checkpoint records and strict JSON reading.
- :mod:`~torchcomm.experiment.errors` — the runtime's error types (all ``ValueError``).
- :mod:`~torchcomm.experiment.devices` — ``check_device``.
- :mod:`~torchcomm.experiment.logging` — atomic JSON / CSV / text / figure writers, TensorBoard helpers.
- :mod:`~torchcomm.experiment.registry` — experiments by name (the sweep knows none).
- :mod:`~torchcomm.experiment.plan`, :mod:`~torchcomm.experiment.stats`,
  :mod:`~torchcomm.experiment.chunk_records`, :mod:`~torchcomm.experiment.backends`,
  :mod:`~torchcomm.experiment.progress`, :mod:`~torchcomm.experiment.sweep` — the sweep:
  plan, merge statistics, chunk records, local/Ray backends, progress, run and results.
- :mod:`~torchcomm.experiment.beta` — the β-schedule config shared by the experiments.
- :mod:`~torchcomm.experiment.planner_config` — the Dec-MCTS fields shared by the experiments that run it.
- the experiments, one package each, each registering itself with the registry:
  :mod:`~torchcomm.experiment.chain_game` (config, run, results, merge, claims, plots, report,
  registration), :mod:`~torchcomm.experiment.budget` (config, envs, run, stats, gap,
  results, plots, report, registration) and :mod:`~torchcomm.experiment.info_gathering`
  (config, worlds, policies, scenario, calibration, references, claims, results, merge, run,
  plots, report, registration).
"""

from torchcomm.experiment.config import (
    ConfigError,
    added_field,
    apply_overrides,
    config_hash,
    format_value,
    from_dict,
    load_config,
    parse_assignments,
    require,
    run_name,
    save_config,
    to_dict,
    to_overrides,
)
from torchcomm.experiment.errors import RecordError, RunError, RunFolderError, SweepError
from torchcomm.experiment.logging import (
    flatten,
    log_curve,
    log_figure,
    log_hparams,
    matrix_figure,
    open_writer,
    read_results,
    write_csv,
    write_figures,
    write_json,
    write_text,
)
from torchcomm.experiment.runtime import RunFolder, batch_subseed, open_run, subseed

__all__ = [
    "ConfigError",
    "RecordError",
    "RunError",
    "RunFolder",
    "RunFolderError",
    "SweepError",
    "apply_overrides",
    "config_hash",
    "flatten",
    "format_value",
    "from_dict",
    "load_config",
    "log_curve",
    "log_figure",
    "log_hparams",
    "matrix_figure",
    "open_run",
    "open_writer",
    "parse_assignments",
    "read_results",
    "require",
    "run_name",
    "save_config",
    "subseed",
    "batch_subseed",
    "added_field",
    "to_dict",
    "to_overrides",
    "write_csv",
    "write_figures",
    "write_json",
    "write_text",
]
