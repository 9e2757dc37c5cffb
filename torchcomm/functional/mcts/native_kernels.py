"""numba kernels of the native backend: :func:`run_trees`, one compiled loop per tree over its
simulations (select, expand, rollout, reward, backup, D-UCT choices).

B trees, N nodes, A max actions, H max sequence length (``md = H - 1``), V graph vertices
(row ``V`` = the sink), D reward disks, D4 nibbles, W2 bitset words, C max disks per vertex,
G discount powers, S simulations.

Each kernel reproduces the torch eager kernels of this package exactly, operation for operation
in the tree's float dtype (numba keeps ``float32 op float32`` in float32; every constant comes in
as an array of that dtype); torch's summation order and ``log`` are matched as
:mod:`torchcomm.functional.mcts.native_duct` says.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from torchcomm.functional.mcts.native_duct import (EPS, FIRST, FMAX, LANES, LEN_FLOOR, ONE, POLICY, RATIO, S_END,
                                                    UNIFORM, best_child, torch_sum)

_OPT = dict(cache=True, error_model="numpy", nogil=True)

__all__ = ["run_trees"]


@njit(**_OPT)
def _count_within(walk_inf, v, c, cap):
    """Feasible prefix of vertex ``v``'s length-sorted row from path length ``c`` (``<= cap``)."""
    A = walk_inf.shape[1]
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
    best = 0
    bv = -np.inf
    bnan = False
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
    H = rollout.shape[2]
    md = H - 1
    V = walk_inf.shape[0] - 1
    D4 = reward_table.shape[1]
    W2 = cover_bits.shape[1]
    D1 = value_weights.shape[1]
    C = vertex_disks.shape[1]
    ft = consts.dtype.type
    one = consts[ONE]
    fmax = consts[FMAX]
    s_end = ints[S_END]
    first = ints[FIRST]
    lanes = ints[LANES]
    informed = ints[POLICY] != UNIFORM
    paused = 0
    path = np.empty(H, dtype=np.int64)
    seq = np.empty(H, dtype=np.int64)
    untried = np.zeros(A, dtype=np.bool_)
    covered = np.zeros(D1, dtype=np.bool_)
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
            cur = 0
            d = 0
            path[0] = 0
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
                    a = 0
                    cs = 0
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
                col = _policy_step(b, rv, n, u[ub, b, 1 + k], walk_succ, walk_len, vertex_disks, value_weights,
                                   covered, consts, ints, row)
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
