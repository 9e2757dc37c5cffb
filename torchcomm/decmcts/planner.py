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
   Rows with fewer than ``K`` real candidates are padded with duplicates of the best one (no
   mask, no NaN; a duplicate only splits its candidate's probability, never the argmax plan).
4. **Re-initialise** ``q^i`` when the candidate set changed (some new candidate's path is
   not among the old ones); when it did not change, ``q^i`` is carried over, permuted to
   the new order. Choice (``reinit``):

   * ``"values"`` (default): ``q^i[k] ∝ exp(c[k] / β)`` with ``c[k]`` the exact conditional
     utility of the new candidate under ``i``'s view — the Boltzmann distribution Eq. 2
     converges to for fixed utilities, so a changed set does not throw the optimisation
     back to uniform (early on, the set changes almost every iteration);
   * ``"uniform"``: ``q^i = 1/K``;
   * ``"carry"``: an old candidate keeps its probability, a new one enters with ``1/K``,
     renormalised (the Q update moves ``q`` to new candidates: robots that change their sets
     together do not all jump to best responses at once); ``"carry_keep"``: ``"carry"``, and a
     plan that a re-selection would drop goes back into the weakest slot (the experiment's default).
5. **Update** ``q^i <- Q(q^i, c)`` (:func:`torchcomm.update.q_update`, Eq. 2) with
   ``c[k] = E[f^i | x^i = k]`` under ``i``'s own view; β is the run's cooling schedule.

The plan of robot ``i`` is its candidate ``argmax_k q^i[k]``.

**Functional form** (mctx / TorchRL style, DESIGN §6): :func:`make_params` validates the
static configuration once (a frozen :class:`DecMCTSParams`), :func:`init` makes the
:class:`DecMCTSState` (trees, candidates and covers, champion, node covers, counters) and
:func:`step` ``(params, state, n, team, beta, *, generator) -> (state, q, ctx)`` is one
iteration, unchecked. :func:`team_step` makes it a ``local_step`` of :func:`torchcomm.team.run_team`
whose planner state lives in ``TeamState.local``. Every tensor they create is on the inputs'
device. The stateful wrapper is :class:`torchcomm.decmcts.DecMCTS` (:mod:`torchcomm.decmcts.wrapper`).
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_positive, check_tensor
from torchcomm.decmcts.candidates import (CANDIDATES, REINIT, add_seconds, best_rollouts, check_beam_inputs, pad_candidates,
                                          reinitialise_q, with_champion)
from torchcomm.decmcts.objective import TrialCoverage
from torchcomm.decmcts.rollouts import ROLLOUTS, lookahead_policy, ratio_policy
from torchcomm.functional import mcts as F
from torchcomm.functional.update import q_update as functional_q_update
from torchcomm.functional.mcts.native import native_simulations
from torchcomm.mcts import (Graph, PreparedGraph, Tree, init_tree, path_cost, prepare_graph, resolve_backend,
                            rollout_policy, search, top_candidates)

__all__ = ["DecMCTSParams", "DecMCTSState", "make_params", "init", "initial", "step", "team_step",
           "own_value_weights", "plans", "candidate_costs"]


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
    #: search backend (``"auto"``, ``"torch"``, ``"numba"``; see :func:`torchcomm.mcts.search`)
    backend: str = "auto"


def make_params(graph: Graph, roots: Tensor, budget, objective: TrialCoverage, *, iterations: int,
                sims_per_iteration: int = 16, num_candidates: int = 10, alpha: float = 0.5,
                reselect_every: int = 1, reinit: str = "values", max_depth: int = 12, gamma: float = 0.9,
                c_p: float = 0.1, share_draws: int = 1, rollout: str = "uniform", rollout_temperature: float = 1.0,
                rollout_epsilon: float = 0.1, normalise_uct: bool = False, search_options: dict | None = None,
                candidates: str = "mean", rollout_top: int = 8, hybrid_margin: float = 0.0, beam_width: int = 16,
                beam_every: int = 5, donate: bool = True, backend: str = "auto") -> DecMCTSParams:
    """Validate Dec-MCTS's configuration once (the arguments of :class:`DecMCTS`).

    Every tensor made here is on ``roots``' device (``budget`` [B] in the weights' dtype).

    Args:
        donate: :func:`step` may overwrite its input state's tree and node covers (the
            trees grow in place, as :class:`DecMCTS` does); ``False``: :func:`step` never
            modifies its input (one tree copy per step, same results).
        backend: the search backend, ``"auto"`` (default: the native numba loops where they
            support the options, e.g. not ``rollout="softmax"`` / ``"ratio2"``; bit-identical
            trees), ``"torch"`` or ``"numba"`` (``ValueError`` at the first step if unsupported).

    Returns:
        :class:`DecMCTSParams`.

    Raises:
        ValueError: naming the argument, for any invalid input.
    """
    check_tensor("roots", roots)
    if roots.dim() != 2 or roots.dtype != torch.int64 or 0 in roots.shape:
        raise ValueError(f"roots: expected int64 [E, R] with E, R >= 1, got {roots.dtype} {tuple(roots.shape)}")
    V = graph.succ.shape[0]
    if int(roots.min()) < 0 or int(roots.max()) >= V:
        raise ValueError(f"roots: expected vertices of the graph in [0, {V}), got [{int(roots.min())}, {int(roots.max())}]")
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
    clash = {"gamma", "c_p", "uniforms", "generator", "inplace", "backend"} & set(opts)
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
    if backend not in ("auto", "torch", "numba"):
        raise ValueError(f"backend: expected 'auto', 'torch' or 'numba', got {backend!r}")
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not (0.5 < gamma <= 1.0):
        raise ValueError(f"gamma: expected a number in (0.5, 1], got {gamma!r}")
    check_positive("c_p", c_p, allow_zero=True)
    sim = None
    if set(opts) <= _UNCHECKED_OPTIONS:  # the search's own checks, once here instead of every step
        sim = F.SimOptions(two_cp=2.0 * float(c_p), first=False, normalise=bool(opts.get("normalise_uct", False)),
                           policy=rollout_policy(opts.get("rollout", "uniform"), opts.get("rollout_temperature", 1.0),
                                                  opts.get("rollout_epsilon", 0.1)), reward=None)
    prepared = prepare_graph(graph, dt)  # checks the graph
    if candidates == "beam":  # the beam champion's own needs, here once rather than at its first call
        check_beam_inputs(graph, roots, bud, objective.weights)
    return DecMCTSParams(graph, prepared, roots, bud, objective, E, R, K, S, iterations,
                         reselect_every, max_depth, float(alpha), reinit, float(gamma), float(c_p), share, candidates,
                         float(hybrid_margin), beam_width, beam_every, opts, donate, sim, backend)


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
    if p.backend != "torch" and resolve_backend(p.backend, t, ctx, p.sim_options, grad=vw.requires_grad) == "numba":
        native_simulations(t, ctx, scratch, p.sim_options, p.S, uniforms=u, generator=generator)
        return t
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
        extra = {} if p.backend == "auto" else {"backend": p.backend}
        tree = search(state.tree, p.prepared, vw, p.S, gamma=p.gamma, c_p=p.c_p, uniforms=u, generator=generator,
                      inplace=p.donate, **extra, **p.search_options)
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
            new_paths, new_cover, valid, upto = best_rollouts(p, tree, node_cover, upto, vw)
        else:
            new_paths, new_cover, valid = top_candidates(tree, p.prepared, K)  # validated once
        if p.candidates in ("hybrid", "beam"):
            beam = p.candidates == "beam" and n % p.beam_every == 0
            new_paths, new_cover, valid, cp, cc, better, upto = with_champion(
                p, tree, node_cover, upto, vw, new_paths, new_cover, valid, cp, cc, beam=beam, timing=timing)
            champion_changes = champion_changes + better.view(E, R).long()
        new_paths, new_cover = pad_candidates(q, paths, cover, new_paths, new_cover, valid, p.reinit,
                                              p.candidates in ("hybrid", "beam"))
        cond = (new_cover.to(vw.dtype) * vw[:, None, :]).sum(-1)  # [B, K]
        q, changed = reinitialise_q(q, paths, new_paths, cond, beta, p.reinit)
        changed_count = changed_count + changed.view(E, R).long()
        paths, cover = new_paths, new_cover
    else:
        cond = (cover.to(vw.dtype) * vw[:, None, :]).sum(-1)
    t2 = time.perf_counter()
    q = functional_q_update(q, cond, p.alpha, beta, None)
    t3 = time.perf_counter()
    add_seconds(timing, "search_s", t1 - t0)
    add_seconds(timing, "select_s", t2 - t1)
    add_seconds(timing, "update_s", t3 - t2)
    new = DecMCTSState(tree, paths, cover, cp, cc, node_cover, upto, changed_count, champion_changes)
    return new, q.view(E, R, K), (cover.view(E, R, K, -1),)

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
