"""Experiment infrastructure: configs (dataclass <-> CLI <-> JSON), TensorBoard and results
writers, and the experiments themselves (:mod:`torchcomm.experiment.chain_game`).

DESIGN.md §4 layer 5; imports the library and ``sims``, never the other way round.
"""

from torchcomm.experiment.config import (
    ConfigError,
    apply_overrides,
    config_hash,
    from_dict,
    load_config,
    parse_assignments,
    run_name,
    save_config,
    to_dict,
    to_overrides,
)
from torchcomm.experiment.logging import (
    flatten,
    log_curve,
    log_figure,
    log_hparams,
    matrix_figure,
    open_writer,
    write_csv,
    write_json,
    write_text,
)

__all__ = [
    "ConfigError",
    "apply_overrides",
    "config_hash",
    "flatten",
    "from_dict",
    "load_config",
    "log_curve",
    "log_figure",
    "log_hparams",
    "matrix_figure",
    "open_writer",
    "parse_assignments",
    "run_name",
    "save_config",
    "to_dict",
    "to_overrides",
    "write_csv",
    "write_json",
    "write_text",
]
