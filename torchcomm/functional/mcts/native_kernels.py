"""numba kernels of the native backend: :func:`run_trees` (one compiled loop per tree over its
simulations: select, expand, rollout, reward, backup), the D-UCT choice :func:`best_child` /
:func:`resolve` and :func:`torch_sum`. One file: numba's ``cache=True`` tracks only the source
file of the function it compiled, so kernels that call each other must live together.

B trees, N nodes, A max actions, H max sequence length (``md = H - 1``), V graph vertices
(row ``V`` = the sink), D4 nibbles, W2 bitset words, C max disks per vertex, G discount powers.

Each kernel reproduces the torch eager kernels operation for operation in the tree's float
dtype (numba keeps ``float32 op float32`` in float32; every constant comes in as an array of
that dtype). Two torch behaviours are emulated rather than recomputed:

* ``Tensor.sum`` over a contiguous last dimension (:func:`torch_sum`): the order of ATen's
  ``cascade_sum`` (``W`` SIMD lanes, 4 accumulators, a scalar tail, then the lanes in order).
* ``torch.log`` (SLEEF) is not libm's ``log``: they differ in the last bit for a few percent of
  float32 inputs. The D-UCT choice is made with ``log (1 +- 4 eps)`` (which brackets +- 2 ulps;
  every score is monotone in it);
  when the choice is the same over the whole interval it is torch's choice. Otherwise the node is
  left *pending*: the tree pauses after that simulation, the caller computes the exact
  ``torch.log`` of the pending totals and :func:`resolve` finishes the choice.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_OPT = dict(cache=True, error_model="numpy", nogil=True)

# consts (tree dtype) and ints (integer options): index of each entry
TWO_CP, EPS, LEN_FLOOR, ONE, FMAX, EPS4 = 0, 1, 2, 3, 4, 5
FIRST, NORMALISE, POLICY, LANES, S_END, FORCE_PENDING = 0, 1, 2, 3, 4, 5
UNIFORM, GREEDY, RATIO = 0, 1, 2  # policy codes

__all__ = ["run_trees", "best_child", "resolve", "torch_sum"]


@njit(**_OPT)
def torch_sum(x, n, W):
    """``x[:n].sum()`` in the order of ATen's CPU ``cascade_sum`` for a contiguous row
    (``W`` lanes per SIMD vector, ``n < 64 W``; accumulators in ``x``'s dtype)."""
    zero = x.dtype.type(0.0)
    # 4 (vector) accumulators over groups of 4 vectors, the remaining vectors into the first, then
    # the scalar tail, then the first accumulator's lanes in order (each lane summed on its own).
    # A row shorter than one vector is ATen's scalar row_sum: the same with one lane of width 1.
    if n < W:
        W = 1
    nv = n // W
    m = nv // 4
    total = zero
    for i in range(nv * W, n):
        total += x[i]
    for lane in range(W):
        a0 = a1 = a2 = a3 = zero
        for i in range(m):
            base = 4 * i * W + lane
            a0 += x[base]
            a1 += x[base + W]
            a2 += x[base + 2 * W]
            a3 += x[base + 3 * W]
        for i in range(4 * m, nv):
            a0 += x[i * W + lane]
        a0 += a1
        a0 += a2
        a0 += a3
        total += a0
    return total


@njit(**_OPT)
def _children_stats(b, p, children, edge_count, edge_reward, n_visits, stamp, gamma_pow, normalise, tj, mean):
    """``tj [A]`` (0 where unexpanded) and the (normalised) means of node ``p``'s children;
    returns the number of expanded children and the last one's action."""
    A = children.shape[2]
    npv = n_visits[b, p]
    lo, hi, nan = np.inf, -np.inf, False
    n_exp = last = 0
    for a in range(A):
        c = children[b, p, a]
        cnt = edge_count[b, cc := (c if c >= 0 else 0)]  # unexpanded -> the root, whose edge count is 0
        k = npv - stamp[b, cc]
        tj[a] = cnt * gamma_pow[k if k > 0 else 0]
        if c >= 0:  # unexpanded children's means are masked out (never read)
            v = mean[a] = edge_reward[b, cc] / cnt
            n_exp, last = n_exp + 1, a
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
    return n_exp, last


@njit(**_OPT)
def _argmax_scores(children, b, p, tj, mean, two_cp, L, use_log):
    """torch's ``max(-1).indices`` over the expanded children's scores (first max; NaN wins)."""
    A = children.shape[2]
    best, bv, bnan = -1, -np.inf, False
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
    n_exp, last = _children_stats(b, p, children, edge_count, edge_reward, n_visits, stamp, gamma_pow, ints[NORMALISE],
                                  tj, mean)
    two_cp, minus = consts[TWO_CP], consts.dtype.type(-1.0)
    if n_exp <= 1:  # no choice to make (a lone child wins whatever its score, even NaN)
        return (children[b, p, last] if n_exp else -1), minus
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
    if ints[FORCE_PENDING]:  # tests: every log-dependent choice through the exact path
        return -1, tot
    L = math.log(tot)  # > 0; L (1 +- 4 eps) brackets L +- 2 ulps
    Llo, Lhi = L - L * consts[EPS4], L + L * consts[EPS4]
    # the choice at log + 2 ulps and the runner-up's score there (an upper bound of its score)
    jb, bv, second = -1, -np.inf, -np.inf
    for a in range(A):
        if children[b, p, a] < 0:
            continue
        sc = mean[a] + two_cp * math.sqrt(Lhi / tj[a])
        if sc != sc:
            return -1, tot  # NaN: torch's rule on the exact value (resolve)
        if jb < 0 or sc > bv:
            if jb >= 0:
                second = bv
            jb, bv = a, sc
        elif sc > second:
            second = sc
    if jb < 0:
        return -1, minus
    lo_b = mean[jb] + two_cp * math.sqrt(Llo / tj[jb])
    if lo_b > second:  # beats every other child's upper bound: torch's choice
        return children[b, p, jb], minus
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


@njit(**_OPT)
def _count_within(walk_inf, v, c, cap):
    """Feasible prefix of vertex ``v``'s length-sorted row from path length ``c`` (``<= cap``)."""
    A = walk_inf.shape[1]
    if walk_inf[v, A - 1] + c <= cap:  # the whole (sorted) row: the common case far from the budget
        return A
    n = 0
    while n < A and walk_inf[v, n] + c <= cap:
        n += 1
    return n


@njit(**_OPT)
def _policy_step(b, rv, n, uk, walk_succ, walk_len, vertex_disks, value_weights, covered, consts, ints, row):
    """Column of the rollout step at ``rv`` (``n >= 1`` feasible actions)."""
    code = ints[POLICY]
    ft = consts.dtype.type
    if code == UNIFORM:
        return int(uk * ft(n))
    eps = consts[EPS]
    if eps > 0 and uk < eps:
        c = int(uk / eps * ft(n))
        return c if c < n - 1 else n - 1
    C = vertex_disks.shape[1]
    zero = ft(0.0)
    one = consts[ONE]
    best, bv, bnan = 0, -np.inf, False
    for j in range(n):  # marginal uncovered value of each feasible successor
        nxt = walk_succ[rv, j]
        for c in range(C):
            d = vertex_disks[nxt, c]
            row[c] = value_weights[b, d] * (zero if covered[d] else one)
        s = torch_sum(row, C, ints[LANES])
        if code == RATIO:
            ln = walk_len[rv, j]
            s = s / (ln if ln >= consts[LEN_FLOOR] else consts[LEN_FLOOR])
        if bnan:
            continue
        if s != s:
            best, bnan = j, True
        elif j == 0 or s > bv:
            best, bv = j, s
    return best


@njit(**_OPT)
def run_trees(u, s_begin, start, vertex, parent, action, depth, cost, children, edge_count, edge_reward, n_visits,
              stamp, rollout, num_nodes, budget, n_untried, best, len_nan, succ0, walk_inf, walk_succ, walk_len,
              cover_bits, vertex_disks, value_weights, reward_table, gamma_pow, consts, ints, pend_n, pend_p, pend_tot):
    """Simulations ``start[b] .. ints[S_END] - 1`` of every tree ``b`` (``u[s - s_begin, b]`` its
    draws), in place. A tree with a pending choice stops after that simulation (``start[b]`` is
    then its next simulation, ``pend_n[b]`` the pending nodes ``pend_p[b, :]`` with totals
    ``pend_tot[b, :]``). Returns the number of trees that paused."""
    B, N, A = children.shape
    H, D4, W2, C = rollout.shape[2], reward_table.shape[1], cover_bits.shape[1], vertex_disks.shape[1]
    md = H - 1
    ft = consts.dtype.type
    one, fmax = consts[ONE], consts[FMAX]
    s_end, first, lanes = ints[S_END], ints[FIRST], ints[LANES]
    informed = ints[POLICY] != UNIFORM
    paused = 0
    path = np.empty(H, dtype=np.int64)
    seq = np.empty(H, dtype=np.int64)
    untried = np.zeros(A, dtype=np.bool_)
    covered = np.zeros(value_weights.shape[1], dtype=np.bool_)
    bits = np.zeros(W2, dtype=np.int64)
    vals = np.empty(D4, dtype=consts.dtype)
    row = np.empty(C, dtype=consts.dtype)
    tj = np.empty(A, dtype=consts.dtype)
    mean = np.empty(A, dtype=consts.dtype)
    for b in range(B):
        pend_n[b] = 0
        bud = budget[b]
        cap = bud if bud <= fmax else fmax
        s = start[b]
        while s < s_end:
            ub = s - s_begin
            # select: follow the cached D-UCT choices to a node that expands or has no child
            not_full = num_nodes[b] < N
            cur = d = path[0] = 0
            do_exp = False
            while True:
                if not_full and n_untried[b, cur] > 0:
                    do_exp = True
                    break
                nxt = best[b, cur]
                if nxt < 0:
                    break
                cur = nxt
                d += 1
                path[d] = cur
            node = cur
            if do_exp:  # expand one untried feasible action (uniform among them, or the first)
                leaf = cur
                pv = vertex[b, leaf]
                pc = cost[b, leaf]
                total = 0
                for a in range(A):
                    untried[a] = (pc + len_nan[pv, a] <= bud) and children[b, leaf, a] < 0
                    total += untried[a]
                if first:
                    a = 0
                    while a < A and not untried[a]:
                        a += 1
                    if a == A:
                        a = 0
                else:
                    x = u[ub, b, 0] * ft(total)
                    a = cs = 0
                    for j in range(A - 1):
                        cs += untried[j]
                        if ft(cs) <= x:
                            a += 1
                new = num_nodes[b]
                nv = succ0[pv, a]
                nc = pc + len_nan[pv, a]
                nd = depth[b, leaf] + 1
                vertex[b, new] = nv
                parent[b, new] = leaf
                action[b, new] = a
                depth[b, new] = nd
                cost[b, new] = nc
                children[b, leaf, a] = new
                n_untried[b, new] = _count_within(walk_inf, nv, nc, cap) if nd < md else 0
                n_untried[b, leaf] -= 1
                num_nodes[b] += 1
                node = new
                d += 1
                path[d] = new
            # rollout from the node (its depth is d), then the reward of the full sequence
            for i in range(d + 1):
                seq[i] = vertex[b, path[i]]
            if informed:
                covered[:] = False
                for i in range(d + 1):
                    for c in range(C):
                        covered[vertex_disks[seq[i], c]] = True
            rv = seq[d]
            rc = cost[b, node]
            ln = d + 1
            for k in range(md - d):
                n = _count_within(walk_inf, rv, rc, cap)
                if n == 0:
                    break
                if informed:
                    col = _policy_step(b, rv, n, u[ub, b, 1 + k], walk_succ, walk_len, vertex_disks, value_weights,
                                       covered, consts, ints, row)
                else:  # uniform: inline (a call with this many array arguments costs more than the step)
                    col = int(u[ub, b, 1 + k] * ft(n))
                rc = rc + walk_inf[rv, col]
                rv = walk_succ[rv, col]
                seq[ln] = rv
                ln += 1
                if informed:
                    for c in range(C):
                        covered[vertex_disks[rv, c]] = True
            bits[:] = 0
            for i in range(ln):
                for w in range(W2):
                    bits[w] |= cover_bits[seq[i], w]
            for j in range(D4):
                byte = (bits[j // 16] >> (8 * ((j % 16) // 2))) & 255
                vals[j] = reward_table[b, j, (byte & 15) if j % 2 == 0 else (byte >> 4)]
            r = torch_sum(vals, D4, lanes)
            if do_exp:
                for i in range(H):
                    rollout[b, node, i] = seq[i] if i < ln else -1
            # backup: discounted edge statistics, then the path nodes' D-UCT choices
            for i in range(d):
                p = path[i]
                kk = path[i + 1]
                n_p = n_visits[b, p] + 1
                n_visits[b, p] = n_p
                decay = gamma_pow[n_p - stamp[b, kk]]
                edge_count[b, kk] = edge_count[b, kk] * decay + one
                edge_reward[b, kk] = edge_reward[b, kk] * decay + r
                stamp[b, kk] = n_p
            for i in range(d):
                p = path[i]
                ch, tot = best_child(b, p, children, edge_count, edge_reward, n_visits, stamp, gamma_pow, consts, ints,
                                     tj, mean)
                if tot < 0:
                    best[b, p] = ch
                else:
                    pend_p[b, pend_n[b]] = p
                    pend_tot[b, pend_n[b]] = tot
                    pend_n[b] += 1
            s += 1
            if pend_n[b] > 0:
                paused += 1
                break
        start[b] = s
    return paused
