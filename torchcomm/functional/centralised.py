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

These functions are pure (no in-place writes on inputs, no ``.item()``, no data-dependent
Python branches): the loop over depth is static.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

__all__ = ["Beam", "sparse_cover", "hash_codes", "beam_init", "beam_step", "beam_search", "path_cover"]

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

    Example:
        >>> z = hash_codes(3, salt=0)
        >>> z.shape, int(z[3])
        (torch.Size([4]), 0)
    """
    g = torch.Generator().manual_seed(0x5EED + salt)
    z = torch.randint(-(2**62), 2**62, (n + 1,), generator=g, dtype=torch.int64) * 2 + 1
    z[n] = 0
    return z.to(device)


def _xor_codes(z: Tensor, idx: Tensor, mask: Tensor | None = None) -> Tensor:
    """XOR over the last dim of ``z[idx]`` (where ``mask``), C is small: a static loop."""
    codes = z[idx]
    if mask is not None:
        codes = torch.where(mask, codes, torch.zeros_like(codes))
    out = codes[..., 0]
    for c in range(1, codes.shape[-1]):
        out = out ^ codes[..., c]
    return out


def beam_init(roots: Tensor, value_weights: Tensor, cover_idx: Tensor, z: Tensor, *, beam_width: int,
              max_depth: int, cost_dtype: torch.dtype) -> Beam:
    """The beam holding only each tree's root path (entry 0; the others empty).

    Args:
        roots: int64 ``[B]`` root vertices.
        value_weights: float ``[B, D]``.
        cover_idx: int64 ``[V, C]`` from :func:`sparse_cover`.
        z: int64 ``[D + 1]`` disk codes from :func:`hash_codes`.
        beam_width: ``W``.
        max_depth: max edges (``H = max_depth + 1``).
        cost_dtype: dtype of the path lengths.

    Returns:
        The initial :class:`Beam`.
    """
    B, D = value_weights.shape
    W, H, dev = beam_width, max_depth + 1, roots.device
    rc = cover_idx[roots]  # [B, C]
    vw = torch.cat([value_weights, value_weights.new_zeros(B, 1)], 1)
    v0 = vw.gather(1, rc).sum(1)
    covered = torch.zeros(B, W, D + 1, dtype=torch.bool, device=dev)
    covered[:, 0] = torch.zeros(B, D + 1, dtype=torch.bool, device=dev).scatter(1, rc, True)
    value = torch.full((B, W), -math.inf, dtype=value_weights.dtype, device=dev)
    value[:, 0] = v0
    paths = torch.full((B, W, H), NO_VERTEX, dtype=torch.int64, device=dev)
    paths[:, 0, 0] = roots
    key = torch.zeros(B, W, dtype=torch.int64, device=dev)
    key[:, 0] = _xor_codes(z, rc)
    return Beam(
        vertex=roots[:, None].expand(B, W).clone(),
        cost=torch.zeros(B, W, dtype=cost_dtype, device=dev),
        value=value,
        key=key,
        covered=covered,
        paths=paths,
        best_value=v0,
        best_path=paths[:, 0].clone(),
    )


def beam_step(beam: Beam, succ: Tensor, edge_len: Tensor, cover_idx: Tensor, z: Tensor, zv: Tensor, budget: Tensor,
              value_weights: Tensor, depth: int, *, dedupe: bool = True) -> Beam:
    """Extend every beam entry by every feasible edge and keep the ``W`` best (depth ``depth + 1``).

    Args:
        beam: the beam at depth ``depth`` (paths of ``depth`` edges).
        succ: int64 ``[V, A]``, ``-1`` = no edge.
        edge_len: float ``[V, A]`` (read only where ``succ >= 0``).
        cover_idx: int64 ``[V, C]`` (:func:`sparse_cover`).
        z: int64 ``[D + 1]`` disk codes (:func:`hash_codes`).
        zv: int64 ``[V + 1]`` vertex codes (:func:`hash_codes`).
        budget: ``[B]`` path-length budgets (dtype of ``beam.cost``).
        value_weights: float ``[B, D]``.
        depth: current depth ``t`` (the new vertex goes to column ``t + 1`` of the paths).
        dedupe: merge identical ``(vertex, covered set)`` candidates, keeping the cheapest.

    Returns:
        The beam at depth ``depth + 1`` with the best path updated.
    """
    B, W = beam.vertex.shape
    A = succ.shape[1]
    C = cover_idx.shape[1]
    vw = torch.cat([value_weights, value_weights.new_zeros(B, 1)], 1)  # [B, D + 1]
    alive = beam.value > -math.inf  # [B, W]
    nxt = succ[beam.vertex]  # [B, W, A]
    step = edge_len[beam.vertex].to(beam.cost.dtype)
    ncost = beam.cost[..., None] + torch.where(nxt >= 0, step, torch.zeros_like(step))
    feas = (nxt >= 0) & (ncost <= budget[:, None, None]) & alive[..., None]
    nxt0 = nxt.clamp(min=0)
    disks = cover_idx[nxt0]  # [B, W, A, C]
    already = beam.covered.gather(2, disks.reshape(B, W, A * C)).reshape(B, W, A, C)
    new = ~already
    gain = (vw.gather(1, disks.reshape(B, W * A * C)).reshape(B, W, A, C) * new).sum(-1)
    inf = torch.full((), math.inf, dtype=beam.value.dtype, device=beam.value.device)
    nvalue = torch.where(feas, beam.value[..., None] + gain, -inf).reshape(B, W * A)
    ncost = torch.where(feas, ncost, torch.full((), math.inf, dtype=ncost.dtype, device=ncost.device)).reshape(B, W * A)
    nkey = (beam.key[..., None] ^ _xor_codes(z, disks, new)).reshape(B, W * A)
    nxt0 = nxt0.reshape(B, W * A)
    by_cost = torch.sort(ncost, dim=1, stable=True).indices  # ties: lower candidate index
    if dedupe:
        state = nkey ^ zv[nxt0]
        s = state.gather(1, by_cost)
        o = torch.sort(s, dim=1, stable=True).indices  # groups of equal states, cheapest first
        order = by_cost.gather(1, o)
        ss = s.gather(1, o)
        first = torch.ones_like(ss, dtype=torch.bool)
        first[:, 1:] = ss[:, 1:] != ss[:, :-1]
        keep = torch.zeros_like(first).scatter(1, order, first)
        nvalue = torch.where(keep, nvalue, -inf)
    o = torch.sort(-nvalue.gather(1, by_cost), dim=1, stable=True).indices
    sel = by_cost.gather(1, o)[:, :W]  # [B, W] best by value, then cost, then index
    parent = torch.div(sel, A, rounding_mode="floor")
    vertex = nxt0.gather(1, sel)
    value = nvalue.gather(1, sel)
    paths = beam.paths.gather(1, parent[..., None].expand(B, W, beam.paths.shape[2]))
    ok = value > -math.inf
    col = torch.where(ok, vertex, torch.full_like(vertex, NO_VERTEX))
    paths = torch.cat([paths[..., : depth + 1], col[..., None], paths[..., depth + 2 :]], -1)
    covered = beam.covered.gather(1, parent[..., None].expand(B, W, beam.covered.shape[2]))
    covered = covered.scatter(2, cover_idx[vertex], True)
    better = value[:, 0] > beam.best_value  # the beam is sorted: entry 0 is this depth's best
    return Beam(
        vertex=vertex,
        cost=ncost.gather(1, sel),
        value=value,
        key=nkey.gather(1, sel),
        covered=covered,
        paths=paths,
        best_value=torch.where(better, value[:, 0], beam.best_value),
        best_path=torch.where(better[:, None], paths[:, 0], beam.best_path),
    )


def beam_search(succ: Tensor, edge_len: Tensor, cover_idx: Tensor, roots: Tensor, budget: Tensor,
                value_weights: Tensor, *, beam_width: int, max_depth: int, dedupe: bool = True) -> tuple[Tensor, Tensor]:
    """Best path of every tree by beam search (unchecked; see :func:`torchcomm.centralised.best_paths`).

    Args:
        succ: int64 ``[V, A]``.
        edge_len: float ``[V, A]``.
        cover_idx: int64 ``[V, C]`` (:func:`sparse_cover` of the graph's ``vertex_cover``).
        roots: int64 ``[B]``.
        budget: float ``[B]`` (its dtype is the dtype of the path lengths).
        value_weights: float ``[B, D]``.
        beam_width: ``W``.
        max_depth: max edges of a path.
        dedupe: merge identical ``(vertex, covered set)`` states.

    Returns:
        ``(paths, value)``: int64 ``[B, H]`` (-1 padded) and ``[B]``.
    """
    z = hash_codes(value_weights.shape[1], salt=0, device=roots.device)
    zv = hash_codes(succ.shape[0], salt=1, device=roots.device)
    beam = beam_init(roots, value_weights, cover_idx, z, beam_width=beam_width, max_depth=max_depth,
                     cost_dtype=budget.dtype)
    for t in range(max_depth):
        beam = beam_step(beam, succ, edge_len, cover_idx, z, zv, budget, value_weights, t, dedupe=dedupe)
    return beam.best_path, beam.best_value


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
