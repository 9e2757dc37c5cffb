"""Tests of torchcomm.dubins against geometry and an independent plain-Python reference.

The reference builds each word from the turning circles (tangent lines for CSC, a third
tangent circle for CCC) with the math module, one pair and one word at a time; the kernel
uses the normalised alpha/beta formulas instead, so agreement is a real check.
"""

import math
import random

import pytest
import torch

from torchcomm.dubins import WORDS, DubinsPath, sample, shortest_path, word_lengths

TWO_PI = 2 * math.pi
TURN = {"L": 1, "R": -1, "S": 0}


def mod2pi(a):
    return a % TWO_PI


def left_centre(x, y, h, r):
    return x - r * math.sin(h), y + r * math.cos(h)


def right_centre(x, y, h, r):
    return x + r * math.sin(h), y - r * math.cos(h)


def ref_words(q0, q1, r):
    """Segment lengths (distance units) of each word, None when impossible."""
    x0, y0, h0 = q0
    x1, y1, h1 = q1
    out = {}
    # LSL / RSR: outer tangent of two same-direction circles.
    for w, centre, sgn in (("LSL", left_centre, 1), ("RSR", right_centre, -1)):
        c0, c1 = centre(x0, y0, h0, r), centre(x1, y1, h1, r)
        vx, vy = c1[0] - c0[0], c1[1] - c0[1]
        dist = math.hypot(vx, vy)
        psi = math.atan2(vy, vx) if dist > 0 else h0
        out[w] = (r * mod2pi(sgn * (psi - h0)), dist, r * mod2pi(sgn * (h1 - psi)))
    # LSR / RSL: inner tangent.
    for w, ca, cb, sgn in (("LSR", left_centre, right_centre, 1), ("RSL", right_centre, left_centre, -1)):
        c0, c1 = ca(x0, y0, h0, r), cb(x1, y1, h1, r)
        vx, vy = c1[0] - c0[0], c1[1] - c0[1]
        dist2 = vx * vx + vy * vy
        if dist2 < 4 * r * r:
            out[w] = None
            continue
        ell = math.sqrt(dist2 - 4 * r * r)
        psi = math.atan2(vy, vx) + sgn * math.atan2(2 * r, ell)
        out[w] = (r * mod2pi(sgn * (psi - h0)), ell, r * mod2pi(sgn * (psi - h1)))
    # RLR / LRL: middle circle tangent to both, on either side; keep the long middle arc
    # (the convention of the six-word family; the short one is never optimal).
    for w, centre, sgn in (("RLR", right_centre, -1), ("LRL", left_centre, 1)):
        c0, c1 = centre(x0, y0, h0, r), centre(x1, y1, h1, r)
        vx, vy = c1[0] - c0[0], c1[1] - c0[1]
        dist = math.hypot(vx, vy)
        if dist > 4 * r or dist == 0:
            out[w] = None
            continue
        best = None
        for side in (1, -1):
            hgt = math.sqrt(max(4 * r * r - dist * dist / 4, 0.0))
            mx, my = (c0[0] + c1[0]) / 2, (c0[1] + c1[1]) / 2
            c2 = (mx - side * hgt * vy / dist, my + side * hgt * vx / dist)
            t0 = ((c0[0] + c2[0]) / 2, (c0[1] + c2[1]) / 2)
            t1 = ((c2[0] + c1[0]) / 2, (c2[1] + c1[1]) / 2)
            # heading at a point p on a circle of centre c turning sgn: centre = p + sgn*r*(-sin, cos)
            ha = math.atan2(-sgn * (c0[0] - t0[0]), sgn * (c0[1] - t0[1]))
            hb = math.atan2(-sgn * (c1[0] - t1[0]), sgn * (c1[1] - t1[1]))
            seg = (r * mod2pi(sgn * (ha - h0)), r * mod2pi(-sgn * (hb - ha)), r * mod2pi(sgn * (h1 - hb)))
            if seg[1] >= math.pi * r - 1e-9 and (best is None or sum(seg) < sum(best)):
                best = seg
        out[w] = best
    return out


def integrate(q0, word, seg, r):
    x, y, h = q0
    for ch, s in zip(word, seg):
        k = TURN[ch]
        if k == 0:
            x, y = x + s * math.cos(h), y + s * math.sin(h)
        else:
            h2 = h + k * s / r
            x, y = x + k * r * (math.sin(h2) - math.sin(h)), y - k * r * (math.cos(h2) - math.cos(h))
            h = h2
    return x, y, h


def angle_diff(a, b):
    return (a - b + math.pi) % TWO_PI - math.pi


def random_pairs(n, seed, spread=6.0):
    rng = random.Random(seed)
    q0 = [(rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-4, 4)) for _ in range(n)]
    q1 = [(rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-4, 4)) for _ in range(n)]
    return q0, q1


def test_reference_words_reach_goal():
    q0s, q1s = random_pairs(200, 1)
    for q0, q1 in zip(q0s, q1s):
        for w, seg in ref_words(q0, q1, 1.3).items():
            if seg is None:
                continue
            x, y, h = integrate(q0, w, seg, 1.3)
            assert math.hypot(x - q1[0], y - q1[1]) < 1e-9 and abs(angle_diff(h, q1[2])) < 1e-9


@pytest.mark.parametrize("radius", [0.5, 1.0, 2.5])
def test_matches_reference_per_word_and_min(radius):
    q0s, q1s = random_pairs(400, 2)
    start = torch.tensor(q0s, dtype=torch.float64)
    goal = torch.tensor(q1s, dtype=torch.float64)
    words = word_lengths(start, goal, radius)
    path = shortest_path(start, goal, radius)
    for b, (q0, q1) in enumerate(zip(q0s, q1s)):
        ref = ref_words(q0, q1, radius)
        for wi, w in enumerate(WORDS):
            got = float(words[b, wi])
            if ref[w] is None:
                assert got == math.inf, (b, w)
            else:
                assert got == pytest.approx(sum(ref[w]), abs=1e-7), (b, w)
        best = min(sum(s) for s in ref.values() if s is not None)
        assert float(path.length[b]) == pytest.approx(best, abs=1e-7)
        # The chosen word and segments really drive start to goal.
        x, y, h = integrate(q0, WORDS[int(path.word[b])], path.segments[b].tolist(), radius)
        assert math.hypot(x - q1[0], y - q1[1]) < 1e-7 and abs(angle_diff(h, q1[2])) < 1e-7


def test_length_at_least_euclidean():
    q0s, q1s = random_pairs(1000, 3, spread=20)
    start, goal = torch.tensor(q0s, dtype=torch.float64), torch.tensor(q1s, dtype=torch.float64)
    path = shortest_path(start, goal, 1.7)
    dist = (goal[:, :2] - start[:, :2]).norm(dim=-1)
    assert bool((path.length >= dist - 1e-9).all())
    assert bool(torch.isfinite(path.length).all())
    torch.testing.assert_close(path.segments.sum(-1), path.length)
    assert path.word.dtype == torch.int64


def test_straight_when_aligned():
    rng = random.Random(4)
    q0, q1 = [], []
    for _ in range(100):
        x, y, h, d = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi), rng.uniform(0.1, 10)
        q0.append((x, y, h))
        q1.append((x + d * math.cos(h), y + d * math.sin(h), h))
    start, goal = torch.tensor(q0, dtype=torch.float64), torch.tensor(q1, dtype=torch.float64)
    path = shortest_path(start, goal, 1.0)
    dist = (goal[:, :2] - start[:, :2]).norm(dim=-1)
    torch.testing.assert_close(path.length, dist)
    torch.testing.assert_close(path.segments[:, 1], dist)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pure_turning(dtype):
    r = 2.0
    phis = torch.linspace(0.1, math.pi, 20, dtype=dtype)
    start = torch.zeros(20, 3, dtype=dtype)
    left = torch.stack([r * torch.sin(phis), r * (1 - torch.cos(phis)), phis], -1)
    right = torch.stack([r * torch.sin(phis), -r * (1 - torch.cos(phis)), -phis], -1)
    for goal in (left, right):
        path = shortest_path(start, goal, r)
        # float32 near a zero-length middle segment is accurate to about sqrt(eps) * r.
        atol = 2e-3 if dtype == torch.float32 else 1e-7
        torch.testing.assert_close(path.length, r * phis, atol=atol, rtol=0)
        end = sample(start, goal, r, path, num=2)[:, -1]
        torch.testing.assert_close(end[:, :2], goal[:, :2], atol=1e-2 if dtype == torch.float32 else 1e-6, rtol=0)
    # U-turn: half a circle of radius r.
    u = shortest_path(torch.tensor([1.0, 1.0, 0.0], dtype=dtype), torch.tensor([1.0, 1.0 + 2 * r, math.pi], dtype=dtype), r)
    assert float(u.length) == pytest.approx(math.pi * r, abs=1e-5)
    # Same configuration: length 0 (a full circle would also return, but is not shortest).
    z = shortest_path(torch.tensor([[3.0, -1.0, 0.7]]), torch.tensor([[3.0, -1.0, 0.7]]), r)
    assert float(z.length[0]) == pytest.approx(0.0, abs=1e-6)
    # Turning in place is impossible: same point, opposite heading costs more than pi*r.
    o = shortest_path(torch.tensor([0.0, 0.0, 0.0]), torch.tensor([0.0, 0.0, math.pi]), r)
    assert float(o.length) > math.pi * r


def test_mirror_symmetry():
    q0s, q1s = random_pairs(300, 5)
    start, goal = torch.tensor(q0s, dtype=torch.float64), torch.tensor(q1s, dtype=torch.float64)
    mirror = torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64)  # reflect in the x axis
    a = shortest_path(start, goal, 1.2)
    b = shortest_path(start * mirror, goal * mirror, 1.2)
    torch.testing.assert_close(a.length, b.length)
    # Reversing time: drive the path backwards (swap and turn headings round).
    flip = torch.tensor([0.0, 0.0, math.pi], dtype=torch.float64)
    c = shortest_path(goal + flip, start + flip, 1.2)
    torch.testing.assert_close(a.length, c.length)


def test_heading_periodicity_and_translation():
    q0s, q1s = random_pairs(100, 6)
    start, goal = torch.tensor(q0s, dtype=torch.float64), torch.tensor(q1s, dtype=torch.float64)
    a = shortest_path(start, goal, 1.0)
    shift = torch.tensor([5.0, -3.0, 2 * math.pi], dtype=torch.float64)
    torch.testing.assert_close(shortest_path(start + shift, goal + shift, 1.0).length, a.length)
    turn = torch.tensor([0.0, 0.0, 2 * math.pi], dtype=torch.float64)
    torch.testing.assert_close(shortest_path(start - turn, goal + 2 * turn, 1.0).length, a.length)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(1,), (3,), (2, 3)])
def test_sample_properties(shape, dtype):
    g = torch.Generator().manual_seed(7)
    n = math.prod(shape)
    start = (torch.rand(n, 3, generator=g, dtype=torch.float64) * torch.tensor([10, 10, 7]) - 3).reshape(*shape, 3)
    goal = (torch.rand(n, 3, generator=g, dtype=torch.float64) * torch.tensor([10, 10, 7]) - 3).reshape(*shape, 3)
    start, goal = start.to(dtype), goal.to(dtype)
    r = 1.5
    path = shortest_path(start, goal, r)
    assert path.length.shape == shape and path.word.shape == shape and path.segments.shape == (*shape, 3)
    assert path.length.dtype == dtype and path.segments.dtype == dtype
    num = 200
    pts = sample(start, goal, r, path, num=num)
    assert pts.shape == (*shape, num, 3) and pts.dtype == dtype
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    torch.testing.assert_close(pts[..., 0, :], start, atol=tol, rtol=0)
    torch.testing.assert_close(pts[..., -1, :2], goal[..., :2], atol=10 * tol, rtol=0)
    dh = torch.remainder(pts[..., -1, 2] - goal[..., 2] + math.pi, 2 * math.pi) - math.pi
    assert float(dh.abs().max()) < 10 * tol
    # Spacing: consecutive samples are length/(num-1) apart in arc length; the chord is at
    # most that and, with spacing << radius, nearly equal to it.
    spacing = path.length / (num - 1)
    chord = (pts[..., 1:, :2] - pts[..., :-1, :2]).norm(dim=-1)
    assert bool((chord <= spacing.unsqueeze(-1) + 10 * tol).all())
    lower = 2 * r * torch.sin(spacing / (2 * r))  # chord of an arc of that length
    assert bool((chord >= lower.unsqueeze(-1) - 10 * tol).all())
    # Heading continuity and curvature <= 1/r.
    dheading = (pts[..., 1:, 2] - pts[..., :-1, 2]).abs()
    assert bool((dheading <= spacing.unsqueeze(-1) / r + 10 * tol).all())
    # Heading agrees with the direction of motion (tangent).
    mid = pts[..., 1:, :2] - pts[..., :-1, :2]
    move = torch.atan2(mid[..., 1], mid[..., 0])
    avg = (pts[..., 1:, 2] + pts[..., :-1, 2]) / 2
    err = torch.remainder(move - avg + math.pi, 2 * math.pi) - math.pi
    moving = chord > 1e-3
    assert float(err[moving].abs().max()) < 1e-2


def test_sample_step_and_radius_tensor():
    start = torch.tensor([[0.0, 0.0, 0.0], [1.0, 2.0, 1.0]], dtype=torch.float64)
    goal = torch.tensor([[5.0, 1.0, 2.0], [-4.0, 2.0, -1.0]], dtype=torch.float64)
    radius = torch.tensor([1.0, 0.5], dtype=torch.float64)
    path = shortest_path(start, goal, radius)
    pts = sample(start, goal, radius, step=0.1)
    S = pts.shape[-2]
    assert S == math.ceil(float(path.length.max()) / 0.1) + 1
    assert bool((path.length / (S - 1) <= 0.1 + 1e-12).all())
    # Per-element radius gives the same result as separate calls.
    for b in range(2):
        single = shortest_path(start[b], goal[b], float(radius[b]))
        assert float(single.length) == pytest.approx(float(path.length[b]))
    torch.testing.assert_close(sample(start, goal, radius, num=S), pts)


def test_batch_independence():
    q0s, q1s = random_pairs(12, 8)
    start, goal = torch.tensor(q0s, dtype=torch.float64), torch.tensor(q1s, dtype=torch.float64)
    full = shortest_path(start, goal, 1.0)
    for b in range(12):
        one = shortest_path(start[b : b + 1], goal[b : b + 1], 1.0)
        assert float(one.length[0]) == float(full.length[b])


def test_validation():
    s = torch.zeros(4, 3)
    with pytest.raises(ValueError, match="start"):
        shortest_path(torch.zeros(4, 2), s, 1.0)
    with pytest.raises(ValueError, match="goal"):
        shortest_path(s, torch.zeros(5, 3), 1.0)
    with pytest.raises(ValueError, match="goal"):
        shortest_path(s, torch.zeros(4, 3, dtype=torch.float64), 1.0)
    with pytest.raises(ValueError, match="radius"):
        shortest_path(s, s, 0.0)
    with pytest.raises(ValueError, match="radius"):
        shortest_path(s, s, -1.0)
    with pytest.raises(ValueError, match="radius"):
        shortest_path(s, s, float("nan"))
    with pytest.raises(ValueError, match="radius"):
        shortest_path(s, s, torch.ones(3))
    bad = s.clone()
    bad[1, 2] = float("nan")
    with pytest.raises(ValueError, match="start"):
        shortest_path(bad, s, 1.0)
    with pytest.raises(ValueError, match="start"):
        shortest_path(torch.zeros(4, 3, dtype=torch.int64), s, 1.0)
    with pytest.raises(ValueError, match="step/num"):
        sample(s, s, 1.0)
    with pytest.raises(ValueError, match="step/num"):
        sample(s, s, 1.0, num=3, step=0.1)
    with pytest.raises(ValueError, match="num"):
        sample(s, s, 1.0, num=1)
    with pytest.raises(ValueError, match="step"):
        sample(s, s, 1.0, step=-0.5)
    with pytest.raises(ValueError, match="path"):
        sample(s, s, 1.0, shortest_path(s[:2], s[:2], 1.0), num=3)
    assert isinstance(shortest_path(s, s, 1.0), DubinsPath)


def test_float32_matches_float64():
    q0s, q1s = random_pairs(2000, 9, spread=15)
    start, goal = torch.tensor(q0s, dtype=torch.float64), torch.tensor(q1s, dtype=torch.float64)
    a = shortest_path(start, goal, 2.0)
    b = shortest_path(start.float(), goal.float(), 2.0)
    assert b.length.dtype == torch.float32
    torch.testing.assert_close(b.length.double(), a.length, atol=5e-3, rtol=0)
