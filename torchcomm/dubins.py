"""Batched Dubins shortest paths (forward-only car with a minimum turning radius).

A configuration is ``(x, y, heading)`` with the heading in radians. The shortest path
between two configurations is one of six *words* of three segments each (Dubins 1957):
``LSL, RSR, LSR, RSL, RLR, LRL`` (``L``/``R`` = arc of the turning radius to the left/right,
``S`` = straight). All six are computed at once for every pair in the batch (an
impossible word has length ``inf``) and the shortest is kept.

Shapes: ``...`` is any batch shape, ``S`` the number of samples along a path.

Example:
    >>> import torch
    >>> from torchcomm.dubins import shortest_path, sample, WORDS
    >>> start = torch.tensor([0.0, 0.0, 0.0])
    >>> goal = torch.tensor([4.0, 0.0, 0.0])
    >>> path = shortest_path(start, goal, 1.0)
    >>> round(float(path.length), 4), WORDS[int(path.word)]
    (4.0, 'LSL')
    >>> sample(start, goal, 1.0, path, num=5)[:, 0].tolist()
    [0.0, 1.0, 2.0, 3.0, 4.0]
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchcomm import _checks

__all__ = ["WORDS", "DubinsPath", "shortest_path", "sample", "word_lengths"]

#: The six Dubins words, in the order used by ``DubinsPath.word``.
WORDS = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")

# Turning direction of each segment of each word: +1 left, -1 right, 0 straight.
_SEGMENT_TURN = ((1, 0, 1), (-1, 0, -1), (1, 0, -1), (-1, 0, 1), (-1, 1, -1), (1, -1, 1))

_TWO_PI = 2.0 * math.pi


class DubinsPath(NamedTuple):
    """The shortest Dubins path of each pair of a batch.

    Attributes:
        length: ``[...]`` total length in distance units (``inf`` never occurs: some word
            always exists).
        word: ``int64 [...]`` index into ``WORDS``.
        segments: ``[..., 3]`` length of each of the three segments, in distance units.
    """

    length: Tensor
    word: Tensor
    segments: Tensor


def _snap_eps(dtype: torch.dtype) -> float:
    # Angles this close to a full turn are rounding noise of a zero turn (a straight segment
    # along the exact line would otherwise come out as a loop of 2*pi*r). Near a zero-length
    # middle segment the angles come from sqrt of a rounded square, so the noise is about
    # sqrt(machine epsilon), not epsilon.
    return 1e-6 if dtype == torch.float64 else 1e-3


def _psq_tol(dtype: torch.dtype) -> float:
    # A squared tangent length this far below 0 is rounding noise of a zero-length tangent.
    return 1e-12 if dtype == torch.float64 else 1e-6


def _mod2pi(a: Tensor, eps: float) -> Tensor:
    m = torch.remainder(a, _TWO_PI)
    return torch.where(m > _TWO_PI - eps, torch.zeros_like(m), m)


def _check_inputs(start, goal, radius) -> tuple[Tensor, Tensor, Tensor]:
    start = _checks.check_tensor("start", start, min_dim=1, floating=True)
    goal = _checks.check_tensor("goal", goal, min_dim=1, floating=True)
    _checks.check_shape("start", start, [3])
    _checks.check_shape("goal", goal, [3])
    _checks.check_same_device(start=start, goal=goal)
    if start.shape != goal.shape:
        raise ValueError(f"goal: expected the shape of start {tuple(start.shape)}, got {tuple(goal.shape)}")
    if goal.dtype != start.dtype:
        raise ValueError(f"goal: expected dtype {start.dtype} (that of start), got {goal.dtype}")
    _checks.check_finite("start", start)
    _checks.check_finite("goal", goal)
    radius = _checks.as_tensor("radius", radius, like=start)
    if radius.is_floating_point() and bool(torch.isnan(radius).any()):
        raise ValueError("radius: expected a finite value > 0, got NaN")
    _checks.check_positive("radius", radius)
    batch = start.shape[:-1]
    try:
        _checks.broadcast_shapes(radius.shape, batch)
    except RuntimeError:
        raise ValueError(
            f"radius: expected a number or a tensor broadcastable to the batch shape {tuple(batch)}, "
            f"got shape {tuple(radius.shape)}"
        ) from None
    if _checks.broadcast_shapes(radius.shape, batch) != batch:
        raise ValueError(
            f"radius: expected a number or a tensor broadcastable to the batch shape {tuple(batch)}, "
            f"got shape {tuple(radius.shape)}"
        )
    return start, goal, radius.to(start.dtype)


def _word_segments(start: Tensor, goal: Tensor, radius: Tensor) -> Tensor:
    """Normalised segment lengths ``[..., 6, 3]`` of all six words (``inf`` = impossible)."""
    eps = _snap_eps(start.dtype)
    dx = goal[..., 0] - start[..., 0]
    dy = goal[..., 1] - start[..., 1]
    d = torch.sqrt(dx * dx + dy * dy) / radius
    theta = torch.atan2(dy, dx)
    a = _mod2pi(start[..., 2] - theta, eps)
    b = _mod2pi(goal[..., 2] - theta, eps)
    sa, sb, ca, cb = torch.sin(a), torch.sin(b), torch.cos(a), torch.cos(b)
    cab = torch.cos(a - b)
    d2 = d * d
    inf = torch.full_like(d, math.inf)
    tol = _psq_tol(start.dtype) * (1 + d2)
    m = lambda x: _mod2pi(x, eps)  # noqa: E731

    # LSL and RSR always exist (p_sq is the squared distance of two circle centres).
    p = torch.sqrt((2 + d2 - 2 * cab + 2 * d * (sa - sb)).clamp_min(0))
    t1 = torch.atan2(cb - ca, d + sa - sb)
    lsl = torch.stack([m(t1 - a), p, m(b - t1)], -1)

    p = torch.sqrt((2 + d2 - 2 * cab + 2 * d * (sb - sa)).clamp_min(0))
    t1 = torch.atan2(ca - cb, d - sa + sb)
    rsr = torch.stack([m(a - t1), p, m(t1 - b)], -1)

    # LSR / RSL need the two circles apart (inner tangent).
    psq = -2 + d2 + 2 * cab + 2 * d * (sa + sb)
    p = torch.sqrt(psq.clamp_min(0))
    t0 = torch.atan2(-ca - cb, d + sa + sb) - torch.atan2(-2 * torch.ones_like(p), p)
    lsr = torch.stack([m(t0 - a), p, m(t0 - b)], -1)
    lsr = torch.where((psq >= -tol).unsqueeze(-1), lsr, inf.unsqueeze(-1))

    psq = -2 + d2 + 2 * cab - 2 * d * (sa + sb)
    p = torch.sqrt(psq.clamp_min(0))
    t0 = torch.atan2(ca + cb, d - sa - sb) - torch.atan2(2 * torch.ones_like(p), p)
    rsl = torch.stack([m(a - t0), p, m(b - t0)], -1)
    rsl = torch.where((psq >= -tol).unsqueeze(-1), rsl, inf.unsqueeze(-1))

    # RLR / LRL need the circles close (a third circle tangent to both); middle arc > pi.
    c = (6 - d2 + 2 * cab + 2 * d * (sa - sb)) / 8
    phi = torch.atan2(ca - cb, d - sa + sb)
    p = m(_TWO_PI - torch.acos(c.clamp(-1, 1)))
    t = m(a - phi + m(p / 2))
    rlr = torch.stack([t, p, m(a - b - t + m(p))], -1)
    rlr = torch.where((c.abs() <= 1).unsqueeze(-1), rlr, inf.unsqueeze(-1))

    c = (6 - d2 + 2 * cab + 2 * d * (sb - sa)) / 8
    phi = torch.atan2(ca - cb, d + sa - sb)
    p = m(_TWO_PI - torch.acos(c.clamp(-1, 1)))
    t = m(-a - phi + p / 2)
    lrl = torch.stack([t, p, m(b - a - t + m(p))], -1)
    lrl = torch.where((c.abs() <= 1).unsqueeze(-1), lrl, inf.unsqueeze(-1))

    return torch.stack([lsl, rsr, lsr, rsl, rlr, lrl], -2)


def word_lengths(start: Tensor, goal: Tensor, radius: Tensor | float) -> Tensor:
    """Lengths of all six Dubins words.

    Args:
        start: ``[..., 3]`` start configurations ``(x, y, heading)``.
        goal: ``[..., 3]`` goal configurations.
        radius: minimum turning radius, a number or a tensor broadcastable to ``[...]``.

    Returns:
        ``[..., 6]`` length of each word in ``WORDS`` order, ``inf`` where impossible.
    """
    start, goal, radius = _check_inputs(start, goal, radius)
    seg = _word_segments(start, goal, radius)
    return seg.sum(-1) * radius.unsqueeze(-1)


def shortest_path(start: Tensor, goal: Tensor, radius: Tensor | float) -> DubinsPath:
    """Shortest Dubins path between each pair of configurations.

    Args:
        start: ``[..., 3]`` start configurations ``(x, y, heading)``, floating point.
        goal: ``[..., 3]`` goal configurations, same shape and dtype as ``start``.
        radius: minimum turning radius (> 0), a number or a tensor broadcastable to ``[...]``.

    Returns:
        DubinsPath with ``length [...]``, ``word int64 [...]`` and ``segments [..., 3]``
        (segment lengths in distance units).

    Raises:
        ValueError: on wrong shapes, dtypes, non-finite inputs or a non-positive radius.
    """
    start, goal, radius = _check_inputs(start, goal, radius)
    seg = _word_segments(start, goal, radius)  # [..., 6, 3], in radii
    word = seg.sum(-1).argmin(-1)
    best = torch.gather(seg, -2, word[..., None, None].expand(*word.shape, 1, 3)).squeeze(-2)
    segments = best * radius.expand(word.shape).unsqueeze(-1)
    return DubinsPath(length=segments.sum(-1), word=word, segments=segments)


def _advance(conf: Tensor, turn: Tensor, s: Tensor, radius: Tensor) -> Tensor:
    """Move ``conf [..., 3]`` by arc length ``s [...]`` with ``turn`` in {-1, 0, 1}."""
    x, y, h = conf.unbind(-1)
    k = turn.to(conf.dtype)
    h1 = h + k * s / radius
    straight = turn == 0
    kr = torch.where(straight, torch.ones_like(k), k) * radius
    x1 = torch.where(straight, x + s * torch.cos(h), x + kr * (torch.sin(h1) - torch.sin(h)))
    y1 = torch.where(straight, y + s * torch.sin(h), y - kr * (torch.cos(h1) - torch.cos(h)))
    return torch.stack([x1, y1, h1], -1)


def sample(
    start: Tensor,
    goal: Tensor,
    radius: Tensor | float,
    path: DubinsPath | None = None,
    *,
    step: float | None = None,
    num: int | None = None,
) -> Tensor:
    """Points equally spaced in arc length along the shortest Dubins path of each pair.

    Every path gets the same number ``S`` of samples, both endpoints included, so the
    spacing of path ``b`` is ``length[b] / (S - 1)``. Give exactly one of ``num`` (``S``
    itself) or ``step`` (the largest allowed spacing: ``S = ceil(max length / step) + 1``
    over the batch).

    Headings are continuous along the path (not wrapped): the first sample equals
    ``start`` exactly and the last equals ``goal`` up to rounding and a multiple of 2*pi.

    Args:
        start: ``[..., 3]`` start configurations ``(x, y, heading)``.
        goal: ``[..., 3]`` goal configurations.
        radius: minimum turning radius (> 0), a number or a tensor broadcastable to ``[...]``.
        path: the result of ``shortest_path(start, goal, radius)``, recomputed when None.
        step: maximum spacing between consecutive samples (> 0).
        num: number of samples per path (>= 2).

    Returns:
        ``[..., S, 3]`` configurations along each path.
    """
    start, goal, radius = _check_inputs(start, goal, radius)
    if (step is None) == (num is None):
        raise ValueError(f"step/num: expected exactly one of them, got step={step!r}, num={num!r}")
    if path is None:
        path = shortest_path(start, goal, radius)
    elif not isinstance(path, DubinsPath):
        raise ValueError(f"path: expected a DubinsPath or None, got {type(path).__name__}")
    batch = start.shape[:-1]
    if path.length.shape != batch or path.segments.shape != (*batch, 3):
        raise ValueError(
            f"path: expected length shape {tuple(batch)} and segments {(*batch, 3)}, "
            f"got {tuple(path.length.shape)} and {tuple(path.segments.shape)}"
        )
    if num is not None:
        num = _checks.check_int("num", num, minimum=2)
    else:
        _checks.check_positive("step", step)
        longest = float(path.length.max()) if path.length.numel() else 0.0
        num = max(2, int(math.ceil(longest / step - 1e-9)) + 1)

    seg = path.segments.to(start.dtype)
    turns = torch.tensor(_SEGMENT_TURN, device=start.device)[path.word]  # [..., 3]
    r = radius.expand(batch)

    # Configurations at the start of each segment.
    c0 = start
    c1 = _advance(c0, turns[..., 0], seg[..., 0], r)
    c2 = _advance(c1, turns[..., 1], seg[..., 1], r)
    seg_start = torch.stack([c0, c1, c2], -2)  # [..., 3, 3]

    frac = torch.linspace(0, 1, num, dtype=start.dtype, device=start.device)
    s = path.length.unsqueeze(-1) * frac  # [..., S]
    ends = seg.cumsum(-1)  # [..., 3]
    idx = (s.unsqueeze(-1) > ends[..., :2].unsqueeze(-2)).sum(-1)  # [..., S] in {0, 1, 2}
    offset = torch.cat([torch.zeros_like(ends[..., :1]), ends[..., :2]], -1)
    local = s - torch.gather(offset, -1, idx)
    local = torch.minimum(local, torch.gather(seg, -1, idx)).clamp_min(0)
    base = torch.gather(seg_start, -2, idx.unsqueeze(-1).expand(*idx.shape, 3))
    turn = torch.gather(turns, -1, idx)
    return _advance(base, turn, local, r.unsqueeze(-1))
