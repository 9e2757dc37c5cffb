"""One-tree-at-a-time reference of ``torchcomm.mcts.search`` in plain Python (private).

Written from the same equations (DESIGN.md §2, module docstring of ``torchcomm.mcts``)
with Python lists and objects, for the tests and the benchmark. Given the same uniform
numbers it makes the same choices as the batched search.
"""

from __future__ import annotations

import math


class Node:
    __slots__ = ("vertex", "parent", "action", "depth", "cost", "children", "count", "reward", "n_visits", "stamp", "rollout")

    def __init__(self, vertex, parent, action, depth, cost, num_actions):
        self.vertex = vertex
        self.parent = parent
        self.action = action
        self.depth = depth
        self.cost = cost
        self.children = [-1] * num_actions
        self.count = 0.0  # discounted count of the edge into this node, as of `stamp`
        self.reward = 0.0  # discounted reward sum, as of `stamp`
        self.n_visits = 0  # visits of this node as a parent
        self.stamp = 0
        self.rollout = [vertex]


class RefGraph:
    """Plain-Python copy of a ``Graph``: adjacency lists and cover sets."""

    def __init__(self, graph):
        succ = graph.succ.tolist()
        lens = graph.edge_len.tolist()
        cover = graph.vertex_cover.tolist()
        self.succ = succ
        self.lens = lens
        self.cover = [[d for d, c in enumerate(row) if c] for row in cover]
        self.num_actions = len(succ[0]) if succ else 0
        # rollout order: by edge length, ties by action index (missing edges dropped)
        self.by_length = [sorted((a for a in range(self.num_actions) if succ[v][a] >= 0), key=lambda a: (lens[v][a], a))
                          for v in range(len(succ))]


def _feasible(g: RefGraph, v, cost, depth, budget, max_depth):
    if depth >= max_depth:
        return []
    return [a for a in range(g.num_actions) if g.succ[v][a] >= 0 and cost + g.lens[v][a] <= budget]


def _pick(allowed, u):
    n = len(allowed)
    return allowed[min(int(u * n), n - 1)]


class RefTree:
    """One search tree (node ``n`` created at simulation ``n``)."""

    def __init__(self, root, budget, *, num_nodes, max_depth, num_actions):
        self.nodes = [Node(root, -1, -1, 0, 0.0, num_actions)]
        self.budget = budget
        self.capacity = num_nodes
        self.max_depth = max_depth

    def search(self, g: RefGraph, weights, uniforms, *, gamma=0.9, c_p=1 / math.sqrt(2), first=False,
               epsilon=None, normalise=False):
        """``weights``: list [D]; ``uniforms``: list of S lists of H numbers.

        ``epsilon``: None = uniform rollouts, else epsilon-greedy on the marginal uncovered
        value (``rollout="greedy"``); ``normalise``: sibling min-max D-UCT (``normalise_uct``).
        """
        for u in uniforms:
            self._simulate(g, weights, u, gamma, c_p, first, epsilon, normalise)
        return self

    def _simulate(self, g, weights, u, gamma, c_p, first, epsilon=None, normalise=False):
        nodes, md = self.nodes, self.max_depth
        full = len(nodes) >= self.capacity
        path = [0]
        node = nodes[0]
        while True:
            feas = _feasible(g, node.vertex, node.cost, node.depth, self.budget, md)
            untried = [a for a in feas if node.children[a] < 0]
            if untried and not full:
                a = untried[0] if first else _pick(untried, u[0])
                v = g.succ[node.vertex][a]
                child = Node(v, path[-1], a, node.depth + 1, node.cost + g.lens[node.vertex][a], g.num_actions)
                node.children[a] = len(nodes)
                nodes.append(child)
                path.append(len(nodes) - 1)
                node = child
                expanded = True
                break
            kids = [(a, c) for a, c in enumerate(node.children) if c >= 0]
            if not kids:
                expanded = False
                break
            n_p = node.n_visits
            ts = [nodes[c].count * gamma ** (n_p - nodes[c].stamp) for _, c in kids]
            tot = max(sum(ts), 1.0)
            means = [nodes[c].reward / nodes[c].count for _, c in kids]
            if normalise:
                lo, hi = min(means), max(means)
                means = [(m - lo) / (hi - lo) if hi > lo else 0.0 for m in means]
            best, best_score = None, -math.inf
            for (a, c), tj, mean in zip(kids, ts, means):
                score = mean + 2 * c_p * math.sqrt(math.log(tot) / tj)
                if score > best_score:
                    best, best_score = c, score
            path.append(best)
            node = nodes[best]
        seq = [nodes[n].vertex for n in path]
        v, cost, depth = node.vertex, node.cost, node.depth
        covered = set()
        for x in seq:
            covered.update(g.cover[x])
        for k in range(md):
            feas = [] if depth >= md else [a for a in g.by_length[v] if cost + g.lens[v][a] <= self.budget]
            if not feas:
                break
            if epsilon is None:
                a = _pick(feas, u[1 + k])
            elif u[1 + k] < epsilon:
                a = feas[min(int(u[1 + k] / epsilon * len(feas)), len(feas) - 1)]
            else:  # largest marginal uncovered value, first (shortest) on ties
                gains = [sum(weights[d] for d in g.cover[g.succ[v][b]] if d not in covered) for b in feas]
                a = feas[gains.index(max(gains))]
            cost = cost + g.lens[v][a]
            v = g.succ[v][a]
            depth += 1
            seq.append(v)
            covered.update(g.cover[v])
        covered = set()
        for x in seq:
            covered.update(g.cover[x])
        r = sum(weights[d] for d in sorted(covered))
        if expanded:
            node.rollout = seq
        for p, c in zip(path[:-1], path[1:]):
            par, ch = nodes[p], nodes[c]
            par.n_visits += 1
            decay = gamma ** (par.n_visits - ch.stamp)
            ch.count = ch.count * decay + 1.0
            ch.reward = ch.reward * decay + r
            ch.stamp = par.n_visits
        return r

    def top_candidates(self, k):
        """List of up to ``k`` rollout sequences, best mean first (root last if needed)."""
        ranked = sorted(range(1, len(self.nodes)), key=lambda n: -self.nodes[n].reward / self.nodes[n].count)
        out = [self.nodes[n].rollout for n in ranked[:k]]
        if len(out) < k:
            out.append(self.nodes[0].rollout)
        return out
