"""What makes a copy stale: calibration of ``σ`` at delivered replies, and a belief that models it.

The package, one job per module (every name is re-exported here):

- :mod:`torchcomm.staleness.measure`: the calibration statistics (:class:`CalibrationStats`,
  :func:`update_stats`), what a reply shows (:func:`set_changed`, :func:`measure_replies`) and
  :class:`MeasuredPolicy`;
- :mod:`torchcomm.staleness.report`: :func:`calibration_summary` / :func:`calibration_record`,
  their merge, the figure;
- :mod:`torchcomm.staleness.learn`: the online estimators of the calibrated belief (hazard,
  staleness curve, pair factors, noise fit, drift, the never-heard prior) and their kernels;
- :mod:`torchcomm.staleness.planner`: :class:`CalibratedPlanner`, :class:`CalibratedState`,
  :data:`CALIBRATED_VARIANTS`;
- :mod:`torchcomm.staleness.budget`: per-step request budgets instead of the θ rule
  (:func:`team_budget_plan`, :func:`share_budgets`; ``CalibratedPlanner(budget_share=...)``).

Issue #9, DESIGN §6 "Calibration is the belief's test". Shape letters (DESIGN §4): ``E`` trials
(any leading batch ``...``), ``R`` robots, ``K`` candidates, ``P`` particles, ``T`` horizon,
``D`` reward disks, ``B`` staleness bins.

**Calibration.** When robot ``j``'s reply reaches robot ``i`` (in use at step ``n + 1``), the
planner's decision at step ``n`` had predicted ``q^j(n+1)`` (the noiseless prediction, the first
step of the table's prediction) and assigned the node "no reply, one more step" the
uncertainty ``σ = sigma[i, j, 0, 1]``. The realised move is::

    e_ij = E_i[f^i | j <- (fresh q^j, fresh X̂^j)] - E_i[f^i | j <- (predicted q^j, old X̂^j)]

with every other robot (``i`` included) at ``i``'s noiseless one-step prediction — exactly the
quantity whose spread ``σ`` models. A calibrated belief has ``z = e / σ`` of unit spread and
about 68% of the replies with ``|e| <= σ``. :class:`CalibrationStats` accumulates, per pair and
per staleness ``τ`` of the reply (iterations since the copy in use was fresh, ``1..B``, the last
bin is ``>= B``), the counts a report needs; :func:`calibration_summary` reduces them.

- :class:`MeasuredPolicy` wraps any planned policy (``BeliefPlanner``, ``FirstContact(...)``)
  and measures it without changing a single decision or random draw.
- :class:`CalibratedPlanner` is the belief of issue #9 (``docs/belief_calibration.md``):
  today's particle table plus (1) a learned hazard of the teammate's candidate set changing and
  the squared utility change a change brings, folded into every DAG node; (2) the noise scale
  fitted online per pair from the observed ``z``; (3) a prior for never-heard teammates from how
  much their reachable candidates could change the observer's utility (no first-contact rule).

The measurement happens lazily at the next :meth:`decide`, because the fresh candidates (the
objective context) reach a policy only there (``observe`` is given the views, not the copies).
"""

from torchcomm.staleness.measure import (TAU_BINS, CalibrationStats, MemoDecision, Measured, MeasuredPolicy, Pending,
                                         RecordedStats, init_stats, measure_replies, one_step_prediction, set_changed,
                                         update_stats)
from torchcomm.staleness.budget import (first_action_differs, front_loaded_budgets, share_budgets, team_budget_plan,
                                        unheard_fill, unheard_floor)
from torchcomm.staleness.report import (calibration_record, calibration_summary, merge_calibration_records,
                                        plot_calibration)
from torchcomm.staleness.learn import change_probability, hazard_mle, random_walk_cover, substituted_local
from torchcomm.staleness.planner import CalibratedPlanner, CalibratedState
from torchcomm.staleness.variants import CALIBRATED_BELIEFS, CALIBRATED_VARIANTS

from torchcomm.staleness.measure import MeasureState, own_context, own_views, rounding_tolerance
from torchcomm.staleness.report import summary_of_sums, summary_of_totals
from torchcomm.staleness.learn import hazard_grid

__all__ = [
    "TAU_BINS",
    "CalibrationStats",
    "init_stats",
    "update_stats",
    "calibration_summary",
    "calibration_record",
    "merge_calibration_records",
    "plot_calibration",
    "substituted_local",
    "set_changed",
    "hazard_mle",
    "change_probability",
    "MeasuredPolicy",
    "CalibratedPlanner",
    "CalibratedState",
    "MemoDecision",
    "random_walk_cover",
    "Measured",
    "Pending",
    "measure_replies",
    "one_step_prediction",
    "CALIBRATED_VARIANTS",
    "CALIBRATED_BELIEFS",
    "RecordedStats",
    "share_budgets",
    "front_loaded_budgets",
    "unheard_floor",
    "team_budget_plan",
    "unheard_fill",
    "first_action_differs",
    "MeasureState",
    "own_views",
    "own_context",
    "rounding_tolerance",
    "summary_of_totals",
    "summary_of_sums",
    "hazard_grid",
]
