"""Reference planners with full knowledge: ``centralised`` and ``independent`` (DESIGN.md §6).

A communication policy can only matter as much as the team gains by coordinating. Two
references bound every Dec-MCTS table:

* :func:`centralised` — sequential greedy with full knowledge: robot 0 takes its best path,
  robot 1 its best path given robot 0's coverage, ... (robot index order);
* :func:`independent` — every robot's best path alone (full weights), as if nobody talked.

The gap between them is the coordination potential. Both rest on :func:`best_paths`, a
beam search for the best path of each of ``B`` trees, batched over trees: on the stacked
graph of :func:`torchcomm.decmcts.stack_graphs` (trial ``e``'s vertex ``v`` is ``e*V + v``) or
on one graph shared by every trial. The kernels are in :mod:`torchcomm.functional.centralised`.
A caller that searches one graph many times builds its tables once (:func:`prepare_beam`) and
passes them as ``best_paths(..., prepared=...)``. (DecMCTS's ``candidates="beam"`` rule, a planner
itself, calls the functional kernels directly: :func:`torchcomm.decmcts.candidates.beam_tables`.)

Shape letters (DESIGN.md §4): ``E`` trials, ``R`` robots, ``D`` reward disks, ``V`` vertices,
``A`` max actions, ``H = max_depth + 1`` vertices of a path, ``B`` trees.

A *path* is a vertex sequence from the root, each step an edge, total length ``<= budget``,
at most ``max_depth`` edges; its value is the sum of ``value_weights[d]`` over the disks
covered by any of its vertices (root included).

Both references are deterministic: when every trial shares one world (the paper protocol),
compute them once with ``E = 1`` and broadcast. Beam-width convergence and timings are in
docs/paper_world.md (the paper world is converged from width 2048; the default worlds are
not converged at 1024).

Example:
    >>> import torch
    >>> from torchcomm.mcts import Graph
    >>> succ = torch.tensor([[1, 2], [0, 2], [0, 1]])
    >>> g = Graph(succ, torch.ones(3, 2), torch.eye(3, dtype=torch.bool))
    >>> roots = torch.tensor([[0, 0]])                   # 1 trial, 2 robots at vertex 0
    >>> w = torch.tensor([[1.0, 1.0, 2.0]])
    >>> c = centralised(g, roots, 1.0, w, beam_width=4, max_depth=2)
    >>> c.paths.tolist(), c.reward.tolist()
    ([[[0, 2, -1], [0, 1, -1]]], [1.0])
    >>> i = independent(g, roots, 1.0, w, beam_width=4, max_depth=2)
    >>> i.reward.tolist(), i.solo.tolist()                # both take 0 -> 2
    ([0.75], [[0.75, 0.75]])
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_same_device, check_tensor
from torchcomm.functional.centralised import BeamGraph, beam_graph, chunked_beam_search, path_cover
from torchcomm.mcts import Graph, check_graph

__all__ = ["ReferencePlan", "best_paths", "prepare_beam", "centralised", "independent", "path_value", "RANKS"]

RANKS = ("projected", "value")  # candidate rankings of the beam (see best_paths)


class ReferencePlan(NamedTuple):
    """Paths of a reference planner and what they collect.

    Attributes:
        paths: int64 ``[E, R, H]`` vertex sequences from each root, -1 padded.
        reward: ``[E]`` fraction of the total weight covered by the union of the ``R`` paths.
        solo: ``[E, R]`` fraction covered by each robot's path alone.
    """

    paths: Tensor  # [E, R, H] int64, -1 padded
    reward: Tensor  # [E] fraction of the total weight, union of the R paths
    solo: Tensor  # [E, R] fraction of the total weight, each path alone


def _check_graph(graph) -> tuple[Tensor, Tensor, Tensor]:
    check_graph(graph)  # the search's boundary check of a Graph
    succ, edge_len, cover = graph
    V, A = succ.shape
    if V == 0 or A == 0:
        raise ValueError(f"graph.succ: expected V >= 1 vertices and A >= 1 actions, got shape {(V, A)}")
    return succ, edge_len, cover


def _check_roots(name: str, roots, V: int, dim: int) -> Tensor:
    check_tensor(name, roots)
    if roots.dim() != dim or roots.dtype != torch.int64:
        letters = "[B]" if dim == 1 else "[E, R]"
        raise ValueError(f"{name}: expected int64 {letters}, got {roots.dtype} {tuple(roots.shape)}")
    if roots.numel() == 0:
        raise ValueError(f"{name}: expected at least one root, got shape {tuple(roots.shape)}")
    if int(roots.min()) < 0 or int(roots.max()) >= V:
        raise ValueError(f"{name}: expected vertices in [0, {V}), got [{int(roots.min())}, {int(roots.max())}]")
    return roots


def _check_budget(budget, shape, like: Tensor) -> Tensor:
    if isinstance(budget, bool) or not isinstance(budget, (int, float, Tensor)):
        raise ValueError(f"budget: expected a number or a tensor of shape {tuple(shape)}, got {type(budget).__name__}")
    dt = like.dtype
    if isinstance(budget, Tensor):
        if budget.device != like.device:
            raise ValueError(f"budget: expected device {like.device} (that of graph.edge_len), got {budget.device}")
        if budget.dim() == 0:
            budget = budget.expand(shape)
        if tuple(budget.shape) != tuple(shape):
            raise ValueError(f"budget: expected shape {tuple(shape)} (or a number), got {tuple(budget.shape)}")
        if budget.is_floating_point():
            dt = torch.promote_types(dt, budget.dtype)
        budget = budget.to(dt)
    else:
        budget = torch.full(tuple(shape), float(budget), dtype=dt, device=like.device)
    if bool(torch.isnan(budget).any()) or bool((budget < 0).any()):
        raise ValueError(f"budget: expected values >= 0 (inf allowed), got min {float(budget.min())}")
    return budget


def _check_weights(name: str, w, shape, device) -> Tensor:
    check_tensor(name, w, floating=True)
    if tuple(w.shape) != tuple(shape):
        letters = "[B, D]" if name == "value_weights" else "[E, D]"
        raise ValueError(f"{name}: expected shape {letters} = {tuple(shape)}, got {tuple(w.shape)}")
    if w.device != device:
        raise ValueError(f"{name}: expected device {device} (that of the graph), got {w.device}")
    if not bool(torch.isfinite(w).all()) or bool((w < 0).any()):
        raise ValueError(f"{name}: expected finite values >= 0, got min {float(w.min())}, NaN/inf present: "
                         f"{not bool(torch.isfinite(w).all())}")
    return w


def _check_sizes(beam_width, max_depth, rank="value") -> None:
    check_int("beam_width", beam_width, minimum=1)
    check_int("max_depth", max_depth, minimum=1)
    if rank not in RANKS:
        raise ValueError(f"rank: expected one of {RANKS}, got {rank!r}")


#: Trees of one beam-search call are processed in chunks of at most this many candidates
#: (``trees * beam_width * A``) per step, so a wide beam over many trials fits in memory;
#: trees are independent, so chunking does not change any result.
CHUNK_CANDIDATES = 1 << 23


def _search(rank):
    # the functional chunked search, read CHUNK_CANDIDATES at call time (tests patch it)
    def run(bg, roots, budget, vw, *, beam_width, max_depth, dedupe):
        return chunked_beam_search(bg, roots, budget, vw, beam_width=beam_width, max_depth=max_depth, dedupe=dedupe,
                                   rank=rank, chunk_candidates=CHUNK_CANDIDATES)

    return run


def prepare_beam(graph: Graph, cost_dtype: torch.dtype | None = None) -> BeamGraph:
    """The beam search's tables of ``graph``, validated and built once (for :func:`best_paths`'s ``prepared``).

    A caller that searches the same graph many times builds them here once instead of on every call; results are the same.

    Args:
        graph: the :class:`~torchcomm.mcts.Graph` (checked here).
        cost_dtype: dtype of the path lengths, the dtype :func:`best_paths` gives the budget
            (that of ``graph.edge_len`` promoted with a floating budget tensor's); None: that
            of ``graph.edge_len``.

    Returns:
        :class:`~torchcomm.functional.centralised.BeamGraph`.

    Example:
        >>> from torchcomm.mcts import Graph
        >>> g = Graph(torch.tensor([[1], [0]]), torch.ones(2, 1), torch.eye(2, dtype=torch.bool))
        >>> bg = prepare_beam(g)
        >>> best_paths(g, torch.tensor([0]), 1.0, torch.ones(1, 2), beam_width=2, max_depth=1, prepared=bg)
        (tensor([[0, 1]]), tensor([2.]))
    """
    succ, edge_len, cover = _check_graph(graph)
    dt = edge_len.dtype if cost_dtype is None else cost_dtype
    if not isinstance(dt, torch.dtype) or not dt.is_floating_point:
        raise ValueError(f"cost_dtype: expected a floating torch.dtype or None, got {cost_dtype!r}")
    return beam_graph(succ, edge_len, cover, dt)


def _check_prepared(prepared, succ: Tensor, cover: Tensor, cost_dtype: torch.dtype) -> BeamGraph:
    """Shape / dtype / device agreement of a :func:`prepare_beam` result with the graph (no data read)."""
    if not isinstance(prepared, BeamGraph):
        raise ValueError(f"prepared: expected a BeamGraph (prepare_beam), got {type(prepared).__name__}")
    V, A = succ.shape
    D = cover.shape[1]
    got = (tuple(prepared.succ0.shape), tuple(prepared.step.shape), prepared.cover_idx.shape[0],
           tuple(prepared.edge_disks.shape[::2]), prepared.z.shape[0], prepared.zv.shape[0])
    want = ((V, A), (V, A), V, (V, A), D + 1, V + 1)
    if got != want:
        raise ValueError(f"prepared: expected the tables of this graph (succ [V, A] = {(V, A)}, D = {D}), got "
                         f"succ0 {got[0]}, step {got[1]}, {got[2]} cover rows, edge_disks [V, A] {got[3]}, "
                         f"{got[4] - 1} disks, {got[5] - 1} vertex codes")
    if prepared.step.dtype != cost_dtype:
        raise ValueError(f"prepared: expected path lengths in {cost_dtype} (the budget's dtype), got "
                         f"{prepared.step.dtype}; build it with prepare_beam(graph, {cost_dtype})")
    if prepared.succ0.device != succ.device:
        raise ValueError(f"prepared: expected device {succ.device} (that of the graph), got {prepared.succ0.device}")
    return prepared


def best_paths(graph: Graph, roots: Tensor, budget, value_weights: Tensor, *, beam_width: int,
               max_depth: int, dedupe: bool = True, rank: str = "projected",
               prepared: BeamGraph | None = None) -> tuple[Tensor, Tensor]:
    """Beam search for the best path of each tree.

    The beam at depth ``t`` holds the ``beam_width`` best paths of ``t`` edges per tree; each
    is expanded by every feasible edge, identical ``(vertex, covered set)`` states are merged
    (keeping the cheapest), and the best path seen at any depth is returned. With a beam at
    least as wide as the number of distinct states per depth it is exact, whatever the
    ranking. Ranking (``rank``): ``"value"`` keeps the highest values (ties: shorter first);
    ``"projected"`` (default) ranks by ``value - rate * length`` with ``rate`` = a 16-wide
    pilot's best value / budget, so paths that spent less of their budget are not crowded
    out (:func:`torchcomm.functional.centralised.projected_beam_search`; same quality at
    about a quarter of the width, measured in docs/paper_world.md).

    Args:
        graph: the :class:`~torchcomm.mcts.Graph` (``succ [V, A]``, ``edge_len [V, A]``,
            ``vertex_cover [V, D]``).
        roots: int64 ``[B]`` root vertex of each tree.
        budget: path-length budget, a number or ``[B]`` (``inf`` allowed).
        value_weights: float ``[B, D]`` value of each disk in each tree (>= 0).
        beam_width: ``W >= 1``.
        max_depth: max edges of a path (``H = max_depth + 1``).
        dedupe: merge identical states (same result, fewer duplicates in the beam).
        rank: ``"projected"`` or ``"value"``.
        prepared: the graph's tables from :func:`prepare_beam` (built once by a caller that
            searches the same graph many times; the graph is then not re-checked, only the
            tables' shapes, dtype and device against it). None: built here. Same results.

    Returns:
        ``(paths, value)``: int64 ``[B, H]`` vertex sequences (-1 padded) and ``[B]`` their
        values (dtype of ``value_weights``).

    Raises:
        ValueError: naming the argument, on bad shapes, dtypes, devices or values.
    """
    if prepared is None:
        succ, edge_len, cover = _check_graph(graph)
    else:  # checked by prepare_beam
        if not isinstance(graph, tuple) or len(graph) != 3:
            raise ValueError(f"graph: expected a Graph (succ, edge_len, vertex_cover), got {type(graph).__name__}")
        succ, edge_len, cover = graph
    V, D = cover.shape
    roots = _check_roots("roots", roots, V, 1)
    B = roots.shape[0]
    _check_weights("value_weights", value_weights, (B, D), succ.device)
    budget = _check_budget(budget, (B,), edge_len)
    _check_sizes(beam_width, max_depth, rank)
    check_same_device(succ=succ, roots=roots)
    if prepared is None:
        bg = beam_graph(succ, edge_len, cover, budget.dtype)
    else:
        bg = _check_prepared(prepared, succ, cover, budget.dtype)
    return _search(rank)(bg, roots, budget, value_weights, beam_width=beam_width, max_depth=max_depth,
                         dedupe=bool(dedupe))


def path_value(vertex_cover: Tensor, paths: Tensor, weights: Tensor) -> Tensor:
    """Fraction of the total weight covered by the union of paths.

    Args:
        vertex_cover: bool ``[V, D]``.
        paths: int64 ``[E, R, H]`` (-1 padded).
        weights: ``[E, D]`` raw disk weights.

    Returns:
        ``[E]`` union coverage fraction.
    """
    cov = path_cover(vertex_cover, paths).any(1).to(weights.dtype)
    return (cov * weights).sum(-1) / weights.sum(-1)


def _prepare(graph, roots, budget, weights, beam_width, max_depth, rank):
    succ, edge_len, cover = _check_graph(graph)
    V, D = cover.shape
    roots = _check_roots("roots", roots, V, 2)
    E, R = roots.shape
    weights = _check_weights("weights", weights, (E, D), succ.device)
    total = weights.sum(-1)
    if bool((total <= 0).any()):
        raise ValueError(f"weights: expected a positive total weight in every trial, got {total.tolist()}")
    budget = _check_budget(budget, (E, R), edge_len)
    _check_sizes(beam_width, max_depth, rank)
    check_same_device(succ=succ, roots=roots)
    return cover, beam_graph(succ, edge_len, cover, budget.dtype), roots, budget, weights, total


def centralised(graph: Graph, roots: Tensor, budget, weights: Tensor, *, beam_width: int, max_depth: int,
                dedupe: bool = True, rank: str = "projected") -> ReferencePlan:
    """Sequential greedy with full knowledge (robot index order).

    Robot 0 takes its best path (:func:`best_paths` with the full weights), robot 1 its best
    path for the weights of the disks robot 0 left, and so on; all trials move together
    (``R`` beam searches of ``E`` trees each).

    Args:
        graph: the (stacked or shared) :class:`~torchcomm.mcts.Graph`.
        roots: int64 ``[E, R]`` start vertex of every robot.
        budget: a number or ``[E, R]``.
        weights: ``[E, D]`` raw disk weights (>= 0, positive total per trial).
        beam_width: ``W``.
        max_depth: max edges per path.
        dedupe, rank: see :func:`best_paths`.

    Returns:
        :class:`ReferencePlan`.
    """
    cover, bg, roots, budget, weights, total = _prepare(graph, roots, budget, weights, beam_width, max_depth, rank)
    E, R = roots.shape
    covered = torch.zeros(E, cover.shape[1], dtype=torch.bool, device=cover.device)
    paths = []
    for r in range(R):
        vw = torch.where(covered, torch.zeros_like(weights), weights)
        p, _ = _search(rank)(bg, roots[:, r], budget[:, r], vw,
                           beam_width=beam_width, max_depth=max_depth, dedupe=bool(dedupe))
        covered = covered | path_cover(cover, p)
        paths.append(p)
    paths = torch.stack(paths, 1)
    return _plan(cover, paths, weights, total)


def independent(graph: Graph, roots: Tensor, budget, weights: Tensor, *, beam_width: int, max_depth: int,
                dedupe: bool = True, rank: str = "projected") -> ReferencePlan:
    """Every robot's best solo path (full weights); reward = union coverage of those paths.

    All ``E * R`` trees move through one beam search.

    Args:
        graph: the (stacked or shared) :class:`~torchcomm.mcts.Graph`.
        roots: int64 ``[E, R]``.
        budget: a number or ``[E, R]``.
        weights: ``[E, D]`` raw disk weights.
        beam_width: ``W``.
        max_depth: max edges per path.
        dedupe, rank: see :func:`best_paths`.

    Returns:
        :class:`ReferencePlan` (``solo`` = each robot's best solo value as a fraction).
    """
    cover, bg, roots, budget, weights, total = _prepare(graph, roots, budget, weights, beam_width, max_depth, rank)
    E, R = roots.shape
    vw = weights[:, None, :].expand(E, R, weights.shape[1]).reshape(E * R, -1)
    p, _ = _search(rank)(bg, roots.reshape(-1), budget.reshape(-1), vw,
                       beam_width=beam_width, max_depth=max_depth, dedupe=bool(dedupe))
    return _plan(cover, p.view(E, R, -1), weights, total)


def _plan(cover: Tensor, paths: Tensor, weights: Tensor, total: Tensor) -> ReferencePlan:
    pc = path_cover(cover, paths).to(weights.dtype)  # [E, R, D]
    solo = (pc * weights[:, None, :]).sum(-1) / total[:, None]
    union = (pc.amax(1) * weights).sum(-1) / total
    return ReferencePlan(paths=paths, reward=union, solo=solo)
