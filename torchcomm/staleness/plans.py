"""Never-heard plan models closer to what teammates choose (issue #9 deliver 4; ``docs/belief_calibration.md`` §13).

The prior of :mod:`torchcomm.staleness.prior` is ``σ⁰²_ij = E_{x^j ~ Π_j}[(E_{x^i} e_ij(x^i, x^j))²]`` over a
plan set ``Π_j``. For coverage the move is linear in the teammate's cover ``c = c(x^j)``,
``e_ij = Σ_d g_ijd (p_ijd - c_d)``, so the prior needs only the plan set's first two moments:

    σ⁰²_ij = (g_ij · δ_ij)² + g_ij^T C_j g_ij,     δ_ij = p_ij - c̄_j,   C_j = Cov_{Π_j}[c]        ("current", g = a p_ii)
    σ⁰²_ij = (a δ)^T S_i (a δ) + Σ_{d,d'} a_d a_d' S_i,dd' C_j,dd'       (a = a_ij; S_i = E_{Π_i}[c c^T])  ("reach")

Two plan models (:class:`PlanPrior`):

- **every direct path, enumerated** (:func:`direct_path_moments`): one plan per vertex within the
  teammate's budget (the shortest path there), uniformly weighted — exact moments, no sampling; the
  union of its plans is every disk the teammate can reach at all, so ``σ⁰_ij = 0`` exactly iff no plan
  within the budget can touch a disk the observer values (no real plan can move ``E[f^i]`` either);
- **a cover model learned from the replies** (``bins > 0``, :func:`learned_cover_rates`): observer
  ``i`` models a teammate's plan as independent Bernoulli covers, ``P(x^j covers d) = π_i(b(r_jd))`` with
  ``r_jd`` the distance from ``j``'s start to disk ``d`` over ``j``'s budget (:func:`disk_reach_ratio`;
  ``π = 0`` for ``r > 1``: no plan within the budget covers it), ``b`` one of ``B`` equal bins of
  ``[0, 1]`` and ``π_i(b)`` the mean of ``i``'s copies ``p^(i)j_d`` of every *heard* teammate over the
  disks of that bin — the real plans ``i`` has received. The closed form (:func:`bernoulli_prior_m2`):

    σ⁰²_ij = (g · (p_ij - π_ij))² + Σ_d g_d² π_ijd (1 - π_ijd)                                       ("current")
    σ⁰²_ij = (Σ_d a_d π_iid δ_d)² + Σ_d a_d² (v_iid δ_d² + π_iid v_ijd),  δ = p_ij - π_ij, v = π (1 - π)  ("reach")

  An observer that has heard nobody yet uses the enumerated direct paths (the fallback), or, with
  ``PlanPrior.fallback``, the prior of given sampled plans (e.g. §11's 64 direct paths).

``kind = "current_or_reach"`` as in :func:`~torchcomm.staleness.prior.reachable_prior_m2`: "reach" for an
observer row that is 0 under "current". Batched over all pairs ``[E, R, R]``; references in
``tests/test_staleness_plans.py`` (the sampled prior on the same plans, exact enumeration of the covers).

Shape letters (DESIGN §4): ``E`` trials, ``R`` robots, ``K`` candidates, ``D`` disks, ``V`` vertices,
``B`` cover-model bins.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm._checks import check_int
from torchcomm.staleness.prior import PRIOR_KINDS, pair_disk_values, reachable_prior_m2, shortest_paths

__all__ = ["COVER_BINS", "PlanPrior", "direct_path_covers", "direct_path_moments", "disk_reach_ratio", "moment_prior_m2",
           "bernoulli_prior_m2", "learned_cover_rates", "scaled_cover_rates", "plan_prior_m2"]

#: the learned cover model's bins of the reach ratio ``r`` in ``[0, 1]`` (deciles of the budget; fixed before any run)
COVER_BINS = 10


class PlanPrior(NamedTuple):
    """A never-heard plan model of every robot (``E`` may be 1: shared by every trial).

    ``mean [E, R, D]`` and ``cov [E, R, D, D]`` (float64): the plan set's mean cover and covariance;
    ``second [E, R, D, D]``: its second moment ``E[c c^T]``; ``ratio [E, R, D]``: the disk's distance
    from the robot's start over its budget (``inf``: unreachable); ``bins``: ``0`` = the plan set alone,
    ``B >= 1`` = the learned cover model with ``B`` bins (the plan set before any reply); ``fallback``:
    ``None`` or bool ``[E, R, W, D]`` sampled plans whose prior
    (:func:`~torchcomm.staleness.prior.reachable_prior_m2`) the learned model falls back to instead of the
    moments (an observer that has heard nobody decides exactly as with those plans); ``prior_weight``: the
    learned rates as a posterior mean with the direct paths' rates (``mean``) as the prior mean and this many
    plans' worth of pseudo-observations (:func:`learned_cover_rates`; ``0``: the plain mean, as before);
    ``shape``: ``"pooled"`` (one rate per bin for every teammate, :func:`learned_cover_rates`) or ``"scaled"``
    (each teammate's direct-path cover probabilities rescaled per bin to the heard plans' size,
    :func:`scaled_cover_rates`; ``prior_weight`` unused).
    """

    mean: Tensor
    cov: Tensor
    second: Tensor
    ratio: Tensor
    bins: int = 0
    fallback: Tensor | None = None
    prior_weight: float = 0.0
    shape: str = "pooled"


def direct_path_covers(succ: Tensor, edge_len: Tensor, vertex_cover: Tensor, roots: Tensor,
                       budget: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Every direct path of every robot: the shortest path from its start to each vertex within its budget.

    Args:
        succ: int64 ``[V, A]`` successors (``-1`` = none).
        edge_len: ``[V, A]`` positive edge lengths.
        vertex_cover: bool ``[V, D]``.
        roots: int64 ``[E, R]`` start vertices.
        budget: ``[E, R]`` path-length budgets.

    Returns:
        ``(cover bool [E, R, V, D], ok bool [E, R, V], dist [E, R, V])``: the path to vertex ``v``'s
        cover, whether ``v`` is within the budget, and its distance.

    Example:
        >>> succ = torch.tensor([[1], [2], [-1]]); ln = torch.ones(3, 1)
        >>> cov, ok, _ = direct_path_covers(succ, ln, torch.eye(3, dtype=torch.bool), torch.tensor([[0]]),
        ...                                 torch.tensor([[1.0]]))
        >>> ok[0, 0].tolist(), cov[0, 0, 1].tolist()
        ([True, True, False], [True, True, False])
    """
    E, R = roots.shape
    V = succ.shape[0]
    dist, pred = shortest_paths(succ, edge_len, roots.reshape(-1))  # [M, V]
    ok = dist <= budget.reshape(-1, 1).to(dist.dtype)
    v = torch.arange(V, device=succ.device).expand(E * R, V)
    cov = vertex_cover[v].clone()  # [M, V, D]
    for _ in range(V):  # follow every target's predecessors back to the start
        p = pred.gather(1, v)
        if not bool((p >= 0).any()):
            break
        v = torch.where(p >= 0, p, v)
        cov |= vertex_cover[v]
    D = vertex_cover.shape[1]
    return cov.view(E, R, V, D), ok.view(E, R, V), dist.view(E, R, V)


def disk_reach_ratio(vertex_cover: Tensor, dist: Tensor, budget: Tensor) -> Tensor:
    """``[E, R, D]`` float64: ``min_{v covers d} dist[e, r, v] / budget[e, r]`` (``inf`` where no vertex
    within reach covers ``d``; a plan within the budget covers ``d`` only where this is ``<= 1``).

    Args:
        vertex_cover: bool ``[V, D]``.
        dist: ``[E, R, V]`` distances from every robot's start (:func:`direct_path_covers`).
        budget: ``[E, R]``.
    """
    d = dist.double().unsqueeze(-1).masked_fill(~vertex_cover, float("inf"))  # [E, R, V, D]
    return d.amin(-2) / budget.double().unsqueeze(-1)


def direct_path_moments(succ: Tensor, edge_len: Tensor, vertex_cover: Tensor, roots: Tensor, budget: Tensor, *,
                        bins: int = 0) -> PlanPrior:
    """The :class:`PlanPrior` of every direct path (uniform over the vertices within each robot's budget).

    Args:
        succ, edge_len, vertex_cover, roots, budget: as :func:`direct_path_covers`.
        bins: the learned cover model's bins (``0``: the direct paths alone).

    Returns:
        the moments ``[E, R, D(, D)]`` float64 and the reach ratio.
    """
    check_int("bins", bins, minimum=0)
    cov, ok, dist = direct_path_covers(succ, edge_len, vertex_cover, roots, budget)
    c = cov.double() * ok.unsqueeze(-1)
    n = ok.sum(-1).double()[..., None]  # [E, R, 1] (>= 1: the start)
    mean = c.sum(-2) / n
    second = torch.einsum("ervd,ervf->erdf", c, cov.double()) / n.unsqueeze(-1)
    return PlanPrior(mean, second - mean.unsqueeze(-1) * mean.unsqueeze(-2), second,
                     disk_reach_ratio(vertex_cover, dist, budget), int(bins))


def _blank_to_reach(cur: Tensor, reach_fn) -> Tensor:
    """``"current_or_reach"``: the rows of ``cur [E, R, R]`` that are 0 everywhere get ``reach_fn()``."""
    blank = ~(cur > 0).any(-1, keepdim=True)
    return torch.where(blank, reach_fn(), cur) if bool(blank.any()) else cur


def moment_prior_m2(views: Tensor, cover: Tensor, weights: Tensor, mean: Tensor, cov: Tensor, second: Tensor, *,
                    kind: str = "current") -> Tensor:
    """``[E, R, R]`` float64: the prior of :func:`~torchcomm.staleness.prior.reachable_prior_m2` from a plan
    set's moments (module docstring) — equal to it on the plans whose moments these are.

    Args:
        views: ``[E, R, R, K]``; cover: ``[E, R, R, K, D]``; weights: ``[E, D]`` or ``[D]``.
        mean: ``[E or 1, R, D]``; cov, second: ``[E or 1, R, D, D]`` (float64).
        kind: one of :data:`~torchcomm.staleness.prior.PRIOR_KINDS`.
    """
    if kind not in PRIOR_KINDS:
        raise ValueError(f"kind: expected one of {PRIOR_KINDS}, got {kind!r}")
    dt = torch.float64
    E, R = views.shape[:2]
    a, p = pair_disk_values(views.to(dt), cover, weights.to(dt))  # [E, R, R, D]
    mean, cov, second = (x.to(dt).expand(E, *x.shape[1:]) for x in (mean, cov, second))
    off = ~torch.eye(R, dtype=torch.bool, device=views.device)
    delta = p - mean.unsqueeze(1)  # [E, R(i), R(j), D]

    def reach():
        out = torch.empty(E, R, R, dtype=dt, device=views.device)
        for i in range(R):  # one observer at a time: [E, R(j), D, D] slabs
            ad, ai, si = a[:, i] * delta[:, i], a[:, i], second[:, i]  # [E, R(j), D], [E, D, D]
            t1 = torch.einsum("ejd,edf,ejf->ej", ad, si, ad)
            t2 = torch.einsum("ejd,ejdf,ejf->ej", ai, si.unsqueeze(1) * cov, ai)
            out[:, i] = t1 + t2
        return out.clamp_min(0) * off

    if kind == "reach":
        return reach()
    idx = torch.arange(R, device=views.device)
    g = a * p[:, idx, idx].unsqueeze(2)  # [E, R(i), R(j), D]
    m2 = ((g * delta).sum(-1) ** 2 + torch.einsum("eijd,ejdf,eijf->eij", g, cov, g)).clamp_min(0) * off
    return _blank_to_reach(m2, reach) if kind == "current_or_reach" else m2


def bernoulli_prior_m2(views: Tensor, cover: Tensor, weights: Tensor, pi: Tensor, *, kind: str = "current") -> Tensor:
    """``[E, R, R]`` float64: the prior under independent Bernoulli covers (module docstring).

    Args:
        views: ``[E, R, R, K]``; cover: ``[E, R, R, K, D]``; weights: ``[E, D]`` or ``[D]``.
        pi: ``[E, R(i), R(j), D]`` in ``[0, 1]``: observer ``i``'s model of ``j``'s cover probabilities
            (``pi[:, i, i]``: of its own, used by ``"reach"``).
        kind: one of :data:`~torchcomm.staleness.prior.PRIOR_KINDS`.
    """
    if kind not in PRIOR_KINDS:
        raise ValueError(f"kind: expected one of {PRIOR_KINDS}, got {kind!r}")
    dt = torch.float64
    R = views.shape[1]
    a, p = pair_disk_values(views.to(dt), cover, weights.to(dt))
    pi = pi.to(dt)
    v = pi * (1 - pi)
    delta = p - pi
    off = ~torch.eye(R, dtype=torch.bool, device=views.device)
    idx = torch.arange(R, device=views.device)
    own = pi[:, idx, idx].unsqueeze(2)  # [E, R(i), 1, D]

    def reach():
        m = (a * own * delta).sum(-1) ** 2 + (a * a * (own * (1 - own) * delta * delta + own * v)).sum(-1)
        return m.clamp_min(0) * off

    if kind == "reach":
        return reach()
    g = a * p[:, idx, idx].unsqueeze(2)
    m2 = ((g * delta).sum(-1) ** 2 + (g * g * v).sum(-1)).clamp_min(0) * off
    return _blank_to_reach(m2, reach) if kind == "current_or_reach" else m2


def learned_cover_rates(p: Tensor, heard: Tensor, ratio: Tensor, bins: int, *, prior_mean: Tensor | None = None,
                        prior_weight: float = 0.0) -> tuple[Tensor, Tensor]:
    """``(pi [E, R, R, D], fitted [E, R])``: every observer's Bernoulli cover model of every robot.

    ``π_i(b)`` = the mean of ``p[e, i, j, d]`` over the heard teammates ``j ≠ i`` and the disks ``d`` with
    ``r_jd`` in bin ``b`` of ``B`` equal bins of ``[0, 1]`` (a bin without data: the mean over all of
    ``i``'s data); ``pi[e, i, l, d] = π_i(b(r_ld))`` for ``r_ld <= 1``, else 0. ``fitted``: the observer
    has heard some teammate (elsewhere ``pi`` is 0 and unused).

    With ``prior_weight = w > 0`` the rate is a posterior mean: ``w`` plans' worth of pseudo-observations
    at the prior mean ``prior_mean`` (the direct paths' mean cover) join the data — the average teammate
    ``l ≠ i``'s disks of bin ``b`` at ``prior_mean[l, d]``,

        π_i(b) = (S_ib + w/(R-1) Σ_{l≠i} Σ_{d: b(r_ld)=b} μ_ld) / (N_ib + w/(R-1) Σ_{l≠i} |{d: b(r_ld)=b}|),

    with ``S_ib``, ``N_ib`` the sum and count of the heard copies above (one heard teammate ``j`` adds
    ``|{d: b(r_jd)=b}|`` to ``N_ib``: ``w = 1`` weighs the prior as one plan). A bin with few observations
    stays near the direct paths' rate; ``fitted`` is unchanged (real data only).

    Args:
        p: ``[E, R(i), R(j), D]`` observer ``i``'s copy of ``j``'s cover probabilities.
        heard: bool ``[E, R, R]``.
        ratio: ``[E or 1, R, D]`` (:func:`disk_reach_ratio`).
        bins: ``B >= 1``.
        prior_mean: ``[E or 1, R, D]`` the prior mean cover (needed when ``prior_weight > 0``).
        prior_weight: ``w >= 0`` plans' worth (``0``: the plain mean, bit-identical to before).

    Example:
        >>> p = torch.tensor([[[[0.0, 0.0], [1.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]]]])  # i=0 heard j=1 at [1, 1]
        >>> heard = torch.tensor([[[False, True], [False, False]]])
        >>> ratio = torch.tensor([[[0.2, 0.2], [0.2, 0.2]]])
        >>> learned_cover_rates(p, heard, ratio, 1)[0][0, 0, 1].tolist()
        [1.0, 1.0]
        >>> mu = torch.full((1, 2, 2), 0.25)
        >>> learned_cover_rates(p, heard, ratio, 1, prior_mean=mu, prior_weight=1.0)[0][0, 0, 1].tolist()
        [0.625, 0.625]
    """
    check_int("bins", bins, minimum=1)
    if isinstance(prior_weight, bool) or not isinstance(prior_weight, (int, float)) or not prior_weight >= 0 \
            or prior_weight == float("inf"):
        raise ValueError(f"prior_weight: expected a finite number >= 0, got {prior_weight!r}")
    if prior_weight > 0:
        if prior_mean is None:
            raise ValueError("prior_mean: expected a tensor [E or 1, R, D] with prior_weight > 0, got None")
        if prior_mean.dim() != 3 or prior_mean.shape[1:] != p.shape[2:]:
            raise ValueError(f"prior_mean: expected shape [E or 1, {p.shape[2]}, {p.shape[3]}], "
                             f"got {tuple(prior_mean.shape)}")
    E, R = p.shape[:2]
    dt = torch.float64
    ratio = ratio.to(dt).expand(E, *ratio.shape[1:])
    inside = ratio <= 1  # [E, R(j), D]
    b = (ratio.clamp(0, 1) * bins).floor().long().clamp_max(bins - 1)  # [E, R(j), D]
    off = ~torch.eye(R, dtype=torch.bool, device=p.device)
    use = (heard & off).unsqueeze(-1) & inside.unsqueeze(1)  # [E, R(i), R(j), D]
    onehot = torch.nn.functional.one_hot(b, bins).to(dt) * inside.unsqueeze(-1)  # [E, R(j), D, B]
    w = use.to(dt)
    s = torch.einsum("eijd,ejdb->eib", w * p.to(dt), onehot)  # [E, R(i), B]
    n = torch.einsum("eijd,ejdb->eib", w, onehot)
    tot_s, tot_n = s.sum(-1, keepdim=True), n.sum(-1, keepdim=True)
    fitted = tot_n.squeeze(-1) > 0
    if prior_weight > 0:  # w plans' worth at the prior mean: the average teammate l != i's disks of each bin
        mu = prior_mean.to(dt).expand(E, R, -1)  # [E, R(l), D]
        k = prior_weight / max(R - 1, 1)
        oth = off.to(dt).expand(E, R, R)  # [E, R(i), R(l)]
        s = s + k * torch.einsum("eil,eldb->eib", oth, mu.unsqueeze(-1) * onehot)
        n = n + k * torch.einsum("eil,eldb->eib", oth, onehot)
        tot_s, tot_n = s.sum(-1, keepdim=True), n.sum(-1, keepdim=True)
        rate = torch.where(n > 0, s / n.clamp_min(torch.finfo(dt).tiny), tot_s / tot_n.clamp_min(torch.finfo(dt).tiny))
    else:
        rate = torch.where(n > 0, s / n.clamp_min(1), tot_s / tot_n.clamp_min(1))  # [E, R(i), B]
    pi = torch.gather(rate.unsqueeze(2).expand(E, R, R, bins), -1,
                      b.unsqueeze(1).expand(E, R, R, -1))  # [E, R(i), R(l), D]
    return pi * inside.unsqueeze(1), fitted


def scaled_cover_rates(p: Tensor, heard: Tensor, ratio: Tensor, bins: int, mean: Tensor) -> tuple[Tensor, Tensor]:
    """``(pi [E, R, R, D], fitted [E, R])``: the direct paths' cover probabilities of every teammate rescaled,
    per bin, to the size of the plans observer ``i`` has heard (``docs/belief_learned_early.md`` §4).

    ``ρ_i(b) = S_ib / M_ib`` with ``S_ib`` the sum of ``i``'s heard copies ``p[e, i, j, d]`` (``j ≠ i`` heard,
    ``b(r_jd) = b``, ``r_jd <= 1``) and ``M_ib`` the sum of the direct paths' ``mean[e, j, d]`` over the same
    ``(j, d)`` — the ratio estimator of "real cover / direct-path cover" in bin ``b`` (a bin without data: the
    ratio over all of ``i``'s data). ``pi[e, i, l, d] = min(1, mean[e, l, d] ρ_i(b(r_ld)))`` for ``r_ld <= 1``,
    else 0: the teammate's own geometry (which disks lie on the way to many targets) with the learned plan
    size. ``fitted`` as :func:`learned_cover_rates`.

    Args:
        p: ``[E, R(i), R(j), D]``; heard: bool ``[E, R, R]``; ratio: ``[E or 1, R, D]``; bins: ``B >= 1``.
        mean: ``[E or 1, R, D]`` the direct paths' mean cover (``> 0`` wherever ``ratio <= 1``).

    Example:
        >>> p = torch.tensor([[[[0.0, 0.0], [0.6, 0.2]], [[0.0, 0.0], [0.0, 0.0]]]])  # i=0 heard j=1
        >>> heard = torch.tensor([[[False, True], [False, False]]])
        >>> ratio = torch.full((1, 2, 2), 0.2); mu = torch.tensor([[[0.1, 0.1], [0.3, 0.1]]])
        >>> [round(x, 6) for x in scaled_cover_rates(p, heard, ratio, 1, mu)[0][0, 0, 1].tolist()]  # ρ = 0.8 / 0.4
        [0.6, 0.2]
    """
    check_int("bins", bins, minimum=1)
    E, R = p.shape[:2]
    if mean.dim() != 3 or mean.shape[1:] != p.shape[2:]:
        raise ValueError(f"mean: expected shape [E or 1, {p.shape[2]}, {p.shape[3]}], got {tuple(mean.shape)}")
    dt = torch.float64
    ratio = ratio.to(dt).expand(E, *ratio.shape[1:])
    mu = mean.to(dt).expand(E, *mean.shape[1:])
    inside = ratio <= 1
    b = (ratio.clamp(0, 1) * bins).floor().long().clamp_max(bins - 1)
    off = ~torch.eye(R, dtype=torch.bool, device=p.device)
    w = ((heard & off).unsqueeze(-1) & inside.unsqueeze(1)).to(dt)  # [E, R(i), R(j), D]
    onehot = torch.nn.functional.one_hot(b, bins).to(dt) * inside.unsqueeze(-1)  # [E, R(j), D, B]
    s = torch.einsum("eijd,ejdb->eib", w * p.to(dt), onehot)
    m = torch.einsum("eijd,ejdb->eib", w * mu.unsqueeze(1), onehot)
    n = torch.einsum("eijd,ejdb->eib", w, onehot)
    fitted = n.sum(-1) > 0
    tiny = torch.finfo(dt).tiny
    rho = torch.where(m > 0, s / m.clamp_min(tiny), s.sum(-1, keepdim=True) / m.sum(-1, keepdim=True).clamp_min(tiny))
    rl = torch.gather(rho.unsqueeze(2).expand(E, R, R, bins), -1, b.unsqueeze(1).expand(E, R, R, -1))  # [E, R, R(l), D]
    return (mu.unsqueeze(1) * rl).clamp_max(1) * inside.unsqueeze(1), fitted


def plan_prior_m2(prior: PlanPrior, views: Tensor, cover: Tensor, weights: Tensor, heard: Tensor | None = None, *,
                  kind: str = "current") -> Tensor:
    """``[E, R, R]`` float64: the never-heard prior of every pair under ``prior`` (module docstring).

    Args:
        prior: the :class:`PlanPrior`.
        views: ``[E, R, R, K]``; cover: ``[E, R, R, K, D]``; weights: ``[E, D]`` or ``[D]``.
        heard: bool ``[E, R, R]`` (the learned model's data; ``None``: nobody heard).
        kind: one of :data:`~torchcomm.staleness.prior.PRIOR_KINDS`.
    """
    if prior.fallback is not None:
        m2 = reachable_prior_m2(views, cover, weights, prior.fallback, kind=kind)
    else:
        m2 = moment_prior_m2(views, cover, weights, prior.mean, prior.cov, prior.second, kind=kind)
    if prior.bins == 0 or heard is None:
        return m2
    a, p = pair_disk_values(views.double(), cover, weights.double())
    if prior.shape == "scaled":
        pi, fitted = scaled_cover_rates(p, heard, prior.ratio, prior.bins, prior.mean)
    elif prior.shape == "pooled":
        pi, fitted = learned_cover_rates(p, heard, prior.ratio, prior.bins, prior_mean=prior.mean,
                                         prior_weight=prior.prior_weight)
    else:
        raise ValueError(f"prior.shape: expected 'pooled' or 'scaled', got {prior.shape!r}")
    if not bool(fitted.any()):
        return m2
    learned = bernoulli_prior_m2(views, cover, weights, pi, kind=kind)
    return torch.where(fitted.unsqueeze(-1), learned, m2)
