"""FROZEN BASELINE (copy of torchcomm/mcts.py at commit dbeded6, before the issue #8 rewrite): kept for
benchmarks/bench_mcts.py side-by-side timing. Do not edit.

Batched Dec-MCTS tree search (DESIGN.md §2): one tree per robot per trial.

B denotes the batch dimension (``B = E*R`` trees: trials x robots). Shape letters follow
DESIGN.md §4: ``N`` tree nodes, ``A`` max actions per vertex, ``H`` max sequence length
(``H = max_depth + 1`` vertices, root included), ``D`` reward disks, ``K`` candidates,
``V`` graph vertices, ``S`` simulations.

The tree is an mctx-style frozen container of preallocated arrays with a leading batch:
node ``n`` is created at simulation ``n`` (node 0 is the root), ``-1`` means "none".
Per-edge statistics live on the child node. Selection uses D-UCT (discounted UCB): at
node ``p`` with visit count ``n_p``, child ``j`` has discounted count
``t_j = sum_u gamma^(n_p - u) 1{j chosen at p's u-th visit}`` and discounted mean
``F_j`` (same weights), and the score is ``F_j + 2 c_p sqrt(ln(sum_j t_j) / t_j)``.
Every child decays at each visit of its parent, chosen or not; the decay is applied
lazily from a per-edge stamp (exact, O(depth) work per simulation).

Choices (DESIGN.md asks to mark them):

* A *visit* of node ``p`` is a simulation that passes through ``p`` and chooses a child
  there (selection through an existing child or expansion of a new one). A simulation
  that ends at ``p`` (terminal leaf, or full tree) does not count as a visit of ``p``.
* ``D-UCT`` is read with the counts as of ``n_p`` (before the new visit), so
  ``sum_j t_j >= 1`` and the log is never negative. Ties go to the lowest action index.
* Untried feasible actions are expanded before any D-UCT selection at a node.
  ``expand="random"`` (default) picks uniformly among the untried actions,
  ``expand="first"`` picks the lowest action index.
* Rollouts are uniform random walks over feasible actions; every random choice of
  simulation ``s`` in tree ``b`` reads one number ``u`` of ``uniforms[s, b, :]``
  (column 0: expansion, column ``1 + k``: rollout step ``k``) and takes the
  ``floor(u * n)``-th of the ``n`` allowed actions: in action order for expansion, in
  order of increasing edge length (ties: lower action index) for rollouts, where the
  feasible actions are then a prefix. The numbers of one tree never depend on the
  others, which makes batch independence testable.
* When the tree is full (``N`` nodes used), selection follows D-UCT to a node without
  children and rolls out from it without expanding; the edges on the way are updated.
* A node without feasible actions is a terminal leaf: it is evaluated (its path reward)
  and backed up; nothing is expanded.
* An action is feasible iff the edge exists, ``cost + edge_len <= budget`` and the
  node's depth is below ``max_depth``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_positive, check_same_device, check_tensor

__all__ = ["Graph", "PreparedGraph", "Tree", "init_tree", "prepare_graph", "search", "edge_stats", "top_candidates", "path_cost"]


class Graph(NamedTuple):
    """A directed graph as padded tensors.

    Attributes:
        succ: int64 ``[V, A]`` successor vertex of each action, ``-1`` = no action.
        edge_len: float ``[V, A]`` edge length, ``inf`` where there is no action.
        vertex_cover: bool ``[V, D]`` reward disks collected by visiting the vertex.
    """

    succ: Tensor  # [V, A] int64, -1 = none
    edge_len: Tensor  # [V, A] float, inf = none
    vertex_cover: Tensor  # [V, D] bool


class Tree(NamedTuple):
    """A batch of ``B`` search trees with ``N`` preallocated nodes each.

    Per-edge statistics (``edge_count``, ``edge_reward``, ``stamp``) describe the edge
    from a node's parent into it and are stored on the child node.
    """

    vertex: Tensor  # [B, N] int64 graph vertex of the node, -1 = unused
    parent: Tensor  # [B, N] int64 parent node, -1 for the root / unused
    action_from_parent: Tensor  # [B, N] int64 action taken at the parent, -1 root/unused
    depth: Tensor  # [B, N] int64 number of edges from the root
    cost: Tensor  # [B, N] float path length from the root
    children: Tensor  # [B, N, A] int64 child node per action, -1 = not expanded
    edge_count: Tensor  # [B, N] float discounted visit count, valid as of `stamp`
    edge_reward: Tensor  # [B, N] float discounted reward sum, valid as of `stamp`
    n_visits: Tensor  # [B, N] int64 visits of the node as a parent (its n_p)
    stamp: Tensor  # [B, N] int64 parent's n_p when the edge stats were last updated
    rollout: Tensor  # [B, N, H] int64 full vertex sequence (root first) made at expansion, -1 pad
    num_nodes: Tensor  # [B] int64 nodes in use
    budget: Tensor  # [B] float path-length budget


def _check_graph(graph: Graph, num_actions: int | None = None) -> None:
    if not isinstance(graph, tuple) or len(graph) != 3:
        raise ValueError(f"graph: expected a Graph(succ, edge_len, vertex_cover), got {type(graph).__name__}")
    succ, edge_len, cover = graph
    check_tensor("graph.succ", succ)
    check_tensor("graph.edge_len", edge_len, floating=True)
    check_tensor("graph.vertex_cover", cover)
    if succ.dim() != 2 or succ.dtype != torch.int64:
        raise ValueError(f"graph.succ: expected int64 [V, A], got {succ.dtype} {tuple(succ.shape)}")
    V, A = succ.shape
    if tuple(edge_len.shape) != (V, A):
        raise ValueError(f"graph.edge_len: expected shape {(V, A)}, got {tuple(edge_len.shape)}")
    if cover.dim() != 2 or cover.shape[0] != V or cover.dtype != torch.bool:
        raise ValueError(f"graph.vertex_cover: expected bool [{V}, D], got {cover.dtype} {tuple(cover.shape)}")
    check_same_device(succ=succ, edge_len=edge_len, vertex_cover=cover)
    if succ.numel() and (int(succ.min()) < -1 or int(succ.max()) >= V):
        raise ValueError(f"graph.succ: expected values in [-1, {V}), got [{int(succ.min())}, {int(succ.max())}]")
    lens = edge_len[succ >= 0]
    if lens.numel() and (bool(torch.isnan(lens).any()) or bool((lens < 0).any()) or bool(torch.isinf(lens).any())):
        raise ValueError("graph.edge_len: expected finite lengths >= 0 on existing edges, got negative/NaN/inf")
    if num_actions is not None and A != num_actions:
        raise ValueError(f"graph.succ: expected A = {num_actions} actions (the tree's), got {A}")


def init_tree(root: Tensor, budget: Tensor, *, num_nodes: int, max_depth: int, num_actions: int) -> Tree:
    """Allocate ``B`` empty trees holding only their root.

    Args:
        root: int ``[B]`` root vertex of each tree.
        budget: float ``[B]`` path-length budget (>= 0; ``inf`` allowed). Its dtype is the
            dtype of all statistics (an integer budget becomes the default float dtype).
        num_nodes: ``N``, nodes per tree (``simulations + 1`` keeps every simulation
            expanding).
        max_depth: max edges of any path (tree path + rollout); ``H = max_depth + 1``.
        num_actions: ``A``, the graph's max out-degree.

    Returns:
        A ``Tree`` whose root rollout is ``[root, -1, ...]``.

    Example:
        >>> t = init_tree(torch.tensor([0, 3]), torch.tensor([2.0, 5.0]), num_nodes=4, max_depth=3, num_actions=2)
        >>> t.children.shape, t.rollout[1, 0].tolist()
        (torch.Size([2, 4, 2]), [3, -1, -1, -1])
    """
    check_tensor("root", root)
    if root.dim() != 1 or root.is_floating_point() or root.dtype == torch.bool:
        raise ValueError(f"root: expected an integer tensor [B], got {root.dtype} {tuple(root.shape)}")
    check_tensor("budget", budget)
    if tuple(budget.shape) != tuple(root.shape):
        raise ValueError(f"budget: expected shape {tuple(root.shape)} (that of root), got {tuple(budget.shape)}")
    check_same_device(root=root, budget=budget)
    if not budget.is_floating_point():
        budget = budget.to(torch.get_default_dtype())
    check_positive("budget", budget, allow_zero=True, allow_inf=True)
    if root.numel() and int(root.min()) < 0:
        raise ValueError(f"root: expected vertices >= 0, got {int(root.min())}")
    N = check_int("num_nodes", num_nodes, minimum=1)
    max_depth = check_int("max_depth", max_depth, minimum=1)
    A = check_int("num_actions", num_actions, minimum=1)
    B, H, dev, dt = root.shape[0], max_depth + 1, root.device, budget.dtype
    ints = dict(dtype=torch.int64, device=dev)
    vertex = torch.full((B, N), -1, **ints)
    vertex[:, 0] = root
    rollout = torch.full((B, N, H), -1, **ints)
    rollout[:, 0, 0] = root
    return Tree(
        vertex=vertex,
        parent=torch.full((B, N), -1, **ints),
        action_from_parent=torch.full((B, N), -1, **ints),
        depth=torch.zeros((B, N), **ints),
        cost=torch.zeros((B, N), dtype=dt, device=dev),
        children=torch.full((B, N, A), -1, **ints),
        edge_count=torch.zeros((B, N), dtype=dt, device=dev),
        edge_reward=torch.zeros((B, N), dtype=dt, device=dev),
        n_visits=torch.zeros((B, N), **ints),
        stamp=torch.zeros((B, N), **ints),
        rollout=rollout,
        num_nodes=torch.ones((B,), **ints),
        budget=budget.clone(),
    )


def search(
    tree: Tree,
    graph: Graph,
    value_weights: Tensor,
    num_simulations: int,
    *,
    gamma: float = 0.9,
    c_p: float = 1.0 / math.sqrt(2.0),
    expand: str = "random",
    uniforms: Tensor | None = None,
    generator: torch.Generator | None = None,
    inplace: bool = False,
) -> Tree:
    """Run ``num_simulations`` D-UCT simulations in every tree of the batch.

    Each simulation selects from the root with D-UCT, expands one untried feasible child,
    rolls out uniformly at random until no feasible action remains or ``max_depth`` is
    reached, scores the full path (tree path + rollout, root included) as
    ``sum_d value_weights[b, d] * covered[d]`` and backs the reward up to the root.

    Args:
        tree: the trees to grow (not modified unless ``inplace``).
        graph: the ``Graph`` (``A`` must equal the tree's ``A``), or a
            :class:`PreparedGraph` from :func:`prepare_graph` (validated and precomputed once:
            cheaper when the same graph is searched again and again).
        value_weights: float ``[B, D]`` value of collecting each disk in each tree.
        num_simulations: ``S >= 1``.
        gamma: D-UCT discount in ``(0.5, 1]`` (1 = plain UCT).
        c_p: exploration constant ``>= 0``. The default ``1/sqrt(2)`` gives UCB1 for
            rewards in ``[0, 1]``: scale ``value_weights`` (e.g. by the total available
            reward) or ``c_p`` accordingly.
        expand: ``"random"`` (uniform among untried actions) or ``"first"`` (lowest
            untried action index).
        uniforms: optional float ``[S, B, H]`` numbers in ``[0, 1)`` used for every
            random choice (see the module docstring); drawn from ``generator`` if None.
        generator: random generator for the draws when ``uniforms`` is None.
        inplace: grow ``tree``'s own tensors instead of a copy (saves copying the
            ``O(B * N * H)`` tree on every call when the caller drops the old tree).

    Returns:
        The grown ``Tree`` (sharing ``tree``'s tensors when ``inplace``).

    Example:
        >>> g = Graph(torch.tensor([[1, 2], [-1, -1], [-1, -1]]),
        ...           torch.tensor([[1.0, 1.0], [float("inf")] * 2, [float("inf")] * 2]),
        ...           torch.tensor([[False, False], [True, False], [False, True]]))
        >>> t = init_tree(torch.tensor([0]), torch.tensor([1.0]), num_nodes=8, max_depth=2, num_actions=2)
        >>> t = search(t, g, torch.tensor([[1.0, 0.25]]), 7, generator=torch.Generator().manual_seed(0))
        >>> int(t.num_nodes[0]), top_candidates(t, g, 1)[0][0, 0].tolist()
        (3, [0, 1, -1])
    """
    if not isinstance(tree, tuple) or len(tree) != len(Tree._fields):
        raise ValueError(f"tree: expected a Tree from init_tree, got {type(tree).__name__}")
    tree = Tree(*tree)
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    max_depth = H - 1
    dt, dev = tree.cost.dtype, tree.cost.device
    if isinstance(graph, PreparedGraph):
        prep, graph = graph, graph.graph
        if graph.succ.shape[1] != A:
            raise ValueError(f"graph.succ: expected A = {A} actions (the tree's), got {graph.succ.shape[1]}")
        if prep.len_nan.dtype != dt:
            raise ValueError(f"graph: prepared for {prep.len_nan.dtype}, expected the tree's {dt}")
    else:
        _check_graph(graph, A)
        prep = None
    check_same_device(tree=tree.cost, succ=graph.succ)
    V, D = graph.vertex_cover.shape
    if int(tree.vertex[:, 0].max()) >= V:
        raise ValueError(f"tree: expected root vertices < V = {V}, got {int(tree.vertex[:, 0].max())}")
    check_tensor("value_weights", value_weights, floating=True)
    if tuple(value_weights.shape) != (B, D):
        raise ValueError(f"value_weights: expected shape {(B, D)} ([B, D]), got {tuple(value_weights.shape)}")
    check_same_device(tree=tree.cost, value_weights=value_weights)
    if not bool(torch.isfinite(value_weights).all()):
        raise ValueError("value_weights: expected finite values, got NaN/inf")
    S = check_int("num_simulations", num_simulations, minimum=1)
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not (0.5 < gamma <= 1.0):
        raise ValueError(f"gamma: expected a number in (0.5, 1], got {gamma!r}")
    check_positive("c_p", c_p, allow_zero=True)
    if expand not in ("random", "first"):
        raise ValueError(f"expand: expected 'random' or 'first', got {expand!r}")
    if uniforms is not None:
        check_tensor("uniforms", uniforms, floating=True)
        if tuple(uniforms.shape) != (S, B, H):
            raise ValueError(f"uniforms: expected shape {(S, B, H)} ([S, B, H]), got {tuple(uniforms.shape)}")
        check_same_device(tree=tree.cost, uniforms=uniforms)
        if uniforms.numel() and (float(uniforms.min()) < 0 or float(uniforms.max()) >= 1):
            raise ValueError("uniforms: expected values in [0, 1), got some outside")

    t = tree if inplace else Tree(*(x.clone(memory_format=torch.contiguous_format) for x in tree))
    if inplace and not all(x.is_contiguous() for x in t):
        raise ValueError("tree: expected contiguous tensors with inplace=True (as init_tree makes them)")
    if prep is None:
        prep = _prepare_graph(graph, dt)
    ctx = _prepare(t, prep, value_weights.to(dt), gamma, c_p, expand == "first")
    if uniforms is not None:  # a cast may round up to 1: keep u < 1 (see _pick)
        uniforms = uniforms.to(dt).clamp(max=1.0 - torch.finfo(dt).eps / 2)
    for s in range(S):
        u = uniforms[s] if uniforms is not None else torch.rand(B, H, generator=generator, dtype=dt, device=dev)
        _simulate(t, ctx, u)
    return t


class _Ctx(NamedTuple):
    """Per-call constants of ``search`` (private)."""

    succ0: Tensor  # [V, A] successors with -1 -> 0 (only read where feasible)
    len_nan: Tensor  # [V, A] edge lengths in the tree dtype, NaN where no edge (never feasible)
    walk_len: Tensor  # [V + 1, A] len_nan with each row sorted (stable, missing last); row V = sink, NaN
    walk_len_flat: Tensor  # [(V + 1) * A] walk_len flattened
    walk_succ_flat: Tensor  # [(V + 1) * A] successors in the same order, flattened
    cover_nib: Tensor  # [V + 1, W] int64 words of 8 nibble bytes (4 disks a byte); row V = sink
    reward_table: Tensor  # [B, D4, 16] sum of value_weights over the disks of each nibble value
    table_base: Tensor  # [B, D4] flat offset of reward_table[b, j, 0]
    gamma: Tensor  # [] tree dtype
    two_cp: float
    first: bool
    ar: Tensor  # [B] arange


_NIB_SHIFT = torch.arange(4)  # bit k of a nibble <-> disk 4j + k


class PreparedGraph(NamedTuple):
    """A :class:`Graph` with the tables :func:`search` derives from it, computed once
    (:func:`prepare_graph`); pass it to :func:`search` in place of the graph when the same
    graph is searched many times (Dec-MCTS: every iteration)."""

    graph: Graph
    succ0: Tensor  # [V, A] successors with -1 -> 0 (only read where feasible)
    len_nan: Tensor  # [V, A] edge lengths in the tree dtype, NaN where no edge
    walk_len: Tensor  # [V + 1, A] len_nan with each row sorted (stable, missing last); row V = sink
    walk_succ: Tensor  # [V + 1, A] successors in the same order; row V = sink
    cover_nib: Tensor  # [V + 1, W] int64 words of 8 nibble bytes (4 disks a byte); row V = sink


def prepare_graph(graph: Graph, dtype: torch.dtype | None = None) -> PreparedGraph:
    """Validate ``graph`` once and precompute what :func:`search` needs from it.

    Args:
        graph: the :class:`Graph`.
        dtype: float dtype of the trees it will be searched with (default: torch's default).

    Returns:
        :class:`PreparedGraph`, accepted by :func:`search` wherever a ``Graph`` is.
    """
    _check_graph(graph)
    return _prepare_graph(graph, dtype or torch.get_default_dtype())


def _prepare_graph(graph: Graph, dt: torch.dtype) -> PreparedGraph:
    dev = graph.succ.device
    V, D = graph.vertex_cover.shape
    D4 = max(1, -(-D // 32)) * 8  # nibble bytes, padded to whole int64 words
    # Rewards from nibble codes: covered disks are OR-ed as packed nibbles along the path,
    # then one table lookup per nibble replaces a [B, H, D] gather (once the hot spot).
    cov = torch.zeros(V + 1, D4, 4, dtype=torch.uint8, device=dev)
    cov.view(V + 1, D4 * 4)[:V, :D] = graph.vertex_cover
    cover_nib = (cov[..., 0] | (cov[..., 1] << 1) | (cov[..., 2] << 2) | (cov[..., 3] << 3)).view(torch.int64)
    A = graph.succ.shape[1]
    succ0 = graph.succ.clamp(min=0)
    len_nan = torch.where(graph.succ >= 0, graph.edge_len.to(dt), torch.full((), math.nan, dtype=dt, device=dev))
    key = torch.where(graph.succ >= 0, graph.edge_len.to(dt), torch.full((), math.inf, dtype=dt, device=dev))
    order = torch.sort(key, dim=1, stable=True).indices
    walk_succ = torch.full((V + 1, A), V, dtype=torch.int64, device=dev)
    walk_succ[:V] = succ0.gather(1, order)
    walk_len = torch.full((V + 1, A), math.nan, dtype=dt, device=dev)
    walk_len[:V] = len_nan.gather(1, order)
    return PreparedGraph(graph, succ0, len_nan, walk_len, walk_succ, cover_nib)


def _prepare(t: Tree, prep: PreparedGraph, w: Tensor, gamma: float, c_p: float, first: bool) -> _Ctx:
    B = t.vertex.shape[0]
    dt, dev = t.cost.dtype, t.cost.device
    D = prep.graph.vertex_cover.shape[1]
    D4 = prep.cover_nib.shape[1] * 8
    shift = _NIB_SHIFT.to(dev)
    wp = torch.zeros(B, D4 * 4, dtype=dt, device=dev)
    wp[:, :D] = w
    bits = ((torch.arange(16, device=dev)[:, None] >> shift) & 1).to(dt)  # [16, 4]
    table = wp.view(B, D4, 4) @ bits.T  # [B, D4, 16]
    return _Ctx(
        succ0=prep.succ0,
        len_nan=prep.len_nan,
        walk_len=prep.walk_len,
        walk_len_flat=prep.walk_len.reshape(-1),
        walk_succ_flat=prep.walk_succ.reshape(-1),
        cover_nib=prep.cover_nib,
        reward_table=table.contiguous(),
        table_base=torch.arange(B * D4, device=dev).view(B, D4) * 16,
        gamma=torch.tensor(float(gamma), dtype=dt, device=dev),
        two_cp=2.0 * float(c_p),
        first=first,
        ar=torch.arange(B, device=dev),
    )


def _pick(allowed: Tensor, u: Tensor) -> Tensor:
    """Index of the ``floor(u * n)``-th True of each row of ``allowed [B, A]``, ``u [B]``.

    ``u < 1`` makes ``u * n < n`` in floating point, so the answer is the number of
    actions whose running count is ``<= u * n``. The last column is left out so that a
    row without any allowed action gives an in-range index (never used).
    """
    cs = allowed.cumsum(-1)
    return (cs[:, :-1] <= (u * cs[:, -1])[:, None]).sum(-1)


def _take(x: Tensor, flat: Tensor) -> Tensor:
    """``x.view(-1)[flat]`` with ``flat``'s shape (index_select: much faster than gather
    or advanced indexing on CPU)."""
    return x.view(-1).index_select(0, flat.reshape(-1)).view(flat.shape)


def _put(x: Tensor, flat: Tensor, value: Tensor) -> None:
    """``x.view(-1)[flat] = value`` in place (``flat`` without duplicates)."""
    x.view(-1).index_copy_(0, flat.reshape(-1), value.reshape(-1).to(x.dtype))


def _simulate(t: Tree, ctx: _Ctx, u: Tensor) -> None:
    """One simulation in every tree, mutating the (private copy of the) tree in place.

    Node ``n`` of tree ``b`` is addressed by the flat index ``b * N + n`` throughout.
    """
    B, N, A = t.children.shape
    H = t.rollout.shape[-1]
    md = H - 1
    ar, dev = ctx.ar, t.vertex.device
    base = ar * N
    bud = t.budget[:, None]
    not_full = t.num_nodes < N
    cur = torch.zeros(B, dtype=torch.int64, device=dev)
    path = torch.full((B, H), -1, dtype=torch.int64, device=dev)  # nodes, column = depth
    path[:, 0] = 0
    active = torch.ones(B, dtype=torch.bool, device=dev)
    do_exp = torch.zeros_like(active)
    untried_leaf = torch.zeros(B, A, dtype=torch.bool, device=dev)
    children2 = t.children.view(B * N, A)
    # (1) selection, one depth level per step
    for d in range(md + 1):
        flat = base + cur
        v = _take(t.vertex, flat)
        ch = children2.index_select(0, flat)
        expanded = ch >= 0
        if d < md:  # nodes at max_depth have no feasible action
            feas = (_take(t.cost, flat)[:, None] + ctx.len_nan.index_select(0, v)) <= bud
            untried = feas & ~expanded
            can_exp = active & not_full & untried.any(-1)
            do_exp |= can_exp
            untried_leaf = torch.where(can_exp[:, None], untried, untried_leaf)
            go = active & ~can_exp & expanded.any(-1)
        else:
            go = active & expanded.any(-1)
        if not bool(go.any()):
            break
        # D-UCT; unexpanded actions point at node 0, whose edge stats are 0 (masked below)
        chf = base[:, None] + ch.clamp(min=0)
        cnt = _take(t.edge_count, chf)
        tj = cnt * ctx.gamma.pow((_take(t.n_visits, flat)[:, None] - _take(t.stamp, chf)).to(cnt.dtype))
        score = _take(t.edge_reward, chf) / cnt
        if ctx.two_cp != 0.0:
            tot = tj.sum(-1).clamp(min=1.0)
            score = score + ctx.two_cp * torch.sqrt(torch.log(tot)[:, None] / tj)
        score = torch.where(expanded, score, torch.full_like(score, -math.inf))
        best = _take(ch, ar * A + score.argmax(-1))
        cur = torch.where(go, best, cur)
        path[:, d + 1] = torch.where(go, cur, path[:, d + 1])
        active = go
    # (2) expansion
    bi = do_exp.nonzero().squeeze(1)
    if bi.numel():
        ul = untried_leaf.index_select(0, bi)
        a = ul.long().argmax(-1) if ctx.first else _pick(ul, u[:, 0].index_select(0, bi))
        p = cur.index_select(0, bi)
        pf = bi * N + p
        new = t.num_nodes.index_select(0, bi)
        nf = bi * N + new
        pv = _take(t.vertex, pf)
        ea = pv * A + a
        nd = _take(t.depth, pf) + 1
        _put(t.vertex, nf, _take(ctx.succ0, ea))
        _put(t.parent, nf, p)
        _put(t.action_from_parent, nf, a)
        _put(t.depth, nf, nd)
        _put(t.cost, nf, _take(t.cost, pf) + _take(ctx.len_nan, ea))
        _put(t.children, pf * A + a, new)
        _put(t.num_nodes, bi, new + 1)
        cur = cur.index_copy(0, bi, new)
        _put(path, bi * H + nd, new)
    # (3) rollout: a batched random walk. Each vertex's actions are pre-sorted by length,
    # so the feasible ones (cost + len <= budget) are a prefix of n actions and the
    # floor(u * n)-th is read directly. A walk with no feasible action moves to the sink
    # vertex V (no actions, no disks) and stays there; walks beyond max_depth keep going
    # but land past column H of seq and are cut off: no per-step masking is needed.
    V = ctx.walk_len.shape[0] - 1
    flat = base + cur
    rv, rc, start = _take(t.vertex, flat), _take(t.cost, flat), _take(t.depth, flat)
    ar_md = torch.arange(md, device=dev)
    roll = torch.full((B, md), V, dtype=torch.int64, device=dev)
    sink = torch.full_like(rv, V)
    for k in range(md - int(start.min())):
        n = ((rc[:, None] + ctx.walk_len.index_select(0, rv)) <= bud).sum(-1)
        fa = rv * A + (u[:, 1 + k] * n).long()  # u < 1: index < n when n >= 1
        rc = rc + ctx.walk_len_flat.index_select(0, fa)
        rv = torch.where(n > 0, ctx.walk_succ_flat.index_select(0, fa), sink)
        roll[:, k] = rv
        if k % 4 == 3 and bool((rv == V).all()):
            break
    seq = torch.full((B, H + md + 1), V, dtype=torch.int64, device=dev)
    seq[:, :H] = torch.where(path >= 0, _take(t.vertex, base[:, None] + path.clamp(min=0)), V)
    seq.scatter_(1, start[:, None] + 1 + ar_md, roll)
    seq[:, H:] = V  # steps beyond max_depth do not count
    # (4) reward of the full path: OR the nibble-coded disks of its vertices (row V of
    # cover_nib is empty) by halving over a power-of-two length, then one table lookup
    Hp = 1 << (H - 1).bit_length()
    x = ctx.cover_nib.index_select(0, seq[:, :Hp].T.reshape(-1)).view(Hp, B, -1)
    while x.shape[0] > 1:
        x = x[: x.shape[0] // 2] | x[x.shape[0] // 2 :]
    D4 = ctx.reward_table.shape[1]
    nib = x[0].view(torch.uint8)[:, :D4].long()
    r = _take(ctx.reward_table, ctx.table_base + nib).sum(-1)
    if bi.numel():
        sb = seq.index_select(0, bi)[:, :H]
        t.rollout.view(B * N, H).index_copy_(0, bi * N + new, torch.where(sb == V, torch.full_like(sb, -1), sb))
    # (5) backup along the path (nodes of one path are distinct: no loop needed)
    kids = path[:, 1:]
    eb, ed = (kids >= 0).nonzero(as_tuple=True)
    ebN = eb * N
    pf = ebN + _take(path, eb * H + ed)
    kf = ebN + _take(kids.contiguous(), eb * md + ed)
    n_p = _take(t.n_visits, pf) + 1
    _put(t.n_visits, pf, n_p)
    decay = ctx.gamma.pow((n_p - _take(t.stamp, kf)).to(ctx.gamma.dtype))
    _put(t.edge_count, kf, _take(t.edge_count, kf) * decay + 1.0)
    _put(t.edge_reward, kf, _take(t.edge_reward, kf) * decay + r.index_select(0, eb))
    _put(t.stamp, kf, n_p)


def edge_stats(tree: Tree, *, gamma: float = 0.9) -> tuple[Tensor, Tensor]:
    """Discounted count and mean of every edge, as of its parent's current visit count.

    Args:
        tree: the trees.
        gamma: the discount used by ``search``.

    Returns:
        ``(count, mean)``, float ``[B, N]``: ``count[b, j] = t_j`` (``edge_count`` decayed by
        ``gamma^(n_parent - stamp)``) and ``mean[b, j] = F_j`` (decay cancels); 0 for the
        root and unused nodes.
    """
    if isinstance(gamma, bool) or not isinstance(gamma, (int, float)) or not (0.5 < gamma <= 1.0):
        raise ValueError(f"gamma: expected a number in (0.5, 1], got {gamma!r}")
    has = (tree.parent >= 0) & (tree.edge_count > 0)
    n_par = tree.n_visits.gather(1, tree.parent.clamp(min=0))
    g = torch.tensor(float(gamma), dtype=tree.edge_count.dtype, device=tree.edge_count.device)
    count = tree.edge_count * g.pow((n_par - tree.stamp).to(g.dtype))
    mean = tree.edge_reward / torch.where(has, tree.edge_count, torch.ones_like(tree.edge_count))
    zero = torch.zeros_like(count)
    return torch.where(has, count, zero), torch.where(has, mean, zero)


def _cover_of(paths: Tensor, cover: Tensor) -> Tensor:
    """Union of ``cover [V, D]`` over ``paths [..., H]`` (-1 padded) -> bool ``[..., D]``."""
    c = cover[paths.clamp(min=0)] & (paths >= 0)[..., None]
    return c.any(-2)


def top_candidates(tree: Tree, graph: Graph, k: int) -> tuple[Tensor, Tensor, Tensor]:
    """The ``K`` nodes with the highest discounted mean reward and their full rollouts.

    The root is excluded; it is included (as the stay-at-root path ``[root]``, ranked last)
    only when fewer than ``K`` other nodes exist. Ties go to the earlier-created node.
    Candidates are not de-duplicated (two nodes may carry the same sequence).

    Args:
        tree: the trees.
        graph: the graph (for the coverage).
        k: ``K >= 1`` candidates.

    Returns:
        ``(paths, cover, valid)``: int64 ``[B, K, H]`` vertex sequences from the root
        (-1 padded, -1 everywhere when invalid), bool ``[B, K, D]`` union of
        ``vertex_cover`` over each path, bool ``[B, K]`` False for padding.
    """
    K = check_int("k", k, minimum=1)
    _check_graph(graph, tree.children.shape[-1])
    B, N = tree.vertex.shape
    dev = tree.vertex.device
    ar_n = torch.arange(N, device=dev)
    nonroot = (ar_n[None, :] >= 1) & (ar_n[None, :] < tree.num_nodes[:, None])
    mean = tree.edge_reward / torch.where(nonroot, tree.edge_count, torch.ones_like(tree.edge_count))
    key = torch.where(nonroot, mean, torch.full_like(mean, -math.inf))
    if K > N:
        key = torch.cat([key, key.new_full((B, K - N), -math.inf)], 1)
    order = torch.sort(key, dim=1, descending=True, stable=True).indices[:, :K]
    pos = torch.arange(K, device=dev)[None, :]
    m = (tree.num_nodes - 1)[:, None]
    idx = torch.where(pos < m, order, torch.where(pos == m, torch.zeros_like(order), torch.full_like(order, -1)))
    valid = pos <= m
    paths = tree.rollout[torch.arange(B, device=dev)[:, None], idx.clamp(min=0)]
    paths = torch.where(valid[..., None], paths, torch.full_like(paths, -1))
    return paths, _cover_of(paths, graph.vertex_cover), valid


def path_cost(paths: Tensor, graph: Graph) -> Tensor:
    """Total length of vertex sequences; ``inf`` where consecutive vertices are not an edge.

    Args:
        paths: int64 ``[..., H]`` (typically ``[B, K, H]``) vertex sequences, -1 padded
            at the end (an all -1 row costs 0).
        graph: the graph; with parallel edges the shortest one counts.

    Returns:
        float ``[...]`` (typically ``[B, K]``), in ``graph.edge_len``'s dtype.
    """
    check_tensor("paths", paths, min_dim=1)
    if paths.dtype != torch.int64:
        raise ValueError(f"paths: expected int64, got {paths.dtype}")
    _check_graph(graph)
    a, b = paths[..., :-1], paths[..., 1:]
    step = b >= 0
    match = (graph.succ[a.clamp(min=0)] == b[..., None]) & step[..., None] & (a >= 0)[..., None]
    lens = torch.where(match, graph.edge_len[a.clamp(min=0)], torch.full_like(graph.edge_len[a.clamp(min=0)], math.inf))
    seg = lens.min(-1).values
    seg = torch.where(step, seg, torch.zeros_like(seg))
    return seg.sum(-1)
