"""Candidate rules of Dec-MCTS: how ``X̂^i`` is re-selected (top ``K`` by discounted mean,
best rollouts by exact value, the hybrid / beam champion) and how ``q^i`` is carried over or
re-initialised when the set changes (steps 3 and 4 of :mod:`torchcomm.decmcts.planner`).

Shape letters (DESIGN.md §4): ``B = E*R`` trees, ``K`` candidates, ``H`` max sequence length,
``N`` tree nodes, ``D`` reward disks.
"""

from __future__ import annotations

import math
import time
import weakref
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from torchcomm._checks import check_same_device
from torchcomm.functional import centralised as FC
from torchcomm.mcts import Tree

if TYPE_CHECKING:  # annotations only (the planner imports this module)
    from torchcomm.decmcts.planner import DecMCTSParams

__all__ = ["REINIT", "CANDIDATES", "reinitialise_q"]  # pad_candidates, check_beam_inputs: the planner's (not re-exported yet)

#: ``q`` re-initialisation rules by name; ``"carry_keep"`` is ``"carry"`` whose re-selected set
#: also keeps the robot's plan (:func:`pad_candidates`)
REINIT = ("values", "uniform", "carry", "carry_keep")
#: candidate rules by name (the experiment configs accept exactly these); see :class:`DecMCTS`
CANDIDATES = ("mean", "value", "hybrid", "beam")


def reinitialise_q(q: Tensor, old_paths: Tensor, new_paths: Tensor, cond: Tensor, beta, reinit: str = "values"
                   ) -> tuple[Tensor, Tensor]:
    """``q`` over a re-selected candidate set (step 4 of :mod:`torchcomm.decmcts.planner`).

    A new candidate is *found* when its path equals an old candidate's (the first such old
    candidate is its match). When every new candidate is found the set is unchanged and ``q``
    is carried over (permuted to the new order, duplicates renormalised); otherwise it is
    re-initialised by ``reinit``: ``"values"`` ``softmax(cond / beta)``, ``"uniform"`` ``1/K``,
    ``"carry"`` (and ``"carry_keep"``, whose difference is in the set, :func:`pad_candidates`)
    the match's old probability for a found candidate and ``1/K`` for a new one, renormalised.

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
    elif reinit in ("carry", "carry_keep"):
        fresh = torch.where(found, q.gather(1, match), torch.full_like(q, 1.0 / K))
        fresh = fresh / fresh.sum(-1, keepdim=True)
    else:
        fresh = torch.full_like(q, 1.0 / K)
    return torch.where(changed[:, None], fresh, carried), changed


def pad_candidates(q: Tensor, old_paths: Tensor, old_cover: Tensor, new_paths: Tensor, new_cover: Tensor,
                   valid: Tensor, reinit: str = "carry", champion: bool = False) -> tuple[Tensor, Tensor]:
    """The re-selected set as the planner uses it: invalid slots padded with duplicates of
    candidate 0 (the best one, always valid: the root is ranked last), and with ``reinit="carry_keep"`` the robot's *plan* kept in the set.

    The plan is the old candidate ``argmax_k q[k]``. Under ``"carry"`` a re-selection that drops
    it (e.g. the champion the robot holds with ``q`` near 1 is replaced) leaves the kept
    candidates almost no mass, so after renormalisation a new candidate takes nearly all of
    it: every robot whose plan was dropped jumps to a best response in the same iteration.
    ``"carry_keep"`` puts a dropped plan back in the slot of the weakest tree candidate
    (``K - 2`` when slot ``K - 1`` is a champion, ``champion=True``; else ``K - 1``), where
    :func:`reinitialise_q` finds it and carries its probability, so the Q update, not the
    re-selection, moves ``q`` off it. Nothing changes when the plan is already in the new set,
    or when ``K == 1`` (one slot: keeping the plan there would freeze it, or push out the champion).

    Args:
        q: ``[B, K]`` distributions over the old candidates.
        old_paths, old_cover: int64 ``[B, K, H]``, bool ``[B, K, D]`` the old candidates.
        new_paths, new_cover: int64 ``[B, K, H]``, bool ``[B, K, D]`` the re-selected ones.
        valid: bool ``[B, K]`` which re-selected slots hold a real candidate.
        reinit: one of :data:`REINIT` (only ``"carry_keep"`` keeps the plan).
        champion: slot ``K - 1`` is the champion (``candidates="hybrid"`` / ``"beam"``).

    Returns:
        ``(paths [B, K, H], cover [B, K, D])``.

    Example:
        >>> old = torch.tensor([[[0, 1], [0, 2]]])
        >>> new = torch.tensor([[[0, 3], [0, 4]]])            # the plan [0, 1] is dropped
        >>> oc, nc = torch.zeros(1, 2, 3, dtype=torch.bool), torch.ones(1, 2, 3, dtype=torch.bool)
        >>> ok = torch.ones(1, 2, dtype=torch.bool)
        >>> pad_candidates(torch.tensor([[0.9, 0.1]]), old, oc, new, nc, ok, "carry_keep", champion=True)[0]
        tensor([[[0, 1],
                 [0, 4]]])
    """
    new_paths = torch.where(valid[..., None], new_paths, new_paths[:, :1])
    new_cover = torch.where(valid[..., None], new_cover, new_cover[:, :1])
    K = q.shape[-1]
    slot = K - 2 if champion else K - 1
    if reinit != "carry_keep" or K < 2:
        return new_paths, new_cover
    k = q.argmax(-1)[:, None, None]  # [B, 1, 1]
    plan = old_paths.gather(1, k.expand(-1, 1, old_paths.shape[-1]))  # [B, 1, H]
    plan_cover = old_cover.gather(1, k.expand(-1, 1, old_cover.shape[-1]))  # [B, 1, D]
    found = (new_paths == plan).all(-1).any(-1)  # [B]
    put = (~found)[:, None, None] & (torch.arange(K, device=q.device) == slot)[None, :, None]
    return torch.where(put, plan, new_paths), torch.where(put, plan_cover, new_cover)


def add_seconds(timing: dict | None, key: str, seconds: float) -> None:
    if timing is not None:
        timing[key] = timing.get(key, 0.0) + seconds


def with_champion(p: DecMCTSParams, tree: Tree, node_cover: Tensor, upto: int, vw: Tensor, paths: Tensor,
                   cover: Tensor, valid: Tensor, cp: Tensor, cc: Tensor, *, beam: bool = False,
                   timing: dict | None = None):
    """``candidates="hybrid"``: the last of the ``K`` discounted-mean candidates is replaced
    by the robot's *champion*, the best node rollout seen so far.

    The champion starts as the stay-at-start path. At every re-selection the tree's best
    node rollout under the current view ``vw [B, D]`` (:func:`best_rollouts`) replaces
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
    bp, bc, _, upto = best_rollouts(p, tree, node_cover, upto, vw, 1)
    bv = (bc[:, 0].to(vw.dtype) * vw).sum(-1)
    if beam:
        t = time.perf_counter()
        # the unchecked kernel (torchcomm.centralised.best_paths's search; its checks: once per
        # params, check_beam_inputs, when the tables are built)
        bg = beam_tables(p)
        zp, _ = FC.chunked_beam_search(bg, p.roots.reshape(-1), p.budget.to(bg.step.dtype), vw.clamp(min=0),
                                       beam_width=p.beam_width, max_depth=p.max_depth, rank="projected")
        zc = FC.path_cover(p.graph.vertex_cover, zp)
        zv = (zc.to(vw.dtype) * vw).sum(-1)
        use = zv > bv
        bp = torch.where(use[:, None, None], zp[:, None, :], bp)
        bc = torch.where(use[:, None, None], zc[:, None, :], bc)
        bv = torch.where(use, zv, bv)
        add_seconds(timing, "beam_s", time.perf_counter() - t)
    cv = (cc.to(vw.dtype) * vw).sum(-1)
    better = bv > (1.0 + p.hybrid_margin) * cv
    cp = torch.where(better[:, None], bp[:, 0], cp)
    cc = torch.where(better[:, None], bc[:, 0], cc)
    last = torch.arange(K, device=paths.device) == K - 1
    paths = torch.where(last[None, :, None], cp[:, None, :], paths)
    cover = torch.where(last[None, :, None], cc[:, None, :], cover)
    return paths, cover, valid | last[None, :], cp, cc, better, upto


#: the beam tables of each DecMCTSParams (weak keys: dropped with the params)
_BEAM_TABLES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def check_beam_inputs(graph, roots: Tensor, budget: Tensor, weights: Tensor) -> None:
    """What the beam search of ``candidates="beam"`` needs beyond :func:`~torchcomm.decmcts.make_params`'s
    checks, validated once per params (``ValueError`` naming the argument).

    These are the checks :func:`torchcomm.centralised.best_paths` made on every beam call
    that :func:`~torchcomm.decmcts.make_params` (the graph through ``prepare_graph``, the
    roots' dtype and range, ``beam_width``, ``max_depth``) and :func:`~torchcomm.decmcts.init`
    (the budget, through ``init_tree``) do not: a graph with ``V >= 1`` vertices and
    ``A >= 1`` actions, at least one root, a budget ``[B]`` of floats ``>= 0`` (``inf``
    allowed, no NaN), and one device for the graph, roots, budget and weights. The beam's
    value weights are made by the planner from the objective each step (finite, ``>= 0``
    after its clamp) and are not checked again.

    Args:
        graph: the :class:`~torchcomm.mcts.Graph` (checked by ``prepare_graph``).
        roots: int64 ``[E, R]`` (or ``[B]``).
        budget: float ``[B]``, ``B = E * R``.
        weights: ``[E, D]`` the objective's weights.

    Example:
        >>> from torchcomm.mcts import Graph
        >>> g = Graph(torch.tensor([[1], [0]]), torch.ones(2, 1), torch.eye(2, dtype=torch.bool))
        >>> check_beam_inputs(g, torch.tensor([[0, 1]]), torch.tensor([1.0, 1.0]), torch.ones(1, 2))
        >>> check_beam_inputs(g, torch.zeros(0, 2, dtype=torch.int64), torch.zeros(0), torch.ones(0, 2))
        Traceback (most recent call last):
        ...
        ValueError: roots: expected at least one root, got shape (0, 2)
    """
    V, A = graph.succ.shape
    if V == 0 or A == 0:
        raise ValueError(f"graph.succ: expected V >= 1 vertices and A >= 1 actions, got shape {(V, A)}")
    if roots.numel() == 0:
        raise ValueError(f"roots: expected at least one root, got shape {tuple(roots.shape)}")
    B = roots.numel()
    if not budget.is_floating_point() or tuple(budget.shape) != (B,):
        raise ValueError(f"budget: expected a float tensor [B] = {(B,)}, got {budget.dtype} {tuple(budget.shape)}")
    if bool(torch.isnan(budget).any()) or bool((budget < 0).any()):
        raise ValueError(f"budget: expected values >= 0 (inf allowed), got min {float(budget.min())}")
    check_same_device(graph=graph.succ, roots=roots, budget=budget, weights=weights)


def build_beam_tables(p: DecMCTSParams) -> FC.BeamGraph:
    """The beam search's tables of ``p.graph`` (:func:`torchcomm.functional.centralised.beam_graph`),
    built now, after :func:`check_beam_inputs` (uncached; the planner calls :func:`beam_tables`).

    Path lengths in the dtype :func:`torchcomm.centralised.best_paths` gives ``p.budget``: that
    of the edge lengths promoted with the budget's (the planner passes ``p.budget`` in it).
    """
    check_beam_inputs(p.graph, p.roots, p.budget, p.objective.weights)
    g = p.graph
    return FC.beam_graph(g.succ, g.edge_len, g.vertex_cover, torch.promote_types(g.edge_len.dtype, p.budget.dtype))


def beam_tables(p: DecMCTSParams) -> FC.BeamGraph:
    """:func:`build_beam_tables` of ``p``, built at the first beam call of ``p`` and reused by
    the later ones (the graph does not change over a run; same results as building them on
    every call). One table build, and one validation, per params.
    """
    bg = _BEAM_TABLES.get(p)
    if bg is None:
        bg = build_beam_tables(p)
        _BEAM_TABLES[p] = bg
    return bg


def best_rollouts(p: DecMCTSParams, tree: Tree, node_cover: Tensor, upto: int, vw: Tensor, k: int | None = None):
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
