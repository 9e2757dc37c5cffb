"""The never-heard prior from reachable plans (issue #9, deliver 4; ``docs/belief_calibration.md`` §11).

Before observer ``i`` ever hears from teammate ``j``, it still knows the world (the shared map),
``j``'s start and ``j``'s budget — so it knows which plans ``j`` *could* choose. The prior
variance of ``i``'s utility is how much ``i``'s utility varies over those plans:

    e_ij(x^i, x^j) = f^i(x^i | j <- x^j) - f^i(x^i | j <- copy)               (a move the reply could bring)
    σ⁰²_ij = E_{x^j ~ Π_j} E_{x^i ~ Π_i} [ e_ij(x^i, x^j)² ]                  (``kind = "reach"``)
    σ⁰²_ij = E_{x^j ~ Π_j} [ (E_{x^i ~ q^i} e_ij(x^i, x^j))² ]                (``kind = "current"``)

with ``Π_j`` the empirical distribution of ``W`` random walks of ``j`` from its start within its
budget (:func:`walk_covers`, the tree search's rollout policy) and, for ``"reach"``, ``Π_i`` the
same of the observer (what ``i`` itself could plan, whatever its current candidates are);
``"current"`` evaluates ``i``'s utility at its current candidates and ``q^i`` instead. For
coverage (``f^i(x^i) = Σ_d w_d [x^i covers d] Π_{l≠i} (1 - p^l_d)``) the move is linear:

    e_ij(x^i, x^j) = Σ_d a_ijd c_d(x^i) (p^(i)j_d - c_d(x^j)),    a_ijd = w_d Π_{l ∉ {i, j}} (1 - p^(i)l_d)

(``p^(i)l`` the probability that ``i``'s copy of ``l`` covers ``d``; products without division).
A teammate whose walks reach no disk that the observer's walks reach gets ``σ⁰ = 0`` exactly
(every term is a product with an exact zero); one that overlaps gets ``σ⁰ > 0`` wherever a shared
disk still has value. Batched over all pairs ``[E, R, R]``; the per-pair loop reference is in
``tests/test_staleness_prior.py``.

Shape letters (DESIGN §4): ``E`` trials, ``R`` robots, ``K`` candidates, ``D`` disks, ``W`` walks.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm._checks import check_int
from torchcomm.functional.objectives import coverage_probabilities, exclusive_prod

__all__ = ["PRIOR_KINDS", "PRIOR_PLANS", "walk_covers", "shortest_paths", "target_path_covers", "solo_plan_covers", "pair_disk_values",
           "reachable_prior_m2"]

#: the observer side of :func:`reachable_prior_m2`
PRIOR_KINDS = ("reach", "current", "current_or_reach")
#: the reachable plans ``Π_j``: random walks (:func:`walk_covers`) or direct paths to reachable targets
#: (:func:`target_path_covers`) or best solo plans under random views (:func:`solo_plan_covers`); §13 (the
#: moments of :mod:`torchcomm.staleness.plans`): every direct path enumerated, or the learned cover model (falling
#: back to every direct path, or with ``"learned_paths"`` to the sampled ``"paths"``)
PRIOR_PLANS = ("walks", "paths", "solo", "all_paths", "learned", "learned_paths", "learned_prior", "learned_scaled")


def walk_covers(succ: Tensor, edge_len: Tensor, vertex_cover: Tensor, roots: Tensor, budget: Tensor, *,
                walks: int, max_depth: int, uniforms: Tensor | None = None,
                generator: torch.Generator | None = None) -> Tensor:
    """The covers of ``W`` uniform random walks of every robot within its budget.

    Walk ``w`` of robot ``j`` starts at ``roots[e, j]``; each step takes a uniformly chosen edge
    that fits the remaining budget (at most ``max_depth`` edges; the tree search's rollout
    policy). :func:`torchcomm.staleness.random_walk_cover` is the mean of these over ``W``
    (the same draws for the same ``uniforms`` / generator state).

    Args:
        succ: int64 ``[V, A]`` successors (``-1`` = none).
        edge_len: ``[V, A]`` edge lengths.
        vertex_cover: bool ``[V, D]``.
        roots: int64 ``[E, R]`` start vertices.
        budget: ``[E, R]`` path-length budgets.
        walks: ``W >= 1``.
        max_depth: edges per walk.
        uniforms: optional ``[max_depth, E, R, W, A]`` numbers in ``[0, 1)`` (the feasible
            action with the largest number is taken); drawn step by step as ``[E*R*W, A]`` with
            ``generator`` when omitted.
        generator: random generator.

    Returns:
        bool ``[E, R, W, D]``.

    Example:
        >>> succ = torch.tensor([[1], [-1]]); ln = torch.ones(2, 1)
        >>> vc = torch.tensor([[True, False], [False, True]])
        >>> walk_covers(succ, ln, vc, torch.tensor([[0]]), torch.tensor([[5.0]]), walks=2, max_depth=3)[0, 0]
        tensor([[True, True],
                [True, True]])
    """
    check_int("walks", walks, minimum=1)
    check_int("max_depth", max_depth, minimum=0)
    E, R = roots.shape
    A = succ.shape[1]
    if uniforms is not None and uniforms.shape != (max_depth, E, R, walks, A):
        raise ValueError(f"uniforms: expected shape {(max_depth, E, R, walks, A)}, got {tuple(uniforms.shape)}")
    v = roots.unsqueeze(-1).expand(E, R, walks).reshape(-1)
    b = budget.to(edge_len.dtype).unsqueeze(-1).expand(E, R, walks).reshape(-1).clone()
    cov = vertex_cover[v].clone()
    for s in range(max_depth):
        nxt, ln = succ[v], edge_len[v]  # [M, A]
        ok = (nxt >= 0) & (ln <= b[:, None])
        u = (torch.rand(ok.shape, generator=generator, device=succ.device) if uniforms is None
             else uniforms[s].reshape(-1, A))  # drawn step by step: [E*R*W, A]
        a = u.masked_fill(~ok, -1.0).argmax(-1, keepdim=True)
        can = ok.any(-1)
        b = torch.where(can, b - ln.gather(1, a).squeeze(1), b)
        v = torch.where(can, nxt.gather(1, a).squeeze(1), v)
        cov |= vertex_cover[v]
    return cov.view(E, R, walks, -1)


def shortest_paths(succ: Tensor, edge_len: Tensor, roots: Tensor) -> tuple[Tensor, Tensor]:
    """``(dist [M, V], pred [M, V])``: shortest path lengths from every root and each vertex's predecessor.

    Batched Bellman–Ford over the distinct roots (until no distance improves), ties broken towards the
    largest predecessor index; ``pred = -1`` at the root and at unreachable vertices.

    Args:
        succ: int64 ``[V, A]`` successors (``-1`` = none).
        edge_len: ``[V, A]`` positive edge lengths.
        roots: int64 ``[M]`` start vertices.

    Returns:
        the pair (``dist`` in ``edge_len``'s dtype, ``inf`` where unreachable; ``pred`` int64).

    Example:
        >>> succ = torch.tensor([[1], [2], [-1]]); ln = torch.ones(3, 1)
        >>> shortest_paths(succ, ln, torch.tensor([0]))
        (tensor([[0., 1., 2.]]), tensor([[-1,  0,  1]]))
    """
    V, A = succ.shape
    dt = edge_len.dtype
    inf = torch.tensor(float("inf"), dtype=dt, device=succ.device)
    uroots, inv = torch.unique(roots.reshape(-1), return_inverse=True)  # distances depend on the start only
    U = uroots.shape[0]
    valid = succ >= 0
    tgt = succ.clamp_min(0).reshape(1, V * A).expand(U, V * A)
    src = torch.arange(V, device=succ.device).view(1, V, 1).expand(U, V, A).reshape(U, V * A)
    dist = torch.full((U, V), float("inf"), dtype=dt, device=succ.device)
    dist[torch.arange(U, device=succ.device), uroots] = 0
    pred = torch.full((U, V), -1, dtype=torch.int64, device=succ.device)
    for _ in range(V):  # Bellman-Ford: at most V - 1 rounds improve
        cand = torch.where(valid, dist.unsqueeze(-1) + edge_len, inf).reshape(U, V * A)
        new = dist.scatter_reduce(1, tgt, cand, "amin")
        better = new < dist
        if not bool(better.any()):
            break
        hit = (cand == new.gather(1, tgt)) & valid.reshape(1, V * A) & better.gather(1, tgt)
        p_new = torch.full_like(pred, -1).scatter_reduce(1, tgt, torch.where(hit, src, -1), "amax")
        pred = torch.where(better, p_new, pred)
        dist = new
    return dist[inv], pred[inv]


def target_path_covers(succ: Tensor, edge_len: Tensor, vertex_cover: Tensor, roots: Tensor, budget: Tensor, *,
                       walks: int, generator: torch.Generator | None = None) -> Tensor:
    """The covers of ``W`` direct paths of every robot: a shortest path from its start to a target
    drawn uniformly among the vertices it can reach within its budget.

    A budget-limited plan goes somewhere and back is not needed: every vertex within the budget is
    the end of some plan, and the shortest path there is the plan that reaches it with the least
    budget. Unlike random walks (which diffuse around the start), these plans reach as far as the
    budget allows. Shortest paths by batched Bellman–Ford over all robots (until no distance
    improves), ties broken towards the largest predecessor index; targets with replacement.

    Args:
        succ: int64 ``[V, A]`` successors (``-1`` = none).
        edge_len: ``[V, A]`` positive edge lengths.
        vertex_cover: bool ``[V, D]``.
        roots: int64 ``[E, R]`` start vertices.
        budget: ``[E, R]`` path-length budgets.
        walks: ``W >= 1`` paths per robot.
        generator: random generator (the targets).

    Returns:
        bool ``[E, R, W, D]``.

    Example:
        >>> succ = torch.tensor([[1], [2], [-1]]); ln = torch.ones(3, 1)
        >>> vc = torch.eye(3, dtype=torch.bool)
        >>> target_path_covers(succ, ln, vc, torch.tensor([[0]]), torch.tensor([[1.0]]), walks=1,
        ...                    generator=torch.Generator().manual_seed(0)).shape
        torch.Size([1, 1, 1, 3])
    """
    check_int("walks", walks, minimum=1)
    E, R = roots.shape
    V = succ.shape[0]
    M = E * R
    dt = edge_len.dtype
    dist, pred = shortest_paths(succ, edge_len, roots.reshape(-1))  # [M, V] per robot row
    ok = dist <= budget.reshape(M, 1).to(dt)  # [M, V] reachable within the budget (the start included)
    v = torch.multinomial(ok.to(dt), walks, replacement=True, generator=generator)  # [M, W]
    cov = vertex_cover[v].clone()  # [M, W, D]
    for _ in range(V):  # follow the predecessors back to the start
        p = pred.gather(1, v)
        if not bool((p >= 0).any()):
            break
        v = torch.where(p >= 0, p, v)
        cov |= vertex_cover[v]
    return cov.view(E, R, walks, -1)


def solo_plan_covers(graph, roots: Tensor, budget: Tensor, weights: Tensor, *, walks: int, beam_width: int,
                     max_depth: int, generator: torch.Generator | None = None) -> Tensor:
    """The covers of ``W`` best solo plans of every robot, each under a random view of what the others take.

    A teammate plans its best path against its own copies of the others, which the observer does not
    know: plan ``w`` of robot ``j`` is its best path (the centralised beam search,
    :func:`torchcomm.centralised.best_paths`) under the weights ``w_d m_wd`` with ``m_wd`` a fair coin per
    disk (a random half of the disks taken by others: no information either way). Trials with the same
    starts, budgets and weights (the paper protocol) share one draw.

    Args:
        graph: the :class:`~torchcomm.mcts.Graph` (``succ [V, A]``, ``edge_len [V, A]``, ``vertex_cover [V, D]``).
        roots: int64 ``[E, R]`` start vertices.
        budget: ``[E, R]`` path-length budgets.
        weights: ``[E, D]`` disk weights.
        walks: ``W >= 1`` plans per robot.
        beam_width: the beam search's width.
        max_depth: max edges per plan.
        generator: random generator (the coins).

    Returns:
        bool ``[E, R, W, D]``.
    """
    from torchcomm.functional import centralised as FC  # a planner reaches the beam search through the kernels

    check_int("walks", walks, minimum=1)
    check_int("beam_width", beam_width, minimum=1)
    check_int("max_depth", max_depth, minimum=1)
    E, R = roots.shape
    succ, edge_len, vc = graph
    D = vc.shape[1]
    same = bool((roots == roots[:1]).all() and (budget == budget[:1]).all() and (weights == weights[:1]).all())
    Eu = 1 if same else E
    coins = torch.rand(Eu, R, walks, D, generator=generator, device=weights.device) < 0.5
    vw = weights[:Eu, None, None, :].to(edge_len.dtype) * coins  # [Eu, R, W, D]
    rt = roots[:Eu, :, None].expand(Eu, R, walks).reshape(-1)
    bd = budget[:Eu, :, None].expand(Eu, R, walks).reshape(-1).to(edge_len.dtype)
    bg = FC.beam_graph(succ, edge_len, vc, bd.dtype)
    paths, _ = FC.chunked_beam_search(bg, rt, bd, vw.reshape(-1, D), beam_width=beam_width,
                                      max_depth=max_depth)  # [B, H]
    ok = paths >= 0
    cov = (vc[paths.clamp_min(0)] & ok.unsqueeze(-1)).any(1)  # [B, D]
    return cov.view(Eu, R, walks, D).expand(E, R, walks, D)


def pair_disk_values(views: Tensor, cover: Tensor, weights: Tensor) -> tuple[Tensor, Tensor]:
    """``(a [E, R, R, D], p [E, R, R, D])`` of coverage under the observers' views.

    ``a[e, i, j, d] = w_d Π_{l ∉ {i, j}} (1 - p[e, i, l, d])``: the value to ``i`` of covering
    ``d`` if neither ``j`` nor anyone else but ``i`` does (products without division);
    ``p[e, i, l, d] = Σ_k views[e, i, l, k] cover[e, i, l, k, d]``: ``i``'s copy of ``l``'s
    probability to cover ``d``.

    Args:
        views: ``[E, R, R, K]``.
        cover: ``[E, R, R, K, D]`` (bool or in ``[0, 1]``; a cover shared by the observers may be
            an expanded ``[E, 1, R, K, D]``).
        weights: ``[E, D]`` (or ``[D]``) disk weights.

    Returns:
        the pair.
    """
    R = views.shape[-2]
    p = coverage_probabilities(views, cover)  # [E, R(i), R(l), D]
    eye = torch.eye(R, dtype=torch.bool, device=views.device).unsqueeze(-1)  # [R(i), R(l), 1]
    miss = torch.where(eye, torch.ones_like(p), 1 - p)  # i's own factor left out
    w = weights if weights.dim() == 1 else weights.view(weights.shape[0], 1, 1, weights.shape[-1])
    return w * exclusive_prod(miss, -2), p


def reachable_prior_m2(views: Tensor, cover: Tensor, weights: Tensor, walks: Tensor, *,
                       kind: str = "reach") -> Tensor:
    """``[E, R, R]`` float64: the never-heard prior ``σ⁰²`` of every pair (0 on the diagonal).

    The mean squared move of observer ``i``'s utility if ``j``'s copy were replaced by one of
    ``j``'s reachable plans (module docstring):

    - ``kind = "reach"``: ``mean_{w', w} (Σ_d a_ijd c^i_{w'd} (p_ijd - c^j_{wd}))²`` over all
      ``W × W`` pairs of a walk of ``i`` and a walk of ``j``;
    - ``kind = "current"``: ``mean_w (Σ_d a_ijd p_iid (p_ijd - c^j_{wd}))²`` (``i`` at its current
      candidates and ``q^i``);
    - ``kind = "current_or_reach"``: ``"current"``, except for an observer whose current candidates no
      teammate's reachable plan can move (its whole row 0, e.g. candidates that are still its start):
      its next candidates are unknown, so that row is ``"reach"`` (isolated pairs stay exactly 0).

    Args:
        views: ``[E, R, R, K]`` the observers' views.
        cover: ``[E, R, R, K, D]`` the copies' candidates (the views' context).
        weights: ``[E, D]`` or ``[D]`` disk weights (as the objective uses them, e.g. normalised).
        walks: ``[E, R, W, D]`` bool or in ``[0, 1]``: every robot's reachable plans (:func:`walk_covers`).
        kind: one of :data:`PRIOR_KINDS`.

    Returns:
        ``[E, R, R]`` float64.

    Example:
        >>> views = torch.ones(1, 2, 2, 1)                  # one candidate each: stay at the start
        >>> cover = torch.tensor([[True, False, False], [False, False, True]]).view(1, 1, 2, 1, 3).expand(1, 2, 2, 1, 3)
        >>> walks = torch.tensor([[[True, True, False]], [[False, True, True]]]).view(1, 2, 1, 3)
        >>> reachable_prior_m2(views, cover, torch.ones(3) / 3, walks)[0]  # both can reach disk 1
        tensor([[0.0000, 0.1111],
                [0.1111, 0.0000]], dtype=torch.float64)
    """
    if kind not in PRIOR_KINDS:
        raise ValueError(f"kind: expected one of {PRIOR_KINDS}, got {kind!r}")
    dt = torch.float64
    a, p = pair_disk_values(views.to(dt), cover, weights.to(dt))  # [E, R, R, D]
    c = walks.to(dt)  # [E, R(j), W, D]
    R = views.shape[-2]
    idx = torch.arange(R, device=views.device)
    # e = Σ_d g_d (p_ijd - c^j_wd) = (g · p_ij) - (g · c^j_w): two contractions, no [.., W, D] difference tensor
    off = ~torch.eye(R, dtype=torch.bool, device=views.device)
    if kind == "reach":
        return _reach_m2(a, p, c) * off
    g = a * p[:, idx, idx].unsqueeze(2)  # [E, R(i), R(j), D]: i at its own q and candidates
    e = (g * p).sum(-1, keepdim=True) - torch.einsum("eijd,ejwd->eijw", g, c)  # [E, R, R, W]
    m2 = (e * e).mean(-1) * off
    if kind == "current_or_reach":
        blank = ~(m2 > 0).any(-1, keepdim=True)  # [E, R(i), 1]: nobody can move i's current utility
        if bool(blank.any()):
            m2 = torch.where(blank, _reach_m2(a, p, c) * off, m2)
    return m2


def _reach_m2(a: Tensor, p: Tensor, c: Tensor) -> Tensor:
    """``[E, R, R]``: ``mean_{w', w} (Σ_d a_ijd c^i_{w'd} (p_ijd - c^j_{wd}))²`` (``"reach"``)."""
    R = a.shape[1]
    ap = torch.einsum("eiwd,eijd->eijw", c, a * p)  # [E, R(i), R(j), W(i)]
    m2 = torch.empty(a.shape[:-1], dtype=a.dtype, device=a.device)
    for i in range(R):  # one observer at a time: [E, R(j), W, D] slabs, not [E, R, R, W, D]
        g = a[:, i].unsqueeze(-2) * c[:, i].unsqueeze(1)  # [E, R(j), W(i), D]: i at its own walk w'
        e = ap[:, i].unsqueeze(-1) - torch.matmul(g, c.transpose(-1, -2))  # [E, R(j), W(i), W(j)]
        m2[:, i] = (e * e).mean((-1, -2))
    return m2
