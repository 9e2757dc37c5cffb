"""Unchecked beam-search kernels of the reference planners (:mod:`torchcomm.centralised`).

Shape letters (DESIGN.md §4): ``B`` trees (a batch of independent searches), ``W`` beam
width, ``V`` graph vertices, ``A`` max actions, ``D`` reward disks, ``C`` max disks one
vertex covers, ``H = max_depth + 1`` vertices of a path (root included).

A *path* is a vertex sequence from the root, each step an edge of the graph, of total length
``<= budget`` and at most ``max_depth`` edges; its value is the sum of ``value_weights[d]``
over the disks covered by any of its vertices (root included). Every prefix of a path is a
path, so the best path is tracked over all depths.

The beam at depth ``t`` holds up to ``W`` paths of exactly ``t`` edges: every entry is
expanded by every feasible edge, identical states ``(vertex, covered set)`` are merged
(keeping the cheapest; it dominates the others: same value, same future, more budget left),
and the ``W`` best by value are kept (ties: lower cost, then lower candidate index =
``parent * A + action``, all sorts stable, so results are deterministic).

Coverage is kept as a ``bool [B, W, D + 1]`` set (column ``D`` is a sink for padding); the
gain of an edge is read through the *sparse* cover ``cover_idx [V, C]`` (a vertex covers few
disks), so an expansion costs ``O(W A C)`` per tree, not ``O(W A D)``. A covered set is
identified by a 64-bit random hash (the XOR of random codes ``z_d`` of its disks, XOR-ed with
a random code of the vertex for a state); two different states share a key with probability
``2^-64`` per pair (XOR of independent uniform codes).

The search kernels (:func:`beam_init`, :func:`beam_step`, :func:`beam_search`,
:func:`projected_beam_search`) write into no input, call no ``.item()`` and branch on no
data (the loop over depth is static); they have not been run under ``vmap`` or
``torch.compile`` (not needed by their callers; untested there). :func:`sparse_cover` and
:func:`beam_graph` are one-off preparation and read the tensor sizes on the host. Every
tensor is created on the inputs' device (the hash codes too, :func:`hash_codes`; tested with
``torch.device("meta")`` as the default device in tests/test_centralised.py).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["Beam", "BeamGraph", "sparse_cover", "hash_codes", "beam_graph", "beam_init", "beam_step", "beam_search",
           "projected_beam_search", "chunked_beam_search", "path_cover", "PILOT_WIDTH", "CHUNK_CANDIDATES"]

NO_VERTEX = -1  # padding of vertex sequences and missing successors


class Beam(NamedTuple):
    """A beam of ``W`` partial paths per tree, plus the best path seen so far."""

    vertex: Tensor  # [B, W] int64 last vertex of each entry (valid only where value > -inf)
    cost: Tensor  # [B, W] float path length so far
    value: Tensor  # [B, W] float path value, -inf = empty entry
    key: Tensor  # [B, W] int64 hash of the covered set
    covered: Tensor  # [B, W, D + 1] bool covered disks (column D: padding sink)
    paths: Tensor  # [B, W, H] int64 vertex sequences, -1 padded
    best_value: Tensor  # [B] float value of the best path seen
    best_path: Tensor  # [B, H] int64 the best path seen, -1 padded


def sparse_cover(vertex_cover: Tensor) -> Tensor:
    """``int64 [V, C]`` ids of the disks each vertex covers, padded with ``D``.

    Args:
        vertex_cover: bool ``[V, D]``.

    Returns:
        ``[V, C]`` with ``C = max(1, max covered disks of one vertex)``; ascending ids first.

    Example:
        >>> sparse_cover(torch.tensor([[True, False, True], [False, False, False]])).tolist()
        [[0, 2], [3, 3]]
    """
    V, D = vertex_cover.shape
    C = max(1, int(vertex_cover.sum(1).max())) if V else 1
    order = torch.sort((~vertex_cover).to(torch.uint8), dim=1, stable=True).indices[:, :C]
    if order.shape[1] < C:  # D < C only when D == 0
        order = torch.cat([order, torch.zeros(V, C - order.shape[1], dtype=order.dtype, device=order.device)], 1)
    hit = vertex_cover.gather(1, order) if D else torch.zeros_like(order, dtype=torch.bool)
    return torch.where(hit, order, torch.full_like(order, D))


def hash_codes(n: int, *, salt: int, device=None) -> Tensor:
    """``int64 [n + 1]`` fixed random codes (entry ``n`` = 0, the padding); ``salt`` picks the table.

    Drawn on ``device`` (None: the CPU) by a generator of that device seeded from ``salt``, so
    no tensor is made elsewhere and moved: the table is fixed per device type (the CPU's is the
    one of every earlier version). The codes only decide which duplicates a bucket collision of
    the dedupe keeps (:func:`_dedupe`); any table gives correct searches.

    Example:
        >>> z = hash_codes(3, salt=0)
        >>> z.shape, int(z[3]), bool((z[:3] % 2 == 1).all())
        (torch.Size([4]), 0, True)
    """
    dev = torch.device("cpu") if device is None else torch.device(device)
    g = torch.Generator(device=dev).manual_seed(0x5EED + salt)
    z = torch.randint(-(2**62), 2**62, (n + 1,), generator=g, dtype=torch.int64, device=dev) * 2 + 1
    return torch.where(torch.arange(n + 1, device=dev) == n, torch.zeros((), dtype=torch.int64, device=dev), z)


def _xor_last(codes: Tensor) -> Tensor:
    """XOR over the last dim (small: a static loop)."""
    out = codes[..., 0]
    for c in range(1, codes.shape[-1]):
        out = out ^ codes[..., c]
    return out


def _xor_codes(z: Tensor, idx: Tensor) -> Tensor:
    """XOR over the last dim of ``z[idx]``."""
    return _xor_last(z[idx])


class BeamGraph(NamedTuple):
    """The tables one beam search reads, derived once from a graph (:func:`beam_graph`)."""

    succ0: Tensor  # [V, A] int64 successor, 0 where there is no edge (never feasible there)
    step: Tensor  # [V, A] float edge length in the cost dtype, NaN where no edge (NaN <= b is False)
    cover_idx: Tensor  # [V, C] int64 disks each vertex covers, D = padding (sparse_cover)
    edge_disks: Tensor  # [V, C, A] int64 disks the successor of each action covers, D where none
    z: Tensor  # [D + 1] int64 disk codes, z[D] = 0
    zv: Tensor  # [V + 1] int64 vertex codes


def beam_graph(succ: Tensor, edge_len: Tensor, vertex_cover: Tensor, cost_dtype: torch.dtype) -> BeamGraph:
    """Precompute the :class:`BeamGraph` of ``(succ [V, A], edge_len [V, A], vertex_cover [V, D])``."""
    V, D = vertex_cover.shape
    cidx = sparse_cover(vertex_cover)
    succ0 = succ.clamp(min=0)
    nan = torch.full((), math.nan, dtype=cost_dtype, device=succ.device)
    step = torch.where(succ >= 0, edge_len.to(cost_dtype), nan)
    # [V, C, A] (cidx[succ0] with the C axis second: the loops over C read whole rows), D where no edge;
    # built column by column in that layout, the padding written into the fresh table
    flat = succ0.reshape(-1)
    edge_disks = torch.stack([cidx[:, c].index_select(0, flat).view(succ0.shape) for c in range(cidx.shape[1])], 1)
    edge_disks = edge_disks.masked_fill_((succ < 0)[:, None, :], D)
    return BeamGraph(succ0, step, cidx, edge_disks, hash_codes(D, salt=0, device=succ.device),
                     hash_codes(V, salt=1, device=succ.device))


def _ordered(x: Tensor) -> Tensor:
    """int64 with the order of float32 ``x`` (monotone; -0.0 < 0.0)."""
    i = x.to(torch.float32).view(torch.int32).to(torch.int64)
    return torch.where(i >= 0, i, i ^ 0x7FFFFFFF)


def beam_init(roots: Tensor, value_weights: Tensor, bg: BeamGraph, *, beam_width: int, max_depth: int) -> Beam:
    """The beam holding only each tree's root path (entry 0; the others empty).

    Args:
        roots: int64 ``[B]`` root vertices.
        value_weights: float ``[B, D]``.
        bg: :class:`BeamGraph` (its ``step`` dtype is the dtype of the path lengths).
        beam_width: ``W``.
        max_depth: max edges (``H = max_depth + 1``).

    Returns:
        The initial :class:`Beam`.
    """
    B, D = value_weights.shape
    W, H, dev = beam_width, max_depth + 1, roots.device
    rc = bg.cover_idx[roots]  # [B, C]
    vw = torch.cat([value_weights, value_weights.new_zeros(B, 1)], 1)
    v0 = vw.gather(1, rc).sum(1)
    covered = torch.zeros(B, W, D + 1, dtype=torch.bool, device=dev)
    covered[:, 0] = torch.zeros(B, D + 1, dtype=torch.bool, device=dev).scatter(1, rc, True)
    value = torch.full((B, W), -math.inf, dtype=value_weights.dtype, device=dev)
    value[:, 0] = v0
    paths = torch.full((B, W, H), NO_VERTEX, dtype=torch.int64, device=dev)
    paths[:, 0, 0] = roots
    key = torch.zeros(B, W, dtype=torch.int64, device=dev)
    key[:, 0] = _xor_codes(bg.z, rc)
    return Beam(
        vertex=roots[:, None].expand(B, W).clone(),
        cost=torch.zeros(B, W, dtype=bg.step.dtype, device=dev),
        value=value,
        key=key,
        covered=covered,
        paths=paths,
        best_value=v0,
        best_path=paths[:, 0].clone(),
    )


_INT64_MAX = 2**63 - 1


def _dedupe(state: Tensor, ncost: Tensor, live: Tensor, ordered_cost: Tensor | None = None) -> Tensor:
    """``bool [B, n]``: False for a live candidate whose state a cheaper one (ties: lower index)
    also reaches.

    A hash table per tree (``M >= 2n`` buckets, ``scatter_reduce(amin)`` of ``(cost, index)``)
    picks a winner per bucket; a candidate is dropped only when the winner of its bucket has
    the same state, so a bucket collision of two states never drops anything (it only keeps
    a duplicate).
    """
    B, n = state.shape
    M = 1 << max(1, (2 * n - 1).bit_length())
    idx = torch.arange(n, device=state.device)
    oc = _ordered(ncost) if ordered_cost is None else ordered_cost  # the caller's _ordered(ncost), if it has it
    rkey = torch.where(live, oc * n + idx, torch.full_like(state, _INT64_MAX))
    bucket = (state & (M - 1)) + torch.arange(B, device=state.device)[:, None] * M
    table = torch.full((B * M,), _INT64_MAX, dtype=torch.int64, device=state.device)
    # in place on the fresh table (no copy of it); no input is written
    table = table.scatter_reduce_(0, bucket.reshape(-1), rkey.reshape(-1), reduce="amin", include_self=True)
    win = table.index_select(0, bucket.reshape(-1)).view(B, n)  # [B, n]
    win_idx = torch.where(win == _INT64_MAX, idx.expand(B, n), win % n)
    same = state.gather(1, win_idx) == state
    return ~live | (win == rkey) | ~same


def beam_step(beam: Beam, bg: BeamGraph, budget: Tensor, value_weights: Tensor, depth: int, *,
              dedupe: bool = True, cost_rate: Tensor | None = None) -> Beam:
    """Extend every beam entry by every feasible edge and keep the ``W`` best (depth ``depth + 1``).

    Candidates are ranked by value (descending, compared in float32), then length (ascending,
    float32); exact ties are broken by ``torch.topk``, deterministically for a given input.

    Args:
        beam: the beam at depth ``depth`` (paths of ``depth`` edges).
        bg: :class:`BeamGraph`.
        budget: ``[B]`` path-length budgets.
        value_weights: float ``[B, D]``.
        depth: current depth ``t`` (the new vertex goes to column ``t + 1`` of the paths).
        dedupe: merge identical ``(vertex, covered set)`` candidates, keeping the cheapest.

    Returns:
        The beam at depth ``depth + 1`` with the best path updated.
    """
    B, W = beam.vertex.shape
    A = bg.succ0.shape[1]
    C = bg.cover_idx.shape[1]
    alive = beam.value > -math.inf  # [B, W]
    # rows of the constant tables by index_select (a row copy; same values as advanced indexing)
    vflat = beam.vertex.reshape(-1)
    nxt = bg.succ0.index_select(0, vflat).view(B, W, A)  # [B, W, A]
    ncost = beam.cost[..., None] + bg.step.index_select(0, vflat).view(B, W, A)  # NaN where no edge
    feas = (ncost <= budget[:, None, None]) & alive[..., None]
    disks = bg.edge_disks.reshape(bg.edge_disks.shape[0], C * A).index_select(0, vflat).view(B, W, C * A)
    vw = torch.cat([value_weights, value_weights.new_zeros(B, 1)], 1)  # [B, D + 1]
    left = torch.where(beam.covered, torch.zeros((), dtype=vw.dtype, device=vw.device), vw[:, None, :])
    gain = left.gather(2, disks).reshape(B, W, C, A).sum(-2)
    neg = torch.full((), -math.inf, dtype=beam.value.dtype, device=beam.value.device)
    nvalue = torch.where(feas, beam.value[..., None] + gain, neg).reshape(B, W * A)
    codes = torch.where(beam.covered, torch.zeros((), dtype=torch.int64, device=vw.device), bg.z)
    inc = codes.gather(2, disks).reshape(B, W, C, A)
    for c in range(C):
        beam_key = inc[:, :, c] if c == 0 else beam_key ^ inc[:, :, c]
    nkey = (beam.key[..., None] ^ beam_key).reshape(B, W * A)
    nxt = nxt.reshape(B, W * A)
    ncost = ncost.reshape(B, W * A)
    live = nvalue > -math.inf
    ocost = _ordered(ncost)  # once: the dedupe's and the ranking's tie-break
    if dedupe:
        keep = _dedupe(nkey ^ bg.zv.index_select(0, nxt.reshape(-1)).view(B, W * A), ncost, live, ocost)
        nvalue = torch.where(keep, nvalue, neg)
        live = live & keep
    score = nvalue if cost_rate is None else torch.where(live, nvalue - cost_rate[:, None] * ncost, nvalue)
    rank = -_ordered(score) * (1 << 32) + torch.where(live, ocost, torch.zeros_like(nxt))
    sel = torch.topk(rank, W, dim=1, largest=False, sorted=True).indices  # [B, W]
    parent = torch.div(sel, A, rounding_mode="floor")
    vertex = nxt.gather(1, sel)
    value = nvalue.gather(1, sel)
    # the parents' rows, by index_select on the flattened [B * W] rows (same as a gather on dim 1)
    prow = (parent + torch.arange(B, device=parent.device)[:, None] * W).reshape(-1)
    H1, D1 = beam.paths.shape[2], beam.covered.shape[2]
    paths = beam.paths.reshape(B * W, H1).index_select(0, prow).view(B, W, H1)
    ok = value > -math.inf
    col = torch.where(ok, vertex, torch.full_like(vertex, NO_VERTEX))
    paths = torch.cat([paths[..., : depth + 1], col[..., None], paths[..., depth + 2 :]], -1)
    covered = beam.covered.reshape(B * W, D1).index_select(0, prow).view(B, W, D1)
    covered = covered.scatter_(2, bg.cover_idx.index_select(0, vertex.reshape(-1)).view(B, W, C), True)
    top, at = value.max(1)  # exact (the ranking compares float32)
    better = top > beam.best_value
    return Beam(
        vertex=vertex,
        cost=ncost.gather(1, sel),
        value=value,
        key=nkey.gather(1, sel),
        covered=covered,
        paths=paths,
        best_value=torch.where(better, top, beam.best_value),
        best_path=torch.where(better[:, None], paths.gather(1, at[:, None, None].expand(B, 1, paths.shape[2]))[:, 0],
                              beam.best_path),
    )


PILOT_WIDTH = 16  # beam width of the pilot pass that sets the projected ranking's cost rate


def beam_search(bg: BeamGraph, roots: Tensor, budget: Tensor, value_weights: Tensor, *, beam_width: int,
                max_depth: int, dedupe: bool = True, cost_rate: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Best path of every tree by one beam search (unchecked; see :func:`torchcomm.centralised.best_paths`).

    Args:
        bg: :class:`BeamGraph` of the graph (:func:`beam_graph`).
        roots: int64 ``[B]``.
        budget: ``[B]`` budgets (dtype of ``bg.step``).
        value_weights: float ``[B, D]``.
        beam_width: ``W``.
        max_depth: max edges of a path.
        dedupe: merge identical ``(vertex, covered set)`` states.
        cost_rate: ``[B]`` or None: rank candidates by ``value - cost_rate * length`` (the value
            the rest of the budget would add at that rate, up to a constant) instead of by value.

    Returns:
        ``(paths, value)``: int64 ``[B, H]`` (-1 padded) and ``[B]``.
    """
    beam = beam_init(roots, value_weights, bg, beam_width=beam_width, max_depth=max_depth)
    for t in range(max_depth):
        beam = beam_step(beam, bg, budget, value_weights, t, dedupe=dedupe, cost_rate=cost_rate)
    return beam.best_path, beam.best_value


def projected_beam_search(bg: BeamGraph, roots: Tensor, budget: Tensor, value_weights: Tensor, *,
                          beam_width: int, max_depth: int, dedupe: bool = True) -> tuple[Tensor, Tensor]:
    """Beam search ranked by projected value (the default of :func:`torchcomm.centralised.best_paths`).

    Paths of one depth differ in how much budget they have used; ranking them by value alone
    keeps the ones that spent the most. A pilot pass (value ranking, width
    ``min(W, PILOT_WIDTH)``) finds a value ``v0`` per tree; the main pass ranks candidates by
    ``value - (v0 / budget) * length``, i.e. by the value they would reach if the rest of the
    budget earned at the pilot's average rate. The better of the two passes is returned (so
    never worse than the pilot; exact, like any ranking, once the beam holds every state).

    Args and returns as :func:`beam_search`.
    """
    p0, v0 = beam_search(bg, roots, budget, value_weights, beam_width=min(beam_width, PILOT_WIDTH),
                         max_depth=max_depth, dedupe=dedupe)
    pos = (budget > 0) & torch.isfinite(budget)
    rate = torch.where(pos, v0.to(budget.dtype) / torch.where(pos, budget, torch.ones_like(budget)),
                       torch.zeros_like(budget)).to(value_weights.dtype)
    p1, v1 = beam_search(bg, roots, budget, value_weights, beam_width=beam_width, max_depth=max_depth,
                         dedupe=dedupe, cost_rate=rate)
    better = v1 > v0
    return torch.where(better[:, None], p1, p0), torch.where(better, v1, v0)


def path_cover(vertex_cover: Tensor, paths: Tensor) -> Tensor:
    """``bool [..., D]`` disks covered by any vertex of each path.

    Args:
        vertex_cover: bool ``[V, D]``.
        paths: int64 ``[..., H]``, -1 padded.

    Example:
        >>> cover = torch.tensor([[True, False], [False, False], [False, True]])
        >>> path_cover(cover, torch.tensor([[0, 1, -1], [1, -1, -1]])).tolist()
        [[True, False], [False, False]]
    """
    c = vertex_cover[paths.clamp(min=0)] & (paths >= 0)[..., None]
    return c.any(-2)


#: candidates (trees x beam width x actions) one chunk of :func:`chunked_beam_search` expands at once
CHUNK_CANDIDATES = 1 << 23


def chunked_beam_search(bg: BeamGraph, roots: Tensor, budget: Tensor, value_weights: Tensor, *, beam_width: int,
                        max_depth: int, dedupe: bool = True, rank: str = "projected",
                        chunk_candidates: int = CHUNK_CANDIDATES) -> tuple[Tensor, Tensor]:
    """:func:`projected_beam_search` (``rank="projected"``) or :func:`beam_search` (``"value"``)
    over the trees in chunks of at most ``chunk_candidates // (beam_width * A)`` trees (the
    trees are independent: the same result as one call, bounded memory). Unchecked: the inputs
    of :func:`torchcomm.centralised.best_paths` after its validation.

    Args:
        bg: :func:`beam_graph` tables.
        roots: int64 ``[B]``.
        budget: ``[B]`` in the tables' cost dtype.
        value_weights: ``[B, D]`` (>= 0).
        beam_width, max_depth, dedupe: as :func:`beam_search`.
        rank: ``"projected"`` or ``"value"``.
        chunk_candidates: ``>= 1``.

    Returns:
        ``(paths [B, H] int64, value [B])``.
    """
    fn = projected_beam_search if rank == "projected" else beam_search
    B, A = roots.shape[0], bg.succ0.shape[1]
    step = max(1, chunk_candidates // (beam_width * A))
    if step >= B:
        return fn(bg, roots, budget, value_weights, beam_width=beam_width, max_depth=max_depth, dedupe=dedupe)
    out = [fn(bg, roots[i : i + step], budget[i : i + step], value_weights[i : i + step], beam_width=beam_width,
              max_depth=max_depth, dedupe=dedupe) for i in range(0, B, step)]
    return torch.cat([p for p, _ in out]), torch.cat([v for _, v in out])
