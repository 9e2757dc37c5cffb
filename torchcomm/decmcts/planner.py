"""The Dec-MCTS robot team planner (DESIGN.md §2) on top of :mod:`torchcomm.mcts`.

Shape letters (DESIGN.md §4): ``E`` trials, ``R`` robots, ``K`` candidates, ``D`` reward
disks, ``H`` max sequence length, ``V`` graph vertices, ``A`` max actions, ``B = E*R`` trees.

Every robot of every trial owns one tree; all ``B = E*R`` trees move through one batched
:func:`torchcomm.mcts.search` call per lock-step iteration. One iteration of robot ``i``
(:meth:`DecMCTS.local_step`, usable as the ``local_step`` of :func:`torchcomm.team.run_team`):

1. **Rewards from its copies.** ``vw^i = Coverage.value_weights`` of view ``i``, row ``i``:
   ``vw^i_d = w_d prod_{j != i} (1 - p^j_d)`` with ``p^j`` from ``i``'s copies of
   ``(q^j, cover^j)``; a path's rollout reward is ``sum_d vw^i_d covered(path)_d``, the exact
   ``E[f^i | x^i = path]`` (DESIGN §2 choice: exact by default).
2. **Grow the tree** by ``sims_per_iteration`` simulations (trees persist across iterations).
3. **Re-select** ``X̂^i`` = the top ``K`` nodes (:func:`torchcomm.mcts.top_candidates`) every
   ``reselect_every`` iterations (``τ_n = reselect_every * sims_per_iteration`` simulations).
   Rows with fewer than ``K`` real candidates are padded with duplicates of the best one
   (no mask, so no NaN and no special case downstream; a duplicate only splits its
   candidate's probability, never changes the argmax plan).
4. **Re-initialise** ``q^i`` when the candidate set changed (some new candidate's path is
   not among the old ones); when it did not change, ``q^i`` is carried over, permuted to
   the new order. Choice (``reinit``):

   * ``"values"`` (default): ``q^i[k] ∝ exp(c[k] / β)`` with ``c[k]`` the exact conditional
     utility of the new candidate under ``i``'s view — the Boltzmann distribution Eq. 2
     converges to for fixed utilities, so a changed set does not throw the optimisation
     back to uniform (early on, the set changes almost every iteration);
   * ``"uniform"``: ``q^i = 1/K``;
   * ``"carry"``: a candidate that was in the old set keeps its old probability, a new one
     enters with ``1/K``, then renormalised (the Q update, not the re-initialisation, moves
     ``q`` towards the new candidates: no jump to the best response when one candidate
     changes, so robots that change their sets at the same time do not all jump at once).
5. **Update** ``q^i <- Q(q^i, c)`` (:func:`torchcomm.update.q_update`, Eq. 2) with
   ``c[k] = E[f^i | x^i = k]`` under ``i``'s own view; β is the run's cooling schedule.

The plan of robot ``i`` is its candidate ``argmax_k q^i[k]``.

**Functional form** (mctx / TorchRL style, DESIGN §6): :func:`make_params` validates the
static configuration once (a frozen :class:`DecMCTSParams`), :func:`init` makes the
:class:`DecMCTSState` (trees, candidates and covers, champion, node covers, counters) and
:func:`step` ``(params, state, n, team, beta, *, generator) -> (state, q, ctx)`` is one
iteration, unchecked. :func:`team_step` makes it a ``local_step`` of
:func:`torchcomm.team.run_team` whose planner state lives in the team state
(``TeamState.local``). :class:`DecMCTS` is a thin stateful wrapper over these functions
(same results, bit for bit). Every tensor they create is on the inputs' device.

Worlds that differ per trial are stacked as **one disjoint graph**: trial ``e``'s vertex
``v`` is ``e*V + v`` (``V`` padded to the largest world, ``A`` to the largest out-degree);
disks keep their per-trial index ``d < D``, and the per-tree ``value_weights [B, D]`` say
what disk ``d`` is worth in that tree's trial. :class:`TrialCoverage` is the coverage
objective with per-trial weights ``[E, D]`` (the library's :class:`Coverage` broadcasts its
weights against the batch of each call, which for per-trial weights lines ``E`` up with the
view dim; this subclass aligns them with the trial dim of ``cover``).

Example:
    >>> import torch
    >>> from torchcomm.mcts import Graph
    >>> succ = torch.tensor([[1, 2], [0, 2], [0, 1]])
    >>> g = Graph(succ, torch.ones(3, 2), torch.eye(3, dtype=torch.bool))
    >>> planner = DecMCTS(g, roots=torch.tensor([[0, 1]]), budget=2.0,
    ...                   objective=TrialCoverage(torch.ones(1, 3)), iterations=3,
    ...                   sims_per_iteration=4, num_candidates=3, max_depth=2,
    ...                   generator=torch.Generator().manual_seed(0))
    >>> q0, ctx0 = planner.initial()
    >>> q0.shape, ctx0[0].shape
    (torch.Size([1, 2, 3]), torch.Size([1, 2, 3, 3]))
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_positive, check_tensor
from torchcomm.comm import CommPolicy
from torchcomm.mcts import (Graph, PreparedGraph, Tree, init_tree, path_cost, prepare_graph, rollout_policy, search,
                            top_candidates)
from torchcomm.objectives import Coverage, exclusive_prod
from torchcomm.functional import mcts as F
from torchcomm.functional.update import q_update as functional_q_update

__all__ = ["TrialCoverage", "DecMCTS", "FirstContact", "stack_graphs", "plan_reward", "ratio_policy",
           "lookahead_policy", "reinitialise_q", "REINIT", "CANDIDATES", "ROLLOUTS", "DecMCTSParams", "DecMCTSState",
           "make_params", "init", "initial", "step", "team_step", "own_value_weights", "plans", "candidate_costs"]

REINIT = ("values", "uniform", "carry")
#: candidate rules by name (the experiment configs accept exactly these); see :class:`DecMCTS`
CANDIDATES = ("mean", "value", "hybrid", "beam")
#: rollout policies by name (the experiment configs accept exactly these); see :class:`DecMCTS`
ROLLOUTS = ("uniform", "softmax", "greedy", "ratio", "ratio2")


class TrialCoverage(Coverage):
    """:class:`~torchcomm.objectives.Coverage` that insists on per-trial disk weights ``[E, D]``
    (``Coverage`` aligns them with the trial dim of ``cover``).

    The context ``cover`` of every call must have the trial dim ``E`` first:
    ``[E, R, K, D]`` (one robot's own candidates) or ``[E, R, R, K, D]`` (copies, observer
    dim second). ``q``'s batch right-aligns with ``cover``'s batch as usual, so extra
    leading dims of ``q`` (e.g. the horizon of the planner's predictions) are fine.

    Args:
        weights: ``[E, D]`` non-negative disk weights per trial (``[D]`` is one trial).
        normalize: divide each trial's weights by its total (utilities in ``[0, 1]``).

    Example:
        >>> cov = TrialCoverage(torch.tensor([[1.0, 3.0], [1.0, 1.0]]))
        >>> q = torch.ones(2, 1, 1)                      # 2 trials, 1 robot, 1 candidate
        >>> cover = torch.tensor([True, False]).expand(2, 1, 1, 2)
        >>> cov.expected_global(q, cover)
        tensor([0.2500, 0.5000])
    """

    def __init__(self, weights: Tensor, normalize: bool = True):
        check_tensor("weights", weights, min_dim=1, floating=True)
        if weights.dim() == 1:
            weights = weights.unsqueeze(0)
        if weights.dim() != 2:
            raise ValueError(f"weights: expected shape [E, D], got {tuple(weights.shape)}")
        super().__init__(weights, normalize=normalize)

    def __repr__(self) -> str:
        E, D = self.weights.shape
        return f"TrialCoverage(E={E}, D={D}, normalize={self.normalize})"


def stack_graphs(succs: Sequence[Tensor], edge_lens: Sequence[Tensor], covers: Sequence[Tensor]) -> tuple[Graph, int]:
    """Stack per-trial graphs into one disjoint :class:`~torchcomm.mcts.Graph`.

    Trial ``e``'s vertex ``v`` becomes ``e * V + v`` with ``V`` the largest vertex count
    (smaller worlds get isolated padding vertices); actions are padded to the largest
    out-degree ``A``; disks keep their per-trial index (``D`` = the largest disk count).

    Args:
        succs: ``E`` int64 ``[V_e, A_e]`` successor tables (``-1`` = no action).
        edge_lens: ``E`` float ``[V_e, A_e]`` edge lengths (``inf`` where none).
        covers: ``E`` bool ``[V_e, D_e]`` vertex covers.

    Returns:
        ``(graph, V)``: the stacked graph (``[E*V, A]``, ``[E*V, D]``) and the vertex offset
        per trial.
    """
    E = len(succs)
    if not (E == len(edge_lens) == len(covers)) or E == 0:
        raise ValueError(f"succs/edge_lens/covers: expected the same number >= 1 of trials, got {len(succs)}, {len(edge_lens)}, {len(covers)}")
    V = max(s.shape[0] for s in succs)
    A = max(s.shape[1] for s in succs)
    D = max(c.shape[1] for c in covers)
    dt, dev = edge_lens[0].dtype, succs[0].device
    succ = torch.full((E, V, A), -1, dtype=torch.int64, device=dev)
    elen = torch.full((E, V, A), math.inf, dtype=dt, device=dev)
    cov = torch.zeros((E, V, D), dtype=torch.bool, device=dev)
    for e, (s, ln, c) in enumerate(zip(succs, edge_lens, covers)):
        v, a = s.shape
        succ[e, :v, :a] = torch.where(s >= 0, s + e * V, s)
        elen[e, :v, :a] = ln
        cov[e, :v, : c.shape[1]] = c
    return Graph(succ.view(E * V, A), elen.view(E * V, A), cov.view(E * V, D)), V


def plan_reward(q: Tensor, cover: Tensor, weights: Tensor) -> Tensor:
    """Total weight covered by the union of every robot's argmax plan, as a fraction.

    Args:
        q: ``[E, R, K]``.
        cover: bool ``[E, R, K, D]``.
        weights: ``[E, D]`` raw disk weights.

    Returns:
        ``[E]`` fraction of the total weight covered by ``argmax_k q^i[k]`` of all robots.
    """
    k = q.argmax(-1)  # [E, R]
    c = cover.gather(2, k[..., None, None].expand(*k.shape, 1, cover.shape[-1])).squeeze(2)  # [E, R, D]
    covered = c.any(1).to(weights.dtype)
    return (covered * weights).sum(-1) / weights.sum(-1)


_RATIO_POLICIES: dict = {}


def ratio_policy(epsilon: float = 0.1):
    """Rollout step of largest uncovered value per unit edge length (a search ``rollout`` callable).

    At the walk's vertex, each feasible action ``a`` scores ``m_a / max(len_a, 1e-6)`` with
    ``m_a`` the value of the successor's disks not covered yet
    (:func:`torchcomm.functional.mcts.marginal_values`, the robot's value weights); ties go
    to the shorter edge. With probability ``epsilon`` (``u < epsilon``) the step is uniform
    over the feasible actions instead (``u / epsilon`` rescaled), as the ``"greedy"`` policy.

    Args:
        epsilon: in ``[0, 1]``.

    Returns:
        ``policy(ctx, vertex, cost, n, u, covered) -> column`` (int64 ``[B]``).
    """
    from torchcomm.functional.mcts import marginal_values

    eps = float(epsilon)
    if not 0.0 <= eps <= 1.0:
        raise ValueError(f"rollout_epsilon: expected a number in [0, 1], got {epsilon!r}")
    if eps in _RATIO_POLICIES:  # one callable per epsilon: a compiled search step is reused
        return _RATIO_POLICIES[eps]

    def policy(ctx, vertex, cost, n, u, covered):
        mv = marginal_values(ctx, vertex, covered)  # [B, A], the walk's length-sorted order
        A = mv.shape[1]
        ln = ctx.prep.walk_len.index_select(0, vertex).clamp(min=1e-6)
        ok = torch.arange(A, device=n.device)[None, :] < n[:, None]
        best = torch.where(ok, mv / ln, torch.full_like(mv, -math.inf)).argmax(-1)
        if eps <= 0.0:
            return best
        uni = torch.minimum((u / eps * n).long(), (n - 1).clamp(min=0))
        return torch.where(u < eps, uni, best)

    policy.uses_cover = True
    _RATIO_POLICIES[eps] = policy
    return policy


def lookahead_policy(budget: Tensor, *, top: int = 8, epsilon: float = 0.0):
    """Ratio rollout step with a two-step lookahead (a search ``rollout`` callable; ``"ratio2"``).

    At the walk's vertex ``v`` (path length ``cost`` so far, disks ``covered``), each feasible
    action ``a`` (edge length ``l_a``, successor ``s_a``, marginal uncovered value ``m_a``,
    :func:`torchcomm.functional.mcts.marginal_values`) scores

    ``score(a) = max(m_a / l_a, max_b (m_a + m_{b|a}) / (l_a + l_b))``

    over the actions ``b`` of ``s_a`` with ``cost + l_a + l_b <= budget``, where ``m_{b|a}`` is
    the value of ``b``'s successor's disks covered neither so far nor by ``s_a`` (lengths
    clamped at ``1e-6``). The step takes the feasible action of largest score (ties: the
    shorter edge). Only the ``top`` actions of largest one-step ratio ``m_a / l_a`` get the
    lookahead (the others score ``-inf``), which bounds the work per step to ``O(B top A C)``.
    With probability ``epsilon`` (``u < epsilon``) the step is uniform over the feasible
    actions instead (``u / epsilon`` rescaled), as in :func:`ratio_policy`.

    Args:
        budget: float ``[B]`` path-length budget of every tree of the search it is used in
            (the walk's feasibility two steps ahead needs it; the search's ``n`` only says
            which first steps fit).
        top: ``>= 1`` first-step actions looked ahead from.
        epsilon: in ``[0, 1]``.

    Returns:
        ``policy(ctx, vertex, cost, n, u, covered) -> column`` (int64 ``[B]``, a column of the
        walk's length-sorted row).

    Example:
        >>> from torchcomm.functional.mcts import build_prepared_graph, make_context
        >>> inf = math.inf   # 0 -> 1 (disk 0, worth 1) -> 3 (nothing); 0 -> 2 (nothing) -> 4 (disk 1, worth 3)
        >>> succ = torch.tensor([[1, 2], [3, -1], [4, -1], [-1, -1], [-1, -1]])
        >>> elen = torch.tensor([[1.0, 1.0], [1.0, inf], [1.0, inf], [inf, inf], [inf, inf]])
        >>> cover = torch.tensor([[0, 0], [1, 0], [0, 0], [0, 0], [0, 1]], dtype=torch.bool)
        >>> ctx = make_context(build_prepared_graph(Graph(succ, elen, cover), torch.float32),
        ...                    torch.tensor([[1.0, 3.0]]), 0.9, 1)
        >>> pol = lookahead_policy(torch.tensor([2.0]))   # (0 + 3) / 2 via vertex 2 beats 1 / 1 via vertex 1
        >>> covered = torch.zeros(1, 3, dtype=torch.bool)
        >>> int(pol(ctx, torch.tensor([0]), torch.tensor([0.0]), torch.tensor([2]), torch.tensor([0.5]), covered))
        1
    """
    from torchcomm.functional.mcts import marginal_values

    check_tensor("budget", budget, floating=True)
    if budget.dim() != 1:
        raise ValueError(f"budget: expected a float tensor [B], got shape {tuple(budget.shape)}")
    top = check_int("rollout_top", top, minimum=1)
    eps = float(epsilon)
    if isinstance(epsilon, bool) or not 0.0 <= eps <= 1.0:
        raise ValueError(f"rollout_epsilon: expected a number in [0, 1], got {epsilon!r}")

    def policy(ctx, vertex, cost, n, u, covered):
        prep = ctx.prep
        B, A = vertex.shape[0], prep.walk_succ.shape[1]
        k = min(top, A)
        bud = budget.to(cost.dtype)
        m1 = marginal_values(ctx, vertex, covered)  # [B, A] in the walk's length-sorted order
        l1 = prep.walk_len.index_select(0, vertex)
        ok1 = torch.arange(A, device=n.device)[None, :] < n[:, None]
        ninf = torch.full_like(m1, -math.inf)
        r1 = torch.where(ok1, m1 / l1.clamp(min=1e-6), ninf)
        cols = r1.topk(k, -1).indices if k < A else torch.arange(A, device=n.device).expand(B, A)  # [B, k]
        s1 = prep.walk_succ.index_select(0, vertex).gather(1, cols)  # [B, k]
        L1, M1, R1 = l1.gather(1, cols), m1.gather(1, cols), r1.gather(1, cols)
        D1 = covered.shape[1]
        cov = covered[:, None, :].expand(B, k, D1).clone()
        cov.scatter_(2, prep.vertex_disks.index_select(0, s1.reshape(-1)).view(B, k, -1), True)  # covered + s_a
        s2 = prep.walk_succ.index_select(0, s1.reshape(-1)).view(B, k, A)
        l2 = prep.walk_len.index_select(0, s1.reshape(-1)).view(B, k, A)
        ok2 = (cost[:, None, None] + L1[..., None] + l2) <= bud[:, None, None]  # NaN (no edge): False
        d2 = prep.vertex_disks.index_select(0, s2.reshape(-1)).view(B, k, A * prep.vertex_disks.shape[1])
        m2 = (ctx.value_weights.gather(1, d2.view(B, -1)).view(d2.shape) * ~cov.gather(2, d2))
        m2 = m2.view(B, k, A, -1).sum(-1)  # [B, k, A]
        r2 = torch.where(ok2, (M1[..., None] + m2) / (L1[..., None] + l2).clamp(min=1e-6),
                         torch.full_like(m2, -math.inf)).amax(-1)
        score = torch.where(torch.isfinite(R1), torch.maximum(R1, r2), torch.full_like(R1, -math.inf))
        # ties: the shorter edge, i.e. the lower column (topk may list equal ratios in any order)
        best_score = score.amax(-1, keepdim=True)
        best = torch.where(score == best_score, cols, torch.full_like(cols, A)).amin(-1)
        if eps <= 0.0:
            return best
        uni = torch.minimum((u / eps * n).long(), (n - 1).clamp(min=0))
        return torch.where(u < eps, uni, best)

    policy.uses_cover = True
    return policy


def reinitialise_q(q: Tensor, old_paths: Tensor, new_paths: Tensor, cond: Tensor, beta, reinit: str = "values"
                   ) -> tuple[Tensor, Tensor]:
    """``q`` over a re-selected candidate set (step 4 of the module docstring).

    A new candidate is *found* when its path equals an old candidate's (the first such old
    candidate is its match). When every new candidate is found the set is unchanged and ``q``
    is carried over (permuted to the new order, duplicates renormalised); otherwise it is
    re-initialised by ``reinit``: ``"values"`` ``softmax(cond / beta)``, ``"uniform"`` ``1/K``,
    ``"carry"`` the match's old probability for a found candidate and ``1/K`` for a new one,
    renormalised.

    Args:
        q: ``[B, K]`` distributions over the old candidates.
        old_paths: int64 ``[B, K, H]`` old candidate paths.
        new_paths: int64 ``[B, K, H]`` new candidate paths.
        cond: ``[B, K]`` conditional utilities of the new candidates (for ``"values"``).
        beta: temperature, a number or a tensor broadcasting against ``[B, K]``.
        reinit: one of :data:`REINIT`.

    Returns:
        ``(q [B, K], changed bool [B])``.

    Example:
        >>> old = torch.tensor([[[0, 1], [0, 2]]])
        >>> new = torch.tensor([[[0, 2], [0, 3]]])            # [0, 2] kept, [0, 3] new
        >>> q, changed = reinitialise_q(torch.tensor([[0.8, 0.2]]), old, new, torch.zeros(1, 2), 1.0, "carry")
        >>> q, changed
        (tensor([[0.2857, 0.7143]]), tensor([True]))
    """
    if reinit not in REINIT:
        raise ValueError(f"reinit: expected one of {REINIT}, got {reinit!r}")
    K = q.shape[-1]
    same = (new_paths[:, :, None, :] == old_paths[:, None, :, :]).all(-1)  # [B, K(new), K(old)]
    found = same.any(-1)
    changed = ~found.all(-1)  # [B]
    match = same.long().argmax(-1)  # first old candidate with the same path
    carried = q.gather(1, match) * found
    carried = carried / carried.sum(-1, keepdim=True).clamp_min(1e-30)
    if reinit == "values":
        fresh = torch.softmax(cond / beta, -1)
    elif reinit == "carry":
        fresh = torch.where(found, q.gather(1, match), torch.full_like(q, 1.0 / K))
        fresh = fresh / fresh.sum(-1, keepdim=True)
    else:
        fresh = torch.full_like(q, 1.0 / K)
    return torch.where(changed[:, None], fresh, carried), changed


class DecMCTSState(NamedTuple):
    """Everything of Dec-MCTS that changes per iteration (``B = E * R`` trees; the
    ``state.local`` of a :class:`~torchcomm.team.TeamState` when :func:`run_team
    <torchcomm.team.run_team>` carries it, see :func:`team_step`)."""

    tree: Tree  # the B trees, N = iterations * S + 1 nodes each
    paths: Tensor  # int64 [B, K, H] candidate vertex sequences (-1 padded)
    cover: Tensor  # bool [B, K, D] disks each candidate covers
    champion_paths: Tensor  # int64 [B, H] candidates "hybrid"/"beam": the best rollout kept so far
    champion_cover: Tensor  # bool [B, D] its cover
    node_cover: Tensor  # bool [B, N, D] cover of every node's rollout (candidates != "mean"; else N = 0)
    covered_upto: int  # every tree's nodes below this index have their node_cover filled
    changed_count: Tensor  # int64 [E, R] re-selections that changed the candidate set
    champion_changes: Tensor  # int64 [E, R] champion replacements ("hybrid" / "beam")


#: the old private name of the state (aliases stay this session)
_State = DecMCTSState


@dataclasses.dataclass(frozen=True, eq=False)
class DecMCTSParams:
    """Static configuration of Dec-MCTS, validated once by :func:`make_params` (see
    :class:`DecMCTS` for the meaning of every field; ``B = E * R``)."""

    graph: Graph  # the stacked graph
    prepared: PreparedGraph  # its search tables (the trees' dtype)
    roots: Tensor  # int64 [E, R]
    budget: Tensor  # float [B]
    objective: TrialCoverage  # weights [E, D]
    E: int
    R: int
    K: int  # num_candidates
    S: int  # sims_per_iteration
    iterations: int
    reselect_every: int
    max_depth: int
    alpha: float
    reinit: str
    gamma: float
    c_p: float
    share: int  # share_draws
    candidates: str
    hybrid_margin: float
    beam_width: int
    beam_every: int
    search_options: dict  # keyword arguments of torchcomm.mcts.search (what differs from its defaults)
    donate: bool = True  # step may overwrite the input state's tree and node_cover (no copy)
    #: the simulation options of the search, resolved and validated once (``None``: search
    #: options beyond the rollout ones were given, each step then calls the checked search)
    sim_options: F.SimOptions | None = None


def make_params(graph: Graph, roots: Tensor, budget, objective: TrialCoverage, *, iterations: int,
                sims_per_iteration: int = 16, num_candidates: int = 10, alpha: float = 0.5,
                reselect_every: int = 1, reinit: str = "values", max_depth: int = 12, gamma: float = 0.9,
                c_p: float = 0.1, share_draws: int = 1, rollout: str = "uniform", rollout_temperature: float = 1.0,
                rollout_epsilon: float = 0.1, normalise_uct: bool = False, search_options: dict | None = None,
                candidates: str = "mean", rollout_top: int = 8, hybrid_margin: float = 0.0, beam_width: int = 16,
                beam_every: int = 5, donate: bool = True) -> DecMCTSParams:
    """Validate Dec-MCTS's configuration once (the arguments of :class:`DecMCTS`).

    Every tensor made here is on ``roots``' device (``budget`` [B] in the weights' dtype).

    Args:
        donate: :func:`step` may overwrite its input state's tree and node covers (the
            trees grow in place, as :class:`DecMCTS` does); ``False``: :func:`step` never
            modifies its input (one tree copy per step, same results).

    Returns:
        :class:`DecMCTSParams`.

    Raises:
        ValueError: naming the argument, for any invalid input.
    """
    check_tensor("roots", roots)
    if roots.dim() != 2 or roots.dtype != torch.int64:
        raise ValueError(f"roots: expected int64 [E, R], got {roots.dtype} {tuple(roots.shape)}")
    V = graph.succ.shape[0]
    if roots.numel() and (int(roots.min()) < 0 or int(roots.max()) >= V):
        raise ValueError(f"roots: expected vertices of the graph in [0, {V}), got [{int(roots.min())}, "
                         f"{int(roots.max())}]")
    if candidates not in CANDIDATES:
        raise ValueError(f"candidates: expected one of {CANDIDATES}, got {candidates!r}")
    if search_options is not None and not isinstance(search_options, dict):
        raise ValueError(f"search_options: expected a dict of search keyword arguments, got {type(search_options).__name__}")
    opts = dict(search_options or {})
    if not callable(rollout) and rollout not in ROLLOUTS:
        raise ValueError(f"rollout: expected one of {ROLLOUTS}, got {rollout!r}")
    dt = objective.weights.dtype
    E, R = roots.shape
    bud = torch.as_tensor(budget, dtype=dt, device=roots.device).expand(E, R).reshape(-1).clone()
    # only what differs from search's defaults is passed (older searches lack the options)
    if rollout == "ratio":
        opts["rollout"] = ratio_policy(rollout_epsilon)
    elif rollout == "ratio2":
        opts["rollout"] = lookahead_policy(bud, top=rollout_top, epsilon=rollout_epsilon)
    elif rollout != "uniform":
        opts.update(rollout=rollout, rollout_temperature=rollout_temperature, rollout_epsilon=rollout_epsilon)
    if normalise_uct:
        opts["normalise_uct"] = True
    clash = {"gamma", "c_p", "uniforms", "generator", "inplace"} & set(opts)
    if clash:
        raise ValueError(f"search_options: {sorted(clash)} are DecMCTS's own arguments, not search options")
    if isinstance(hybrid_margin, bool) or not isinstance(hybrid_margin, (int, float)) or not hybrid_margin >= 0:
        raise ValueError(f"hybrid_margin: expected a number >= 0, got {hybrid_margin!r}")
    beam_width = check_int("beam_width", beam_width, minimum=1)
    beam_every = check_int("beam_every", beam_every, minimum=1)
    if not isinstance(objective, TrialCoverage):
        raise ValueError(f"objective: expected a TrialCoverage, got {type(objective).__name__}")
    if objective.weights.shape[0] != E or objective.weights.shape[1] != graph.vertex_cover.shape[1]:
        raise ValueError(f"objective.weights: expected shape {(E, graph.vertex_cover.shape[1])} ([E, D]), "
                         f"got {tuple(objective.weights.shape)}")
    if reinit not in REINIT:
        raise ValueError(f"reinit: expected one of {REINIT}, got {reinit!r}")
    check_positive("alpha", alpha)
    S = check_int("sims_per_iteration", sims_per_iteration, minimum=1)
    K = check_int("num_candidates", num_candidates, minimum=1)
    iterations = check_int("iterations", iterations, minimum=1)
    reselect_every = check_int("reselect_every", reselect_every, minimum=1)
    max_depth = check_int("max_depth", max_depth, minimum=1)
    share = check_int("share_draws", share_draws, minimum=1)
    if E % share:
        raise ValueError(f"share_draws: expected a divisor of E={E}, got {share_draws}")
    if not isinstance(donate, bool):
        raise ValueError(f"donate: expected a bool, got {donate!r}")
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not (0.5 < gamma <= 1.0):
        raise ValueError(f"gamma: expected a number in (0.5, 1], got {gamma!r}")
    check_positive("c_p", c_p, allow_zero=True)
    sim = None
    if set(opts) <= _UNCHECKED_OPTIONS:  # the search's own checks, once here instead of every step
        sim = F.SimOptions(two_cp=2.0 * float(c_p), first=False, normalise=bool(opts.get("normalise_uct", False)),
                           policy=rollout_policy(opts.get("rollout", "uniform"), opts.get("rollout_temperature", 1.0),
                                                  opts.get("rollout_epsilon", 0.1)), reward=None)
    return DecMCTSParams(graph, prepare_graph(graph, dt), roots, bud, objective, E, R, K, S, iterations,
                         reselect_every, max_depth, float(alpha), reinit, float(gamma), float(c_p), share, candidates,
                         float(hybrid_margin), beam_width, beam_every, opts, donate, sim)


#: search options :func:`step` runs through the unchecked simulation kernels (others: :func:`search`)
_UNCHECKED_OPTIONS = {"rollout", "rollout_temperature", "rollout_epsilon", "normalise_uct"}


def _grow(p: DecMCTSParams, tree: Tree, vw: Tensor, u: Tensor | None, generator) -> Tree:
    """``p.S`` simulations in every tree: :func:`torchcomm.mcts.search`'s loop over the
    unchecked kernels of :mod:`torchcomm.functional.mcts` (same calls, same draws, so the
    same trees; the checks were made once by :func:`make_params`)."""
    t = tree if p.donate else Tree(*(x.clone(memory_format=torch.contiguous_format) for x in tree))
    B, H = t.rollout.shape[0], t.rollout.shape[-1]
    dt, dev = t.cost.dtype, t.cost.device
    # every n_p - stamp of this call is at most the root's visit count now + S (as search)
    G = (int(t.n_visits[:, F.ROOT_INDEX].max()) if t.n_visits.numel() else 0) + p.S + 1
    ctx = F.make_context(p.prepared, vw.to(dt), p.gamma, G)
    scratch = F.tree_scratch(t, p.prepared, ctx, p.sim_options, p.gamma)
    if u is not None:  # a cast may round up to 1: keep u < 1
        u = u.to(dt).clamp(max=1.0 - torch.finfo(dt).eps / 2)
    adaptive = dev.type == "cpu"  # eager on CPU: depth loops sized by the deepest node (as search)
    for s in range(p.S):
        us = u[s] if u is not None else torch.rand(B, H, generator=generator, dtype=dt, device=dev)
        if adaptive:
            F.simulate(t, ctx, scratch, us, p.sim_options, int(scratch.max_depth), sync=True)
        else:
            F.simulate(t, ctx, scratch, us, p.sim_options)
    return t


def init(params: DecMCTSParams) -> DecMCTSState:
    """The state before the first iteration: every tree holds its root, every candidate (and
    the champion) is "stay at the start" (on ``params.roots``' device).

    Returns:
        :class:`DecMCTSState`.
    """
    p = params
    dev = p.roots.device
    B, H, D = p.E * p.R, p.max_depth + 1, p.graph.vertex_cover.shape[1]
    root = p.roots.reshape(-1)
    N = p.iterations * p.S + 1
    tree = init_tree(root, p.budget, num_nodes=N, max_depth=p.max_depth, num_actions=p.graph.succ.shape[1])
    paths = torch.full((B, p.K, H), -1, dtype=torch.int64, device=dev)
    paths[:, :, 0] = root.reshape(-1, 1)
    cover = p.graph.vertex_cover[root].unsqueeze(1).expand(B, p.K, -1).clone()
    node_cover = torch.zeros(B, N if p.candidates != "mean" else 0, D, dtype=torch.bool, device=dev)
    zeros = torch.zeros(p.E, p.R, dtype=torch.int64, device=dev)
    return DecMCTSState(tree, paths, cover, paths[:, 0].clone(), cover[:, 0].clone(), node_cover, 0, zeros,
                        zeros.clone())


def initial(params: DecMCTSParams, state: DecMCTSState) -> tuple[Tensor, tuple[Tensor]]:
    """``(q0 [E, R, K], (cover0 [E, R, K, D],))``: uniform over the state's candidates (the
    ``q0`` / ``own_ctx`` of :func:`~torchcomm.team.run_team`)."""
    w = params.objective.weights
    q0 = torch.full((params.E, params.R, params.K), 1.0 / params.K, dtype=w.dtype, device=w.device)
    return q0, (state.cover.view(params.E, params.R, params.K, -1).clone(),)


def own_value_weights(params: DecMCTSParams, views: Tensor, copies: Tensor) -> Tensor:
    """``[E, R, D]``: row ``i`` of view ``i``'s value weights (the rollout rewards of robot ``i``),
    from ``views [E, R, R, K]`` and ``copies [E, R, R, K, D]``."""
    vw = params.objective.kernel_value_weights(views, copies)  # [E, R(view), R, D]
    idx = torch.arange(params.R, device=vw.device)
    return vw[:, idx, idx, :]


def _add(timing: dict | None, key: str, seconds: float) -> None:
    if timing is not None:
        timing[key] = timing.get(key, 0.0) + seconds


def step(params: DecMCTSParams, state: DecMCTSState, n: int, team, beta: Tensor, *,
         generator: torch.Generator | None = None, timing: dict | None = None
         ) -> tuple[DecMCTSState, Tensor, tuple[Tensor]]:
    """One lock-step iteration of every robot (steps 1-5 of the module docstring), unchecked.

    Args:
        params: from :func:`make_params`.
        state: the planner state (from :func:`init` or the previous step). With
            ``params.donate`` (default) its tree and node covers are overwritten: use the
            returned state only.
        n: iteration index.
        team: the team state (e.g. :class:`torchcomm.team.TeamState`) with ``q [E, R, K]``,
            ``views [E, R, R, K]`` and ``copies = (cover [E, R, R, K, D],)``.
        beta: the temperature of this iteration.
        generator: random generator of the searches (on the trees' device).
        timing: optional dict, adds seconds to ``"search_s"``, ``"select_s"``, ``"update_s"``
            (and ``"beam_s"``, part of ``"select_s"``).

    Returns:
        ``(state, q [E, R, K], (cover [E, R, K, D],))``.
    """
    p = params
    E, R, K, B = p.E, p.R, p.K, p.E * p.R
    t0 = time.perf_counter()
    vw = own_value_weights(p, team.views, team.copies[0]).reshape(B, -1)  # [B, D]
    u = None
    if p.share > 1:
        dt = state.tree.cost.dtype
        u = torch.rand(p.S, B // p.share, p.max_depth + 1, generator=generator, dtype=dt,
                       device=vw.device).repeat(1, p.share, 1)
    # donate: the trees persist across iterations and the old ones are dropped (no copy)
    if p.sim_options is not None:
        tree = _grow(p, state.tree, vw, u, generator)
    else:
        tree = search(state.tree, p.prepared, vw, p.S, gamma=p.gamma, c_p=p.c_p, uniforms=u, generator=generator,
                      inplace=p.donate, **p.search_options)
    t1 = time.perf_counter()
    q = team.q.reshape(B, K)
    paths, cover = state.paths, state.cover
    cp, cc = state.champion_paths, state.champion_cover
    node_cover, upto = state.node_cover, state.covered_upto
    changed_count, champion_changes = state.changed_count, state.champion_changes
    if not p.donate and node_cover.numel():
        node_cover = node_cover.clone()
    if (n + 1) % p.reselect_every == 0:
        if p.candidates == "value":
            new_paths, new_cover, valid, upto = _best_rollouts(p, tree, node_cover, upto, vw)
        else:
            new_paths, new_cover, valid = top_candidates(tree, p.graph, K)
        if p.candidates in ("hybrid", "beam"):
            beam = p.candidates == "beam" and n % p.beam_every == 0
            new_paths, new_cover, valid, cp, cc, better, upto = _with_champion(
                p, tree, node_cover, upto, vw, new_paths, new_cover, valid, cp, cc, beam=beam, timing=timing)
            champion_changes = champion_changes + better.view(E, R).long()
        # pad with duplicates of the best candidate (always valid: the root is ranked last)
        new_paths = torch.where(valid[..., None], new_paths, new_paths[:, :1])
        new_cover = torch.where(valid[..., None], new_cover, new_cover[:, :1])
        cond = (new_cover.to(vw.dtype) * vw[:, None, :]).sum(-1)  # [B, K]
        q, changed = reinitialise_q(q, paths, new_paths, cond, beta, p.reinit)
        changed_count = changed_count + changed.view(E, R).long()
        paths, cover = new_paths, new_cover
    else:
        cond = (cover.to(vw.dtype) * vw[:, None, :]).sum(-1)
    t2 = time.perf_counter()
    q = functional_q_update(q, cond, p.alpha, beta, None)
    t3 = time.perf_counter()
    _add(timing, "search_s", t1 - t0)
    _add(timing, "select_s", t2 - t1)
    _add(timing, "update_s", t3 - t2)
    new = DecMCTSState(tree, paths, cover, cp, cc, node_cover, upto, changed_count, champion_changes)
    return new, q.view(E, R, K), (cover.view(E, R, K, -1),)


def _with_champion(p: DecMCTSParams, tree: Tree, node_cover: Tensor, upto: int, vw: Tensor, paths: Tensor,
                   cover: Tensor, valid: Tensor, cp: Tensor, cc: Tensor, *, beam: bool = False,
                   timing: dict | None = None):
    """``candidates="hybrid"``: the last of the ``K`` discounted-mean candidates is replaced
    by the robot's *champion*, the best node rollout seen so far.

    The champion starts as the stay-at-start path. At every re-selection the tree's best
    node rollout under the current view ``vw [B, D]`` (:func:`_best_rollouts`) replaces
    it only when it is clearly better: ``value(best) > (1 + hybrid_margin) *
    value(champion)``, both under the current view (so the champion, hence the candidate
    set, changes only on a real improvement and ``q`` is not re-initialised for noise).
    ``beam`` (``candidates="beam"``): a beam search under the current view challenges too.

    Args:
        paths, cover, valid: ``[B, K, H]``, ``[B, K, D]``, ``[B, K]`` from
            :func:`~torchcomm.mcts.top_candidates`.
        cp, cc: the champion ``[B, H]``, ``[B, D]``.

    Returns:
        ``(paths, cover, valid, cp, cc, better [B], upto)`` with slot ``K - 1`` the champion
        (valid), the new champion and which rows replaced it.
    """
    B, K, H = paths.shape
    bp, bc, _, upto = _best_rollouts(p, tree, node_cover, upto, vw, 1)
    bv = (bc[:, 0].to(vw.dtype) * vw).sum(-1)
    if beam:
        from torchcomm.centralised import best_paths

        t = time.perf_counter()
        zp, _ = best_paths(p.graph, p.roots.reshape(-1), p.budget, vw.clamp(min=0), beam_width=p.beam_width,
                           max_depth=p.max_depth)
        zc = p.graph.vertex_cover[zp.clamp(min=0)] & (zp >= 0)[..., None]
        zc = zc.any(-2)
        zv = (zc.to(vw.dtype) * vw).sum(-1)
        use = zv > bv
        bp = torch.where(use[:, None, None], zp[:, None, :], bp)
        bc = torch.where(use[:, None, None], zc[:, None, :], bc)
        bv = torch.where(use, zv, bv)
        _add(timing, "beam_s", time.perf_counter() - t)
    cv = (cc.to(vw.dtype) * vw).sum(-1)
    better = bv > (1.0 + p.hybrid_margin) * cv
    cp = torch.where(better[:, None], bp[:, 0], cp)
    cc = torch.where(better[:, None], bc[:, 0], cc)
    last = torch.arange(K, device=paths.device) == K - 1
    paths = torch.where(last[None, :, None], cp[:, None, :], paths)
    cover = torch.where(last[None, :, None], cc[:, None, :], cover)
    return paths, cover, valid | last[None, :], cp, cc, better, upto


def _best_rollouts(p: DecMCTSParams, tree: Tree, node_cover: Tensor, upto: int, vw: Tensor, k: int | None = None):
    """The ``k`` (default ``K``) distinct-node rollouts of highest exact value under ``vw [B, D]``.

    The covers of the nodes' rollouts are kept incrementally in ``node_cover [B, N, D]``
    (written in place for the nodes created since ``upto``), so each call costs one
    ``[B, N, D] x [B, D]`` product.

    Returns:
        ``(paths [B, K, H], cover [B, K, D], valid [B, K], upto)`` as
        :func:`~torchcomm.mcts.top_candidates` (the root's stay-at-start path competes
        like any node) and the new fill mark.
    """
    B, N, H = tree.rollout.shape
    D = p.graph.vertex_cover.shape[1]
    hi = int(tree.num_nodes.max())
    lo = upto  # every tree has all its nodes below lo covered
    if hi > lo:
        seq = tree.rollout[:, lo:hi]  # [B, n, H] (unused nodes: all -1, empty cover)
        c = p.graph.vertex_cover[seq.clamp(min=0)] & (seq >= 0)[..., None]
        node_cover[:, lo:hi] = c.any(-2)
        # trees grow at different rates (a terminal leaf expands nothing): redo from the slowest
        upto = int(tree.num_nodes.min())
    used = torch.arange(hi, device=vw.device)[None, :] < tree.num_nodes[:, None]  # [B, hi]
    val = torch.cat([torch.einsum("bnd,bd->bn", node_cover[:, a:min(a + 512, hi)].to(vw.dtype), vw)
                     for a in range(0, hi, 512)], 1)  # chunks: no [B, N, D] float copy
    key = torch.where(used, val, torch.full_like(val, -math.inf))
    K = p.K if k is None else k
    kk = min(K, hi)
    top = key.topk(kk, dim=1)  # ties: any order (values equal)
    idx = top.indices
    valid = torch.isfinite(top.values)
    if kk < K:
        idx = torch.cat([idx, idx[:, :1].expand(B, K - kk)], 1)
        valid = torch.cat([valid, torch.zeros(B, K - kk, dtype=torch.bool, device=valid.device)], 1)
    paths = tree.rollout.gather(1, idx[..., None].expand(B, K, H))
    cover = node_cover.gather(1, idx[..., None].expand(B, K, D))
    paths = torch.where(valid[..., None], paths, torch.full_like(paths, -1))
    return paths, cover & valid[..., None], valid, upto


def plans(params: DecMCTSParams, state: DecMCTSState, q: Tensor) -> Tensor:
    """int64 ``[E, R, H]``: every robot's argmax candidate path under ``q [E, R, K]``."""
    k = q.argmax(-1)
    pth = state.paths.view(params.E, params.R, params.K, -1)
    return pth.gather(2, k[..., None, None].expand(*k.shape, 1, pth.shape[-1])).squeeze(2)


def candidate_costs(params: DecMCTSParams, state: DecMCTSState) -> Tensor:
    """``[E, R, K]`` path length of every candidate (each must be ``<=`` its budget)."""
    return path_cost(state.paths, params.graph).view(params.E, params.R, params.K)


def team_step(params: DecMCTSParams, *, generator: torch.Generator | None = None, timing: dict | None = None):
    """:func:`step` as a functional ``local_step`` of :func:`~torchcomm.team.run_team`, whose
    planner state lives in the team state (``state.local``; pass ``local_state=init(params)``).

    Returns:
        ``local_step(n, team_state, beta) -> (q [E, R, K], (cover [E, R, K, D],), DecMCTSState)``.

    Example:
        >>> from torchcomm.comm import make_policy
        >>> from torchcomm.team import BetaSchedule, run_team
        >>> succ = torch.tensor([[1, 2], [0, 2], [0, 1]])
        >>> g = Graph(succ, torch.ones(3, 2), torch.eye(3, dtype=torch.bool))
        >>> obj = TrialCoverage(torch.ones(1, 3))
        >>> p = make_params(g, torch.tensor([[0, 1]]), 2.0, obj, iterations=3, sims_per_iteration=4,
        ...                 num_candidates=3, max_depth=2)
        >>> s0 = init(p)
        >>> q0, ctx0 = initial(p, s0)
        >>> res = run_team(obj, q0, make_policy("all-to-all"), iterations=3, own_ctx=ctx0,
        ...                local_step=team_step(p, generator=torch.Generator().manual_seed(0)),
        ...                local_state=s0, beta_schedule=BetaSchedule())
        >>> type(res.final.local).__name__, plans(p, res.final.local, res.final.q).shape
        ('DecMCTSState', torch.Size([1, 2, 3]))
    """

    def local_step(n: int, team, beta: Tensor):
        s, q, ctx = step(params, team.local, n, team, beta, generator=generator, timing=timing)
        return q, ctx, s

    return local_step


class DecMCTS:
    """Batched Dec-MCTS for ``E`` trials of ``R`` robots: a thin stateful wrapper over
    :func:`make_params` / :func:`init` / :func:`step` that keeps the state in ``self.state``.

    Args:
        graph: the (stacked) graph; every tree of trial ``e`` lives in trial ``e``'s part.
        roots: int64 ``[E, R]`` start vertex of every robot (ids of ``graph``).
        budget: path-length budget, a number or ``[E, R]``.
        objective: :class:`TrialCoverage` with weights ``[E, D]`` (D = the graph's disks).
        iterations: lock-step iterations to preallocate tree nodes for
            (``N = iterations * sims_per_iteration + 1``).
        sims_per_iteration: simulations per robot per iteration.
        num_candidates: ``K``.
        alpha: step size of Eq. 2.
        reselect_every: re-select the candidates every this many iterations.
        reinit: ``"values"``, ``"uniform"`` or ``"carry"`` (see the module docstring).
        max_depth: max edges of a path (tree path + rollout).
        gamma: D-UCT discount.
        c_p: D-UCT exploration constant (rewards are fractions of the total weight).
        share_draws: the batch is this many copies of the same ``E / share_draws`` trials
            (e.g. one θ per copy in a calibration) and the copies' trees read the same random
            numbers (common random numbers: differences between copies come from their
            communication only).
        generator: random generator of the searches.
        rollout: rollout policy of :func:`~torchcomm.mcts.search` (``"uniform"``, the
            default and the paper's; ``"softmax"`` / ``"greedy"``: biased towards the disks
            the path has not covered yet, weighted by the robot's own value weights, i.e.
            what is still uncovered *under its view* of the team); ``"ratio"``: the
            feasible edge of largest uncovered value *per unit length* (the orienteering
            greedy rule; :func:`ratio_policy`), uniform with probability ``rollout_epsilon``;
            ``"ratio2"``: the ratio rule with a two-step lookahead from the ``rollout_top``
            best first steps (:func:`lookahead_policy`). The names are :data:`ROLLOUTS`.
        rollout_temperature: of ``rollout="softmax"``.
        rollout_epsilon: of ``rollout="greedy"`` / ``"ratio"`` / ``"ratio2"``.
        rollout_top: of ``rollout="ratio2"``: first steps looked ahead from (``>= 1``).
        normalise_uct: D-UCT means rescaled by each tree's reward range (``c_p`` then does
            not depend on how much a robot can still collect).
        search_options: further keyword arguments of :func:`~torchcomm.mcts.search`.
        candidates: how ``X̂^i`` is re-selected (the names are :data:`CANDIDATES`): ``"mean"``
            (default, DESIGN §2: the top ``K`` nodes by discounted mean), ``"value"`` (the top
            ``K`` node rollouts by their exact value under the robot's *current* view, i.e. the
            best sequences seen), ``"hybrid"`` (the top ``K - 1`` by discounted mean plus a
            *champion*: the best node rollout seen so far, replaced only by a rollout that is
            better by the factor ``1 + hybrid_margin`` under the current view) or ``"beam"``
            (``"hybrid"`` where, at the re-selections of iterations ``n`` with ``n % beam_every
            == 0``, a beam search of width
            ``beam_width`` under the current view, :func:`torchcomm.centralised.best_paths`,
            also challenges the champion). Measured (docs/info_gathering_strength.md): the
            champion rules need ``reinit="carry"``; with ``"values"`` every champion change
            makes the robot jump to its best response at once, all robots together, and the
            team miscoordinates.
        hybrid_margin: ``>= 0``, of ``candidates="hybrid"`` / ``"beam"``.
        beam_width, beam_every: ``>= 1``, of ``candidates="beam"``.

    Attributes:
        params: the :class:`DecMCTSParams` (the static configuration; its fields ``E``, ``R``,
            ``K``, ``S``, ``graph``, ``budget``, ... are also attributes of the wrapper).
        state: the :class:`DecMCTSState` after the last :meth:`local_step`.
        timing: seconds spent in ``search``, in candidate selection, and in the Q update.
        timing_beam_s: seconds of the beam searches of ``candidates="beam"`` (part of the
            candidate selection time).
        changed_count: int64 ``[E, R]`` re-selections that changed the candidate set.
        champion_changes: int64 ``[E, R]`` champion replacements (``"hybrid"`` / ``"beam"``).
    """

    def __init__(self, graph: Graph, roots: Tensor, budget, objective: TrialCoverage, *, iterations: int,
                 sims_per_iteration: int = 16, num_candidates: int = 10, alpha: float = 0.5,
                 reselect_every: int = 1, reinit: str = "values", max_depth: int = 12, gamma: float = 0.9,
                 c_p: float = 0.1, share_draws: int = 1, generator: torch.Generator | None = None,
                 rollout: str = "uniform", rollout_temperature: float = 1.0, rollout_epsilon: float = 0.1,
                 normalise_uct: bool = False, search_options: dict | None = None, candidates: str = "mean",
                 rollout_top: int = 8, hybrid_margin: float = 0.0, beam_width: int = 16, beam_every: int = 5):
        self.params = make_params(graph, roots, budget, objective, iterations=iterations,
                                  sims_per_iteration=sims_per_iteration, num_candidates=num_candidates, alpha=alpha,
                                  reselect_every=reselect_every, reinit=reinit, max_depth=max_depth, gamma=gamma,
                                  c_p=c_p, share_draws=share_draws, rollout=rollout,
                                  rollout_temperature=rollout_temperature, rollout_epsilon=rollout_epsilon,
                                  normalise_uct=normalise_uct, search_options=search_options, candidates=candidates,
                                  rollout_top=rollout_top, hybrid_margin=hybrid_margin, beam_width=beam_width,
                                  beam_every=beam_every)
        self.generator = generator
        self.state = init(self.params)
        self.timing = {"search_s": 0.0, "select_s": 0.0, "update_s": 0.0}
        self.timing_beam_s = 0.0

    # the static configuration, read through to the params
    E = property(lambda self: self.params.E)
    R = property(lambda self: self.params.R)
    K = property(lambda self: self.params.K)
    S = property(lambda self: self.params.S)
    iterations = property(lambda self: self.params.iterations)
    reselect_every = property(lambda self: self.params.reselect_every)
    max_depth = property(lambda self: self.params.max_depth)
    alpha = property(lambda self: self.params.alpha)
    reinit = property(lambda self: self.params.reinit)
    gamma = property(lambda self: self.params.gamma)
    c_p = property(lambda self: self.params.c_p)
    share = property(lambda self: self.params.share)
    graph = property(lambda self: self.params.graph)
    objective = property(lambda self: self.params.objective)
    budget = property(lambda self: self.params.budget)
    roots = property(lambda self: self.params.roots)
    search_options = property(lambda self: self.params.search_options)
    candidates = property(lambda self: self.params.candidates)
    hybrid_margin = property(lambda self: self.params.hybrid_margin)
    beam_width = property(lambda self: self.params.beam_width)
    beam_every = property(lambda self: self.params.beam_every)
    # the per-iteration counters, read from the state
    changed_count = property(lambda self: self.state.changed_count)
    champion_changes = property(lambda self: self.state.champion_changes)
    _champion = property(lambda self: (self.state.champion_paths, self.state.champion_cover))  # old private name
    _node_cover = property(lambda self: self.state.node_cover)  # old private name

    # ------------------------------------------------------------------ team interface

    def initial(self) -> tuple[Tensor, tuple[Tensor]]:
        """``(q0 [E, R, K], (cover0 [E, R, K, D],))``: every candidate is "stay at the start"."""
        return initial(self.params, self.state)

    @property
    def paths(self) -> Tensor:
        """int64 ``[E, R, K, H]`` current candidate sequences."""
        return self.state.paths.view(self.E, self.R, self.K, -1)

    def plans(self, q: Tensor) -> Tensor:
        """int64 ``[E, R, H]``: every robot's argmax candidate path."""
        return plans(self.params, self.state, q)

    @property
    def prepared(self) -> PreparedGraph:
        """The graph validated and precomputed once for :func:`~torchcomm.mcts.search`."""
        return self.params.prepared

    def own_value_weights(self, views: Tensor, copies: Tensor) -> Tensor:
        """``[E, R, D]``: row ``i`` of view ``i``'s value weights (the rollout rewards of robot ``i``)."""
        return own_value_weights(self.params, views, copies)

    def local_step(self, n: int, state, beta: Tensor):
        """One lock-step iteration of every robot (``run_team``'s ``local_step``; :func:`step`).

        Args:
            n: iteration index.
            state: :class:`torchcomm.team.TeamState` with ``q [E, R, K]``, ``views
                [E, R, R, K]`` and ``copies = (cover [E, R, R, K, D],)``.
            beta: the temperature of this iteration.

        Returns:
            ``(q [E, R, K], (cover [E, R, K, D],))``.
        """
        t = {}
        self.state, q, ctx = step(self.params, self.state, n, state, beta, generator=self.generator, timing=t)
        for key in self.timing:
            self.timing[key] += t.get(key, 0.0)
        self.timing_beam_s += t.get("beam_s", 0.0)
        return q, ctx

    def candidate_costs(self) -> Tensor:
        """``[E, R, K]`` path length of every candidate (each must be ``<=`` its budget)."""
        return candidate_costs(self.params, self.state)


class _ContactState(NamedTuple):
    inner: object  # the wrapped policy's state
    heard: Tensor  # bool [E, R, R]  i has received at least one reply from j


class FirstContact(CommPolicy):
    """Wrap a policy so that robot ``i`` also requests every teammate it never heard from.

    Why: Dec-MCTS robots start with trivial candidate sets ("stay at the start"), so a copy
    that was never refreshed has ``K`` identical candidates; the influence of such a copy on
    ``E[f^i]`` is constant over ``k``, its uncertainty ``σ`` is exactly 0 forever and the
    belief planner would never ask (the σ model measures the drift of ``q^j`` over a *known*
    candidate set, not a set it has never seen). The extra first requests are counted in
    the communication rate like any other.

    Args:
        policy: the wrapped policy (e.g. a :class:`~torchcomm.comm.BeliefPlanner`).
    """

    def __init__(self, policy: CommPolicy):
        self.policy = policy
        self.name = policy.name

    def __repr__(self) -> str:
        return f"FirstContact({self.policy!r})"

    @property
    def horizon(self):
        """The wrapped policy's horizon ``T`` (``None`` if it has none), so that
        :func:`~torchcomm.team.run_team` gives the wrapper as many temperatures as the policy."""
        return getattr(self.policy, "horizon", None)

    def init(self, views):
        R = views.shape[-2]
        heard = torch.eye(R, dtype=torch.bool, device=views.device).expand(views.shape[:-1]).clone()
        return _ContactState(self.policy.init(views), heard)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        d = self.policy.decide(state.inner, views, *ctx, betas=betas, generator=generator)
        return d._replace(requests=d.requests | ~state.heard)

    def observe(self, state, decision, delivered, views):
        return _ContactState(self.policy.observe(state.inner, decision, delivered, views), state.heard | delivered)
