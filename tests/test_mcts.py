"""Tests of the batched Dec-MCTS tree search (torchcomm.mcts)."""

from __future__ import annotations

import math

import pytest
import torch

from torchcomm._mcts_reference import RefGraph, RefTree
from torchcomm.mcts import Graph, edge_stats, init_tree, path_cost, search, top_candidates

INF = math.inf


def random_graph(V, A, D, seed, *, p_none=0.3, dtype=torch.float64):
    """Random directed graph with dyadic edge lengths (exact sums) and random disks."""
    g = torch.Generator().manual_seed(seed)
    succ = torch.randint(0, V, (V, A), generator=g)
    succ[torch.rand(V, A, generator=g) < p_none] = -1
    lens = (torch.randint(1, 9, (V, A), generator=g).to(dtype)) / 4
    lens[succ < 0] = INF
    cover = torch.rand(V, D, generator=g) < 2.0 / V
    return Graph(succ, lens, cover)


def dyadic_weights(B, D, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 9, (B, D), generator=g).to(dtype) / (8 * D) * 4


def two_child_graph():
    succ = torch.tensor([[1, 2], [-1, -1], [-1, -1]])
    lens = torch.tensor([[1.0, 1.0], [INF, INF], [INF, INF]], dtype=torch.float64)
    cover = torch.tensor([[False, False], [True, False], [False, True]])
    return Graph(succ, lens, cover)


# --------------------------------------------------------------------------- discounting


def test_discounting_matches_hand_computation():
    g = two_child_graph()
    gamma = 0.9
    tree = init_tree(torch.tensor([0]), torch.tensor([1.0], dtype=torch.float64), num_nodes=8, max_depth=2, num_actions=2)
    # c_p = 0: greedy on the discounted mean, so the selections are known by hand:
    # u=1 expand A (first untried), u=2 expand B, then A (1 > .5), A (.558 > .5),
    # B (.5 > .346), B (.789 > .346), B (.480 > .346).
    weights = [(1.0, 0.0), (1.0, 0.5), (0.2, 0.5), (0.0, 0.5), (0.0, 1.0), (0.0, 0.0), (0.0, 0.25)]
    chosen = ["A", "B", "A", "A", "B", "B", "B"]
    for s, w in enumerate(weights):
        tree = search(tree, g, torch.tensor([w], dtype=torch.float64), 1, gamma=gamma, c_p=0.0, expand="first")
        n = s + 1
        hand = {}
        for child, node in (("A", 1), ("B", 2)):
            us = [u for u in range(1, n + 1) if chosen[u - 1] == child]
            rew = [weights[u - 1][0 if child == "A" else 1] for u in us]
            cnt = sum(gamma ** (n - u) for u in us)
            tot = sum(gamma ** (n - u) * r for u, r in zip(us, rew))
            hand[node] = (cnt, tot / cnt if cnt else 0.0, max(us) if us else 0)
        count, mean = edge_stats(tree, gamma=gamma)
        assert int(tree.n_visits[0, 0]) == n
        for node, (cnt, mu, last) in hand.items():
            if node >= int(tree.num_nodes[0]):
                continue
            assert float(count[0, node]) == pytest.approx(cnt, rel=1e-12)
            assert float(mean[0, node]) == pytest.approx(mu, rel=1e-12)
            assert int(tree.stamp[0, node]) == last
    # the stored (lazy) value is exact as of the stamp: B was last updated at u=7
    assert float(tree.edge_count[0, 2]) == pytest.approx(gamma**5 + gamma**2 + gamma + 1, rel=1e-12)
    assert float(tree.edge_count[0, 1]) == pytest.approx(gamma**3 + gamma + 1, rel=1e-12)
    # A was not chosen after u=4: its current count decayed by gamma^(7-4)
    assert float(count[0, 1]) == pytest.approx(gamma**6 + gamma**4 + gamma**3, rel=1e-12)


def test_gamma_one_is_plain_counts():
    g = two_child_graph()
    tree = init_tree(torch.tensor([0]), torch.tensor([1.0], dtype=torch.float64), num_nodes=3, max_depth=1, num_actions=2)
    tree = search(tree, g, torch.tensor([[0.5, 0.25]], dtype=torch.float64), 20, gamma=1.0, expand="first")
    count, mean = edge_stats(tree, gamma=1.0)
    assert float(count[0, 1] + count[0, 2]) == 20.0
    torch.testing.assert_close(mean[0, 1:], torch.tensor([0.5, 0.25], dtype=torch.float64))


# --------------------------------------------------------------------------- known optimum


def fork_graph():
    # 0 -> 1, 2, 3; 1 -> 4, 5; 2 -> 6, 7; 3 -> 8; every edge has length 1.
    succ = torch.full((9, 3), -1)
    for v, kids in {0: [1, 2, 3], 1: [4, 5], 2: [6, 7], 3: [8]}.items():
        succ[v, : len(kids)] = torch.tensor(kids)
    lens = torch.where(succ >= 0, 1.0, INF)
    cover = torch.zeros(9, 4, dtype=torch.bool)
    cover[7, 0] = True  # heavy disk down branch 2
    cover[1, 1] = cover[4, 1] = True
    cover[3, 2] = cover[8, 2] = True
    cover[5, 3] = True
    return Graph(succ, lens, cover), torch.tensor([0.6, 0.2, 0.15, 0.1])


def test_best_path_is_top_candidate_in_every_tree():
    g, w = fork_graph()
    roots = torch.tensor([0, 0, 0, 0, 1, 2])
    B = roots.numel()
    tree = init_tree(roots, torch.full((B,), 2.0), num_nodes=101, max_depth=4, num_actions=3)
    tree = search(tree, g, w.expand(B, 4).clone(), 100, generator=torch.Generator().manual_seed(1))
    paths, cover, valid = top_candidates(tree, g, 3)
    assert bool(valid.all())
    best = {0: [0, 2, 7], 1: [1, 5], 2: [2, 7]}
    for b in range(B):
        want = best[int(roots[b])]
        assert paths[b, 0, : len(want)].tolist() == want
        assert bool((paths[b, 0, len(want):] == -1).all())
        assert cover[b, 0].tolist() == (g.vertex_cover[torch.tensor(want)].any(0)).tolist()


# --------------------------------------------------------------------------- budgets and edges


def _feasible_from(g, v, cost, depth, budget, max_depth):
    if depth >= max_depth:
        return False
    return bool(((g.succ[v] >= 0) & (cost + g.edge_len[v] <= budget)).any())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_budget_never_exceeded_and_paths_follow_edges(seed):
    V, A, D, B, S, md = 30, 4, 12, 5, 60, 7
    g = random_graph(V, A, D, seed)
    gen = torch.Generator().manual_seed(100 + seed)
    roots = torch.randint(0, V, (B,), generator=gen)
    budget = torch.rand(B, generator=gen, dtype=torch.float64) * 6
    budget[0] = 0.0
    tree = init_tree(roots, budget, num_nodes=S // 2, max_depth=md, num_actions=A)
    tree = search(tree, g, torch.rand(B, D, generator=gen, dtype=torch.float64), S, generator=gen)
    assert bool((tree.cost <= budget[:, None]).all())
    paths, cover, valid = top_candidates(tree, g, 6)
    pc = path_cost(paths, g)
    assert bool((pc[valid] <= budget[:, None].expand_as(pc)[valid]).all())
    assert bool((paths[~valid] == -1).all())
    assert bool((paths[..., 0][valid] == roots[:, None].expand_as(valid)[valid]).all())
    # every stored rollout: starts at the root, passes the node, follows edges, within
    # budget, and stops only when no feasible action is left (or at max_depth)
    for b in range(B):
        for n in range(int(tree.num_nodes[b])):
            seq = tree.rollout[b, n]
            L = int((seq >= 0).sum())
            assert bool((seq[:L] >= 0).all()) and bool((seq[L:] == -1).all())
            assert int(seq[0]) == int(roots[b]) and int(seq[tree.depth[b, n]]) == int(tree.vertex[b, n])
            c = float(path_cost(seq, g))
            assert c <= float(budget[b])
            if n > 0:
                assert not _feasible_from(g, int(seq[L - 1]), c, L - 1, float(budget[b]), md)
    assert bool((tree.num_nodes <= S // 2).all())


def test_path_cost_by_hand():
    g = two_child_graph()
    paths = torch.tensor([[[0, 1, -1], [0, -1, -1], [1, 0, -1], [-1, -1, -1]]])
    torch.testing.assert_close(path_cost(paths, g), torch.tensor([[1.0, 0.0, INF, 0.0]], dtype=torch.float64))


# --------------------------------------------------------------------------- batch independence


def test_batch_independence_with_same_draws():
    V, A, D, B, S, md = 25, 3, 10, 4, 40, 6
    g = random_graph(V, A, D, 7)
    gen = torch.Generator().manual_seed(5)
    roots = torch.tensor([0, 3, 3, 11])
    budget = torch.tensor([3.0, 4.0, 4.0, 2.5], dtype=torch.float64)
    w = torch.rand(B, D, generator=gen, dtype=torch.float64)
    w[2] = 0.0  # zero weights in one tree must not change the others
    u = torch.rand(S, B, md + 1, generator=gen, dtype=torch.float64)
    tree = search(init_tree(roots, budget, num_nodes=S + 1, max_depth=md, num_actions=A), g, w, S, uniforms=u, c_p=0.5)
    for b in range(B):
        alone = search(init_tree(roots[b : b + 1], budget[b : b + 1], num_nodes=S + 1, max_depth=md, num_actions=A),
                       g, w[b : b + 1], S, uniforms=u[:, b : b + 1], c_p=0.5)
        for name, x, y in zip(tree._fields, tree, alone):
            torch.testing.assert_close(x[b : b + 1], y, rtol=0, atol=0, msg=f"field {name}, tree {b}")
    # changing tree 2's weights leaves the others bit-identical
    w2 = w.clone()
    w2[2] = 1.0
    tree2 = search(init_tree(roots, budget, num_nodes=S + 1, max_depth=md, num_actions=A), g, w2, S, uniforms=u, c_p=0.5)
    keep = torch.tensor([0, 1, 3])
    for x, y in zip(tree, tree2):
        torch.testing.assert_close(x[keep], y[keep], rtol=0, atol=0)


def test_generator_reproducible_and_float32():
    g = random_graph(20, 3, 8, 3, dtype=torch.float32)
    make = lambda: init_tree(torch.tensor([0, 5]), torch.tensor([3.0, 3.0]), num_nodes=30, max_depth=5, num_actions=3)
    w = torch.rand(2, 8)
    t1 = search(make(), g, w, 29, generator=torch.Generator().manual_seed(3))
    t2 = search(make(), g, w, 29, generator=torch.Generator().manual_seed(3))
    for x, y in zip(t1, t2):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    assert t1.edge_count.dtype == torch.float32


# --------------------------------------------------------------------------- reference


def _compare_with_reference(tree, refs, rtol=1e-12):
    for b, ref in enumerate(refs):
        n = len(ref.nodes)
        assert int(tree.num_nodes[b]) == n
        nodes = ref.nodes
        assert tree.vertex[b, :n].tolist() == [x.vertex for x in nodes]
        assert tree.parent[b, :n].tolist() == [x.parent for x in nodes]
        assert tree.action_from_parent[b, :n].tolist() == [x.action for x in nodes]
        assert tree.depth[b, :n].tolist() == [x.depth for x in nodes]
        assert tree.children[b, :n].tolist() == [x.children for x in nodes]
        assert tree.n_visits[b, :n].tolist() == [x.n_visits for x in nodes]
        assert tree.stamp[b, :n].tolist() == [x.stamp for x in nodes]
        H = tree.rollout.shape[-1]
        assert tree.rollout[b, :n].tolist() == [x.rollout + [-1] * (H - len(x.rollout)) for x in nodes]
        dt = tree.edge_count.dtype
        torch.testing.assert_close(tree.cost[b, :n], torch.tensor([x.cost for x in nodes], dtype=dt), rtol=rtol, atol=0)
        torch.testing.assert_close(tree.edge_count[b, :n], torch.tensor([x.count for x in nodes], dtype=dt), rtol=rtol, atol=0)
        torch.testing.assert_close(tree.edge_reward[b, :n], torch.tensor([x.reward for x in nodes], dtype=dt), rtol=rtol, atol=1e-15)


@pytest.mark.parametrize(
    "seed,expand,gamma,c_p,cap",
    [(0, "first", 0.9, 0.7, None), (1, "random", 0.9, 1 / math.sqrt(2), None), (2, "random", 1.0, 0.3, None),
     (3, "random", 0.6, 2.0, 12), (4, "first", 0.95, 0.0, 8)],
)
def test_batched_matches_reference(seed, expand, gamma, c_p, cap):
    V, A, D, B, S, md = 40, 4, 16, 3, 50, 8
    g = random_graph(V, A, D, seed)
    gen = torch.Generator().manual_seed(1000 + seed)
    roots = torch.randint(0, V, (B,), generator=gen)
    budget = (torch.randint(4, 24, (B,), generator=gen) / 4).to(torch.float64)
    N = S + 1 if cap is None else cap  # cap: a full tree keeps simulating without expanding
    tree = init_tree(roots, budget, num_nodes=N, max_depth=md, num_actions=A)
    rg = RefGraph(g)
    refs = [RefTree(int(roots[b]), float(budget[b]), num_nodes=N, max_depth=md, num_actions=A) for b in range(B)]
    for it in range(2):  # two calls with different weights (the others' plans changed)
        w = dyadic_weights(B, D, 10 * seed + it)
        u = torch.rand(S, B, md + 1, generator=gen, dtype=torch.float64)
        tree = search(tree, g, w, S, gamma=gamma, c_p=c_p, expand=expand, uniforms=u)
        for b, ref in enumerate(refs):
            ref.search(rg, w[b].tolist(), u[:, b].tolist(), gamma=gamma, c_p=c_p, first=expand == "first")
        _compare_with_reference(tree, refs)
    paths, _, valid = top_candidates(tree, g, 5)
    for b, ref in enumerate(refs):
        want = ref.top_candidates(5)
        got = [[x for x in p if x >= 0] for p, ok in zip(paths[b].tolist(), valid[b].tolist()) if ok]
        assert got == want


def test_tiny_trees_root_included_when_too_few_nodes():
    g = two_child_graph()
    tree = init_tree(torch.tensor([0, 1]), torch.tensor([1.0, 1.0], dtype=torch.float64), num_nodes=5, max_depth=2, num_actions=2)
    tree = search(tree, g, torch.tensor([[1.0, 0.5], [1.0, 0.5]], dtype=torch.float64), 4, generator=torch.Generator().manual_seed(0))
    paths, cover, valid = top_candidates(tree, g, 4)
    assert valid.tolist() == [[True, True, True, False], [True, False, False, False]]
    assert paths[0, :3, :2].tolist() == [[0, 1], [0, 2], [0, -1]]
    assert paths[1, 0].tolist() == [1, -1, -1]  # vertex 1 has no action: the root is the only node
    assert cover[1, 0].tolist() == [True, False]
    assert bool((paths[0, 3] == -1).all()) and not bool(cover[0, 3].any())


# --------------------------------------------------------------------------- validation


def test_validation_errors():
    g = two_child_graph()
    ok = dict(num_nodes=4, max_depth=2, num_actions=2)
    with pytest.raises(ValueError, match="budget"):
        init_tree(torch.tensor([0]), torch.tensor([-1.0]), **ok)
    with pytest.raises(ValueError, match="budget: expected shape"):
        init_tree(torch.tensor([0]), torch.tensor([1.0, 2.0]), **ok)
    with pytest.raises(ValueError, match="root"):
        init_tree(torch.tensor([0.0]), torch.tensor([1.0]), **ok)
    with pytest.raises(ValueError, match="num_nodes"):
        init_tree(torch.tensor([0]), torch.tensor([1.0]), num_nodes=0, max_depth=2, num_actions=2)
    tree = init_tree(torch.tensor([0]), torch.tensor([1.0], dtype=torch.float64), **ok)
    w = torch.ones(1, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match="num_simulations"):
        search(tree, g, w, 0)
    with pytest.raises(ValueError, match="gamma"):
        search(tree, g, w, 1, gamma=0.5)
    with pytest.raises(ValueError, match="gamma"):
        search(tree, g, w, 1, gamma=1.1)
    with pytest.raises(ValueError, match="c_p"):
        search(tree, g, w, 1, c_p=-1.0)
    with pytest.raises(ValueError, match=r"value_weights: expected shape \(1, 2\)"):
        search(tree, g, torch.ones(1, 3), 1)
    with pytest.raises(ValueError, match="expand"):
        search(tree, g, w, 1, expand="best")
    with pytest.raises(ValueError, match="uniforms"):
        search(tree, g, w, 2, uniforms=torch.rand(1, 1, 3))
    with pytest.raises(ValueError, match="graph.succ: expected A = 3"):
        search(init_tree(torch.tensor([0]), torch.tensor([1.0]), num_nodes=4, max_depth=2, num_actions=3), g, w, 1)
    with pytest.raises(ValueError, match="root vertices"):
        search(init_tree(torch.tensor([7]), torch.tensor([1.0]), **ok), g, w, 1)
    with pytest.raises(ValueError, match="graph.edge_len"):
        search(tree, Graph(g.succ, g.edge_len[:, :1], g.vertex_cover), w, 1)
    with pytest.raises(ValueError, match="k"):
        top_candidates(tree, g, 0)


def test_degenerate_sizes_one_action_no_disks_infinite_budget_one_node():
    g = Graph(torch.tensor([[1], [2], [-1]]), torch.tensor([[1.0], [1.0], [INF]]), torch.zeros(3, 0, dtype=torch.bool))
    full = search(init_tree(torch.tensor([0]), torch.tensor([INF]), num_nodes=1, max_depth=1, num_actions=1),
                  g, torch.zeros(1, 0), 3)
    assert int(full.num_nodes[0]) == 1 and int(full.n_visits[0, 0]) == 0  # full tree: roll out, never expand
    paths, cover, valid = top_candidates(full, g, 2)
    assert paths[0].tolist() == [[0, -1], [-1, -1]] and valid.tolist() == [[True, False]] and cover.shape == (1, 2, 0)
    t = search(init_tree(torch.tensor([0, 1]), torch.tensor([INF, 0.5]), num_nodes=5, max_depth=3, num_actions=1),
               g, torch.zeros(2, 0), 6)
    assert t.num_nodes.tolist() == [3, 1]  # chain 0-1-2 fully expanded; tree 1 cannot move (budget 0.5)
    assert t.rollout[0, 1].tolist() == [0, 1, 2, -1]
    assert t.n_visits[0].tolist() == [6, 5, 0, 0, 0] and int(t.n_visits[1, 0]) == 0


def test_expansion_and_rollout_are_uniform_over_feasible_actions():
    # root 0 -> {1, 2, 3, 4}; 1 -> {5, 6, 7, 8} where 7 is too far for the budget
    succ = torch.full((9, 4), -1)
    succ[0] = torch.tensor([1, 2, 3, 4])
    succ[1] = torch.tensor([5, 6, 7, 8])
    lens = torch.where(succ >= 0, 1.0, INF)
    lens[1, 2] = 5.0
    g = Graph(succ, lens, torch.zeros(9, 1, dtype=torch.bool))
    B = 4000
    gen = torch.Generator().manual_seed(0)
    tree = search(init_tree(torch.zeros(B, dtype=torch.int64), torch.full((B,), 2.0), num_nodes=2, max_depth=3, num_actions=4),
                  g, torch.zeros(B, 1), 1, generator=gen)
    first = torch.bincount(tree.vertex[:, 1], minlength=9)[1:5].double()
    assert bool(((first - B / 4).abs() < 4 * math.sqrt(B * 0.25 * 0.75)).all()), first  # 4 sigma
    from_1 = tree.rollout[tree.vertex[:, 1] == 1, 1, 2]
    counts = torch.bincount(from_1, minlength=9)[5:].double()
    m = from_1.numel()
    assert counts[2] == 0  # vertex 7 is over budget
    keep = counts[[0, 1, 3]]
    assert bool(((keep - m / 3).abs() < 4 * math.sqrt(m * (1 / 3) * (2 / 3))).all()), counts


def test_inplace_matches_copy_and_copy_leaves_input_alone():
    g = random_graph(20, 3, 8, 11)
    make = lambda: init_tree(torch.tensor([0, 4, 9]), torch.tensor([3.0, 2.0, 4.0], dtype=torch.float64),
                             num_nodes=25, max_depth=5, num_actions=3)
    w = dyadic_weights(3, 8, 1)
    u = torch.rand(24, 3, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    before = make()
    grown = search(before, g, w, 24, uniforms=u)
    for x, y in zip(before, make()):
        torch.testing.assert_close(x, y, rtol=0, atol=0)  # the input tree is untouched
    mine = make()
    out = search(mine, g, w, 24, uniforms=u, inplace=True)
    assert out.edge_count.data_ptr() == mine.edge_count.data_ptr()
    for x, y in zip(grown, out):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


def test_prepared_graph_gives_the_same_search():
    # prepare_graph validates and precomputes once; search must not change its results
    from torchcomm.mcts import prepare_graph

    gen = torch.Generator().manual_seed(21)
    V, A, D, B = 30, 4, 6, 5
    succ = torch.randint(0, V, (V, A), generator=gen)
    succ[torch.rand(V, A, generator=gen) < 0.3] = -1
    succ[:, 0] = (torch.arange(V) + 1) % V
    edge_len = torch.where(succ >= 0, torch.rand(V, A, generator=gen) + 0.1, torch.tensor(float("inf")))
    cover = torch.rand(V, D, generator=gen) < 0.3
    g = Graph(succ, edge_len, cover)
    w = torch.rand(B, D, generator=gen)
    tree = init_tree(torch.arange(B), torch.full((B,), 2.0), num_nodes=40, max_depth=6, num_actions=A)
    u = torch.rand(30, B, 7, generator=gen)
    a = search(tree, g, w, 30, uniforms=u)
    b = search(tree, prepare_graph(g, tree.cost.dtype), w, 30, uniforms=u)
    for x, y in zip(a, b):
        assert torch.equal(x, y)
    with pytest.raises(ValueError, match="graph"):
        search(tree, prepare_graph(g, torch.float64), w, 3, uniforms=u[:3])


# --------------------------------------------------------------------------- issue #8: kernels and levers


def _grow_both(seed, *, cap=None, ref_kw=None, **kw):
    """Grow batched trees and plain-Python references with the same uniforms (two calls)."""
    V, A, D, B, S, md = 40, 4, 16, 3, 40, 8
    g = random_graph(V, A, D, seed, p_none=0.2)
    g = Graph(g.succ, g.edge_len, torch.rand(V, D, generator=torch.Generator().manual_seed(seed)) < 0.15)
    gen = torch.Generator().manual_seed(2000 + seed)
    roots = torch.randint(0, V, (B,), generator=gen)
    budget = (torch.randint(8, 24, (B,), generator=gen) / 4).to(torch.float64)
    N = S + 1 if cap is None else cap
    tree = init_tree(roots, budget, num_nodes=N, max_depth=md, num_actions=A)
    rg = RefGraph(g)
    refs = [RefTree(int(roots[b]), float(budget[b]), num_nodes=N, max_depth=md, num_actions=A) for b in range(B)]
    for it in range(2):
        w = dyadic_weights(B, D, 10 * seed + it)
        u = torch.rand(S, B, md + 1, generator=gen, dtype=torch.float64)
        tree = search(tree, g, w, S, uniforms=u, c_p=0.4, **kw)
        for b, ref in enumerate(refs):
            ref.search(rg, w[b].tolist(), u[:, b].tolist(), c_p=0.4, **(ref_kw or {}))
    return tree, refs, g


@pytest.mark.parametrize("seed,epsilon,cap", [(0, 0.0, None), (1, 0.3, None), (2, 1.0, None), (3, 0.2, 10)])
def test_greedy_rollout_matches_reference(seed, epsilon, cap):
    # epsilon-greedy on the marginal uncovered value is deterministic given the uniforms
    tree, refs, _ = _grow_both(seed, cap=cap, rollout="greedy", rollout_epsilon=epsilon, ref_kw={"epsilon": epsilon})
    _compare_with_reference(tree, refs)


def test_greedy_rollout_takes_the_valuable_branch():
    # fork: 0 -> 1 (a disk worth 0.6) or 2 (nothing); epsilon = 0 always takes 1
    succ = torch.tensor([[1, 2], [-1, -1], [-1, -1]])
    lens = torch.tensor([[1.0, 0.5], [INF, INF], [INF, INF]], dtype=torch.float64)  # 2 is the shorter edge
    cover = torch.tensor([[False], [True], [False]])
    g = Graph(succ, lens, cover)
    B = 50
    t = init_tree(torch.zeros(B, dtype=torch.int64), torch.full((B,), 2.0, dtype=torch.float64), num_nodes=1,
                  max_depth=1, num_actions=2)
    t = search(t, g, torch.full((B, 1), 0.6, dtype=torch.float64), 1, rollout="greedy", rollout_epsilon=0.0,
               generator=torch.Generator().manual_seed(0))
    assert int(t.n_visits[0, 0]) == 0  # a full tree: no expansion, the rollout is only scored
    from torchcomm.functional import mcts as F
    from torchcomm.mcts import prepare_graph
    prep = prepare_graph(g, torch.float64)
    ctx = F.make_context(prep, torch.full((B, 1), 0.6, dtype=torch.float64), 0.9, 1)
    cov = torch.zeros(B, 2, dtype=torch.bool)
    roll = F.rollout(ctx, torch.zeros(B, dtype=torch.int64), torch.zeros(B, dtype=torch.float64),
                     torch.full((B,), 2.0, dtype=torch.float64), torch.rand(B, 1, dtype=torch.float64), cov,
                     F.epsilon_greedy_policy(0.0))
    assert roll[:, 0].tolist() == [1] * B and bool(cov[:, 0].all())


@pytest.mark.parametrize("seed,cap", [(4, None), (5, 12)])
def test_normalised_uct_matches_reference(seed, cap):
    tree, refs, _ = _grow_both(seed, cap=cap, normalise_uct=True, ref_kw={"normalise": True})
    _compare_with_reference(tree, refs)


def test_normalised_uct_is_scale_free():
    # min-max over siblings: scaling every weight by 1000 grows the identical tree
    g = random_graph(30, 4, 12, 8)
    gen = torch.Generator().manual_seed(9)
    make = lambda: init_tree(torch.tensor([0, 7]), torch.tensor([4.0, 4.0], dtype=torch.float64), num_nodes=41,
                             max_depth=6, num_actions=4)
    w = dyadic_weights(2, 12, 3)
    u = torch.rand(40, 2, 7, generator=gen, dtype=torch.float64)
    a = search(make(), g, w, 40, uniforms=u, normalise_uct=True)
    b = search(make(), g, w * 1024, 40, uniforms=u, normalise_uct=True)
    for f in ("children", "n_visits", "stamp", "rollout"):
        assert torch.equal(getattr(a, f), getattr(b, f)), f
    c = search(make(), g, w * 1024, 40, uniforms=u)  # plain D-UCT does depend on the scale
    assert not torch.equal(c.children, a.children)


def test_softmax_rollout_is_boltzmann_over_marginal_values():
    # root 0 -> 1, 2, 3, 4 with disk values 0.4, 0.2, 0, 0 (disk 0 already covered by the root,
    # so successor 4's disk 0 is worth nothing); 1-step walks in 8000 trees
    succ = torch.full((5, 4), -1)
    succ[0] = torch.tensor([1, 2, 3, 4])
    lens = torch.where(succ >= 0, 1.0, INF).to(torch.float64)
    cover = torch.zeros(5, 3, dtype=torch.bool)
    cover[0, 0] = cover[4, 0] = True
    cover[1, 1] = cover[2, 2] = True
    g = Graph(succ, lens, cover)
    from torchcomm.functional import mcts as F
    from torchcomm.mcts import prepare_graph
    B, T = 8000, 0.5
    w = torch.tensor([[0.4, 0.4, 0.2]], dtype=torch.float64).expand(B, 3).contiguous()
    ctx = F.make_context(prepare_graph(g, torch.float64), w, 0.9, 1)
    cov = torch.zeros(B, 4, dtype=torch.bool)
    cov[:, 0] = True
    u = torch.rand(B, 1, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    # the temperature is in units of the tree's largest weight, 0.4
    roll = F.rollout(ctx, torch.zeros(B, dtype=torch.int64), torch.zeros(B, dtype=torch.float64),
                     torch.full((B,), 1.0, dtype=torch.float64), u, cov, F.softmax_policy(T))
    counts = torch.bincount(roll[:, 0], minlength=5)[1:].double()
    gain = torch.tensor([0.4, 0.2, 0.0, 0.0], dtype=torch.float64)
    p = torch.softmax(gain / (T * 0.4), 0)
    sd = torch.sqrt(B * p * (1 - p))
    assert bool(((counts - B * p).abs() < 4 * sd).all()), (counts, B * p)


def test_custom_reward_equal_to_the_default_grows_the_same_tree():
    g = random_graph(30, 4, 12, 2)
    B = 3
    w = dyadic_weights(B, 12, 5)
    make = lambda: init_tree(torch.tensor([0, 4, 9]), torch.full((B,), 4.0, dtype=torch.float64), num_nodes=31,
                             max_depth=6, num_actions=4)
    u = torch.rand(30, B, 7, generator=torch.Generator().manual_seed(1), dtype=torch.float64)

    def coverage(paths):  # written independently: dense cover of the -1 padded paths
        c = g.vertex_cover[paths.clamp(min=0)] & (paths >= 0)[..., None]
        return (c.any(-2).to(w.dtype) * w).sum(-1)

    a = search(make(), g, w, 30, uniforms=u)
    b = search(make(), g, w, 30, uniforms=u, reward=coverage)
    for x, y in zip(a, b):  # same choices; sums of weights in another order
        torch.testing.assert_close(x, y, rtol=1e-12, atol=1e-15)
    # a different reward (prefer short paths) changes the search
    c = search(make(), g, w, 30, uniforms=u, reward=lambda p: -(p >= 0).sum(-1).to(w.dtype))
    assert not torch.equal(c.edge_reward, a.edge_reward)


def test_fixed_trip_kernels_equal_the_adaptive_eager_search():
    # search (eager, CPU) sizes the depth loops by the deepest node; the fixed-trip kernel
    # (what compile / accelerators run: no host reads) must grow the identical tree
    from torchcomm.functional import mcts as F
    from torchcomm.mcts import prepare_graph

    g = random_graph(40, 4, 16, 6)
    B, S, md = 4, 40, 8
    gen = torch.Generator().manual_seed(3)
    roots = torch.randint(0, 40, (B,), generator=gen)
    budget = torch.full((B,), 5.0, dtype=torch.float64)
    w = dyadic_weights(B, 16, 2)
    u = torch.rand(S, B, md + 1, generator=gen, dtype=torch.float64)
    for kw, opts in [({}, F.SimOptions(two_cp=0.8)),
                     ({"rollout": "greedy", "rollout_epsilon": 0.25, "normalise_uct": True},
                      F.SimOptions(two_cp=0.8, normalise=True, policy=F.epsilon_greedy_policy(0.25)))]:
        a = search(init_tree(roots, budget, num_nodes=S + 1, max_depth=md, num_actions=4), g, w, S, uniforms=u,
                   c_p=0.4, **kw)
        t = init_tree(roots, budget, num_nodes=S + 1, max_depth=md, num_actions=4)
        prep = prepare_graph(g, torch.float64)
        ctx = F.make_context(prep, w, 0.9, S + 1)
        scratch = F.tree_scratch(t, prep, ctx, opts, 0.9)
        for s in range(S):
            F.simulate(t, ctx, scratch, u[s], opts)
        for name, x, y in zip(a._fields, a, t):
            assert torch.equal(x, y), name


def test_new_keyword_validation():
    g = two_child_graph()
    tree = init_tree(torch.tensor([0]), torch.tensor([1.0], dtype=torch.float64), num_nodes=4, max_depth=2, num_actions=2)
    w = torch.ones(1, 2, dtype=torch.float64)
    with pytest.raises(ValueError, match="rollout"):
        search(tree, g, w, 1, rollout="best")
    with pytest.raises(ValueError, match="rollout_temperature"):
        search(tree, g, w, 1, rollout="softmax", rollout_temperature=0.0)
    with pytest.raises(ValueError, match="rollout_epsilon"):
        search(tree, g, w, 1, rollout="greedy", rollout_epsilon=1.5)
    with pytest.raises(ValueError, match="reward"):
        search(tree, g, w, 1, reward=3)


@pytest.mark.slow
def test_compiled_search_matches_eager():
    # the one compile test (tiny sizes): dyadic numbers, so rounding cannot differ
    g = random_graph(12, 3, 6, 1)
    B = 2
    make = lambda: init_tree(torch.tensor([0, 5]), torch.full((B,), 2.0, dtype=torch.float64), num_nodes=9,
                             max_depth=2, num_actions=3)
    w = dyadic_weights(B, 6, 0)
    u = torch.rand(8, B, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    a = search(make(), g, w, 8, uniforms=u, c_p=0.0)
    b = search(make(), g, w, 8, uniforms=u, c_p=0.0, compile=True)
    for name, x, y in zip(a._fields, a, b):
        assert torch.equal(x, y), name


def test_cached_choices_follow_a_change_of_c_p_between_calls():
    # the tree caches its D-UCT choices; a call with another c_p / normalisation recomputes them
    V, A, D, B, S, md = 30, 4, 16, 2, 30, 6
    g = random_graph(V, A, D, 12)
    gen = torch.Generator().manual_seed(12)
    roots = torch.tensor([0, 9])
    budget = torch.full((B,), 5.0, dtype=torch.float64)
    tree = init_tree(roots, budget, num_nodes=3 * S + 1, max_depth=md, num_actions=A)
    rg = RefGraph(g)
    refs = [RefTree(int(roots[b]), 5.0, num_nodes=3 * S + 1, max_depth=md, num_actions=A) for b in range(B)]
    for c_p, norm in [(0.05, False), (1.5, False), (0.3, True)]:
        w = dyadic_weights(B, D, int(c_p * 100))
        u = torch.rand(S, B, md + 1, generator=gen, dtype=torch.float64)
        tree = search(tree, g, w, S, uniforms=u, c_p=c_p, normalise_uct=norm)
        for b, ref in enumerate(refs):
            ref.search(rg, w[b].tolist(), u[:, b].tolist(), c_p=c_p, normalise=norm)
        _compare_with_reference(tree, refs)


# --------------------------------------------------------------------------- frozen baseline


def _frozen_baseline():
    """``benchmarks/_mcts_baseline.py``: the search before the issue #8 rewrite (frozen copy)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "_mcts_baseline.py"
    spec = importlib.util.spec_from_file_location("_mcts_baseline_frozen", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("dtype,cap,inf_budget,B", [(torch.float64, None, False, 1), (torch.float32, None, True, 3),
                                                    (torch.float32, 9, False, 6), (torch.float64, 14, True, 4)])
def test_default_search_matches_the_frozen_baseline(dtype, cap, inf_budget, B):
    # the eager default (adaptive loops, binary-search feasible counts, bitset cover, cached
    # D-UCT picks) must make every choice of the pre-#8 search and the same numbers. Floats are
    # compared to a few ulps only: torch's pow rounds gamma^k differently in its SIMD and its
    # scalar-tail paths (e.g. 0.9^31 in float32), and the baseline's decay of an edge takes one
    # or the other depending on the edge's position in its flattened batch (the new search
    # reads one table, the same for every tree).
    base = _frozen_baseline()
    V, A, D, S, md = 40, 5, 24, 45, 9
    g = random_graph(V, A, D, 30 + B, p_none=0.25, dtype=dtype)
    g = Graph(g.succ, g.edge_len, torch.rand(V, D, generator=torch.Generator().manual_seed(B)) < 0.12)
    gen = torch.Generator().manual_seed(40 + B)
    roots = torch.randint(0, V, (B,), generator=gen)
    # dyadic budgets and lengths: paths end exactly on the budget (the boundary of every count)
    budget = (torch.randint(2, 24, (B,), generator=gen) / 4).to(dtype)
    if inf_budget:
        budget[0] = INF
    N = S + 1 if cap is None else cap
    mine = init_tree(roots, budget, num_nodes=N, max_depth=md, num_actions=A)
    theirs = base.init_tree(roots, budget, num_nodes=N, max_depth=md, num_actions=A)
    for it in range(2):  # two calls: the cached choices and untried counts carry over
        w = torch.rand(B, D, generator=gen, dtype=dtype)
        u = torch.rand(S, B, md + 1, generator=gen, dtype=dtype)
        mine = search(mine, g, w, S, uniforms=u, c_p=0.3)
        theirs = base.search(theirs, g, w, S, uniforms=u, c_p=0.3)
        for name in base.Tree._fields:
            x, y = getattr(mine, name), getattr(theirs, name)
            if x.is_floating_point():
                tol = 8 * torch.finfo(dtype).eps
                torch.testing.assert_close(x, y, rtol=tol, atol=tol, msg=f"{name}, call {it}")
            else:
                assert torch.equal(x, y), (name, it)
    assert int(mine.n_visits[:, 0].max()) > 0


def test_binary_search_feasible_count_equals_the_comparison():
    # the rollout counts the feasible prefix with searchsorted on inf-padded sorted rows; it must
    # equal the plain count of (cost + len <= budget) on the NaN-padded rows, also for budget = inf,
    # exact boundaries and ties
    from torchcomm.functional import mcts as F

    gen = torch.Generator().manual_seed(0)
    for dt in (torch.float32, torch.float64):
        B, A = 500, 7
        lens = torch.sort((torch.randint(0, 6, (B, A), generator=gen) / 4).to(dt), 1).values
        missing = torch.arange(A)[None, :] >= torch.randint(0, A + 1, (B, 1), generator=gen)
        nan_rows = torch.where(missing, torch.full_like(lens, math.nan), lens)
        inf_rows = torch.nan_to_num(nan_rows, nan=math.inf)
        rc = (torch.randint(0, 8, (B, 1), generator=gen) / 4).to(dt)
        rc[:20] = math.inf  # a walk that took a missing edge past the budget
        bud = (torch.randint(0, 12, (B, 1), generator=gen) / 4).to(dt)
        bud[20:60] = math.inf
        want = ((nan_rows + rc) <= bud).sum(-1, keepdim=True)
        cap = bud.clamp(max=torch.finfo(dt).max)
        got = F.searchsorted_count(inf_rows + rc, cap)
        assert torch.equal(got, want)
        assert torch.equal(F.compare_count(inf_rows + rc, cap), want)


def test_bitset_cover_gives_the_nibble_reward():
    # coverage_reward ORs plain disk bitsets and splits them into nibbles; the nibbles (and so the
    # reward, summed in the same order) must be those of ORing the nibble words directly
    from torchcomm.functional import mcts as F
    from torchcomm.mcts import prepare_graph

    gen = torch.Generator().manual_seed(3)
    for D in (1, 31, 32, 33, 200):
        V, B, H = 25, 6, 11
        cover = torch.rand(V, D, generator=gen) < 0.2
        g = Graph(torch.zeros(V, 1, dtype=torch.int64), torch.ones(V, 1), cover)
        prep = prepare_graph(g, torch.float64)
        w = torch.rand(B, D, generator=gen, dtype=torch.float64)
        ctx = F.make_context(prep, w, 0.9, 4)
        seq = torch.randint(0, V + 1, (B, H), generator=gen)  # V = the sink
        words = prep.cover_nib[seq].clone()
        acc = words[:, 0]
        for j in range(1, H):
            acc = acc | words[:, j]
        D4 = ctx.reward_table.shape[1]
        nib = acc.view(torch.uint8)[:, :D4].long()
        want = F.flat_take(ctx.reward_table, ctx.table_base + nib).sum(-1)
        assert torch.equal(F.coverage_reward(ctx, seq), want)
        dense = (cover[seq.clamp(max=V - 1)] & (seq < V)[..., None]).any(1)
        torch.testing.assert_close(want, (dense.double() * w).sum(-1), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------- epsilon_mix


def _epsilon_mix_loop(informed, u, n, eps, dtype):
    """Plain-Python reference of the epsilon-uniform step, element by element (numpy scalars in
    the tensor's dtype: the kernel's arithmetic, ``u / eps`` then ``* n``, in that precision)."""
    import numpy as np

    f = np.float32 if dtype == torch.float32 else np.float64
    out = []
    for c, uu, nn in zip(informed.reshape(-1).tolist(), u.reshape(-1).tolist(), n.reshape(-1).tolist()):
        uu = f(uu)
        if eps > 0 and uu < f(eps):
            out.append(min(int(uu / f(eps) * f(nn)), max(nn - 1, 0)))
        else:
            out.append(c)
    return torch.tensor(out, dtype=torch.int64).view(informed.shape)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(1,), (3,), (2, 3)])
def test_epsilon_mix_matches_loop_reference(dtype, shape):
    from torchcomm.functional import mcts as F

    g = torch.Generator().manual_seed(len(shape) * 10 + shape[-1])
    for eps in (0.0, 0.1, 0.37, 1.0):
        for _ in range(20):
            n = torch.randint(0, 6, shape, generator=g)
            informed = torch.randint(0, 6, shape, generator=g)
            u = torch.rand(shape, generator=g, dtype=dtype)
            u = torch.where(torch.rand(shape, generator=g) < 0.2, torch.full_like(u, eps), u)  # u == eps: informed
            got = F.epsilon_mix(informed, u, n, eps)
            assert got.dtype == torch.int64 and got.shape == informed.shape
            assert torch.equal(got, _epsilon_mix_loop(informed, u, n, eps, dtype)), (eps, u, n)
            ok = n >= 1
            assert bool(((got < n) | ~ok | (got == informed)).all())  # a uniform column is feasible
    # u just below 1 with epsilon = 1: the last feasible column, never n
    u1 = torch.full((4,), 1.0 - torch.finfo(dtype).eps / 2, dtype=dtype)
    assert F.epsilon_mix(torch.zeros(4, dtype=torch.int64), u1, torch.tensor([1, 2, 3, 5]), 1.0).tolist() == [0, 1, 2, 4]


def test_epsilon_mix_is_uniform_on_a_fraction_epsilon_of_the_draws():
    # an evenly spaced grid of M numbers u: exactly the u < epsilon take the uniform step, and
    # those spread evenly over the n columns (one grid point of slack per column for rounding)
    from torchcomm.functional import mcts as F

    M, eps, n = 100_000, 0.25, 7
    u = (torch.arange(M, dtype=torch.float64) + 0.5) / M
    col = F.epsilon_mix(torch.full((M,), -1, dtype=torch.int64), u, torch.full((M,), n), eps)
    assert int((col == -1).sum()) == int((u >= eps).sum()) == 75_000
    counts = torch.bincount(col[col >= 0], minlength=n)
    assert counts.shape == (n,) and bool(((counts - eps * M / n).abs() <= 1).all()), counts


def test_every_epsilon_rule_takes_its_uniform_step_from_epsilon_mix(monkeypatch):
    # the greedy rule and Dec-MCTS's ratio / lookahead rules all mix in the uniform step through
    # the one helper (patched here: each rule returns what the helper returns, with its own epsilon)
    from torchcomm.decmcts import rollouts
    from torchcomm.functional import mcts as F
    from torchcomm.functional.mcts import policies
    from torchcomm.mcts import prepare_graph

    seen = []

    def fake(informed, u, n, epsilon):
        seen.append(epsilon)
        return torch.full_like(informed, -7)

    monkeypatch.setattr(policies, "epsilon_mix", fake)
    monkeypatch.setattr(rollouts, "epsilon_mix", fake)
    g = random_graph(8, 3, 4, 0)
    B = 5
    ctx = F.make_context(prepare_graph(g, torch.float64), dyadic_weights(B, 4, 0), 0.9, 1)
    args = (torch.arange(B), torch.zeros(B, dtype=torch.float64), torch.full((B,), 2),
            torch.rand(B, dtype=torch.float64, generator=torch.Generator().manual_seed(0)),
            torch.zeros(B, 5, dtype=torch.bool))
    pols = [F.epsilon_greedy_policy(0.3), rollouts.ratio_policy(0.2),
            rollouts.lookahead_policy(torch.full((B,), 3.0, dtype=torch.float64), epsilon=0.1)]
    for pol in pols:
        assert pol(ctx, *args).tolist() == [-7] * B
    assert seen == [0.3, 0.2, 0.1]


# every name importable from the former single module torchcomm/functional/mcts.py (before the
# issue #10 split), public (the former private aliases are gone), with the module that now defines it
_OLD_FUNCTIONAL_MCTS_NAMES = {
    "tree": ["ROOT_INDEX", "NO_NODE", "NO_PARENT", "NO_ACTION", "NO_VERTEX", "UNVISITED", "UNKNOWN", "Graph", "Tree"],
    "graph": ["PreparedGraph", "build_prepared_graph", "NIB_SHIFT"],
    "context": ["SearchContext", "Scratch", "SimOptions", "make_context"],
    "indexing": [  # issue #10: the former private names (_SMALL, _take, ...) are gone, these are their public names
                 "SMALL_INDEX_COUNT", "flat_take", "flat_put", "pick_allowed", "searchsorted_count", "compare_count"],
    "selection": ["best_children", "select"],
    "scratch": ["make_scratch", "tree_scratch"],
    "expansion": ["expand"],
    "policies": ["uniform_policy", "marginal_values", "softmax_policy", "epsilon_greedy_policy",
                 # issue #10: the epsilon-uniform step the greedy and Dec-MCTS's ratio rules share (new)
                 "epsilon_mix"],
    "rollouts": ["rollout"],
    "reward": ["assemble_sequence", "coverage_reward"],
    "backprop": ["backup"],
    "simulation": ["simulate", "walk_and_score"],
}


def test_functional_mcts_modules_import_no_private_name_from_each_other():
    # issue #10: the package's modules use each other's public names (the old private aliases are
    # gone from the package and their modules)
    import re
    from pathlib import Path

    from torchcomm.functional import mcts as F

    for p in Path(F.__file__).parent.glob("*.py"):
        if p.stem == "__init__":
            continue
        for names in re.findall(r"^from torchcomm[\w.]* import \(?([^)\n]*(?:\n[^)\n]*)*?)\)?$", p.read_text(), re.M):
            private = [n.strip() for n in names.replace("\n", ",").split(",") if n.strip().startswith("_")]
            assert not private, (p.name, private)
    from torchcomm.functional.mcts import graph, indexing

    gone = ["_take", "_put", "_pick", "_searchsorted_count", "_compare_count", "_SMALL", "_NIB_SHIFT"]
    assert not [(m.__name__, n) for m in (F, graph, indexing) for n in gone if hasattr(m, n)]  # the old aliases


def test_functional_mcts_layout_one_job_per_module_and_every_old_name():
    # issue #10: the package reads as the architecture (one job per module, each < 300 lines) and
    # re-exports every name of the former module as the very object its defining module holds
    import importlib
    import typing
    from pathlib import Path

    import torchcomm.functional as TF
    from torchcomm.functional import mcts as F

    pkg = Path(F.__file__).parent
    mods = sorted(p.stem for p in pkg.glob("*.py") if p.stem != "__init__")
    # the native backend's modules (not re-exported by the package: they import numba)
    assert mods == sorted([*_OLD_FUNCTIONAL_MCTS_NAMES, "native", "native_kernels"])
    for p in pkg.glob("*.py"):  # native_kernels: one file for numba's cache (< 400, the project rule)
        assert len(p.read_text().splitlines()) < (400 if p.stem == "native_kernels" else 300), p.name
    seen = set()
    for mod, names in _OLD_FUNCTIONAL_MCTS_NAMES.items():
        m = importlib.import_module(f"torchcomm.functional.mcts.{mod}")
        for name in names:
            assert name not in seen, name
            seen.add(name)
            assert getattr(F, name) is getattr(m, name), (mod, name)
            obj = getattr(m, name)
            if callable(obj) and hasattr(obj, "__module__"):
                assert obj.__module__ == m.__name__, (mod, name)  # defined there, not re-imported
        public = [n for n in names if not n.startswith("_")]
        assert sorted(getattr(m, "__all__")) == sorted(public), mod
    # the old module's __all__, unchanged, and its incidental imports
    assert sorted(F.__all__) == sorted(n for names in _OLD_FUNCTIONAL_MCTS_NAMES.values() for n in names
                                       if not n.startswith("_"))
    assert (F.math, F.torch, F.Tensor, F.Callable, F.NamedTuple) == (math, torch, torch.Tensor, typing.Callable,
                                                                     typing.NamedTuple)
    assert TF.mcts is F
    # the modules that composed the search share one object per kernel (no copies)
    from torchcomm.functional.mcts import backprop, expansion, simulation

    assert simulation.select is F.select and simulation.expand is F.expand and simulation.backup is F.backup
    assert simulation.rollout is F.rollout and simulation.coverage_reward is F.coverage_reward
    assert backprop.best_children is F.best_children and expansion.flat_take is F.flat_take is backprop.flat_take
    # the checked layer and the planner still hold the same objects
    import torchcomm.mcts as M
    from torchcomm.decmcts import planner

    assert M.F is F and planner.F is F and M.Graph is F.Graph
    assert not [n for n in ("_pick", "_take", "_put", "_prepare_graph") if hasattr(M, n)]  # old aliases gone (#10)


def test_top_candidates_accepts_the_prepared_graph():
    # DecMCTS passes its PreparedGraph (validated once) instead of re-checking the graph every step
    from torchcomm.mcts import prepare_graph

    g = random_graph(12, 3, 6, 4)
    t = init_tree(torch.tensor([0, 5]), torch.full((2,), 3.0, dtype=torch.float64), num_nodes=20, max_depth=5,
                  num_actions=3)
    t = search(t, g, dyadic_weights(2, 6, 1), 19, generator=torch.Generator().manual_seed(0))
    for a, b in zip(top_candidates(t, g, 4), top_candidates(t, prepare_graph(g, torch.float64), 4)):
        assert torch.equal(a, b)
    with pytest.raises(ValueError, match="A = 3 actions"):
        top_candidates(t, prepare_graph(random_graph(12, 4, 6, 4)), 4)
