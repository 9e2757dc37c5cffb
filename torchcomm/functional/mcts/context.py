"""Unchecked D-UCT tree-search kernels, shaped like mctx (``select`` / ``expand`` / ``rollout`` /
``backup``, composed by ``simulate``).

B denotes the batch dimension (``B = E*R`` trees). Shape letters follow DESIGN.md §4: ``N``
tree nodes, ``A`` max actions per vertex, ``H`` max sequence length (``max_depth + 1``
vertices, root included), ``D`` reward disks, ``V`` graph vertices, ``W`` int64 words of
packed disk nibbles, ``C`` max disks per vertex.

These functions trust their inputs (validate with :func:`torchcomm.mcts.search`, which calls
them). By default they have no host syncs and no data-dependent Python branches: every loop
over depth or rollout steps has a fixed trip count with masks, so one simulation is a fixed
graph of tensor ops (``torch.compile``-able). An eager caller may pass static bounds instead
(``levels``, ``steps``) and ``simulate(..., sync=True)``, which reads one small tensor per
simulation to drop the masks when every tree expands and to stop the walk at the deepest
start; the results are the same. They grow the tree *in place* (the ``[B, N, H]`` rollout
table is far too large to copy per simulation); :func:`torchcomm.mcts.search` works on a copy
unless asked otherwise.

Why eager CPU cost is what it is (issue #8, measured in ``benchmarks/results_mcts.md``): a
simulation is a few hundred small tensor ops (``~580`` aten dispatches at ``max_depth`` 29,
``~330`` of them the rollout's ``~11`` per step), each costing microseconds of dispatch at
400 trees and cache-missing gathers at 4000, so the exact sequential search is bounded near
the frozen baseline's speed, whatever the reshaping.

The semantics (D-UCT, expansion order, rollout draws, reward) are those of
:mod:`torchcomm.mcts`; see its module docstring.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import torch
from torch import Tensor

__all__ = [
    "ROOT_INDEX", "NO_NODE", "NO_PARENT", "NO_ACTION", "NO_VERTEX", "UNVISITED",
    "Graph", "PreparedGraph", "Tree", "SearchContext", "Scratch", "SimOptions",
    "UNKNOWN", "build_prepared_graph", "make_context", "make_scratch", "tree_scratch", "select", "expand", "rollout", "backup",
    "simulate", "walk_and_score", "best_children", "coverage_reward", "assemble_sequence", "marginal_values",
    "uniform_policy", "softmax_policy", "epsilon_greedy_policy",
]

ROOT_INDEX = 0  # node 0 of every tree is its root
NO_NODE = -1  # children[b, n, a]: action a of node n not expanded
NO_PARENT = NO_NODE  # parent of the root and of unused nodes
NO_ACTION = -1  # action_from_parent of the root and of unused nodes; graph.succ: no edge
NO_VERTEX = -1  # vertex of an unused node; padding of stored sequences and paths
UNVISITED = 0  # visit count / edge count of a node nobody has passed through yet
UNKNOWN = -1  # n_untried of a node whose feasible actions were not counted yet (a fresh root)


class Graph(NamedTuple):
    """A directed graph as padded tensors.

    Attributes:
        succ: int64 ``[V, A]`` successor vertex of each action, ``NO_ACTION`` (-1) = no action.
        edge_len: float ``[V, A]`` edge length, ``inf`` where there is no action.
        vertex_cover: bool ``[V, D]`` reward disks collected by visiting the vertex.
    """

    succ: Tensor  # [V, A] int64, NO_ACTION = none
    edge_len: Tensor  # [V, A] float, inf = none
    vertex_cover: Tensor  # [V, D] bool


class Tree(NamedTuple):
    """A batch of ``B`` search trees with ``N`` preallocated nodes each.

    Node ``n`` is created at simulation ``n`` (``ROOT_INDEX`` = 0 is the root). Per-edge
    statistics (``edge_count``, ``edge_reward``, ``stamp``) describe the edge from a node's
    parent into it and are stored on the child node.
    """

    vertex: Tensor  # [B, N] int64 graph vertex of the node, NO_VERTEX = unused
    parent: Tensor  # [B, N] int64 parent node, NO_PARENT for the root / unused
    action_from_parent: Tensor  # [B, N] int64 action taken at the parent, NO_ACTION root/unused
    depth: Tensor  # [B, N] int64 number of edges from the root
    cost: Tensor  # [B, N] float path length from the root
    children: Tensor  # [B, N, A] int64 child node per action, NO_NODE = not expanded
    edge_count: Tensor  # [B, N] float discounted visit count, valid as of `stamp`
    edge_reward: Tensor  # [B, N] float discounted reward sum, valid as of `stamp`
    n_visits: Tensor  # [B, N] int64 visits of the node as a parent (its n_p)
    stamp: Tensor  # [B, N] int64 parent's n_p when the edge stats were last updated
    rollout: Tensor  # [B, N, H] int64 full vertex sequence (root first) made at expansion, NO_VERTEX pad
    num_nodes: Tensor  # [B] int64 nodes in use
    budget: Tensor  # [B] float path-length budget
    n_untried: Tensor  # [B, N] int64 feasible actions not expanded yet (UNKNOWN for a fresh root)
    best: Tensor  # [B, N] int64 cached D-UCT choice of each node, NO_NODE if it has no child
    cache_key: Tensor  # [B, 3] float64 (gamma, 2 c_p, normalise) `best` was computed with; -1 = none


class PreparedGraph(NamedTuple):
    """A :class:`Graph` with the tables the search derives from it, computed once
    (:func:`torchcomm.mcts.prepare_graph`). Row ``V`` of the walk and cover tables is a
    *sink* vertex: no actions, no disks."""

    graph: Graph
    succ0: Tensor  # [V, A] successors with NO_ACTION -> 0 (only read where feasible)
    len_nan: Tensor  # [V, A] edge lengths in the tree dtype, NaN where no edge
    walk_len: Tensor  # [V + 1, A] len_nan with each row sorted (stable, missing last); row V = sink
    walk_succ: Tensor  # [V + 1, A] successors in the same order; row V = sink
    cover_nib: Tensor  # [V + 1, W] int64 words of 8 nibble bytes (4 disks a byte); row V = sink
    vertex_disks: Tensor  # [V + 1, C] int64 disks of each vertex, padded with D (a dummy disk)
    cover_bits: Tensor  # [V + 1, W2] int64 plain bitset (bit d = disk d; half the words of cover_nib); row V = sink
    walk_inf: Tensor  # [V + 1, A] walk_len with inf (not NaN) where no edge: rows stay sorted (binary search)


class SearchContext(NamedTuple):
    """Per-call constants of a search (built by :func:`make_context`)."""

    prep: PreparedGraph
    walk_len_flat: Tensor  # [(V + 1) * A]
    walk_succ_flat: Tensor  # [(V + 1) * A]
    value_weights: Tensor  # [B, D + 1] value of each disk per tree; column D (dummy) = 0
    reward_table: Tensor  # [B, D4, 16] sum of value_weights over the disks of each nibble value
    table_base: Tensor  # [B, D4] flat offset of reward_table[b, j, 0]
    gamma_pow: Tensor  # [G] gamma ** k for k = 0 .. G - 1 (G > every n_p - stamp of this call)
    ar: Tensor  # [B] arange
    weight_scale: Tensor  # [B] largest |value_weights| of each tree (1 where all are 0): softmax units
    walk_inf: Tensor  # [V + 1, A] walk_len with inf (not NaN) where no edge: rows stay sorted
    walk_inf_flat: Tensor  # [(V + 1) * A]
    nibble_table: Tensor  # [B, 16, D4] reward_table with the nibble value first: the zero nibbles of a
    #   path (most of them) read one contiguous row, so a lookup touches few cache lines
    nibble_index: Tensor  # [B, D4] flat offset of nibble_table[b, 0, j]


class Scratch(NamedTuple):
    """Per-call working state beside the tree (built by :func:`make_scratch`).

    ``best`` caches each node's D-UCT choice: a node's scores change only when the node is
    visited (its ``n_p`` and one child's statistics change then), so :func:`backup`
    recomputes them for the nodes of the path and :func:`select` is a pointer chase.
    """

    n_untried: Tensor  # [B, N] int64 feasible actions of each node not expanded yet
    best: Tensor  # [B, N] int64 child D-UCT picks at each node, NO_NODE if it has no child
    max_depth: Tensor  # [] int64 depth of the deepest node of any tree (sizes eager loops)


class SimOptions(NamedTuple):
    """Static (Python-level) options of one simulation."""

    two_cp: float = 2.0 / math.sqrt(2.0)  # 2 * c_p
    first: bool = False  # expand the lowest untried action instead of a random one
    normalise: bool = False  # rescale the D-UCT means by the min and max of the siblings' means
    policy: Callable | None = None  # rollout policy (None: uniform_policy)
    reward: Callable | None = None  # reward of full sequences (None: coverage_reward)


_NIB_SHIFT = (0, 1, 2, 3)  # bit k of a nibble <-> disk 4j + k


def build_prepared_graph(graph: Graph, dt: torch.dtype) -> PreparedGraph:
    """Tables of :class:`PreparedGraph` for ``graph`` (unchecked; one host sync for ``C``).

    Args:
        graph: ``succ [V, A]``, ``edge_len [V, A]``, ``vertex_cover [V, D]``.
        dt: float dtype of the trees.
    """
    dev = graph.succ.device
    V, D = graph.vertex_cover.shape
    D4 = max(1, -(-D // 32)) * 8  # nibble bytes, padded to whole int64 words
    # Rewards from nibble codes: covered disks are OR-ed as packed nibbles along the path,
    # then one table lookup per nibble replaces a [B, H, D] gather.
    cov = torch.zeros(V + 1, D4, 4, dtype=torch.uint8, device=dev)
    cov.view(V + 1, D4 * 4)[:V, :D] = graph.vertex_cover
    cover_nib = (cov[..., 0] | (cov[..., 1] << 1) | (cov[..., 2] << 2) | (cov[..., 3] << 3)).view(torch.int64)
    A = graph.succ.shape[1]
    has = graph.succ >= 0
    succ0 = graph.succ.clamp(min=0)
    len_nan = torch.where(has, graph.edge_len.to(dt), torch.full((), math.nan, dtype=dt, device=dev))
    key = torch.where(has, graph.edge_len.to(dt), torch.full((), math.inf, dtype=dt, device=dev))
    order = torch.sort(key, dim=1, stable=True).indices
    walk_succ = torch.full((V + 1, A), V, dtype=torch.int64, device=dev)
    walk_succ[:V] = succ0.gather(1, order)
    walk_len = torch.full((V + 1, A), math.nan, dtype=dt, device=dev)
    walk_len[:V] = len_nan.gather(1, order)
    # disks per vertex as padded index lists (for the informed rollout policies)
    C = max(1, int(graph.vertex_cover.sum(1).max())) if V and D else 1
    ar_d = torch.arange(D, device=dev)
    key_d = torch.where(graph.vertex_cover, ar_d, torch.full((), D, device=dev))
    vertex_disks = torch.full((V + 1, C), D, dtype=torch.int64, device=dev)
    if D:
        vertex_disks[:V] = torch.sort(key_d, dim=1).values[:, :C]
    # the same disks as a plain bitset: ORed along paths, then split into the nibbles of cover_nib
    W2 = -(-D4 // 16)
    bits = torch.zeros(V + 1, W2 * 64, dtype=torch.uint8, device=dev)
    bits[:V, :D] = graph.vertex_cover
    weights8 = (1 << torch.arange(8, device=dev, dtype=torch.int32)).to(torch.uint8)
    cover_bits = (bits.view(V + 1, W2 * 8, 8) * weights8).sum(-1, dtype=torch.uint8).view(torch.int64)
    walk_inf = torch.nan_to_num(walk_len, nan=math.inf)
    return PreparedGraph(graph, succ0, len_nan, walk_len, walk_succ, cover_nib, vertex_disks, cover_bits, walk_inf)


def make_context(prep: PreparedGraph, value_weights: Tensor, gamma: float, max_exponent: int) -> SearchContext:
    """Per-call constants.

    Args:
        prep: the prepared graph.
        value_weights: float ``[B, D]`` in the tree dtype.
        gamma: D-UCT discount.
        max_exponent: ``G - 1``, a bound on every ``n_p - stamp`` of the call (the largest
            ``n_visits`` of the tree plus the call's number of simulations).
    """
    B, D = value_weights.shape
    dt, dev = value_weights.dtype, value_weights.device
    D4 = prep.cover_nib.shape[1] * 8
    shift = torch.tensor(_NIB_SHIFT, device=dev)
    wp = torch.zeros(B, D4 * 4, dtype=dt, device=dev)
    wp[:, :D] = value_weights
    bits = ((torch.arange(16, device=dev)[:, None] >> shift) & 1).to(dt)  # [16, 4]
    table = wp.view(B, D4, 4) @ bits.T  # [B, D4, 16]
    g = torch.tensor(float(gamma), dtype=dt, device=dev)
    # the same pow kernel as a per-element g.pow(k): table lookups give identical numbers
    gamma_pow = g.pow(torch.arange(max_exponent + 1, device=dev).to(dt))
    w1 = torch.cat([value_weights, value_weights.new_zeros(B, 1)], 1)
    wmax = w1.abs().amax(1)  # column D is 0: defined for D = 0 too
    return SearchContext(
        prep=prep,
        walk_len_flat=prep.walk_len.reshape(-1),
        walk_succ_flat=prep.walk_succ.reshape(-1),
        value_weights=w1,
        reward_table=table.contiguous(),
        table_base=torch.arange(B * D4, device=dev).view(B, D4) * 16,
        nibble_table=table.transpose(1, 2).contiguous(),
        nibble_index=(torch.arange(B, device=dev) * (16 * D4))[:, None] + torch.arange(D4, device=dev)[None, :],
        gamma_pow=gamma_pow,
        ar=torch.arange(B, device=dev),
        weight_scale=torch.where(wmax > 0, wmax, torch.ones((), dtype=dt, device=dev)),
        walk_inf=prep.walk_inf,
        walk_inf_flat=prep.walk_inf.reshape(-1),
    )


def make_scratch(tree: Tree, prep: PreparedGraph, ctx: SearchContext, opts: SimOptions,
                 upto: int | None = None) -> Scratch:
    """Untried-action counts and D-UCT choices of every node (``O(B N A)``, once per call).

    Args:
        tree: the trees.
        prep: the prepared graph.
        ctx: the call's constants.
        opts: the static options (the D-UCT variant).
        upto: static bound on the nodes in use (``>= num_nodes`` of every tree): only the
            first ``upto`` nodes are computed (``[B, upto]`` results); default ``N``.
    """
    B, N, A = tree.children.shape
    M = N if upto is None else upto
    md = tree.rollout.shape[-1] - 1
    used = torch.arange(M, device=tree.vertex.device)[None, :] < tree.num_nodes[:, None]
    v = tree.vertex[:, :M].clamp(min=0)
    feas = (tree.cost[:, :M, None] + prep.len_nan[v]) <= tree.budget[:, None, None]  # [B, M, A]
    feas &= (tree.depth[:, :M] < md)[..., None] & used[..., None]
    n_untried = (feas & (tree.children[:, :M] == NO_NODE)).sum(-1)
    nodes = (ctx.ar * N)[:, None] + torch.arange(M, device=v.device)[None, :]
    return Scratch(n_untried, best_children(tree, ctx, nodes, opts), tree.depth.max())


def tree_scratch(tree: Tree, prep: PreparedGraph, ctx: SearchContext, opts: SimOptions, gamma: float) -> Scratch:
    """The :class:`Scratch` stored in the tree (its ``n_untried`` and ``best``, updated in place).

    The cached D-UCT choices stay valid between calls (they depend on the tree's statistics
    only); they are recomputed (``O(B M A)``, ``M`` nodes in use) when ``gamma``, ``c_p`` or the normalisation
    differ from the tree's ``cache_key`` (one host comparison). A fresh root's untried count
    is filled in (``O(B A)``).
    """
    key = torch.tensor([float(gamma), float(opts.two_cp), float(opts.normalise)], dtype=torch.float64,
                       device=tree.cache_key.device).expand_as(tree.cache_key)
    if not torch.equal(tree.cache_key, key):
        # nodes not in use yet keep their values: expand sets both when it creates a node
        M = int(tree.num_nodes.max())
        fresh = make_scratch(tree, prep, ctx, opts, M)
        tree.n_untried[:, :M] = fresh.n_untried
        tree.best[:, :M] = fresh.best
        tree.cache_key.copy_(key)
    else:
        B, N, A = tree.children.shape
        md = tree.rollout.shape[-1] - 1
        root = tree.vertex[:, ROOT_INDEX]
        feas = (prep.len_nan.index_select(0, root) <= tree.budget[:, None]) & (md > 0)
        count = (feas & (tree.children[:, ROOT_INDEX] == NO_NODE)).sum(-1)
        nu = tree.n_untried[:, ROOT_INDEX]
        tree.n_untried[:, ROOT_INDEX] = torch.where(nu == UNKNOWN, count, nu)
    return Scratch(tree.n_untried, tree.best, tree.depth.max())


_SMALL = 8192  # index counts up to which torch.take / put_ (one dispatch) beat index_select on CPU


def _take(x: Tensor, flat: Tensor) -> Tensor:
    """``x.view(-1)[flat]`` with ``flat``'s shape (contiguous ``x``): ``torch.take`` for few
    indices (one op), ``index_select`` for many (faster per element on CPU)."""
    if flat.numel() <= _SMALL:
        return torch.take(x, flat)
    return x.view(-1).index_select(0, flat.reshape(-1)).view(flat.shape)


def _put(x: Tensor, flat: Tensor, value: Tensor) -> None:
    """``x.view(-1)[flat] = value`` in place (duplicates in ``flat`` must carry equal values)."""
    value = value.to(x.dtype)
    if flat.numel() <= _SMALL and not torch.compiler.is_compiling():
        x.put_(flat, value if value.shape == flat.shape else value.expand(flat.shape))
    else:
        x.view(-1).index_copy_(0, flat.reshape(-1), value.reshape(-1))


def _pick(allowed: Tensor, u: Tensor) -> Tensor:
    """Index of the ``floor(u * n)``-th True of each row of ``allowed [B, A]``, ``u [B]``
    (``u < 1``). The last column is left out so that an empty row gives an in-range index."""
    cs = allowed.cumsum(-1)
    return (cs[:, :-1] <= (u * cs[:, -1])[:, None]).sum(-1)


def best_children(tree: Tree, ctx: SearchContext, flat: Tensor, opts: SimOptions, base: Tensor | None = None) -> Tensor:
    """D-UCT choice at the nodes ``flat [B, M]`` (flat indices ``b * N + n``), as of their
    current visit counts. ``base`` (int64, ``flat``'s shape) is each node's tree offset
    ``b * N`` when ``flat`` is not laid out ``[B, M]`` (default: row ``b`` is tree ``b``).

    Score of child ``j``: ``F_j + 2 c_p sqrt(ln(sum_j t_j) / t_j)`` (``F_j`` min-max rescaled
    over the siblings with ``opts.normalise``); ties go to the lowest action.

    Returns:
        int64 ``[B, M]`` the chosen child, ``NO_NODE`` where the node has no child.
    """
    B, N, A = tree.children.shape
    ch = tree.children.view(B * N, A).index_select(0, flat.reshape(-1)).view(*flat.shape, A)
    unexpanded = ch < 0  # NO_NODE
    # unexpanded -> the root, whose edge count is 0 (adds nothing to sum_j t_j); masked below
    chf = ch.clamp(min=0) + ((ctx.ar * N).view(B, 1, 1) if base is None else base[..., None])
    cnt = _take(tree.edge_count, chf)
    k = _take(tree.n_visits, flat)[..., None] - _take(tree.stamp, chf)
    tj = cnt * _take(ctx.gamma_pow, k.clamp(min=0))
    score = _take(tree.edge_reward, chf) / cnt
    if opts.normalise:
        lo = score.masked_fill(unexpanded, math.inf).amin(-1, keepdim=True)
        hi = score.masked_fill(unexpanded, -math.inf).amax(-1, keepdim=True)
        rng = hi - lo
        ok = rng > 0
        score = torch.where(ok, (score - torch.where(ok, lo, 0.0)) / torch.where(ok, rng, 1.0), torch.zeros_like(score))
    if opts.two_cp != 0.0:
        tot = tj.sum(-1, keepdim=True).clamp(min=1.0)
        score = score + opts.two_cp * torch.sqrt(torch.log(tot) / tj)
    # max(dim) returns the first maximal index, as argmax (ties: lowest action), and is faster
    best = score.masked_fill(unexpanded, -math.inf).max(-1, keepdim=True).indices
    return ch.gather(2, best).squeeze(2)


def select(tree: Tree, ctx: SearchContext, scratch: Scratch, opts: SimOptions,
           levels: int | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Descend from the root with D-UCT until a node that can be expanded or has no children.

    Fixed trip of ``levels`` moves (default ``max_depth``; any bound on the depth of the
    deepest node is exact), trees that stopped keep their node.

    Returns:
        ``(leaf, path, do_expand)``: int64 ``[B]`` node reached; int64 ``[B, H]`` nodes of the
        path by depth, padded by repeating the leaf; bool ``[B]`` whether the leaf is
        expanded (it has untried feasible actions and the tree is not full).
    """
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    base = ctx.ar * N
    not_full = tree.num_nodes < N
    cur = torch.full((B,), ROOT_INDEX, dtype=torch.int64, device=base.device)
    cols = [cur]
    active = torch.ones(B, dtype=torch.bool, device=base.device)
    do_exp = torch.zeros_like(active)
    # one check per depth down to the deepest node; one at max_depth is never needed (no
    # feasible action, no child)
    for _ in range(H - 1 if levels is None else min(levels + 1, H - 1)):
        flat = base + cur
        can_exp = active & not_full & (_take(scratch.n_untried, flat) > 0)
        do_exp = do_exp | can_exp
        best = _take(scratch.best, flat)  # NO_NODE if no child
        go = active & ~can_exp & (best != NO_NODE)
        cur = torch.where(go, best, cur)
        cols.append(cur)
        active = go
    cols += [cur] * (H - len(cols))
    return cur, torch.stack(cols, 1), do_exp


def expand(tree: Tree, ctx: SearchContext, scratch: Scratch, leaf: Tensor, path: Tensor, do_expand: Tensor,
           u: Tensor, opts: SimOptions, all_expand: bool = False) -> tuple[Tensor, Tensor]:
    """Create one child of ``leaf`` where ``do_expand`` (masked writes elsewhere).

    Args:
        leaf: int64 ``[B]`` nodes from :func:`select`.
        path: int64 ``[B, H]`` the selection path (leaf-padded).
        do_expand: bool ``[B]``.
        u: float ``[B]`` uniform numbers for the choice among untried actions.
        all_expand: static promise that ``do_expand`` is all True (plain writes, no masks;
            an eager caller knows it from one host read).

    Returns:
        ``(node, path)``: the node the rollout starts from (the new child, or the leaf) and
        the path with the new child appended (leaf-padded).
    """
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    md = H - 1
    base = ctx.ar * N
    pf = base + leaf
    pv = _take(tree.vertex, pf)
    pc = _take(tree.cost, pf)
    pd = _take(tree.depth, pf)
    bud = tree.budget
    ch = tree.children.view(B * N, A).index_select(0, pf)
    feas = (pc[:, None] + ctx.prep.len_nan.index_select(0, pv)) <= bud[:, None]
    untried = feas & (ch == NO_NODE)
    a = untried.long().argmax(-1) if opts.first else _pick(untried, u)
    new = tree.num_nodes.clamp(max=N - 1)  # a harmless in-range target where not expanding
    nf = base + new
    ea = pv * A + a
    nv = _take(ctx.prep.succ0, ea)
    nc = pc + _take(ctx.prep.len_nan, ea)
    nd = pd + 1
    m = do_expand

    def put(x: Tensor, flat: Tensor, value: Tensor) -> None:
        _put(x, flat, value if all_expand else torch.where(m, value.to(x.dtype), _take(x, flat)))

    put(tree.vertex, nf, nv)
    put(tree.parent, nf, leaf)
    put(tree.action_from_parent, nf, a)
    put(tree.depth, nf, nd)
    put(tree.cost, nf, nc)
    put(tree.children, pf * A + a, new)
    # feasible actions of the new node: the within-budget prefix of its length-sorted row
    cap = bud.clamp(max=torch.finfo(bud.dtype).max)[:, None]
    count = _searchsorted_count if not torch.compiler.is_compiling() else _compare_count
    n_new = count(ctx.walk_inf.index_select(0, nv) + nc[:, None], cap)[:, 0] * (nd < md)
    put(scratch.n_untried, nf, n_new)
    put(scratch.n_untried, pf, _take(scratch.n_untried, pf) - 1)
    ar_h = torch.arange(H, device=leaf.device)
    if all_expand:
        scratch.max_depth.copy_(torch.maximum(scratch.max_depth, nd.max()))
        tree.num_nodes.add_(1)
        return new, torch.where(ar_h[None, :] > pd[:, None], new[:, None], path)
    scratch.max_depth.copy_(torch.maximum(scratch.max_depth, (nd * m).max()))
    tree.num_nodes.copy_(tree.num_nodes + m.long())
    node = torch.where(m, new, leaf)
    path = torch.where(m[:, None] & (ar_h[None, :] > pd[:, None]), new[:, None], path)
    return node, path


def uniform_policy(ctx: SearchContext, vertex: Tensor, cost: Tensor, n: Tensor, u: Tensor,
                   covered: Tensor | None) -> Tensor:
    """Uniform rollout step: the ``floor(u * n)``-th of the ``n`` feasible (shortest) actions.

    Args:
        vertex, cost: ``[B]`` the walk's vertex and path length so far.
        n: int64 ``[B]`` feasible actions (a prefix of the length-sorted row).
        u: float ``[B]`` uniform numbers in ``[0, 1)``.
        covered: unused.

    Returns:
        int64 ``[B]`` column of the chosen action in the sorted row (any column when ``n = 0``).
    """
    return (u * n).long()  # u < 1: index < n when n >= 1


def marginal_values(ctx: SearchContext, vertex: Tensor, covered: Tensor) -> Tensor:
    """Value of the not-yet-covered disks of every successor of ``vertex``.

    Args:
        vertex: int64 ``[B]`` (``V`` = sink allowed).
        covered: bool ``[B, D + 1]`` disks covered so far (column ``D``: dummy, ignored).

    Returns:
        float ``[B, A]``, columns in the walk's (length-sorted) order.
    """
    B = vertex.shape[0]
    A = ctx.prep.walk_succ.shape[1]
    C = ctx.prep.vertex_disks.shape[1]
    nxt = ctx.prep.walk_succ.index_select(0, vertex)  # [B, A]
    disks = ctx.prep.vertex_disks.index_select(0, nxt.reshape(-1)).view(B, A * C)
    w = ctx.value_weights.gather(1, disks) * ~covered.gather(1, disks)
    return w.view(B, A, C).sum(-1)


def softmax_policy(temperature: float) -> Callable:
    """Rollout step with probability ``∝ exp(m / (temperature * w_max))`` over the feasible
    actions: ``m`` the marginal uncovered value (:func:`marginal_values`), ``w_max`` the tree's
    largest ``|value_weights|`` (``ctx.weight_scale``); inverse-CDF of ``u``."""
    T = float(temperature)

    def policy(ctx, vertex, cost, n, u, covered):
        mv = marginal_values(ctx, vertex, covered)
        A = mv.shape[1]
        ok = torch.arange(A, device=n.device)[None, :] < n[:, None]
        mx = torch.where(ok, mv, torch.full_like(mv, -math.inf)).amax(-1, keepdim=True)
        x = (mv - torch.where(ok, mx, torch.zeros_like(mx))) / (T * ctx.weight_scale[:, None])
        p = torch.where(ok, torch.exp(x), torch.zeros_like(mv))
        cs = p.cumsum(-1)
        return (cs[:, :-1] <= (u * cs[:, -1])[:, None]).sum(-1)

    policy.uses_cover = True
    return policy


def epsilon_greedy_policy(epsilon: float) -> Callable:
    """Rollout step: with probability ``epsilon`` (``u < epsilon``) uniform (``u / epsilon``
    rescaled), otherwise the feasible action of largest marginal uncovered value (ties: the
    shorter edge)."""
    eps = float(epsilon)

    def policy(ctx, vertex, cost, n, u, covered):
        mv = marginal_values(ctx, vertex, covered)
        A = mv.shape[1]
        ok = torch.arange(A, device=n.device)[None, :] < n[:, None]
        greedy = torch.where(ok, mv, torch.full_like(mv, -math.inf)).argmax(-1)
        if eps <= 0.0:
            return greedy
        uni = torch.minimum((u / eps * n).long(), (n - 1).clamp(min=0))
        return torch.where(u < eps, uni, greedy)

    policy.uses_cover = True
    return policy


def rollout(ctx: SearchContext, vertex: Tensor, cost: Tensor, budget: Tensor, u: Tensor,
            covered: Tensor | None, policy: Callable | None = None, steps: int | None = None,
            check_every: int = 0) -> Tensor:
    """A batched walk of ``M`` steps from ``vertex`` within ``budget``.

    Each vertex's actions are pre-sorted by length, so the feasible ones (``cost + len <=
    budget``) are a prefix of ``n`` actions; the policy picks a column. When ``n = 0`` any
    column is infeasible: the walk goes on past the budget and those steps are dropped at the
    end (a walk's cost only grows), so no per-step masking is needed.

    Args:
        vertex, cost: ``[B]`` start vertex and path length.
        budget: ``[B]``.
        u: float ``[B, M]`` one uniform number per step.
        covered: bool ``[B, D + 1]`` disks covered by the path so far (updated in place), or
            None when the policy does not use it.
        policy: step rule (default :func:`uniform_policy`).
        steps: static bound on the steps that are used (default ``M``); later columns are
            the sink ``V``. Any bound ``>= max_depth - depth`` of every start is exact.
        check_every: eager only: every this many steps, one host read stops the loop once
            every walk is over budget (a walk's cost only grows: exact). 0 = never.

    Returns:
        int64 ``[B, M]`` vertices of the walk, ``V`` (the sink) after it stopped.
    """
    A = ctx.walk_inf.shape[1]
    V = ctx.walk_inf.shape[0] - 1
    M = u.shape[1]
    K = M if steps is None else max(0, min(int(steps), M))
    # Compare with a finite budget: for finite x, x <= inf and x <= float-max agree, and a
    # missing edge (inf in walk_inf) is then never within budget, even for budget = inf.
    bud = budget.clamp(max=torch.finfo(budget.dtype).max)[:, None]
    # eager: one binary search per row counts the feasible prefix (cheaper than compare + sum
    # on CPU); compiled: compare + sum, which Inductor fuses into the step
    count = _searchsorted_count if not torch.compiler.is_compiling() else _compare_count
    rv, rc = vertex, cost[:, None]  # rc [B, 1]: broadcasts against the [B, A] rows, no reshapes
    us = u.split(1, dim=1)  # M views [B, 1]
    verts, costs = [], []
    for k in range(K):
        cand = ctx.walk_inf.index_select(0, rv) + rc  # [B, A], each row sorted
        n = count(cand, bud)  # [B, 1]
        if policy is None:
            col = (us[k] * n).long()  # u < 1: col < n when n >= 1
        else:
            col = policy(ctx, rv, rc[:, 0], n[:, 0], us[k][:, 0], covered)[:, None]
        fa = torch.add(col, rv.view(-1, 1), alpha=A)  # flat index rv * A + col, [B, 1]
        rc = rc + _take(ctx.walk_inf_flat, fa)
        rv = _take(ctx.walk_succ_flat, fa).view(-1)
        if covered is not None:
            d = ctx.prep.vertex_disks.index_select(0, torch.where(rc[:, 0] <= bud[:, 0], rv, V))
            covered.scatter_(1, d, True)
        verts.append(rv)
        costs.append(rc)
        if check_every and k % check_every == check_every - 1 and k + 1 < K and bool((rc > bud).all()):
            break
    B = vertex.shape[0]
    K = len(verts)
    if not verts:
        return torch.full((B, M), V, dtype=torch.int64, device=vertex.device)
    roll = torch.where(torch.cat(costs, 1) <= bud, torch.stack(verts, 1), V)
    if K < M:
        roll = torch.cat([roll, roll.new_full((B, M - K), V)], 1)
    return roll


def _searchsorted_count(cand: Tensor, bud: Tensor) -> Tensor:
    """Entries ``<= bud [B, 1]`` of each sorted row of ``cand [B, A]`` (int64 ``[B, 1]``)."""
    return torch.searchsorted(cand, bud, right=True)


def _compare_count(cand: Tensor, bud: Tensor) -> Tensor:
    return (cand <= bud).sum(-1, keepdim=True)


def assemble_sequence(path_vertices: Tensor, start: Tensor, roll: Tensor) -> Tensor:
    """Full sequence ``[B, H]``: the tree path up to depth ``start``, then the walk.

    Args:
        path_vertices: int64 ``[B, H]`` vertex of the path node at each depth.
        start: int64 ``[B]`` depth of the node the walk starts from.
        roll: int64 ``[B, M]`` walk vertices (``M >= H - 1``).
    """
    H = path_vertices.shape[1]
    j = torch.arange(H, device=start.device)[None, :]
    idx = (j - start[:, None] - 1).clamp(min=0)
    return torch.where(j <= start[:, None], path_vertices, roll.gather(1, idx))


def coverage_reward(ctx: SearchContext, seq: Tensor) -> Tensor:
    """``sum_d value_weights[b, d] * covered[d]`` over the disks of ``seq``'s vertices.

    Args:
        seq: int64 ``[B, H]`` vertices, ``V`` (sink) as padding.

    Returns:
        float ``[B]``.
    """
    B, H = seq.shape
    V = ctx.prep.cover_bits.shape[0] - 1
    Hp = 1 << (H - 1).bit_length()
    if Hp > H:
        seq = torch.cat([seq, seq.new_full((B, Hp - H), V)], 1)
    # OR the disk bitsets by halving over a power-of-two length, split each byte into its two
    # nibbles (4 disks each), then one table lookup per nibble
    x = ctx.prep.cover_bits.index_select(0, seq.reshape(-1)).view(B, Hp, -1)
    while x.shape[1] > 1:
        h = x.shape[1] // 2
        x = x[:, :h] | x[:, h:]
    by = x[:, 0].view(torch.uint8)
    D4 = ctx.reward_table.shape[1]
    nib = torch.stack([by & 15, by >> 4], -1).view(B, -1)[:, :D4].long()
    # the same numbers as reward_table[b, j, nib] (a transposed copy), summed in the same order
    return _take(ctx.nibble_table, torch.add(ctx.nibble_index, nib, alpha=D4)).sum(-1)


def backup(tree: Tree, ctx: SearchContext, scratch: Scratch, path: Tensor, node: Tensor, reward: Tensor,
           opts: SimOptions, slots: int | None = None, all_edges: bool = False, compact: bool = False) -> None:
    """Add ``reward [B]`` to every edge of ``path [B, H]`` down to ``node [B]`` (D-UCT decay).

    Fixed trip over ``slots`` edge slots (default ``H - 1``; any bound on the path length
    is exact): slots past the path's end repeat its last edge
    with the same values (duplicate writes of equal values), and a path without edges writes
    back the old values. The D-UCT choices of the path's nodes are then recomputed.
    ``all_edges`` is a static promise that every path has an edge (plain writes, no masks).
    ``compact`` (eager only): list the paths' edges with one ``nonzero`` (a host sync) and
    update only those, no padding slots (the pre-#8 search's layout).
    """
    B, N, A = tree.children.shape
    H = path.shape[1]
    base = ctx.ar * N
    L = _take(tree.depth, base + node)  # edges on the path
    if compact:  # edges (tree, depth) of all paths, tree-major; a path's nodes are distinct
        d = torch.arange(H - 1 if slots is None else slots, device=path.device)[None, :]
        eb, ed = (d < L[:, None]).nonzero(as_tuple=True)
        ebN = eb * N
        at = eb * H + ed
        pf = ebN + _take(path, at)
        kf = ebN + _take(path, at + 1)
        n_p = _take(tree.n_visits, pf) + 1
        _put(tree.n_visits, pf, n_p)
        st = _take(tree.stamp, kf)
        decay = _take(ctx.gamma_pow, n_p - st)
        _put(tree.edge_count, kf, _take(tree.edge_count, kf) * decay + 1.0)
        _put(tree.edge_reward, kf, _take(tree.edge_reward, kf) * decay + _take(reward, eb))
        _put(tree.stamp, kf, n_p)
        _put(scratch.best, pf, best_children(tree, ctx, pf[None, :], opts, ebN[None, :])[0])
        return
    inc = L > 0
    d = torch.arange(H - 1 if slots is None else slots, device=path.device)[None, :]
    slot = torch.minimum(d, (L - 1).clamp(min=0)[:, None])
    pf = base[:, None] + path.gather(1, slot)
    kf = base[:, None] + path.gather(1, slot + 1)
    n_p = _take(tree.n_visits, pf) + inc[:, None].long()
    _put(tree.n_visits, pf, n_p)
    st = _take(tree.stamp, kf)
    decay = _take(ctx.gamma_pow, (n_p - st).clamp(min=0))
    cnt = _take(tree.edge_count, kf)
    rew = _take(tree.edge_reward, kf)
    if all_edges:
        _put(tree.edge_count, kf, cnt * decay + 1.0)
        _put(tree.edge_reward, kf, rew * decay + reward[:, None])
        _put(tree.stamp, kf, n_p)
    else:
        m = inc[:, None]
        _put(tree.edge_count, kf, torch.where(m, cnt * decay + 1.0, cnt))
        _put(tree.edge_reward, kf, torch.where(m, rew * decay + reward[:, None], rew))
        _put(tree.stamp, kf, torch.where(m, n_p, st))
    _put(scratch.best, pf, best_children(tree, ctx, pf, opts))


def simulate(tree: Tree, ctx: SearchContext, scratch: Scratch, u: Tensor, opts: SimOptions,
             levels: int | None = None, *, sync: bool = False, walk: Callable | None = None) -> Tensor:
    """One simulation in every tree (select, expand, rollout, reward, backup), in place.

    Args:
        tree, ctx, scratch: from :func:`torchcomm.mcts.init_tree`, :func:`make_context`,
            :func:`make_scratch`.
        u: float ``[B, H]`` uniform numbers (column 0: expansion, ``1 + k``: rollout step ``k``).
        opts: static options.
        levels: static bound on the depth of the deepest node before the simulation (default
            ``max_depth``: no host read needed; an eager caller may pass
            ``int(scratch.max_depth)`` to do only the work the trees need).
        sync: eager only: one host read after the selection (do all trees expand? the
            shallowest rollout start) sizes the expansion and the walk (same results).
        walk: the rollout-and-reward function (default :func:`walk_and_score`; the search
            passes a ``torch.compile`` of it with ``compile=True``).

    Returns:
        float ``[B]`` the rewards of the simulation.
    """
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    base = ctx.ar * N
    md = H - 1
    leaf, path, do_exp = select(tree, ctx, scratch, opts, levels)
    all_exp, steps, low = False, None, 0
    if sync:  # one host read: [all trees expand, shallowest rollout start]
        start0 = _take(tree.depth, base + leaf) + do_exp.long()
        all_exp, low = torch.stack([do_exp.all().long(), start0.min()]).tolist()
        all_exp, steps = bool(all_exp), md - low
    node, path = expand(tree, ctx, scratch, leaf, path, do_exp, u[:, 0], opts, all_exp)
    nf = base + node
    start = _take(tree.depth, nf)
    seq, r = (walk or walk_and_score)(tree, ctx, path, start, nf, u[:, 1:], opts, steps)
    # store the sequence on the new node
    rows = tree.rollout.view(B * N, H)
    seq = torch.where(seq == ctx.prep.walk_len.shape[0] - 1, NO_VERTEX, seq)
    if all_exp:
        rows.index_copy_(0, nf, seq)
    else:
        tgt = base + tree.num_nodes.clamp(max=N) - 1  # the new node where expanded
        rows.index_copy_(0, tgt, torch.where(do_exp[:, None], seq, rows.index_select(0, tgt)))
    backup(tree, ctx, scratch, path, node, r, opts, None if levels is None else min(levels + 1, md), low > 0,
           compact=sync)
    return r


def walk_and_score(tree: Tree, ctx: SearchContext, path: Tensor, start: Tensor, nf: Tensor, u: Tensor,
                   opts: SimOptions, steps: int | None = None) -> tuple[Tensor, Tensor]:
    """Roll out from the path's last node and score the full sequence (no writes to the tree).

    Args:
        path: int64 ``[B, H]`` nodes of the path by depth (padded).
        start: int64 ``[B]`` depth of the node the walk starts from.
        nf: int64 ``[B]`` its flat index ``b * N + node``.
        u: float ``[B, H - 1]`` one uniform number per rollout step.
        opts: the policy and reward.
        steps: static bound on the rollout steps (see :func:`rollout`).

    Returns:
        ``(seq, reward)``: int64 ``[B, H]`` full sequence (``V`` = sink padding), float ``[B]``.
    """
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    base = ctx.ar * N
    V = ctx.prep.walk_len.shape[0] - 1
    ar_h = torch.arange(H, device=u.device)[None, :]
    pv = torch.where(ar_h <= start[:, None], _take(tree.vertex, base[:, None] + path), V)
    policy = opts.policy
    covered = None
    if getattr(policy, "uses_cover", False):
        D1 = ctx.value_weights.shape[1]
        covered = torch.zeros(B, D1, dtype=torch.bool, device=u.device)
        covered.scatter_(1, ctx.prep.vertex_disks.index_select(0, pv.reshape(-1)).view(B, -1), True)
    roll = rollout(ctx, _take(tree.vertex, nf), _take(tree.cost, nf), tree.budget, u, covered, policy, steps,
                   0 if steps is None else 4)
    seq = assemble_sequence(pv, start, roll)
    if opts.reward is None:
        r = coverage_reward(ctx, seq)
    else:
        r = opts.reward(torch.where(seq == V, NO_VERTEX, seq)).to(tree.cost.dtype)
    return seq, r
