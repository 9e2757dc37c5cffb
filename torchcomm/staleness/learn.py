"""The calibrated belief's learned parts: online estimators fed by the measured replies.

Issue #9 (``docs/belief_calibration.md``). Shape letters (DESIGN §4): ``E`` trials, ``R``
robots, ``K`` candidates, ``D`` reward disks, ``B`` staleness bins. Every estimate is per pair
``(i, j)``, ``[E, R, R]`` float64, shrunk with ``shrink`` (``λ``) pseudo-replies towards
observer ``i``'s pool over its teammates (:func:`pool`; decentralised: ``i`` pools only its own
replies):

- the hazard of a teammate's candidate set changing (:func:`hazard_mle`, interval-censored)
  and the size ``m²`` of a change (:func:`estimates`);
- the staleness curve ``g_i(τ)`` and the pair factors ``s_ij`` (:func:`curve`);
- the noise multiplier ``κ²`` (:func:`estimates`) or the additive drift ``d²`` (:func:`drift`);
- the never-heard prior ``m⁰²`` (:func:`prior_m2`, from :func:`substituted_local` with the prior
  candidates of :func:`random_walk_cover`) and its learned factor ``c_i`` (:func:`prior_factor`);
- the sums they are computed from: :func:`learn` adds one iteration's measured replies,
  :func:`decay` forgets (the field names in :data:`LEARNED`).

The functions take the learned sums as a
:class:`~torchcomm.staleness.planner.CalibratedState` and the hyperparameters as keywords;
:class:`~torchcomm.staleness.planner.CalibratedPlanner` calls them with its own.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

from torchcomm.staleness.measure import Measured, update_stats
from torchcomm.staleness.prior import walk_covers

__all__ = ["substituted_local", "change_probability", "hazard_grid", "hazard_mle", "random_walk_cover", "pool",
           "estimates", "curve", "first_level",
           "drift", "prior_factor", "prior_m2", "LEARNED", "LEARNED_OPTIONAL", "CURVE_FITS", "PRIOR_FITS",
           "check_learning", "decay", "learn"]


# ----------------------------------------------------------------------------- kernels


def substituted_local(objective, views: Tensor, ctx: Sequence[Tensor], fresh_q: Tensor,
                      fresh_ctx: Sequence[Tensor]) -> Tensor:
    """``E_i[f^i]`` under view ``i`` with ``j``'s entry replaced by ``(fresh_q^j, fresh_ctx^j)``,
    for every pair ``(i, j)`` at once.

    Args:
        objective: a deterministic :class:`~torchcomm.objectives.Objective`.
        views: ``[E, R, R, K]`` the observers' views (e.g. their one-step predictions).
        ctx: the views' context, each ``[E, R, R, K, ...]`` (e.g. coverage copies).
        fresh_q: ``[E, R, K]`` the replacement of every robot ``j`` (its own distribution).
        fresh_ctx: each ``[E, R, K, ...]``, the replacement context (its own candidates).

    Returns:
        ``[E, R, R]``: ``out[e, i, j]``. ``j = i`` replaces ``i``'s own entry.

    Example:
        >>> from torchcomm.objectives import Chain
        >>> views = torch.full((1, 3, 3, 3), 1 / 3)
        >>> fresh = torch.eye(3).unsqueeze(0)          # robot j surely picks action j
        >>> out = substituted_local(Chain(3, 3), views, (), fresh, ())
        >>> bool(torch.allclose(out[0, 0, 1], torch.tensor(1 / 3)))  # 1(x^1 = x^0 + 1), x^1 = 1
        True
    """
    E, R = views.shape[0], views.shape[-2]
    eye = torch.eye(R, dtype=torch.bool, device=views.device)  # [R(j), R(l)]

    def sub(copy: Tensor, fresh: Tensor) -> Tensor:
        # copy [E, R(i), R(l), ...], fresh [E, R(l), ...] -> [E, R(i), R(j), R(l), ...]
        rest = copy.shape[3:]
        m = eye.view(1, 1, R, R, *([1] * len(rest)))
        f = fresh.to(copy.dtype) if copy.dtype != torch.bool else fresh
        return torch.where(m, f.unsqueeze(1).unsqueeze(1), copy.unsqueeze(2))

    fctx = []
    for c, f in zip(ctx, fresh_ctx):
        if c.dtype == torch.bool and f.dtype != torch.bool:
            c = c.to(f.dtype)
        fctx.append(sub(c.expand(E, R, R, *c.shape[3:]), f))
    vs = sub(views, fresh_q)  # [E, R(i), R(j), R(l), K]
    loc = objective.kernel_expected_local(vs, *fctx)  # [E, R(i), R(j), R(l)]
    idx = torch.arange(R, device=views.device)
    return loc[:, idx, :, idx].movedim(0, 1)  # l = i


def change_probability(h: Tensor, tau) -> Tensor:
    """``1 - (1 - h)^τ``: probability of at least one change in ``τ`` steps at hazard ``h``."""
    return -torch.expm1(torch.as_tensor(tau, dtype=h.dtype, device=h.device) * torch.log1p(-h))


def hazard_grid(n: int, dtype, device) -> Tensor:
    """``[n]``: the hazards of :func:`hazard_mle`'s search, logit-spaced in ``(1e-4, 1 - 1e-4)``."""
    x = torch.linspace(math.log(1e-4 / (1 - 1e-4)), math.log((1 - 1e-4) / 1e-4), n, dtype=dtype, device=device)
    return torch.sigmoid(x)


def hazard_mle(changed: Tensor, same: Tensor, *, grid: int = 96) -> Tensor:
    """Maximum-likelihood per-step hazard from interval-censored replies (grid search).

    A reply of staleness ``τ`` (bin ``b = τ - 1``) shows whether the set changed at least once
    in its ``τ`` steps; with a constant hazard ``h`` that has probability
    ``1 - (1 - h)^τ``. The log-likelihood
    ``Σ_b C_b log(1 - (1 - h)^{b+1}) + U_b (b + 1) log(1 - h)`` is maximised over a fixed
    logit-spaced grid of ``h`` (batched, deterministic, no iteration count to tune).

    Args:
        changed: ``[..., B]`` (pseudo-)counts of replies that showed a change, per staleness bin.
        same: ``[..., B]`` counts of replies that showed none.
        grid: grid size.

    Returns:
        ``[...]`` hazards in ``(0, 1)``.

    Example:
        >>> hazard_mle(torch.tensor([30.0, 0.0]), torch.tensor([70.0, 0.0])).item()  # doctest: +ELLIPSIS
        0.29...
    """
    B = changed.shape[-1]
    h = hazard_grid(grid, changed.dtype, changed.device)  # [G]
    tau = torch.arange(1, B + 1, dtype=changed.dtype, device=changed.device)  # [B]
    lp_change = torch.log(change_probability(h.unsqueeze(-1), tau).clamp_min(1e-300))  # [G, B]
    lp_same = tau * torch.log1p(-h).unsqueeze(-1)  # [G, B]
    ll = changed.unsqueeze(-2) * lp_change + same.unsqueeze(-2) * lp_same  # [..., G, B]
    best = ll.sum(-1).argmax(-1)
    return h[best]


def random_walk_cover(succ: Tensor, edge_len: Tensor, vertex_cover: Tensor, roots: Tensor, budget: Tensor, *,
                      walks: int, max_depth: int, uniforms: Tensor | None = None,
                      generator: torch.Generator | None = None) -> Tensor:
    """Prior candidates of never-heard teammates: the mean cover of uniform random walks within budget.

    ``p⁰[e, j, d]`` = share of ``walks`` random paths of robot ``j`` (from its start, each step a
    uniformly chosen edge that fits the remaining budget, at most ``max_depth`` edges — the
    rollout policy of the tree search) that visit disk ``d``. It is what the observer can know
    about a teammate's future candidates before hearing from it: where it can go.

    Args:
        succ: int64 ``[V, A]`` successors (``-1`` = none), e.g. a stacked graph's.
        edge_len: ``[V, A]`` edge lengths.
        vertex_cover: bool ``[V, D]``.
        roots: int64 ``[E, R]`` start vertices.
        budget: ``[E, R]`` path-length budgets.
        walks: ``W >= 1`` walks per robot.
        max_depth: edges per walk.
        uniforms: optional ``[max_depth, E, R, W, A]`` numbers in ``[0, 1)`` (the feasible
            action with the largest number is taken); drawn step by step as ``[E*R*W, A]`` with
            ``generator`` when omitted.
        generator: random generator.

    Returns:
        ``[E, R, D]`` probabilities (``budget``'s dtype).
    """
    # one implementation: the mean of the individual walks' covers (the same draws)
    return walk_covers(succ, edge_len, vertex_cover, roots, budget, walks=walks, max_depth=max_depth,
                       uniforms=uniforms, generator=generator).to(budget.dtype).mean(2)


# ----------------------------------------------------------------------------- the estimators, all [E, R, R]


def pool(x: Tensor) -> Tensor:
    """Observer ``i``'s pool over its teammates ``j`` (off-diagonal sum), broadcast back to
    ``x``'s shape ``[E, R, R, ...]``."""
    R = x.shape[1]
    off = ~torch.eye(R, dtype=torch.bool, device=x.device)
    off = off.view(1, R, R, *([1] * (x.dim() - 3)))
    return (x * off).sum(2, keepdim=True).expand_as(x)


def estimates(state, prior_m2: Tensor | None = None, *, shrink: float, noise_fit: str, fit_noise: bool,
              prior_scale: bool):
    """``(kappa2, hazard, m2)``, each ``[E, R, R]`` float64 (the planner's equations).

    ``noise_fit="moment_pool"``: the moment fit with the pair's ``λ`` pseudo-replies weighted by observer
    ``i``'s pooled mean ``σ̃²`` instead of the pair's own, ``κ²_ij = (Σ e² + λ κ²_i· s̄²_i) / (Σ σ̃² + λ s̄²_i)``:
    with the pair's own mean a pair with one reply gets ``κ²_ij = (z̃² + λ κ²_i·) / (1 + λ)``, the mean fit's
    explosion (``z̃² ~ 1e13`` when ``σ̃ ~ 1e-9``); with the pool's it is at most ``κ²_i· + Σ e² / (λ s̄²_i)``."""
    lam = shrink
    n_same, z2 = state.n_same, state.sum_z2_same
    if noise_fit in ("moment", "moment_pool"):  # κ² = Σ e² / Σ σ̃², λ pseudo-replies of the mean σ̃² at κ = 1
        se, ss = state.sum_e2_same, state.sum_s2_same
        pool_n, pool_e, pool_s = pool(n_same), pool(se), pool(ss)
        pool_mean = pool_s / pool_n.clamp_min(1.0)
        k2_pool = torch.where(pool_s > 0, (pool_e + lam * pool_mean) / (pool_s + lam * pool_mean),
                              torch.ones_like(pool_s))
        pair_mean = torch.where(n_same > 0, ss / n_same.clamp_min(1.0), pool_mean)
        if noise_fit == "moment_pool":  # the pair's pseudo-replies at the observer's mean σ̃², not the pair's own:
            pair_mean = pool_mean  # one reply of tiny σ̃ no longer sets κ²_ij = its z̃² (docs/belief_outliers.md)
        kappa2 = torch.where(ss + pair_mean > 0, (se + lam * k2_pool * pair_mean) / (ss + lam * pair_mean), k2_pool)
    else:
        pool_n, pool_z2 = pool(n_same), pool(z2)
        k2_pool = (pool_z2 + lam * 1.0) / (pool_n + lam)
        kappa2 = (z2 + lam * k2_pool) / (n_same + lam)
    if not fit_noise or noise_fit == "drift":
        kappa2 = torch.ones_like(z2)
    hc, hs = state.hist_changed, state.hist_same
    pc, ps = pool(hc), pool(hs)
    pn = (pc + ps).sum(-1, keepdim=True)
    w = lam / pn.clamp_min(1.0)
    prior_b = torch.zeros_like(hc)
    prior_b[..., 0] = 0.5  # Jeffreys-like: half a reply each way at tau = 1
    hazard = hazard_mle(hc + w * pc + prior_b, hs + w * ps + prior_b)
    n_ch = hc.sum(-1)
    if prior_m2 is None:  # shrink towards observer i's pool of changed replies
        pool_e2, pool_nc = pool(state.sum_e2_changed), pool(n_ch)
        m2_0 = pool_e2 / (pool_nc + lam)
    else:  # shrink towards the pair's own prior (scaled by c_i with prior_scale)
        m2_0 = prior_m2 * prior_factor(state, shrink=shrink, prior_scale=prior_scale)
    m2 = (state.sum_e2_changed + lam * m2_0) / (n_ch + lam)
    return kappa2, hazard, m2


def curve(state, prior_m2: Tensor | None = None, *, shrink: float, curve_fit: str = "pooled",
          prior_level: Tensor | None = None) -> tuple:
    """``(g, s)``: observer ``i``'s staleness curve ``g [E, R, R, B]`` (the same for every ``j``)
    and the pair factors ``s [E, R, R]`` (``staleness="curve"``). With ``prior_m2`` the pair
    factors shrink towards the pair's relative prior ``s⁰_ij = m⁰²_ij / mean_{j'≠i} m⁰²_ij'``
    (0 for a teammate that cannot change ``i``'s utility), else towards 1.

    ``curve_fit`` (:data:`CURVE_FITS`): ``"pooled"`` (default) ``g_i(b)`` is the mean ``e²`` of the
    observer's replies in bin ``b``, ``(Σ_j E_ijb + λ ḡ) / (Σ_j n_ijb + λ)``; ``"pair"``: the same with
    every reply weighted by its pair's factor, ``(Σ_j E_ijb + λ ḡ) / (Σ_j S_ijb + λ)`` with ``S_ijb`` the
    sum of ``s_ij`` at the replies (``state.sum_s_bin``, :func:`learn`), the ratio estimator of
    ``e²_ij(τ) = s_ij g_i(τ)``: the growth *within* a pair, not confounded by which pairs the planner
    leaves unasked for long (``docs/belief_horizon.md``). ``ḡ`` the overall ratio; cummax in ``τ``.

    ``prior_level`` (``None``: today's curve, whose ``λ`` pseudo-replies of ``ḡ`` sit at 0): ``[E, R, R]``,
    the variance the never-heard prior gives each pair (the planner's ``c_i σ⁰²_ij``). The overall ratio then
    shrinks towards the observer's mean of it, ``ḡ_i = (Σ_jb E_ijb + λ p̄_i) / (Σ_jb n_ijb + λ)`` with
    ``p̄_i = mean_{j≠i} prior_level_ij``, so before observer ``i`` has measured any reply that feeds the curve
    ``g_i ≡ p̄_i`` and ``s_ij g_i = c_i σ⁰²_ij``: a heard copy keeps the prior's variance instead of a
    staleness term of exactly 0 (``docs/belief_outliers.md``; ``curve_fit="pooled"`` only)."""
    if prior_level is not None and curve_fit != "pooled":
        raise ValueError(f"prior_level: expected None with curve_fit={curve_fit!r} (pooled curve only), got a tensor")
    lam = shrink
    n_b = state.hist_changed + state.hist_same  # [E, R, R, B]
    e_b = state.sum_e2_bin
    w_b = n_b
    if curve_fit == "pair":
        w_b = state.sum_s_bin if getattr(state, "sum_s_bin", None) is not None else torch.zeros_like(e_b)
    pe, pn = pool(e_b), pool(w_b)  # [E, R, R, B]
    if prior_level is None:
        overall = pe.sum(-1, keepdim=True) / (pn.sum(-1, keepdim=True) + lam)
    else:
        pbar = (pool(prior_level.double()) / max(e_b.shape[1] - 1, 1)).unsqueeze(-1)  # [E, R, R, 1]
        overall = (pe.sum(-1, keepdim=True) + lam * pbar) / (pn.sum(-1, keepdim=True) + lam)
    g = (pe + lam * overall) / (pn + lam)
    g = torch.cummax(g, dim=-1).values  # staler is never expected to move less
    M = g.mean(-1)
    if prior_m2 is None:
        s0 = torch.ones_like(M)
    else:
        R = M.shape[-1]
        pm = prior_m2.double()
        mean = pool(pm) / max(R - 1, 1)
        s0 = torch.where(mean > 0, pm / mean.clamp_min(torch.finfo(pm.dtype).tiny), torch.zeros_like(pm))
    denom = (n_b * g).sum(-1) + lam * M
    s = torch.where(denom > 0, (e_b.sum(-1) + lam * M * s0) / denom.clamp_min(torch.finfo(g.dtype).tiny), s0)
    return g, s


def first_level(state, *, shrink: float) -> Tensor:
    """``[E, R, R]`` float64: the level the observer's own first replies showed, shrunk towards 0 with ``λ``
    (the same for every ``j``; :func:`curve`'s ``prior_level`` under the planner's ``curve_prior="first"``).

    ``f_i = Σ_{j≠i} e²_first,ij / (Σ_{j≠i} n_first,ij + λ)``: the mean squared move of the first replies of
    never-heard teammates that observer ``i`` has measured (``sum_e2_prior`` / ``n_prior`` under
    ``prior_fit="first"``), with ``λ`` pseudo-replies at 0 — the form of the curve's own overall ratio
    ``ḡ = Σ E / (Σ n + λ)``, fed by the only replies ``i`` has before its first later one. Before any first
    reply it is 0 (today's curve); it is learned from the replies, with no constant of its own
    (docs/belief_justheard.md).

    Example:
        >>> from types import SimpleNamespace
        >>> z = torch.zeros(1, 2, 2, dtype=torch.float64)
        >>> st = SimpleNamespace(sum_e2_prior=z + torch.tensor([[0.0, 3.0], [0.0, 0.0]]), n_prior=z + torch.tensor([[0.0, 1.0], [0.0, 0.0]]))
        >>> first_level(st, shrink=2.0)[0].tolist()   # observer 0: 3 / (1 + 2); observer 1: nothing heard
        [[1.0, 1.0], [0.0, 0.0]]
    """
    return pool(state.sum_e2_prior.double()) / (pool(state.n_prior.double()) + shrink)


def drift(state, *, shrink: float, noise_fit: str, fit_noise: bool) -> Tensor:
    """``[E, R, R]`` float64: the fitted drift variance per step ``d²`` (0 unless
    ``noise_fit="drift"`` and ``fit_noise``)."""
    if not (fit_noise and noise_fit == "drift"):
        return torch.zeros_like(state.sum_e2_changed)
    lam = shrink
    r2, nt = state.sum_r2_drift, state.sum_tau_drift
    p = pool(r2) / (pool(nt) + lam)
    return (r2 + lam * p) / (nt + lam)


def prior_factor(state, *, shrink: float, prior_scale: bool) -> Tensor:
    """``[E, R, R]`` float64: observer ``i``'s learned factor ``c_i`` on the prior (the same
    for every ``j``; ``1`` without ``prior_scale``)."""
    if not prior_scale:
        return torch.ones_like(state.sum_e2_changed)
    lam = shrink
    a, b, n = pool(state.sum_e2_prior), pool(state.sum_m02_prior), pool(state.n_prior)
    M = b / n.clamp_min(1.0)
    return torch.where(b > 0, (a + lam * M) / (b + lam * M).clamp_min(torch.finfo(b.dtype).tiny), torch.ones_like(b))


def prior_m2(objective, views: Tensor, ctx: Sequence[Tensor], prior_ctx: Sequence[Tensor]) -> Tensor:
    """``[E, R, R]`` float64: ``m⁰²`` of every pair under the views ``[E, R, R, K]`` (0 on the
    diagonal): the squared change of ``E_i[f^i]`` when ``j``'s copy is replaced by a uniform
    ``q`` over its prior candidates ``prior_ctx`` (each ``[E, R, K, ...]``)."""
    E, R, _, K = views.shape
    q = torch.full((E, R, K), 1.0 / K, dtype=views.dtype, device=views.device)
    pc = tuple(p.to(views.dtype) if p.dtype == torch.bool else p for p in prior_ctx)
    sub = substituted_local(objective, views, ctx, q, pc)
    loc = objective.kernel_expected_local(views, *ctx).diagonal(dim1=-2, dim2=-1)  # [E, R]: j at i's copy
    d = (sub - loc.unsqueeze(-1)).double()
    m2 = d * d
    m2 = m2 * (~torch.eye(R, dtype=torch.bool, device=views.device))
    return m2


#: the learned counts and sums that ``forget`` discounts every iteration
LEARNED = ("hist_changed", "hist_same", "sum_e2_changed", "sum_z2_same", "n_same", "sum_e2_same", "sum_s2_same",
           "sum_e2_prior", "sum_m02_prior", "n_prior", "sum_r2_drift", "sum_tau_drift", "sum_e2_bin")


#: learned sums that only some options fill (``None`` otherwise): decayed when present
LEARNED_OPTIONAL = ("sum_s_bin",)

#: the options of the learning side: :func:`curve`'s ``curve_fit`` and :func:`learn`'s ``prior_fit``
CURVE_FITS = ("pooled", "pair")
PRIOR_FITS = ("changed", "first", "first_curve")


def check_learning(prior_fit: str, curve_fit: str) -> tuple[str, str]:
    """``(prior_fit, curve_fit)`` checked against :data:`PRIOR_FITS` / :data:`CURVE_FITS` (``ValueError`` naming the argument)."""
    if prior_fit not in PRIOR_FITS:
        raise ValueError(f"prior_fit: expected one of {PRIOR_FITS}, got {prior_fit!r}")
    if curve_fit not in CURVE_FITS:
        raise ValueError(f"curve_fit: expected one of {CURVE_FITS}, got {curve_fit!r}")
    return prior_fit, curve_fit


def decay(state, forget: float):
    """Every :data:`LEARNED` sum of ``state`` (and every :data:`LEARNED_OPTIONAL` one it has) times ``forget``
    (exponential forgetting)."""
    extra = {k: v * forget for k in LEARNED_OPTIONAL if (v := getattr(state, k, None)) is not None}
    return state._replace(**{k: getattr(state, k) * forget for k in LEARNED}, **extra)


def learn(state, m: Measured, bins: int, *, prior_fit: str = "changed", curve_fit: str = "pooled",
          shrink: float | None = None):
    """Add the measured replies ``m`` to the learned sums and the calibration statistics of
    ``state`` (its ``pending`` holds what the last decision predicted). Pure: a new state.

    ``prior_fit`` (:data:`PRIOR_FITS`): ``"changed"`` (default): the prior factor ``c_i`` learns from every
    changed reply with a positive prior; ``"first"``: from the first replies of never-heard teammates only (the
    replies the prior predicts; ``pending.unheard``), which then feed no other learned sum (the
    staleness curve, the change model and the noise fit learn from the later replies); ``"first_curve"``: as
    ``"first"``, but the first replies also feed the staleness curve's sums (``sum_e2_bin`` and the per-bin
    counts ``hist_changed`` / ``hist_same``) at their true staleness ``τ = age + 1`` — under
    ``unheard_model="stale"`` a never-heard copy is priced by that curve, so its first reply is evidence on
    it; the noise fit and the change size still learn from the later replies only. The calibration
    statistics count every reply either way.

    ``curve_fit="pair"`` (with ``shrink``, the planner's ``λ``): also add, per bin, the pair factor ``s_ij``
    of :func:`curve` (``curve_fit="pair"``, on ``state`` before these replies, with the decision's prior
    ``pending.prior_m2``) of every reply that feeds the curve to ``state.sum_s_bin`` (``None``: from 0);
    ``"pooled"`` (default) leaves ``sum_s_bin`` as it is."""
    st = state
    p = st.pending
    stats = update_stats(st.stats, m.e, p.sigma, m.tau, m.mask, m.tol)
    first = None
    mc = m.mask  # the replies that feed the staleness curve's sums
    if prior_fit in ("first", "first_curve") and p.unheard is not None:
        first = m.mask & p.unheard
        m = m._replace(mask=m.mask & ~first)
        if prior_fit == "first":
            mc = m.mask
    B = bins
    onehot = torch.nn.functional.one_hot((m.tau.clamp(1, B) - 1).long(), B).double()
    e2 = m.e.double() ** 2
    ch = m.changed & m.mask
    same = ~m.changed & m.mask
    chc, samec = m.changed & mc, ~m.changed & mc  # the curve's counts (= ch, same unless "first_curve")
    sref = p.sigma_ref.double()
    pos = same & (sref > 0)
    z2 = torch.where(pos, e2 / torch.where(pos, sref, torch.ones_like(sref)) ** 2, torch.zeros_like(e2))
    zero = torch.zeros_like(e2)
    if p.prior_m2 is not None:  # changed replies with a positive prior: evidence on c_i
        pm = p.prior_m2.double()
        wp = (first if first is not None else ch) & (pm > 0)
        prior_sums = dict(sum_e2_prior=st.sum_e2_prior + torch.where(wp, e2, zero),
                          sum_m02_prior=st.sum_m02_prior + torch.where(wp, pm, zero),
                          n_prior=st.n_prior + wp.double())
    else:
        prior_sums = {}
    if curve_fit == "pair":
        if shrink is None:
            raise ValueError("shrink: expected the planner's λ with curve_fit='pair', got None")
        _, sf = curve(st, p.prior_m2, shrink=shrink, curve_fit="pair")  # [E, R, R] the factors in use
        prev = st.sum_s_bin if getattr(st, "sum_s_bin", None) is not None else torch.zeros_like(st.sum_e2_bin)
        prior_sums["sum_s_bin"] = prev + onehot * torch.where(mc, sf, zero).unsqueeze(-1)
    return st._replace(stats=stats, hist_changed=st.hist_changed + onehot * chc.double().unsqueeze(-1),
                       hist_same=st.hist_same + onehot * samec.double().unsqueeze(-1),
                       sum_e2_changed=st.sum_e2_changed + torch.where(ch, e2, zero),
                       sum_z2_same=st.sum_z2_same + z2, n_same=st.n_same + pos.double(),
                       sum_e2_same=st.sum_e2_same + torch.where(pos, e2, zero),
                       sum_s2_same=st.sum_s2_same + torch.where(pos, sref * sref, zero),
                       sum_r2_drift=st.sum_r2_drift + torch.where(same, (e2 - sref * sref).clamp_min(0.0), zero),
                       sum_tau_drift=st.sum_tau_drift + torch.where(same, m.tau.double(), zero),
                       sum_e2_bin=st.sum_e2_bin + onehot * torch.where(mc, e2, zero).unsqueeze(-1), **prior_sums)
