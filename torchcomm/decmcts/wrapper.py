"""The stateful Dec-MCTS wrapper :class:`DecMCTS` over the functional planner
(:mod:`torchcomm.decmcts.planner`; same results, bit for bit).

Shape letters (DESIGN.md §4): ``E`` trials, ``R`` robots, ``K`` candidates, ``D`` reward
disks, ``H`` max sequence length.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm.decmcts.objective import TrialCoverage
from torchcomm.decmcts.planner import candidate_costs, init, initial, make_params, own_value_weights, plans, step
from torchcomm.mcts import Graph, PreparedGraph

__all__ = ["DecMCTS"]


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
        reinit: ``"values"``, ``"uniform"``, ``"carry"`` or ``"carry_keep"`` (``"carry"`` whose
            re-selections keep the robot's plan in the set, :func:`~torchcomm.decmcts.candidates.pad_candidates`;
            see :mod:`torchcomm.decmcts.planner`).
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
            ``beam_width`` under the current view (the search of
            :func:`torchcomm.centralised.best_paths`, run unchecked through
            :func:`torchcomm.functional.centralised.chunked_beam_search`; its inputs are checked
            once per params, :func:`~torchcomm.decmcts.candidates.check_beam_inputs`) also
            challenges the champion). Measured (docs/info_gathering_strength.md): the
            champion rules need ``reinit="carry"``; with ``"values"`` every champion change
            makes the robot jump to its best response at once, all robots together, and the
            team miscoordinates.
        hybrid_margin: ``>= 0``, of ``candidates="hybrid"`` / ``"beam"``.
        beam_width, beam_every: ``>= 1``, of ``candidates="beam"``.
        backend: the search backend: ``"auto"`` (default; the native numba loops where they support
            the options, bit-identical trees), ``"torch"`` or ``"numba"`` (see :func:`make_params`).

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
                 rollout_top: int = 8, hybrid_margin: float = 0.0, beam_width: int = 16, beam_every: int = 5,
                 backend: str = "auto"):
        self.params = make_params(graph, roots, budget, objective, iterations=iterations,
                                  sims_per_iteration=sims_per_iteration, num_candidates=num_candidates, alpha=alpha,
                                  reselect_every=reselect_every, reinit=reinit, max_depth=max_depth, gamma=gamma,
                                  c_p=c_p, share_draws=share_draws, rollout=rollout,
                                  rollout_temperature=rollout_temperature, rollout_epsilon=rollout_epsilon,
                                  normalise_uct=normalise_uct, search_options=search_options, candidates=candidates,
                                  rollout_top=rollout_top, hybrid_margin=hybrid_margin, beam_width=beam_width,
                                  beam_every=beam_every, backend=backend)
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
