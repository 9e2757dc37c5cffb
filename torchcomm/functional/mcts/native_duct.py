"""numba D-UCT choice of the native backend (:func:`best_child`, :func:`resolve`) and the
emulation of torch's summation order (:func:`torch_sum`).

B trees, N nodes, A max actions.

* ``Tensor.sum`` over a contiguous last dimension (:func:`torch_sum`): the order of ATen's
  ``cascade_sum`` (``W`` SIMD lanes, 4 accumulators, a scalar tail, then the lanes in order).
* ``torch.log`` (SLEEF) is not libm's ``log``: they differ in the last bit for a few percent of
  float32 inputs. The D-UCT choice is made with ``log`` +- 2 ulps (every score is monotone in it);
  when the choice is the same for the whole interval it is the choice torch makes. Otherwise
  the node is left *pending*: the tree pauses after that simulation, the caller computes the
  exact ``torch.log`` of the pending totals and :func:`resolve` finishes the choice.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_OPT = dict(cache=True, error_model="numpy", nogil=True)

# consts (tree dtype): index of each constant
TWO_CP, EPS, LEN_FLOOR, ONE, FMAX = 0, 1, 2, 3, 4
# ints: index of each integer option
FIRST, NORMALISE, POLICY, LANES, S_END = 0, 1, 2, 3, 4
UNIFORM, GREEDY, RATIO = 0, 1, 2  # policy codes

__all__ = ["torch_sum", "best_child", "resolve"]


@njit(**_OPT)
def torch_sum(x, n, W):
    """``x[:n].sum()`` in the order of ATen's CPU ``cascade_sum`` for a contiguous row
    (``W`` lanes per SIMD vector, ``n < 64 W``; accumulators in ``x``'s dtype)."""
    zero = x.dtype.type(0.0)
    if n < W:  # scalar row_sum: 4 interleaved accumulators, tail into the first
        a0 = zero
        a1 = zero
        a2 = zero
        a3 = zero
        m = n // 4
        for i in range(m):
            a0 += x[4 * i]
            a1 += x[4 * i + 1]
            a2 += x[4 * i + 2]
            a3 += x[4 * i + 3]
        for i in range(4 * m, n):
            a0 += x[i]
        a0 += a1
        a0 += a2
        a0 += a3
        return a0
    nv = n // W
    m = nv // 4
    acc = np.zeros((4, W), dtype=x.dtype)
    for i in range(m):
        for k in range(4):
            base = (4 * i + k) * W
            for lane in range(W):
                acc[k, lane] += x[base + lane]
    for i in range(4 * m, nv):
        for lane in range(W):
            acc[0, lane] += x[i * W + lane]
    for k in range(1, 4):
        for lane in range(W):
            acc[0, lane] += acc[k, lane]
    total = zero
    for i in range(nv * W, n):
        total += x[i]
    for lane in range(W):
        total += acc[0, lane]
    return total


@njit(**_OPT)
def _children_stats(b, p, children, edge_count, edge_reward, n_visits, stamp, gamma_pow, normalise, tj, mean):
    """``tj [A]`` (0 where unexpanded) and the (normalised) means of node ``p``'s children."""
    A = children.shape[2]
    npv = n_visits[b, p]
    lo = np.inf
    hi = -np.inf
    nan = False
    for a in range(A):
        c = children[b, p, a]
        cc = c if c >= 0 else 0  # unexpanded -> the root, whose edge count is 0
        cnt = edge_count[b, cc]
        k = npv - stamp[b, cc]
        tj[a] = cnt * gamma_pow[k if k > 0 else 0]
        mean[a] = edge_reward[b, cc] / cnt
        if c >= 0:
            v = mean[a]
            if v != v:
                nan = True
            if v < lo:
                lo = v
            if v > hi:
                hi = v
    if normalise:
        rng = hi - lo
        ok = (rng > 0) and not nan
        zero = mean.dtype.type(0.0)
        for a in range(A):
            if ok:
                mean[a] = (mean[a] - mean.dtype.type(lo)) / mean.dtype.type(rng)
            else:
                mean[a] = zero


@njit(**_OPT)
def _argmax_scores(children, b, p, tj, mean, two_cp, L, use_log):
    """torch's ``max(-1).indices`` over the expanded children's scores (first max; NaN wins)."""
    A = children.shape[2]
    best = -1
    bv = -np.inf
    bnan = False
    for a in range(A):
        if children[b, p, a] < 0:
            continue
        s = mean[a] + two_cp * math.sqrt(L / tj[a]) if use_log else mean[a]
        if bnan:
            continue
        if s != s:
            best, bnan = a, True
        elif best < 0 or s > bv:
            best, bv = a, s
    return best


@njit(**_OPT)
def best_child(b, p, children, edge_count, edge_reward, n_visits, stamp, gamma_pow, consts, ints, tj, mean):
    """D-UCT choice at node ``p`` of tree ``b``: ``(child or -1, pending total or -1)``.

    The second value is ``tot = sum_j t_j`` (>= 1) when the choice depends on the last bits of
    ``log(tot)`` (then the first value is meaningless), else ``-1``.
    """
    _children_stats(b, p, children, edge_count, edge_reward, n_visits, stamp, gamma_pow, ints[NORMALISE], tj, mean)
    two_cp = consts[TWO_CP]
    minus = consts.dtype.type(-1.0)
    if two_cp == 0:
        a = _argmax_scores(children, b, p, tj, mean, two_cp, two_cp, False)
        return (children[b, p, a] if a >= 0 else -1), minus
    A = children.shape[2]
    tot = torch_sum(tj, A, ints[LANES])
    one = consts[ONE]
    if tot < one:  # clamp(min=1); NaN stays NaN
        tot = one
    if tot == one:  # log(1) = 0 exactly in libm and SLEEF
        a = _argmax_scores(children, b, p, tj, mean, two_cp, tot - one, True)
        return (children[b, p, a] if a >= 0 else -1), minus
    L = math.log(tot)
    ninf = consts.dtype.type(-np.inf)
    pinf = consts.dtype.type(np.inf)
    Llo = np.nextafter(np.nextafter(L, ninf), ninf)
    Lhi = np.nextafter(np.nextafter(L, pinf), pinf)
    if Llo < 0:
        Llo = tot - tot
    jb = _argmax_scores(children, b, p, tj, mean, two_cp, Lhi, True)
    if jb < 0:
        return -1, minus
    lo_b = mean[jb] + two_cp * math.sqrt(Llo / tj[jb])
    certain = lo_b == lo_b
    for a in range(A):
        if not certain:
            break
        if a == jb or children[b, p, a] < 0:
            continue
        if mean[a] == mean[jb] and tj[a] == tj[jb]:
            continue  # the same score for every log value: the lower index wins, as in torch
        hi_a = mean[a] + two_cp * math.sqrt(Lhi / tj[a])
        if not (lo_b > hi_a or (lo_b == hi_a and jb < a)):
            certain = False
    if certain:
        return children[b, p, jb], minus
    return -1, tot


@njit(**_OPT)
def resolve(pend_b, pend_p, logs, children, edge_count, edge_reward, n_visits, stamp, gamma_pow, consts, ints, best):
    """Finish the pending D-UCT choices with the exact ``logs`` (``torch.log`` of their totals)."""
    A = children.shape[2]
    tj = np.empty(A, dtype=consts.dtype)
    mean = np.empty(A, dtype=consts.dtype)
    for i in range(pend_b.shape[0]):
        b, p = pend_b[i], pend_p[i]
        _children_stats(b, p, children, edge_count, edge_reward, n_visits, stamp, gamma_pow, ints[NORMALISE], tj, mean)
        a = _argmax_scores(children, b, p, tj, mean, consts[TWO_CP], logs[i], True)
        best[b, p] = children[b, p, a] if a >= 0 else -1
