"""A robot's plan against the best path under its own view (issue #8, the fairer ``none`` measure).

``none``'s strength target (per-robot plan ≥ 95% of the robot's best solo path) measures a
robot that never hears from anyone against a path it has no reason to pick: it plans against
copies of its teammates that stay at the start, i.e. under value weights that treat the disks
at the others' start vertices as taken. :func:`own_view_measures` values its plan under the
view it planned with and divides by the best path under that view (the centralised beam
search, :func:`torchcomm.centralised.best_paths`); it also values that best path at full
weights (the view's ceiling: the most any search under the view reaches on the solo measure).
:func:`own_view_summary` reduces them to the ``strength`` entries of ``results.json``.
"""

from __future__ import annotations

import torch

__all__ = ["own_view_measures", "own_view_summary", "OWN_VIEW_TARGET"]

#: Issue #8's ``none`` target (0.95 of the best path), applied to the own-view ratio.
OWN_VIEW_TARGET = 0.95


def own_view_measures(planner, team, q: torch.Tensor, *, beam_width: int, max_depth: int) -> dict:
    """Each robot's plan (argmax of ``q``) against the best path under the robot's own view.

    With ``vw [E, R, D]`` the robot's own value weights under ``team``'s views and copies
    (:meth:`~torchcomm.decmcts.DecMCTS.own_value_weights`, clamped at 0) and ``W [E, D]`` the
    full weights, per robot and trial:

    * ``view_ratio`` = vw-value of the plan / vw-value of the best path under vw (beam search
      of ``beam_width``; 1 where that best value is 0): how well the search does under the
      view it has (1 = optimal);
    * ``ceiling_full`` = full-weight value (fraction of the total) of that best path;
    * ``plan_full`` = full-weight value of the plan.

    Identical ``(root, budget, vw)`` rows (every trial of the paper protocol's ``none``) are
    searched once (``searched_views`` rows searched).

    Args:
        planner: the scenario's :class:`~torchcomm.decmcts.DecMCTS` after its run (its
            candidates' cover ``state.cover``, ``graph``, ``roots [E, R]``, ``budget [E * R]``).
        team: a :class:`~torchcomm.team.TeamState` whose ``views [E, R, R, K]`` and
            ``copies[0] [E, R, R, K, D]`` define the views (for ``none``: the final state,
            whose views are the never-heard ones, the same at every iteration).
        q: ``[E, R, K]`` the robots' distributions over their candidates (the plan: argmax).
        beam_width: width of the reference beam search (``W >= 1``).
        max_depth: max edges of a path.

    Returns:
        ``{"view_ratio": [E][R], "plan_full": [E][R], "ceiling_full": [E][R],
        "searched_views": int, "beam_width": int}`` (floats as float64 lists).
    """
    from torchcomm import centralised as CE

    E, R, K = planner.E, planner.R, planner.K
    if tuple(q.shape) != (E, R, K):
        raise ValueError(f"q: expected shape {(E, R, K)}, got {tuple(q.shape)}")
    if int(beam_width) < 1:
        raise ValueError(f"beam_width: expected >= 1, got {beam_width}")
    vw = planner.own_value_weights(team.views, team.copies[0]).clamp(min=0)  # [E, R, D]
    W = planner.objective.weights  # [E, D]
    D = W.shape[-1]
    cover = planner.state.cover.view(E, R, K, D)
    k = q.argmax(-1)
    c = cover.gather(2, k[..., None, None].expand(E, R, 1, D)).squeeze(2).to(W.dtype)  # [E, R, D]
    plan_view = (c * vw).sum(-1)
    plan_full = (c * W[:, None]).sum(-1) / W.sum(-1, keepdim=True)
    roots = planner.roots.reshape(-1)
    bud = planner.budget.reshape(-1)  # [E * R]
    rows = torch.cat([roots[:, None].to(vw.dtype), bud[:, None].to(vw.dtype), vw.reshape(E * R, D)], 1)
    uniq, inv = torch.unique(rows, dim=0, return_inverse=True)
    first = torch.full((uniq.shape[0],), E * R, dtype=torch.int64, device=roots.device).scatter_reduce(
        0, inv, torch.arange(E * R, device=roots.device), reduce="amin")
    p, v = CE.best_paths(planner.graph, roots[first], bud[first], vw.reshape(E * R, D)[first],
                         beam_width=int(beam_width), max_depth=max_depth)
    best_view = v[inv].view(E, R)
    pc = CE.path_cover(planner.graph.vertex_cover, p).to(W.dtype)[inv].view(E, R, D)
    ceiling_full = (pc * W[:, None]).sum(-1) / W.sum(-1, keepdim=True)
    ok = best_view > 0
    ratio = torch.where(ok, plan_view / torch.where(ok, best_view, torch.ones_like(best_view)),
                        torch.ones_like(best_view))
    return {"view_ratio": ratio.double().cpu().tolist(), "plan_full": plan_full.double().cpu().tolist(),
            "ceiling_full": ceiling_full.double().cpu().tolist(), "searched_views": int(uniq.shape[0]),
            "beam_width": int(beam_width)}


def own_view_summary(measures: dict, solo=None, *, target: float = OWN_VIEW_TARGET) -> dict:
    """The ``strength`` entries of :func:`own_view_measures` (means over robots and trials).

    Args:
        measures: :func:`own_view_measures`'s dict.
        solo: ``[E][R]`` each robot's best solo path (fraction of the total; ``independent``'s
            ``solo_fraction``), or ``None`` (no ceiling then).
        target: the ratio the own-view ratio is held to.

    Returns:
        ``{"none_own_view_ratio": {mean, min, n}, "none_own_view_target": {ratio, target, holds},
        "none_plan_over_own_view_best": {mean, n}`` (full-weight plan ÷ full-weight best own-view
        path), and with ``solo``: ``"none_own_view_ceiling": {mean, min, n}`` (best own-view path
        at full weights ÷ best solo path; robots with a zero solo value left out).

    Example:
        >>> m = {"view_ratio": [[1.0, 0.5]], "plan_full": [[0.2, 0.1]], "ceiling_full": [[0.2, 0.2]]}
        >>> s = own_view_summary(m, [[0.25, 0.2]])
        >>> s["none_own_view_ratio"]["mean"], s["none_own_view_target"]["holds"], s["none_own_view_ceiling"]["mean"]
        (0.75, False, 0.9)
    """
    ratio = torch.tensor(measures["view_ratio"], dtype=torch.float64)
    plan = torch.tensor(measures["plan_full"], dtype=torch.float64)
    ceil = torch.tensor(measures["ceiling_full"], dtype=torch.float64)
    r = float(ratio.mean())
    ok = ceil > 0
    out = {"none_own_view_ratio": {"mean": r, "min": float(ratio.min()), "n": int(ratio.numel())},
           "none_own_view_target": {"ratio": r, "target": target, "holds": r >= target},
           "none_plan_over_own_view_best": {"mean": float((plan[ok] / ceil[ok]).mean()) if bool(ok.any()) else None,
                                            "n": int(ok.sum())}}
    if solo is not None:
        s = torch.tensor(solo, dtype=torch.float64)
        if s.shape != ceil.shape:
            raise ValueError(f"solo: expected shape {tuple(ceil.shape)}, got {tuple(s.shape)}")
        ok = s > 0
        x = ceil[ok] / s[ok]
        out["none_own_view_ceiling"] = {"mean": float(x.mean()) if x.numel() else None,
                                        "min": float(x.min()) if x.numel() else None, "n": int(x.numel())}
    return out
