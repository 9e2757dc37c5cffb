"""Old home of the information-gathering sweep adapter, kept as an alias for this session: the
code is in :mod:`torchcomm.experiment.info_gathering.merge` and ``.registration``."""

from torchcomm.experiment.info_gathering.merge import (  # noqa: F401
    merge_sigma_calibration,
    ig_name,
    merge_info_gathering,
)
from torchcomm.experiment.info_gathering.registration import (  # noqa: F401
    EXPERIMENT,
    make_experiment,
    chunk_config,
    run,
    summary_rows,
)

__all__ = ["merge_info_gathering", "ig_name", "EXPERIMENT"]


# the old private names, kept as aliases this session (issue #10: no private name imported across modules)
_merge_sigma_calibration = merge_sigma_calibration
_experiment = make_experiment
