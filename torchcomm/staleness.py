"""What makes a copy stale: calibration of ``σ`` at delivered replies, and a belief that models it.

Issue #9, DESIGN §6 "Calibration is the belief's test". Shape letters (DESIGN §4): ``E`` trials
(any leading batch ``...``), ``R`` robots, ``K`` candidates, ``P`` particles, ``T`` horizon,
``D`` reward disks, ``B`` staleness bins.

**Calibration.** When robot ``j``'s reply reaches robot ``i`` (in use at step ``n + 1``), the
planner's decision at step ``n`` had predicted ``q^j(n+1)`` (the noiseless prediction, the first
step of the table's prediction) and assigned the node "no reply, one more step" the
uncertainty ``σ = sigma[i, j, 0, 1]``. The realised move is::

    e_ij = E_i[f^i | j <- (fresh q^j, fresh X̂^j)] - E_i[f^i | j <- (predicted q^j, old X̂^j)]

with every other robot (``i`` included) at ``i``'s noiseless one-step prediction — exactly the
quantity whose spread ``σ`` models. A calibrated belief has ``z = e / σ`` of unit spread and
about 68% of the replies with ``|e| <= σ``. :class:`CalibrationStats` accumulates, per pair and
per staleness ``τ`` of the reply (iterations since the copy in use was fresh, ``1..B``, the last
bin is ``>= B``), the counts a report needs; :func:`calibration_summary` reduces them.

- :class:`MeasuredPolicy` wraps any planned policy (``BeliefPlanner``, ``FirstContact(...)``)
  and measures it without changing a single decision or random draw.
- :class:`CalibratedPlanner` is the belief of issue #9 (``docs/belief_calibration.md``):
  today's particle table plus (1) a learned hazard of the teammate's candidate set changing and
  the squared utility change a change brings, folded into every DAG node; (2) the noise scale
  fitted online per pair from the observed ``z``; (3) a prior for never-heard teammates from how
  much their reachable candidates could change the observer's utility (no first-contact rule).

The measurement happens lazily at the next :meth:`decide`, because the fresh candidates (the
objective context) reach a policy only there (``observe`` is given the views, not the copies).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import torch
from torch import Tensor

from torchcomm._checks import check_int, check_positive, check_tensor
from torchcomm.belief import point_belief, predict, uncertainty_table
from torchcomm.comm import CommPolicy
from torchcomm.schedule import plan

__all__ = [
    "TAU_BINS",
    "CalibrationStats",
    "init_stats",
    "update_stats",
    "calibration_summary",
    "calibration_record",
    "merge_calibration_records",
    "plot_calibration",
    "substituted_local",
    "set_changed",
    "hazard_mle",
    "change_probability",
    "MeasuredPolicy",
    "CalibratedPlanner",
    "CalibratedState",
    "MemoDecision",
    "random_walk_cover",
]

#: Default number of staleness bins ``B`` (replies staler than ``B`` iterations share the last).
TAU_BINS = 12


class CalibrationStats(NamedTuple):
    """Sufficient statistics of ``z = e / σ`` at delivered replies, per pair and staleness bin."""

    n: Tensor  # [..., R, R, B]  replies measured
    n_pos: Tensor  # [..., R, R, B]  of which sigma > 0
    sum_z: Tensor  # [..., R, R, B]  sum of e / sigma over sigma > 0
    sum_z2: Tensor  # [..., R, R, B]  sum of (e / sigma)^2 over sigma > 0
    covered: Tensor  # [..., R, R, B]  replies with |e| <= sigma (sigma = 0 counts only when e = 0)
    zero_surprise: Tensor  # [..., R, R, B]  sigma = 0 but e != 0
    sum_e2: Tensor  # [..., R, R, B]  sum of e^2
    sum_s2: Tensor  # [..., R, R, B]  sum of sigma^2


def init_stats(shape: Sequence[int], bins: int = TAU_BINS, *, dtype=torch.float64, device=None) -> CalibrationStats:
    """Empty statistics for a batch of pairs ``shape = (..., R, R)`` with ``B = bins``."""
    check_int("bins", bins, minimum=1)
    z = torch.zeros((*shape, bins), dtype=dtype, device=device)
    return CalibrationStats(*(z.clone() for _ in CalibrationStats._fields))


def _tol(a: Tensor, b: Tensor) -> Tensor:
    # |e| below this is rounding, not a move: both terms are sums of O(K D) products
    return 256 * torch.finfo(a.dtype).eps * (a.abs() + b.abs() + torch.finfo(a.dtype).tiny)


def update_stats(stats: CalibrationStats, e: Tensor, sigma: Tensor, tau: Tensor, mask: Tensor,
                 tol: Tensor | None = None) -> CalibrationStats:
    """Add the replies ``mask`` to ``stats`` (pure: returns new statistics).

    Args:
        stats: statistics with fields ``[..., R, R, B]``.
        e: ``[..., R, R]`` realised moves.
        sigma: ``[..., R, R]`` the σ the last table assigned to the reply's step without a reply.
        tau: int ``[..., R, R]`` staleness of each reply (``>= 1``; clamped into the ``B`` bins).
        mask: bool ``[..., R, R]`` which entries are replies to count.
        tol: ``[..., R, R]`` ``|e| <= tol`` counts as ``e = 0`` (default: exact zero).

    Returns:
        the updated :class:`CalibrationStats`.
    """
    B = stats.n.shape[-1]
    dt = stats.n.dtype
    onehot = torch.nn.functional.one_hot((tau.clamp(1, B) - 1).long(), B).to(dt) * mask.unsqueeze(-1).to(dt)
    e, sigma = e.to(dt), sigma.to(dt)
    zero_e = e.abs() <= (0.0 if tol is None else tol.to(dt))
    pos = sigma > 0
    z = torch.where(pos, e / torch.where(pos, sigma, torch.ones_like(sigma)), torch.zeros_like(e))
    cov = torch.where(pos, e.abs() <= sigma, zero_e)

    def add(acc, x):
        return acc + onehot * x.to(dt).unsqueeze(-1)

    return CalibrationStats(n=stats.n + onehot, n_pos=add(stats.n_pos, pos), sum_z=add(stats.sum_z, z),
                            sum_z2=add(stats.sum_z2, z * z), covered=add(stats.covered, cov),
                            zero_surprise=add(stats.zero_surprise, ~pos & ~zero_e), sum_e2=add(stats.sum_e2, e * e),
                            sum_s2=add(stats.sum_s2, sigma * sigma))


def _summ(n, n_pos, sum_z, sum_z2, covered, zero_surprise, sum_e2, sum_s2) -> dict:
    n, n_pos = float(n), float(n_pos)
    out = {"n": int(round(n)), "n_sigma_positive": int(round(n_pos))}
    if n_pos > 0:
        m = float(sum_z) / n_pos
        m2 = float(sum_z2) / n_pos
        out.update(z_mean=m, z_rms=math.sqrt(m2), z_std=math.sqrt(max(m2 - m * m, 0.0)))
    else:
        out.update(z_mean=None, z_rms=None, z_std=None)
    if n > 0:
        out.update(coverage_1sigma=float(covered) / n, share_sigma0_e_nonzero=float(zero_surprise) / n,
                   share_sigma0=1.0 - n_pos / n, rms_e=math.sqrt(float(sum_e2) / n), rms_sigma=math.sqrt(float(sum_s2) / n))
    else:
        out.update(coverage_1sigma=None, share_sigma0_e_nonzero=None, share_sigma0=None, rms_e=None, rms_sigma=None)
    return out


def calibration_summary(stats: CalibrationStats, select: Tensor | None = None) -> dict:
    """Reduce statistics to the report: totals and ``by_tau``.

    Args:
        stats: fields ``[..., R, R, B]``.
        select: optional bool mask broadcastable to ``[..., R, R]`` (e.g. the trials of one θ).

    Returns:
        ``{"n", "n_sigma_positive", "z_mean", "z_rms", "z_std", "coverage_1sigma",
        "share_sigma0", "share_sigma0_e_nonzero", "rms_e", "rms_sigma", "by_tau": [{"tau", ...}]}``
        (``z_*`` over the replies with ``σ > 0``; ``None`` where there is nothing to average).
    """
    fields = []
    for f in stats:
        x = f.detach().double().cpu()
        if select is not None:
            x = x * select.detach().cpu().to(x.dtype).unsqueeze(-1)
        fields.append(x.reshape(-1, x.shape[-1]).sum(0))  # [B]
    out = _summ(*(f.sum() for f in fields))
    B = fields[0].shape[0]
    out["by_tau"] = [dict(tau=b + 1, last_bin_open=(b == B - 1), **_summ(*(f[b] for f in fields))) for b in range(B)
                     if float(fields[0][b]) > 0]
    return out


def calibration_record(stats: CalibrationStats, select: Tensor | None = None) -> dict:
    """:func:`calibration_summary` plus the summed statistics per staleness bin (``"sums"``), so
    that records of disjoint trial sets merge exactly (:func:`merge_calibration_records`).

    Args:
        stats: fields ``[..., R, R, B]``.
        select: optional bool mask broadcastable to ``[..., R, R]``.

    Returns:
        the summary dict with ``"sums": {field: [B floats]}`` added (JSON-ready).
    """
    sums = {}
    for name, f in zip(CalibrationStats._fields, stats):
        x = f.detach().double().cpu()
        if select is not None:
            x = x * select.detach().cpu().to(x.dtype).unsqueeze(-1)
        sums[name] = x.reshape(-1, x.shape[-1]).sum(0).tolist()
    return {**_summary_of_sums(sums), "sums": sums}


def _summary_of_sums(sums: dict) -> dict:
    fields = [torch.tensor(sums[k], dtype=torch.float64) for k in CalibrationStats._fields]
    out = _summ(*(f.sum() for f in fields))
    B = fields[0].shape[0]
    out["by_tau"] = [dict(tau=b + 1, last_bin_open=(b == B - 1), **_summ(*(f[b] for f in fields))) for b in range(B)
                     if float(fields[0][b]) > 0]
    return out


def merge_calibration_records(records: Sequence[dict]) -> dict:
    """Merge :func:`calibration_record` dicts of disjoint trial sets: sums add, the summary is
    recomputed from them (the same as one record of all trials).

    Raises:
        ValueError: a record without ``"sums"``, or records with different numbers of bins.
    """
    if not records:
        raise ValueError("records: expected at least one calibration record, got none")
    for k, r in enumerate(records):
        if not isinstance(r, dict) or "sums" not in r:
            raise ValueError(f"records[{k}]: expected a calibration_record dict with 'sums', got {type(r).__name__}")
    B = {len(r["sums"]["n"]) for r in records}
    if len(B) != 1:
        raise ValueError(f"records: expected the same number of staleness bins, got {sorted(B)}")
    sums = {k: [sum(v) for v in zip(*(r["sums"][k] for r in records))] for k in CalibrationStats._fields}
    return {**_summary_of_sums(sums), "sums": sums}


def plot_calibration(summaries: dict, *, title: str = ""):
    """Calibration by staleness τ: std of ``z = e / σ`` and the share ``|e| <= σ``, one line per
    summary (``{label: calibration_summary(...)}``), with the target bands of issue #9: a
    matplotlib ``Figure``."""
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), dpi=100)
    a1, a2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for k, (label, sm) in enumerate(summaries.items()):
        color = colormaps["viridis"](k / max(1, len(summaries) - 1) * 0.9)
        bt = [b for b in sm["by_tau"] if b["n"] > 0]
        zs = [(b["tau"], b["z_std"]) for b in bt if b["z_std"] is not None and b["z_std"] > 0]
        if zs:
            a1.plot(*zip(*zs), marker="o", color=color,
                    label=f"{label} (all: {sm['z_std']:.2f})" if sm["z_std"] is not None else label)
        a2.plot([b["tau"] for b in bt], [b["coverage_1sigma"] for b in bt], marker="o", color=color,
                label=f"{label} (all: {sm['coverage_1sigma']:.2f})" if sm["coverage_1sigma"] is not None else label)
    a1.axhspan(0.8, 1.25, color="tab:green", alpha=0.15)
    a2.axhspan(0.6, 0.76, color="tab:green", alpha=0.15)
    if a1.lines:
        a1.set_yscale("log")
    a1.set_xlabel("staleness τ of the reply (iterations)")
    a1.set_ylabel("std of z = e / σ (σ > 0)")
    a2.set_xlabel("staleness τ of the reply (iterations)")
    a2.set_ylabel("share of replies with |e| ≤ σ")
    a2.set_ylim(0, 1)
    for a in (a1, a2):
        a.grid(alpha=0.3)
        if a.lines:
            a.legend(fontsize=6)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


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


def set_changed(old: Sequence[Tensor], new: Sequence[Tensor], *, cand_dim: int = 3) -> Tensor:
    """Whether a copy's candidate set changed, as a *set* (reordering is not a change).

    Args:
        old, new: the same number of context tensors with the candidate dim ``K`` at
            ``cand_dim`` (copies ``[E, R, R, K, ...]``: ``cand_dim = 3``); the dims after it
            are one candidate's row.
        cand_dim: index of ``K``.

    Returns:
        bool ``[...]`` (the dims before ``K``): some new candidate is not among the old ones.

    Example:
        >>> a = torch.tensor([[[1, 0], [0, 1]]]).bool()          # [1, K=2, D=2]
        >>> set_changed((a,), (a.flip(1),), cand_dim=1), set_changed((a,), (a[:, :1].expand(1, 2, 2),), cand_dim=1)
        (tensor([False]), tensor([False]))
    """
    if len(old) != len(new) or not old:
        raise ValueError(f"old/new: expected the same number >= 1 of context tensors, got {len(old)} and {len(new)}")
    out = None
    for a, b in zip(old, new):
        a = a.expand(b.shape) if a.shape != b.shape else a
        af = a.flatten(start_dim=cand_dim + 1) if a.dim() > cand_dim + 1 else a.unsqueeze(-1)
        bf = b.flatten(start_dim=cand_dim + 1) if b.dim() > cand_dim + 1 else b.unsqueeze(-1)
        same = (bf.unsqueeze(-2) == af.unsqueeze(-3)).all(-1)  # [..., K(new), K(old)]
        ch = ~same.any(-1).all(-1)
        out = ch if out is None else out | ch
    return out


def change_probability(h: Tensor, tau) -> Tensor:
    """``1 - (1 - h)^τ``: probability of at least one change in ``τ`` steps at hazard ``h``."""
    return -torch.expm1(torch.as_tensor(tau, dtype=h.dtype, device=h.device) * torch.log1p(-h))


def _hazard_grid(n: int, dtype, device) -> Tensor:
    # logit-spaced hazards in (1e-4, 1 - 1e-4)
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
    h = _hazard_grid(grid, changed.dtype, changed.device)  # [G]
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
    return cov.view(E, R, walks, -1).to(budget.dtype).mean(2)


# ----------------------------------------------------------------------------- policies


class MemoDecision(NamedTuple):
    """A :class:`~torchcomm.comm.Decision` plus what :meth:`observe` must carry into the state."""

    requests: Tensor  # bool [..., R, R]
    sigma: Tensor | None = None  # [..., R, R, T, T+1]
    schedule: Tensor | None = None  # bool [..., R, R, T]
    cost: Tensor | None = None  # int64 [..., R, R]
    advanced: Tensor | None = None  # [..., R, R, P, K]
    memo: object = None  # policy-specific


class _Pending(NamedTuple):
    """What the last decision predicted, to be compared with the replies at the next decide."""

    pred_views: Tensor  # [E, R, R, K]  noiseless one-step predictions
    pred_ctx: tuple  # the copies' context at that decide, each [E, R, R, K, ...]
    pred_local: Tensor  # [E, R]  E_i[f^i] under i's prediction
    sigma: Tensor  # [E, R, R]  sigma[i, j, 0, 1] of the table (the "no reply" node of the reply's step)
    sigma_ref: Tensor  # [E, R, R]  the particle part at the reference noise (CalibratedPlanner)
    age: Tensor  # int64 [E, R, R]  age of the copy in use at that decide
    delivered: Tensor  # bool [E, R, R]  the replies that arrived (set by observe)
    prior_m2: Tensor | None = None  # [E, R, R]  the never-heard prior m0^2 at that decide (CalibratedPlanner)


class Measured(NamedTuple):
    """Result of measuring pending replies."""

    e: Tensor  # [E, R, R]
    tol: Tensor  # [E, R, R]
    tau: Tensor  # int64 [E, R, R]
    changed: Tensor  # bool [E, R, R]
    mask: Tensor  # bool [E, R, R]  the measured replies


def _own(views: Tensor) -> Tensor:
    R = views.shape[-2]
    idx = torch.arange(R, device=views.device)
    return views[..., idx, idx, :]


def _own_ctx(c: Tensor) -> Tensor:
    R = c.shape[1]
    idx = torch.arange(R, device=c.device)
    return c[:, idx, idx]


def _measure(objective, pending: _Pending, views: Tensor, ctx: tuple) -> Measured:
    """e of every pending reply: views/ctx are the copies now, fresh where a reply arrived."""
    R = views.shape[-2]
    mask = pending.delivered & ~torch.eye(R, dtype=torch.bool, device=views.device)
    # the fresh reply of j to i is views[i, j] / ctx[i, j]; substitute it row by row of i
    E = views.shape[0]
    eye = torch.eye(R, dtype=torch.bool, device=views.device)
    pv = pending.pred_views
    vs = torch.where(eye.view(1, 1, R, R, 1), views.unsqueeze(2), pv.unsqueeze(2))  # [E, i, j, l, K]
    cs = []
    for c_old, c_new in zip(pending.pred_ctx, ctx):
        co = c_old.expand(E, R, R, *c_old.shape[3:])
        cn = c_new.expand(E, R, R, *c_new.shape[3:])
        m = eye.view(1, 1, R, R, *([1] * (co.dim() - 3)))
        cs.append(torch.where(m, cn.unsqueeze(2), co.unsqueeze(2)))
    loc = objective.kernel_expected_local(vs, *cs)  # [E, i, j, l]
    idx = torch.arange(R, device=views.device)
    fresh = loc[:, idx, :, idx].movedim(0, 1)  # [E, i, j]
    pred = pending.pred_local.unsqueeze(-1).expand_as(fresh)
    e = fresh - pred
    if ctx:
        changed = set_changed(tuple(c.expand(E, R, R, *c.shape[3:]) for c in pending.pred_ctx),
                              tuple(c.expand(E, R, R, *c.shape[3:]) for c in ctx))
    else:
        changed = torch.zeros_like(mask)
    return Measured(e, _tol(fresh, pred), pending.age + 1, changed & mask, mask)


def _prediction(objective, views, ctx, alpha, betas, mask):
    """(pred_views [E, R, R, K], pred_local [E, R]) one step ahead, noiseless."""
    b = torch.as_tensor(betas, dtype=views.dtype, device=views.device)
    b = b.reshape(-1)[:1]
    pred = predict(views, objective, *ctx, alpha=alpha, betas=b, horizon=1, mask=mask)
    pv = pred.views[1]
    pc = objective.prepare(*ctx, dtype=views.dtype) if hasattr(objective, "prepare") else tuple(ctx)
    loc = objective.kernel_expected_local(pv, *pc)  # [E, R(view), R]
    return pv, loc.diagonal(dim1=-2, dim2=-1)


class _MeasureState(NamedTuple):
    inner: object  # the wrapped policy's state
    stats: CalibrationStats  # [E, R, R, B]
    pending: object  # _Pending | None: the last decision's predictions
    age: Tensor  # int64 [E, R, R]  iterations since the copy in use was fresh


class MeasuredPolicy(CommPolicy):
    """Measure the calibration of a planned policy's σ without changing any decision.

    At each decide it records ``i``'s noiseless one-step prediction and the σ of node
    ``(t = 1, τ = 1)`` of the table the wrapped policy returned; at the next decide it
    compares, for every reply that arrived, the fresh copy with that prediction (module
    docstring). The wrapped policy sees exactly the calls it would see unwrapped, so decisions,
    random draws and results are unchanged. Batched views ``[E, R, R, K]`` (one trial dim).

    Args:
        policy: a policy whose decisions carry ``sigma [E, R, R, T, T+1]`` (e.g.
            :class:`~torchcomm.comm.BeliefPlanner`, or ``FirstContact(BeliefPlanner(...))``).
        objective: the objective the planner models.
        alpha: the step size of the modelled update ``Q``.
        mask: optional valid-candidate mask, as the planner's.
        bins: staleness bins ``B``.

    Attributes: ``stats(state)`` returns the accumulated :class:`CalibrationStats`.
    """

    def __init__(self, policy: CommPolicy, objective, alpha: float, mask: Tensor | None = None, bins: int = TAU_BINS):
        self.policy, self.objective = policy, objective
        check_positive("alpha", alpha)
        self.alpha, self.mask, self.bins = float(alpha), mask, check_int("bins", bins, minimum=1)
        self.name = getattr(policy, "name", "policy")

    def __repr__(self) -> str:
        return f"MeasuredPolicy({self.policy!r})"

    def __getattr__(self, k):  # theta, horizon, ... of the wrapped planner
        if k == "policy":
            raise AttributeError(k)
        return getattr(self.policy, k)

    def init(self, views):
        check_tensor("views", views, min_dim=4, floating=True)
        if views.dim() != 4:
            raise ValueError(f"views: expected shape [E, R, R, K], got {tuple(views.shape)}")
        return _MeasureState(self.policy.init(views), init_stats(views.shape[:-1], self.bins, device=views.device),
                             None, torch.zeros(views.shape[:-1], dtype=torch.int64, device=views.device))

    def stats(self, state) -> CalibrationStats:
        return state.stats

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        stats = state.stats
        if state.pending is not None and bool(state.pending.delivered.any()):
            m = _measure(self.objective, state.pending, views, ctx)
            stats = update_stats(stats, m.e, state.pending.sigma, m.tau, m.mask, m.tol)
        d = self.policy.decide(state.inner, views, *ctx, betas=betas, generator=generator)
        if d.sigma is None:
            raise ValueError(f"policy: expected decisions with a sigma table, got none from {self.policy!r}")
        pv, loc = _prediction(self.objective, views, ctx, self.alpha, betas, self.mask)
        s1 = d.sigma[..., 0, 1]
        return MemoDecision(d.requests, d.sigma, d.schedule, d.cost, d.advanced,
                            memo=(d, stats, pv, tuple(ctx), loc, s1))

    def observe(self, state, decision, delivered, views):
        d, stats, pv, ctx, loc, s1 = decision.memo
        inner = self.policy.observe(state.inner, d, delivered, views)
        pending = _Pending(pv, ctx, loc, s1, s1, state.age, delivered)
        return _MeasureState(inner, stats, pending, torch.where(delivered, 0, state.age + 1))


# ----------------------------------------------------------------------------- the calibrated belief


class CalibratedState(NamedTuple):
    """State of :class:`CalibratedPlanner` (trial dim ``E``; ``B`` staleness bins)."""

    particles: Tensor  # [E, R, R, P, K]  the particle beliefs (advanced at the reference noise)
    age: Tensor  # int64 [E, R, R]  iterations since the copy in use was fresh
    heard: Tensor  # bool [E, R, R]  i has had a reply from j (or knew j's candidates from the start)
    pending: object  # _Pending | None  the last decision's predictions
    stats: CalibrationStats  # [E, R, R, B]  calibration of the full sigma
    hist_changed: Tensor  # [E, R, R, B]  replies that showed a candidate-set change, per staleness
    hist_same: Tensor  # [E, R, R, B]  replies that showed none
    sum_e2_changed: Tensor  # [E, R, R]  sum of e^2 over changed replies
    sum_z2_same: Tensor  # [E, R, R]  sum of (e / sigma_ref)^2 over unchanged replies with sigma_ref > 0
    n_same: Tensor  # [E, R, R]  their count
    sum_e2_same: Tensor | None = None  # [E, R, R]  sum of e^2 over those replies (noise_fit="moment")
    sum_s2_same: Tensor | None = None  # [E, R, R]  sum of sigma_ref^2 over those replies
    sum_e2_prior: Tensor | None = None  # [E, R, R]  sum of e^2 over changed replies with a prior (prior_scale)
    sum_m02_prior: Tensor | None = None  # [E, R, R]  sum of the prior m0^2 at those replies
    n_prior: Tensor | None = None  # [E, R, R]  their count
    sum_r2_drift: Tensor | None = None  # [E, R, R]  sum of max(e^2 - sigma_ref^2, 0) over unchanged replies (drift)
    sum_tau_drift: Tensor | None = None  # [E, R, R]  sum of their staleness tau
    sum_e2_bin: Tensor | None = None  # [E, R, R, B]  sum of e^2 over every measured reply, per staleness bin (curve)


class CalibratedPlanner(CommPolicy):
    """``planned(T, θ)`` with a belief that models what makes a copy stale (issue #9).

    Per pair ``(i, j)`` and node ``(t, τ)`` of the DAG (``docs/belief_calibration.md``)::

        σ²[t-1, τ] = κ²_ij σ̃²[t-1, τ] + H_ij(τ_eff) m²_ij          (heard from j)
        σ²[t-1, t] = κ²_ij σ̃²[t-1, t] + m⁰²_ij                      (never heard, τ = t)

    ``σ̃`` is today's particle table at the reference noise ``noise_scale``; ``κ_ij`` the noise
    multiplier fitted from the unchanged replies' ``z̃ = e / σ̃`` (``κ² = mean z̃²``, the
    Gaussian MLE of a scale); ``H(τ) = 1 - (1 - h_ij)^τ`` with ``h_ij`` the interval-censored
    MLE of the per-step hazard of ``j``'s candidate set changing; ``m²_ij`` the mean squared
    ``e`` of the replies that showed a change; ``τ_eff = τ`` for ``τ < t`` and
    ``age_ij + t`` for ``τ = t``; ``m⁰_ij = |E_i[f^i | j <- prior] - E_i[f^i | j <- copy]|``
    with ``prior_ctx`` the teammates' prior candidates (e.g. the mean cover of random
    reachable paths). Pair estimates are shrunk with ``shrink`` pseudo-replies towards observer
    ``i``'s pool over all its teammates (decentralised: ``i`` only pools its own replies) — ``m²``
    towards the pair's own prior ``m⁰²`` when ``prior_ctx`` is given (an isolated teammate stays
    at 0 after it was heard).

    Args:
        objective: deterministic objective.
        horizon: ``T``.
        theta: bound ``θ`` (number or tensor broadcastable to ``[E, R, R]``).
        num_particles: ``P``.
        alpha: step of the modelled ``Q``.
        noise_scale: the reference noise ``s0`` of the particles (the fitted scale is
            ``κ_ij s0``; ``κ = 1`` before any reply).
        mask: valid-candidate mask.
        prior_ctx: optional tuple of ``[E, R, K, ...]`` prior candidates of every robot (used
            with a uniform ``q``); without it never-heard teammates use the pooled change model.
        change: model candidate-set changes (ablation switch).
        fit_noise: fit ``κ`` (ablation switch; ``False`` keeps ``κ = 1``).
        prior: use ``prior_ctx`` for never-heard teammates (ablation switch).
        shrink: pseudo-replies of the observer's pool in every pair estimate.
        bins: staleness bins ``B``.
        noise_fit: ``"mean"`` (default): ``κ² = mean z̃²`` over the unchanged replies (the
            Gaussian MLE of a scale; one reply with a tiny ``σ̃`` can make it explode);
            ``"moment"``: ``κ² = Σ e² / Σ σ̃²`` over them (the moment estimator: ``κ σ̃`` has the
            replies' mean square whatever the spread of ``σ̃``), pooled and shrunk alike;
            ``"drift"``: ``κ = 1`` and an additive drift ``d²_ij τ_eff`` in every node, fitted from
            the unchanged replies' residual ``d² = Σ max(e² − σ̃², 0) / Σ τ`` (what moves a copy
            whose candidates did not change beyond the modelled noise, e.g. the teammate's replies
            from others; bounded by the observed moves, so it cannot explode), shrunk towards the
            observer's pool (prior 0).
        staleness: how the learned move grows with the staleness ``τ``: ``"hazard"`` (default):
            ``H(τ) m²`` (a per-step hazard of a candidate-set change times the size of a change);
            ``"curve"``: ``s_ij g_i(τ)``, with ``g_i(τ)`` observer ``i``'s mean squared move of
            the replies of staleness ``τ`` over all its teammates (per bin, shrunk towards its
            overall mean, made non-decreasing in ``τ``) and ``s_ij`` the pair's factor
            ``(Σ e² + λ M s⁰_ij) / (Σ_b n_b g_i(b) + λ M)`` (``M`` the mean of ``g_i``, ``s⁰`` the
            pair's relative prior ``m⁰²_ij / mean_j' m⁰²_ij'``, 1 without a prior) — no change
            model in between: the curve is learned from every reply, changed or not. Both need
            candidate sets (a context): without one only the noise term applies.
        forget: every learned count and sum is multiplied by this each iteration (exponential
            forgetting, ``1`` = none, the default): the moves of a Dec-MCTS teammate shrink as its
            search converges, and a cumulative mean lags behind.
        prior_scale: learn observer ``i``'s factor ``c_i`` between the prior and the moves it
            sees, ``c_i = (Σ e² + λ M) / (Σ m⁰² + λ M)`` over its changed replies with a prior
            (``M`` their mean ``m⁰²``; ``c = 1`` before any), and use ``c_i m⁰²`` as the
            never-heard prior and as the shrinkage target of ``m²`` (``False``: ``c = 1``, today).
    """

    name = "planned"

    def __init__(self, objective, horizon: int, theta, num_particles: int = 10, alpha: float = 0.5,
                 noise_scale: float = 0.1, mask: Tensor | None = None, prior_ctx: Sequence[Tensor] | None = None,
                 change: bool = True, fit_noise: bool = True, prior: bool = True, shrink: float = 2.0,
                 bins: int = TAU_BINS, noise_fit: str = "mean", forget: float = 1.0, prior_scale: bool = False,
                 staleness: str = "hazard"):
        self.objective = objective
        self.horizon = check_int("horizon", horizon, minimum=1)
        check_positive("theta", theta, allow_zero=True, allow_inf=True)
        self.theta = theta
        self.num_particles = check_int("num_particles", num_particles, minimum=1)
        check_positive("alpha", alpha)
        check_positive("noise_scale", noise_scale)
        check_positive("shrink", shrink)
        self.alpha, self.noise_scale, self.shrink = float(alpha), float(noise_scale), float(shrink)
        self.mask = mask
        self.prior_ctx = None if prior_ctx is None else tuple(prior_ctx)
        self.change, self.fit_noise, self.use_prior = bool(change), bool(fit_noise), bool(prior)
        self.bins = check_int("bins", bins, minimum=1)
        if noise_fit not in ("mean", "moment", "drift"):
            raise ValueError(f"noise_fit: expected 'mean', 'moment' or 'drift', got {noise_fit!r}")
        if not (isinstance(forget, (int, float)) and 0 < forget <= 1):
            raise ValueError(f"forget: expected a number in (0, 1], got {forget!r}")
        self.noise_fit, self.forget, self.prior_scale = noise_fit, float(forget), bool(prior_scale)
        if staleness not in ("hazard", "curve"):
            raise ValueError(f"staleness: expected 'hazard' or 'curve', got {staleness!r}")
        self.staleness = staleness

    def __repr__(self) -> str:
        extra = "" if (self.noise_fit, self.forget, self.prior_scale, self.staleness) == ("mean", 1.0, False, "hazard") \
            else (f", noise_fit={self.noise_fit!r}, forget={self.forget}, prior_scale={self.prior_scale}, "
                  f"staleness={self.staleness!r}")
        return (f"CalibratedPlanner(horizon={self.horizon}, theta={self.theta}, num_particles={self.num_particles}, "
                f"noise_scale={self.noise_scale}, change={self.change}, fit_noise={self.fit_noise}, "
                f"prior={self.use_prior and self.prior_ctx is not None}{extra})")

    def init(self, views):
        check_tensor("views", views, min_dim=4, floating=True)
        if views.dim() != 4 or views.shape[1] != views.shape[2]:
            raise ValueError(f"views: expected shape [E, R, R, K], got {tuple(views.shape)}")
        shape = views.shape[:-1]
        dev = views.device
        R = views.shape[1]
        heard = torch.ones(shape, dtype=torch.bool, device=dev)
        if self.use_prior and self.prior_ctx is not None:
            heard = torch.eye(R, dtype=torch.bool, device=dev).expand(shape).clone()
        z = torch.zeros(shape, dtype=torch.float64, device=dev)
        zb = torch.zeros((*shape, self.bins), dtype=torch.float64, device=dev)
        return CalibratedState(point_belief(views, self.num_particles), torch.zeros(shape, dtype=torch.int64, device=dev),
                               heard, None, init_stats(shape, self.bins, device=dev), zb, zb.clone(), z, z.clone(),
                               z.clone(), z.clone(), z.clone(), z.clone(), z.clone(), z.clone(), z.clone(), z.clone(),
                               zb.clone())

    # -- the learned quantities, all [E, R, R] -----------------------------------------

    def _pool(self, x: Tensor) -> Tensor:
        """Observer i's pool over its teammates j (off-diagonal sum), broadcast back to [E, R, R]."""
        R = x.shape[1]
        off = ~torch.eye(R, dtype=torch.bool, device=x.device)
        off = off.view(1, R, R, *([1] * (x.dim() - 3)))
        return (x * off).sum(2, keepdim=True).expand_as(x)

    def estimates(self, state: CalibratedState, prior_m2: Tensor | None = None):
        """``(kappa2, hazard, m2)``, each ``[E, R, R]`` float64 (module equations)."""
        lam = self.shrink
        n_same, z2 = state.n_same, state.sum_z2_same
        if self.noise_fit == "moment":  # κ² = Σ e² / Σ σ̃², λ pseudo-replies of the mean σ̃² at κ = 1
            se, ss = state.sum_e2_same, state.sum_s2_same
            pool_n, pool_e, pool_s = self._pool(n_same), self._pool(se), self._pool(ss)
            pool_mean = pool_s / pool_n.clamp_min(1.0)
            k2_pool = torch.where(pool_s > 0, (pool_e + lam * pool_mean) / (pool_s + lam * pool_mean),
                                  torch.ones_like(pool_s))
            pair_mean = torch.where(n_same > 0, ss / n_same.clamp_min(1.0), pool_mean)
            kappa2 = torch.where(ss + pair_mean > 0, (se + lam * k2_pool * pair_mean) / (ss + lam * pair_mean), k2_pool)
        else:
            pool_n, pool_z2 = self._pool(n_same), self._pool(z2)
            k2_pool = (pool_z2 + lam * 1.0) / (pool_n + lam)
            kappa2 = (z2 + lam * k2_pool) / (n_same + lam)
        if not self.fit_noise or self.noise_fit == "drift":
            kappa2 = torch.ones_like(z2)
        hc, hs = state.hist_changed, state.hist_same
        pc, ps = self._pool(hc), self._pool(hs)
        pn = (pc + ps).sum(-1, keepdim=True)
        w = lam / pn.clamp_min(1.0)
        prior_b = torch.zeros_like(hc)
        prior_b[..., 0] = 0.5  # Jeffreys-like: half a reply each way at tau = 1
        hazard = hazard_mle(hc + w * pc + prior_b, hs + w * ps + prior_b)
        n_ch = hc.sum(-1)
        if prior_m2 is None:  # shrink towards observer i's pool of changed replies
            pool_e2, pool_nc = self._pool(state.sum_e2_changed), self._pool(n_ch)
            m2_0 = pool_e2 / (pool_nc + lam)
        else:  # shrink towards the pair's own prior (scaled by c_i with prior_scale)
            m2_0 = prior_m2 * self.prior_factor(state)
        m2 = (state.sum_e2_changed + lam * m2_0) / (n_ch + lam)
        return kappa2, hazard, m2

    def curve(self, state: CalibratedState, prior_m2: Tensor | None = None) -> tuple:
        """``(g, s)``: observer ``i``'s staleness curve ``g [E, R, R, B]`` (the same for every ``j``)
        and the pair factors ``s [E, R, R]`` (``staleness="curve"``; class docstring). With
        ``prior_m2`` the pair factors shrink towards the pair's relative prior
        ``s⁰_ij = m⁰²_ij / mean_{j'≠i} m⁰²_ij'`` (0 for a teammate that cannot change ``i``'s
        utility), else towards 1."""
        lam = self.shrink
        n_b = state.hist_changed + state.hist_same  # [E, R, R, B]
        e_b = state.sum_e2_bin
        pe, pn = self._pool(e_b), self._pool(n_b)  # [E, R, R, B]
        overall = pe.sum(-1, keepdim=True) / (pn.sum(-1, keepdim=True) + lam)
        g = (pe + lam * overall) / (pn + lam)
        g = torch.cummax(g, dim=-1).values  # staler is never expected to move less
        M = g.mean(-1)
        if prior_m2 is None:
            s0 = torch.ones_like(M)
        else:
            R = M.shape[-1]
            pm = prior_m2.double()
            mean = self._pool(pm) / max(R - 1, 1)
            s0 = torch.where(mean > 0, pm / mean.clamp_min(torch.finfo(pm.dtype).tiny), torch.zeros_like(pm))
        denom = (n_b * g).sum(-1) + lam * M
        s = torch.where(denom > 0, (e_b.sum(-1) + lam * M * s0) / denom.clamp_min(torch.finfo(g.dtype).tiny), s0)
        return g, s

    def drift(self, state: CalibratedState) -> Tensor:
        """``[E, R, R]`` float64: the fitted drift variance per step ``d²`` (0 unless
        ``noise_fit="drift"`` and ``fit_noise``)."""
        if not (self.fit_noise and self.noise_fit == "drift"):
            return torch.zeros_like(state.sum_e2_changed)
        lam = self.shrink
        r2, nt = state.sum_r2_drift, state.sum_tau_drift
        pool = self._pool(r2) / (self._pool(nt) + lam)
        return (r2 + lam * pool) / (nt + lam)

    def prior_factor(self, state: CalibratedState) -> Tensor:
        """``[E, R, R]`` float64: observer ``i``'s learned factor ``c_i`` on the prior (the same
        for every ``j``; ``1`` without ``prior_scale``)."""
        if not self.prior_scale:
            return torch.ones_like(state.sum_e2_changed)
        lam = self.shrink
        a, b, n = self._pool(state.sum_e2_prior), self._pool(state.sum_m02_prior), self._pool(state.n_prior)
        M = b / n.clamp_min(1.0)
        return torch.where(b > 0, (a + lam * M) / (b + lam * M).clamp_min(torch.finfo(b.dtype).tiny), torch.ones_like(b))

    def _prior_m2(self, views, ctx):
        """``[E, R, R]`` float64: m⁰² of every pair under the current views (0 on the diagonal)."""
        if not (self.use_prior and self.prior_ctx is not None):
            return None
        E, R, _, K = views.shape
        q = torch.full((E, R, K), 1.0 / K, dtype=views.dtype, device=views.device)
        pc = tuple(p.to(views.dtype) if p.dtype == torch.bool else p for p in self.prior_ctx)
        sub = substituted_local(self.objective, views, ctx, q, pc)
        loc = self.objective.kernel_expected_local(views, *ctx).diagonal(dim1=-2, dim2=-1)  # [E, R]: j at i's copy
        d = (sub - loc.unsqueeze(-1)).double()
        m2 = d * d
        m2 = m2 * (~torch.eye(R, dtype=torch.bool, device=views.device))
        return m2

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        st = state
        measured = None
        if st.pending is not None and self.forget < 1.0:
            st = self._decay(st)
        if st.pending is not None and bool(st.pending.delivered.any()):
            measured = _measure(self.objective, st.pending, views, ctx)
            st = self._learn(st, measured)
        T = self.horizon
        table = uncertainty_table(views, st.particles, self.objective, *ctx, alpha=self.alpha, betas=betas,
                                  noise_scale=self.noise_scale, horizon=T, mask=self.mask, generator=generator)
        prior_m2 = None
        if self.use_prior and self.prior_ctx is not None:
            pctx = self.objective.prepare(*ctx, dtype=views.dtype) if hasattr(self.objective, "prepare") else ctx
            prior_m2 = self._prior_m2(views, tuple(pctx))
        kappa2, hazard, m2 = self.estimates(st, prior_m2)
        sig2 = kappa2[..., None, None] * table.sigma.double() ** 2  # [E, R, R, T, T+1]
        if self.change and ctx:  # candidate sets: without them (the chain game) only the noise moves a copy
            t = torch.arange(1, T + 1, dtype=torch.float64, device=views.device).view(T, 1)
            tau = torch.arange(0, T + 1, dtype=torch.float64, device=views.device).view(1, T + 1)
            eff = torch.where(tau >= t, st.age.double()[..., None, None] + t, tau.expand(T, T + 1))  # [E, R, R, T, T+1]
            valid = (tau <= t).to(torch.float64)
            if self.staleness == "curve":
                g, sf = self.curve(st, prior_m2)  # [E, R, R, B], [E, R, R]
                b = (eff.clamp(1, self.bins) - 1).long()  # [E, R, R, T, T+1]
                gb = torch.gather(g.unsqueeze(-2).expand(*g.shape[:-1], T, self.bins), -1, b)  # [E, R, R, T, T+1]
                ch = sf[..., None, None] * gb * valid
            else:
                ch = change_probability(hazard[..., None, None], eff) * m2[..., None, None] * valid
            if prior_m2 is not None:
                never = ~st.heard
                col = (tau == t).expand(T, T + 1)  # the no-reply nodes
                p0 = prior_m2 * self.prior_factor(st) if self.prior_scale else prior_m2
                ch = torch.where(never[..., None, None] & col, p0[..., None, None].expand_as(ch), ch)
            ch[..., 0] = 0.0
            sig2 = sig2 + ch
        if self.fit_noise and self.noise_fit == "drift":
            t = torch.arange(1, T + 1, dtype=torch.float64, device=views.device).view(T, 1)
            tau = torch.arange(0, T + 1, dtype=torch.float64, device=views.device).view(1, T + 1)
            eff = torch.where(tau >= t, st.age.double()[..., None, None] + t, tau.expand(T, T + 1))
            dr = self.drift(st)[..., None, None] * eff * (tau <= t).to(torch.float64)
            dr[..., 0] = 0.0
            sig2 = sig2 + dr
        R = views.shape[1]
        eye = torch.eye(R, dtype=torch.bool, device=views.device)
        sigma = sig2.sqrt().to(views.dtype).masked_fill(eye[..., None, None], 0.0)
        schedule, cost = plan(sigma, self.theta)
        requests = schedule[..., 0] & ~eye
        pv, loc = _prediction(self.objective, views, ctx, self.alpha, betas, self.mask)
        memo = (st, pv, tuple(ctx), loc, sigma[..., 0, 1], table.sigma[..., 0, 1], prior_m2)
        return MemoDecision(requests, sigma, schedule, cost, table.advanced, memo=memo)

    #: the learned counts and sums that ``forget`` discounts every iteration
    _LEARNED = ("hist_changed", "hist_same", "sum_e2_changed", "sum_z2_same", "n_same", "sum_e2_same", "sum_s2_same",
                "sum_e2_prior", "sum_m02_prior", "n_prior", "sum_r2_drift", "sum_tau_drift", "sum_e2_bin")

    def _decay(self, st: CalibratedState) -> CalibratedState:
        return st._replace(**{k: getattr(st, k) * self.forget for k in self._LEARNED})

    def _learn(self, st: CalibratedState, m: Measured) -> CalibratedState:
        p = st.pending
        stats = update_stats(st.stats, m.e, p.sigma, m.tau, m.mask, m.tol)
        B = self.bins
        onehot = torch.nn.functional.one_hot((m.tau.clamp(1, B) - 1).long(), B).double()
        e2 = m.e.double() ** 2
        ch = m.changed & m.mask
        same = ~m.changed & m.mask
        sref = p.sigma_ref.double()
        pos = same & (sref > 0)
        z2 = torch.where(pos, e2 / torch.where(pos, sref, torch.ones_like(sref)) ** 2, torch.zeros_like(e2))
        zero = torch.zeros_like(e2)
        if p.prior_m2 is not None:  # changed replies with a positive prior: evidence on c_i
            pm = p.prior_m2.double()
            wp = ch & (pm > 0)
            prior_sums = dict(sum_e2_prior=st.sum_e2_prior + torch.where(wp, e2, zero),
                              sum_m02_prior=st.sum_m02_prior + torch.where(wp, pm, zero),
                              n_prior=st.n_prior + wp.double())
        else:
            prior_sums = {}
        return st._replace(stats=stats, hist_changed=st.hist_changed + onehot * ch.double().unsqueeze(-1),
                           hist_same=st.hist_same + onehot * same.double().unsqueeze(-1),
                           sum_e2_changed=st.sum_e2_changed + torch.where(ch, e2, zero),
                           sum_z2_same=st.sum_z2_same + z2, n_same=st.n_same + pos.double(),
                           sum_e2_same=st.sum_e2_same + torch.where(pos, e2, zero),
                           sum_s2_same=st.sum_s2_same + torch.where(pos, sref * sref, zero),
                           sum_r2_drift=st.sum_r2_drift + torch.where(same, (e2 - sref * sref).clamp_min(0.0), zero),
                           sum_tau_drift=st.sum_tau_drift + torch.where(same, m.tau.double(), zero),
                           sum_e2_bin=st.sum_e2_bin + onehot * torch.where(m.mask, e2, zero).unsqueeze(-1), **prior_sums)

    def observe(self, state, decision, delivered, views):
        if delivered.shape != views.shape[:-1]:
            raise ValueError(f"delivered: expected shape {tuple(views.shape[:-1])}, got {tuple(delivered.shape)}")
        st, pv, ctx, loc, s1, sref, prior_m2 = decision.memo
        point = views.unsqueeze(-2).expand_as(decision.advanced)
        particles = torch.where(delivered[..., None, None], point, decision.advanced)
        pending = _Pending(pv, ctx, loc, s1, sref, st.age, delivered, prior_m2)
        age = torch.where(delivered, 0, st.age + 1)
        return st._replace(particles=particles, age=age, heard=st.heard | delivered, pending=pending)

    def stats(self, state) -> CalibrationStats:
        return state.stats
