"""References shared by the staleness tests (not a test module): a plain Dijkstra over a
successor graph, the tiny two-chain world of the never-heard prior, a planner state with
random learned counts and sums, and the staleness curve of one observer, one float at a time."""

from __future__ import annotations

import heapq

import torch


def dijkstra(succ, length, root: int) -> dict:
    """Shortest path lengths from ``root`` over ``succ [V, A]`` (``-1`` = none) with ``length [V, A]``:
    a plain heap Dijkstra, ``{vertex: distance}`` for every reachable vertex."""
    dist = {root: 0.0}
    todo = [(0.0, root)]
    while todo:
        d, v = heapq.heappop(todo)
        if d > dist[v]:
            continue
        for a in range(succ.shape[1]):
            u = int(succ[v, a])
            if u >= 0 and d + float(length[v, a]) < dist.get(u, float("inf")):
                dist[u] = d + float(length[v, a])
                heapq.heappush(todo, (dist[u], u))
    return dist


def tiny_world():
    """Vertices 0-1-2-3 a chain (robots 0 and 1 start at its ends and can both reach vertices 1-2);
    vertices 4-5 another chain (robot 2 alone). One disk per vertex, unit edges, budget 2.

    Returns:
        ``(succ [6, 2], length [6, 2], vertex_cover [6, 6], roots [1, 3], budget [1, 3])``.
    """
    edges = [(0, 1), (1, 2), (2, 3), (4, 5)]
    V, A = 6, 2
    succ = torch.full((V, A), -1, dtype=torch.int64)
    fill = [0] * V
    for u, v in edges:
        for a, b in ((u, v), (v, u)):
            succ[a, fill[a]] = b
            fill[a] += 1
    return (succ, torch.ones(V, A, dtype=torch.float64), torch.eye(V, dtype=torch.bool), torch.tensor([[0, 3, 4]]),
            torch.full((1, 3), 2.0, dtype=torch.float64))


def random_learned_state(pol, views, seed: int, *, unheard=(), n_prior_low: int = 0, sum_s_bin: bool | None = None):
    """``pol.init(views)`` with random learned counts and sums in every field the options read.

    Args:
        pol: a :class:`~torchcomm.staleness.CalibratedPlanner`.
        views: its ``[E, R, ...]`` views.
        seed: the draws' seed (the fields are drawn in one fixed order).
        unheard: ``(i, j)`` pairs marked never heard in every trial (none: ``heard`` as ``init`` left it).
        n_prior_low: the least first-reply count drawn (``n_prior`` in ``[n_prior_low, 3)``).
        sum_s_bin: ``True``: also draw the within-pair curve's weight sums (``curve_fit="pair"``);
            ``False``: set them to ``None``; ``None``: leave them as ``init`` left them.
    """
    g = torch.Generator().manual_seed(seed)
    st = pol.init(views)
    E, R = views.shape[:2]
    B = pol.bins

    def r(*shape, scale=1.0):
        return scale * torch.rand(*shape, generator=g, dtype=torch.float64)

    extra = {}
    if unheard:
        heard = torch.ones(E, R, R, dtype=torch.bool)
        for i, j in unheard:
            heard[:, i, j] = False
        extra["heard"] = heard
    st = st._replace(age=torch.randint(0, 6, (E, R, R), generator=g), **extra,
                     hist_changed=torch.randint(0, 4, (E, R, R, B), generator=g).double(),
                     hist_same=torch.randint(0, 4, (E, R, R, B), generator=g).double(),
                     sum_e2_changed=r(E, R, R, scale=1e-3), sum_z2_same=r(E, R, R, scale=3.0),
                     n_same=torch.randint(0, 4, (E, R, R), generator=g).double(),
                     sum_e2_same=r(E, R, R, scale=1e-4), sum_s2_same=r(E, R, R, scale=1e-4),
                     sum_e2_prior=r(E, R, R, scale=1e-3), sum_m02_prior=r(E, R, R, scale=1e-3),
                     n_prior=torch.randint(n_prior_low, 3, (E, R, R), generator=g).double(),
                     sum_r2_drift=r(E, R, R, scale=1e-5),
                     sum_tau_drift=torch.randint(0, 5, (E, R, R), generator=g).double(),
                     sum_e2_bin=r(E, R, R, B, scale=1e-3))
    if sum_s_bin is not None:
        st = st._replace(sum_s_bin=r(E, R, R, B, scale=3.0) if sum_s_bin else None)
    return st


def curve_loop(st, prior, e: int, i: int, *, bins: int, lam: float, pbar: float = 0.0, pair: bool = False):
    """Observer ``i``'s staleness curve and pair factors in trial ``e``, one float at a time.

    The overall level ``(Σ_jb E_ijb + λ pbar) / (Σ_jb n_ijb + λ)``, each bin shrunk to it with ``λ``
    pseudo-replies, the running maximum over the bins; the pair factors
    ``s_ij = (Σ_b E_ijb + λ M s⁰_ij) / (Σ_b n_ijb g_b + λ M)`` (``M`` the curve's mean, ``s⁰`` the prior's
    share of the observer's mean). ``n`` counts the replies per bin (the pooled curve) or, with ``pair``,
    sums their pair factors (``sum_s_bin``: the within-pair curve).

    Returns:
        ``(curve: list of B floats, s: list of R floats)``.
    """
    R = st.sum_e2_bin.shape[1]
    o = [j for j in range(R) if j != i]
    PE = [sum(float(st.sum_e2_bin[e, i, j, b]) for j in o) for b in range(bins)]
    if pair:
        PN = [sum(float(st.sum_s_bin[e, i, j, b]) for j in o) for b in range(bins)]
    else:
        PN = [sum(float(st.hist_changed[e, i, j, b] + st.hist_same[e, i, j, b]) for j in o) for b in range(bins)]
    overall = (sum(PE) + lam * pbar) / (sum(PN) + lam)
    curve, run = [], 0.0
    for b in range(bins):
        run = max(run, (PE[b] + lam * overall) / (PN[b] + lam))
        curve.append(run)
    M = sum(curve) / bins
    pm = [float(prior[e, i, j]) for j in range(R)]
    mean = sum(pm[j] for j in o) / len(o)
    s = []
    for j in range(R):
        s0 = pm[j] / mean if mean > 0 else 0.0
        n_b = [float(st.hist_changed[e, i, j, b] + st.hist_same[e, i, j, b]) for b in range(bins)]
        den = sum(n_b[b] * curve[b] for b in range(bins)) + lam * M
        num = sum(float(st.sum_e2_bin[e, i, j, b]) for b in range(bins)) + lam * M * s0
        s.append(num / den if den > 0 else s0)
    return curve, s


def views_walks_weights(E: int, R: int = 3, K: int = 2, D: int = 5, W: int = 3, seed: int = 0):
    """Random normalised views ``[E, R, R, K]``, walk covers bool ``[E, R, W, D]`` and disk weights ``[E, D]``."""
    g = torch.Generator().manual_seed(seed)
    views = torch.rand(E, R, R, K, generator=g, dtype=torch.float64) + 0.1
    views = views / views.sum(-1, keepdim=True)
    walks = torch.rand(E, R, W, D, generator=g) < 0.4
    weights = torch.rand(E, D, generator=g, dtype=torch.float64) + 0.05
    return views, walks, weights


def first_fit_planner(weights, walks, *, bins: int, lam: float, **kw):
    """A budget-free :class:`~torchcomm.staleness.CalibratedPlanner` on coverage with the pooled staleness curve,
    the stale never-heard model, the "reach" prior over ``walks`` and (by default) the moment noise fit and the
    first-reply prior fit; ``kw`` adds or overrides keywords."""
    from torchcomm.decmcts import TrialCoverage
    from torchcomm.staleness import CalibratedPlanner

    kw = {"noise_fit": "moment", "prior_fit": "first", **kw}
    return CalibratedPlanner(TrialCoverage(weights), 2, 1e-3, 4, prior_walks=walks, staleness="curve",
                             prior_scale=True, bins=bins, shrink=lam, prior_kind="reach", unheard_model="stale", **kw)
