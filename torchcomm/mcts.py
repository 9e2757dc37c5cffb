"""Batched Dec-MCTS tree search (DESIGN.md §2): one tree per robot per trial.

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

Structure (issue #8): :func:`search` validates once and loops over the unchecked kernels of
:mod:`torchcomm.functional.mcts` (``select``, ``expand``, ``rollout``, ``backup``, composed
by ``simulate``; sentinels ``ROOT_INDEX``, ``NO_NODE``, ``NO_VERTEX``, ...). The kernels have
no host syncs: fixed-trip loops over depth with masks. Each node caches its D-UCT choice
(``Tree.best``, valid because a node's scores change only when it is visited), so selection
is a pointer chase and the backup recomputes the choices of the path's nodes. The eager
search on CPU sizes the depth loops by the deepest node and, after the selection, reads
whether every tree expands and the shallowest rollout start (two small host reads per
simulation, outside the kernels; same results); the walk counts each step's feasible prefix
with one binary search over the inf-padded, length-sorted successor row. ``compile=True``
runs the fixed-trip kernels through ``torch.compile``. ``backend="numba"`` (picked by the
default ``"auto"`` where supported) runs the native loops of
:mod:`torchcomm.functional.mcts.native` instead: one compiled loop per tree, the same trees bit
for bit, about 6-9x the frozen baseline's speed (measured 5.9-9.4x) (``benchmarks/results_mcts.md``).

Opt-in search levers (defaults keep the behaviour above): ``rollout="greedy"`` /
``"softmax"`` (informed rollouts on the marginal uncovered value of each successor),
``normalise_uct`` (sibling min-max rescaled means), ``reward`` (any path reward).
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch import Tensor

from ._checks import check_int, check_positive, check_same_device, check_tensor
from .functional import mcts as F
from .functional.mcts.native import native_simulations, resolve_backend  # resolve_backend: public here too
from .functional.mcts import (NO_ACTION, NO_NODE, NO_PARENT, NO_VERTEX, ROOT_INDEX, UNVISITED, Graph, PreparedGraph,
                              Tree)

__all__ = ["Graph", "PreparedGraph", "Tree", "check_graph", "init_tree", "prepare_graph", "search",
           "edge_stats", "rollout_policy", "resolve_backend", "top_candidates", "path_cost", "ROOT_INDEX",
           "NO_NODE", "NO_PARENT", "NO_ACTION", "NO_VERTEX", "UNVISITED"]


def check_graph(graph: Graph, num_actions: int | None = None) -> None:
    """Boundary check of a :class:`Graph` (and its ``A`` when given); ``ValueError`` naming the field."""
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
    if succ.numel() and (int(succ.min()) < NO_ACTION or int(succ.max()) >= V):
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
    vertex = torch.full((B, N), NO_VERTEX, **ints)
    vertex[:, ROOT_INDEX] = root
    rollout = torch.full((B, N, H), NO_VERTEX, **ints)
    rollout[:, ROOT_INDEX, 0] = root
    return Tree(
        vertex=vertex,
        parent=torch.full((B, N), NO_PARENT, **ints),
        action_from_parent=torch.full((B, N), NO_ACTION, **ints),
        depth=torch.zeros((B, N), **ints),
        cost=torch.zeros((B, N), dtype=dt, device=dev),
        children=torch.full((B, N, A), NO_NODE, **ints),
        edge_count=torch.zeros((B, N), dtype=dt, device=dev),
        edge_reward=torch.zeros((B, N), dtype=dt, device=dev),
        n_visits=torch.zeros((B, N), **ints),
        stamp=torch.zeros((B, N), **ints),
        rollout=rollout,
        num_nodes=torch.ones((B,), **ints),
        budget=budget.clone(),
        n_untried=torch.full((B, N), F.UNKNOWN, **ints),
        best=torch.full((B, N), NO_NODE, **ints),
        cache_key=torch.full((B, 3), -1.0, dtype=torch.float64, device=dev),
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
    rollout: str | Callable = "uniform",
    rollout_temperature: float = 1.0,
    rollout_epsilon: float = 0.1,
    normalise_uct: bool = False,
    reward: Callable[[Tensor], Tensor] | None = None,
    compile: bool = False,
    backend: str = "auto",
) -> Tree:
    """Run ``num_simulations`` D-UCT simulations in every tree of the batch.

    Each simulation selects from the root with D-UCT, expands one untried feasible child,
    rolls out until no feasible action remains or ``max_depth`` is reached, scores the full
    path (tree path + rollout, root included) and backs the reward up to the root
    (:func:`torchcomm.functional.mcts.simulate`: ``select``, ``expand``, ``rollout``,
    ``backup``). The defaults reproduce the plain-Python reference exactly.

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
            reward) or ``c_p`` accordingly, or use ``normalise_uct``.
        expand: ``"random"`` (uniform among untried actions) or ``"first"`` (lowest
            untried action index).
        uniforms: optional float ``[S, B, H]`` numbers in ``[0, 1)`` used for every
            random choice (see the module docstring); drawn from ``generator`` if None.
        generator: random generator for the draws when ``uniforms`` is None.
        inplace: grow ``tree``'s own tensors instead of a copy (saves copying the
            ``O(B * N * H)`` tree on every call when the caller drops the old tree).
        rollout: rollout policy. ``"uniform"`` (default): uniform over the feasible actions.
            ``"softmax"``: probability ``∝ exp(m / (rollout_temperature * w_max))`` where
            ``m`` is the successor's marginal value (weights of its disks not yet covered by
            the path so far) and ``w_max`` the tree's largest ``|value_weights|``.
            ``"greedy"``: the feasible successor of largest ``m`` (ties: the shorter edge),
            uniform instead with probability ``rollout_epsilon``. Or a callable
            ``policy(ctx, vertex, cost, n, u, covered) -> column`` (see
            :func:`torchcomm.functional.mcts.uniform_policy`).
        rollout_temperature: ``> 0``, for ``"softmax"`` (in units of ``w_max``).
        rollout_epsilon: in ``[0, 1]``, for ``"greedy"``.
        normalise_uct: rescale the children's means at each node to ``[0, 1]`` (min-max
            over the siblings; all 0 when they are equal) before adding the exploration
            term, so that ``c_p`` does not depend on the reward scale (mctx's
            ``qtransform_by_parent_and_siblings`` idea, without the parent).
        reward: optional ``reward(paths) -> [B]`` for int64 ``paths [B, H]`` (root first,
            ``-1`` padded), replacing the default ``sum_d value_weights[b, d] *
            covered[d]`` (``value_weights`` then only feeds the informed rollouts).
        compile: run each simulation through ``torch.compile`` (Inductor; a one-off compile
            per configuration, then several times faster; results equal to the eager path up
            to floating-point rounding).
        backend: ``"torch"`` (the eager / compiled tensor kernels), ``"numba"`` (the native
            CPU loops of :mod:`torchcomm.functional.mcts.native`: bit-identical trees, several
            times faster; ``ValueError`` naming the option it does not support) or ``"auto"``
            (default: ``"numba"`` when it supports the call and numba is importable, else
            ``"torch"``). Native: CPU, no gradients, the coverage reward, ``rollout`` uniform /
            greedy / Dec-MCTS ratio, ``compile=False``.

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
    dt, dev = tree.cost.dtype, tree.cost.device
    if isinstance(graph, PreparedGraph):
        prep, graph = graph, graph.graph
        if graph.succ.shape[1] != A:
            raise ValueError(f"graph.succ: expected A = {A} actions (the tree's), got {graph.succ.shape[1]}")
        if prep.len_nan.dtype != dt:
            raise ValueError(f"graph: prepared for {prep.len_nan.dtype}, expected the tree's {dt}")
    else:
        check_graph(graph, A)
        prep = None
    check_same_device(tree=tree.cost, succ=graph.succ)
    V, D = graph.vertex_cover.shape
    if int(tree.vertex[:, ROOT_INDEX].max()) >= V:
        raise ValueError(f"tree: expected root vertices < V = {V}, got {int(tree.vertex[:, ROOT_INDEX].max())}")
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
    policy = rollout_policy(rollout, rollout_temperature, rollout_epsilon)
    if reward is not None and not callable(reward):
        raise ValueError(f"reward: expected a callable paths [B, H] -> [B] or None, got {type(reward).__name__}")
    if backend not in ("auto", "torch", "numba"):
        raise ValueError(f"backend: expected 'auto', 'torch' or 'numba', got {backend!r}")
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
        prep = F.build_prepared_graph(graph, dt)
    # every n_p - stamp of this call is at most the largest visit count now + S; the root has
    # the most visits (every visit of a node is a visit of the root): an O(B) read
    G = (int(t.n_visits[:, ROOT_INDEX].max()) if t.n_visits.numel() else 0) + S + 1
    if compile:  # table length in powers of two: a new length would recompile the step
        G = max(1024, 1 << (G - 1).bit_length())
    ctx = F.make_context(prep, value_weights.to(dt), gamma, G)
    opts = F.SimOptions(two_cp=2.0 * float(c_p), first=expand == "first", normalise=bool(normalise_uct),
                        policy=policy, reward=reward)
    scratch = F.tree_scratch(t, prep, ctx, opts, gamma)
    if uniforms is not None:  # a cast may round up to 1: keep u < 1 (see F.pick_allowed)
        uniforms = uniforms.to(dt).clamp(max=1.0 - torch.finfo(dt).eps / 2)
    grad = value_weights.requires_grad or t.cost.requires_grad
    if backend != "torch" and resolve_backend(backend, t, ctx, opts, compile=compile, grad=grad) == "numba":
        native_simulations(t, ctx, scratch, opts, S, uniforms=uniforms, generator=generator)
        return t
    step = _compiled(opts) if compile else F.simulate
    # Eager on CPU: size the depth loops by the deepest node (one scalar read per simulation,
    # outside the kernels; identical results). Compiled or on an accelerator: fixed trip.
    adaptive = not compile and dev.type == "cpu"
    for s in range(S):
        u = uniforms[s] if uniforms is not None else torch.rand(B, H, generator=generator, dtype=dt, device=dev)
        if adaptive:
            step(t, ctx, scratch, u, opts, int(scratch.max_depth), sync=True)
        else:
            step(t, ctx, scratch, u, opts)
    return t


_POLICIES: dict = {}


def rollout_policy(rollout, temperature: float = 1.0, epsilon: float = 0.1):
    """The rollout policy callable of :func:`search`'s ``rollout`` arguments, checked.

    Args:
        rollout: ``"uniform"`` (returns ``None``: the kernels' uniform draw), ``"softmax"``,
            ``"greedy"`` or a callable (returned as is).
        temperature: of ``"softmax"``, a number ``> 0``.
        epsilon: of ``"greedy"``, a number in ``[0, 1]``.

    Returns:
        The policy (one cached callable per name and value: compiled steps reuse it) or ``None``.

    Raises:
        ValueError: an unknown name or a value out of range, naming the argument.
    """
    if callable(rollout):
        return rollout
    if rollout == "uniform":
        return None
    if rollout == "softmax":
        if isinstance(temperature, bool) or not isinstance(temperature, (int, float)) or not temperature > 0:
            raise ValueError(f"rollout_temperature: expected a number > 0, got {temperature!r}")
        key = ("softmax", float(temperature))
        maker = lambda: F.softmax_policy(float(temperature))
    elif rollout == "greedy":
        if isinstance(epsilon, bool) or not isinstance(epsilon, (int, float)) or not (0.0 <= epsilon <= 1.0):
            raise ValueError(f"rollout_epsilon: expected a number in [0, 1], got {epsilon!r}")
        key = ("greedy", float(epsilon))
        maker = lambda: F.epsilon_greedy_policy(float(epsilon))
    else:
        raise ValueError(f"rollout: expected 'uniform', 'softmax', 'greedy' or a callable, got {rollout!r}")
    if key not in _POLICIES:
        _POLICIES[key] = maker()
    return _POLICIES[key]


_COMPILED: dict = {}


def _compiled(opts: F.SimOptions):
    """``torch.compile`` of one simulation for these static options (compiled once per key)."""
    if opts not in _COMPILED:
        def step(t, ctx, scratch, u, _opts=opts):
            return F.simulate(t, ctx, scratch, u, _opts)

        _COMPILED[opts] = torch.compile(step, dynamic=False, fullgraph=True)
    return _COMPILED[opts]


def prepare_graph(graph: Graph, dtype: torch.dtype | None = None) -> PreparedGraph:
    """Validate ``graph`` once and precompute what :func:`search` needs from it.

    Args:
        graph: the :class:`Graph`.
        dtype: float dtype of the trees it will be searched with (default: torch's default).

    Returns:
        :class:`PreparedGraph`, accepted by :func:`search` wherever a ``Graph`` is.
    """
    check_graph(graph)
    return F.build_prepared_graph(graph, dtype or torch.get_default_dtype())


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
        graph: the graph (for the coverage), or its :class:`PreparedGraph` (validated when it was
            prepared: no check here, which saves the host syncs of a per-iteration call).
        k: ``K >= 1`` candidates.

    Returns:
        ``(paths, cover, valid)``: int64 ``[B, K, H]`` vertex sequences from the root
        (-1 padded, -1 everywhere when invalid), bool ``[B, K, D]`` union of
        ``vertex_cover`` over each path, bool ``[B, K]`` False for padding.
    """
    K = check_int("k", k, minimum=1)
    if isinstance(graph, PreparedGraph):
        graph = graph.graph
        if graph.succ.shape[1] != tree.children.shape[-1]:
            raise ValueError(f"graph.succ: expected A = {tree.children.shape[-1]} actions (the tree's), "
                             f"got {graph.succ.shape[1]}")
    else:
        check_graph(graph, tree.children.shape[-1])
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
    idx = torch.where(pos < m, order, torch.where(pos == m, torch.full_like(order, ROOT_INDEX), torch.full_like(order, NO_NODE)))
    valid = pos <= m
    paths = tree.rollout[torch.arange(B, device=dev)[:, None], idx.clamp(min=0)]
    paths = torch.where(valid[..., None], paths, torch.full_like(paths, NO_VERTEX))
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
    check_graph(graph)
    a, b = paths[..., :-1], paths[..., 1:]
    step = b >= 0
    match = (graph.succ[a.clamp(min=0)] == b[..., None]) & step[..., None] & (a >= 0)[..., None]
    lens = torch.where(match, graph.edge_len[a.clamp(min=0)], torch.full_like(graph.edge_len[a.clamp(min=0)], math.inf))
    seg = lens.min(-1).values
    seg = torch.where(step, seg, torch.zeros_like(seg))
    return seg.sum(-1)
