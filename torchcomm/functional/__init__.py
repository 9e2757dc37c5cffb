"""Public, unchecked, composable kernels (issue #10): pure functions on tensors.

The checked API (:mod:`torchcomm.update`, :mod:`torchcomm.objectives`, ...) validates once
at the boundary and calls these. Every kernel here is safe under autograd,
:func:`torch.func.vmap` and ``torch.compile(fullgraph=True)`` unless its docstring says
otherwise (no ``.item()``, no data-dependent Python branch, no write into an input);
randomness enters as tensor arguments. Shape letters as in DESIGN.md §4.

One submodule per area; each adds its import line below. A submodule here imports only
``torch``, ``torchcomm._checks`` and other ``torchcomm.functional`` submodules, never the
checked layer (``torchcomm.update``, ``torchcomm.objectives``, ...): those import this
package, and the cycle breaks the import.

Example:
    >>> import torch
    >>> from torchcomm import functional as F
    >>> q = torch.full((2, 3), 1 / 3)           # 2 robots, 3 candidates
    >>> F.q_update(q, F.chain_conditional(q), alpha=0.5, beta=1.0).shape
    torch.Size([2, 3])
"""

from torchcomm.functional.update import (
    FLOOR,
    entropy,
    noisy_q_update,
    noisy_q_update_nograd,
    q_update,
    sample_noise,
    uniform,
)
from torchcomm.functional.objectives import (
    chain_conditional,
    chain_expected_global,
    chain_expected_local,
    chain_influence,
    coverage_conditional,
    coverage_expected_global,
    coverage_expected_local,
    coverage_influence,
    coverage_miss_others,
    coverage_probabilities,
    coverage_value_weights,
    exclusive_prod,
)
from torchcomm.functional.objectives import coverage_conditional_influence, exclusive_prod_slabs

from torchcomm.functional.schedule import evaluate, lexmin, plan
from torchcomm.functional.budget import (
    BudgetPlan,
    improve_columns,
    plan_budget,
    plan_budget_exact,
    plan_budget_lagrangian,
    plan_priced,
    schedule_totals,
    step_budgets,
    off_diagonal_index,
)
from torchcomm.functional.belief import (
    Prediction,
    UncertaintyTable,
    particle_sigma,
    particle_sigma_nograd,
    predict,
    uncertainty_table,
    uncertainty_table_blocked,
)
from torchcomm.functional.belief import predict_influence
from torchcomm.functional.gaussian import (
    Linearisation,
    advance_covariance,
    gaussian_sigma,
    gaussian_table,
    jacobians,
    linearise,
)
from torchcomm.functional.gaussian import adjoint_vecs, predict_linearise
from torchcomm.functional.centralised import (
    Beam,
    BeamGraph,
    beam_graph,
    beam_init,
    beam_search,
    beam_step,
    path_cover,
    projected_beam_search,
    sparse_cover,
)
# tree search (DESIGN §2, issue #8): generic names (select, expand, ...), so as a submodule
from torchcomm.functional import mcts

__all__ = [
    # update (DESIGN §1.1, §1.3)
    "FLOOR",
    "entropy",
    "uniform",
    "q_update",
    "noisy_q_update",
    "noisy_q_update_nograd",
    "sample_noise",
    # objectives (DESIGN §1.2)
    "exclusive_prod",
    "chain_conditional",
    "chain_expected_local",
    "chain_expected_global",
    "chain_influence",
    "coverage_probabilities",
    "coverage_miss_others",
    "coverage_value_weights",
    "coverage_conditional",
    "coverage_expected_local",
    "coverage_expected_global",
    "coverage_influence",
    "coverage_conditional_influence",
    "exclusive_prod_slabs",
    # schedule (DESIGN §1.4) and budgets (§6, issue #12)
    "lexmin",
    "plan",
    "evaluate",
    "BudgetPlan",
    "plan_priced",
    "schedule_totals",
    "improve_columns",
    "plan_budget",
    "plan_budget_exact",
    "plan_budget_lagrangian",
    "step_budgets",
    "off_diagonal_index",
    # particle beliefs and sigma (DESIGN §1.3-1.4, issue #11)
    "Prediction",
    "UncertaintyTable",
    "predict",
    "particle_sigma",
    "particle_sigma_nograd",
    "uncertainty_table",
    "uncertainty_table_blocked",
    "predict_influence",
    # the Gaussian belief (DESIGN §6, issue #11)
    "Linearisation",
    "linearise",
    "jacobians",
    "advance_covariance",
    "gaussian_sigma",
    "gaussian_table",
    "adjoint_vecs",
    "predict_linearise",
    # reference planners' beam search (DESIGN §6, issue #8)
    "Beam",
    "BeamGraph",
    "beam_graph",
    "beam_init",
    "beam_step",
    "beam_search",
    "projected_beam_search",
    "path_cover",
    "sparse_cover",
    # tree-search kernels, as F.mcts.select / expand / rollout / backup / simulate (issue #8)
    "mcts",
]
