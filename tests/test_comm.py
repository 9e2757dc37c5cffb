"""Policies and channels: the batched planner against a per-pair loop, rates, resets."""

import itertools

import pytest
import torch

from torchcomm._reference import uncertainty_table_loop
from torchcomm.belief import point_belief
from torchcomm.comm import (
    AllToAll,
    BeliefPlanner,
    BernoulliChannel,
    ContentionChannel,
    NoChannel,
    NoComm,
    PerfectChannel,
    RandomRequests,
    greedy,
    make_channel,
    make_policy,
)
from torchcomm.objectives import Chain, Coverage


def rand_dist(shape, g, dtype=torch.float64):
    q = torch.rand(shape, generator=g, dtype=dtype) + 0.01
    return q / q.sum(-1, keepdim=True)


def brute_force_first_request(sigma, theta):
    """Cheapest feasible schedule over all 2^T, ties by accumulated sigma: returns a_0, cost."""
    T = sigma.shape[0]
    best = None
    for sched in itertools.product([0, 1], repeat=T):
        tau, acc, ok = 0, 0.0, True
        for t in range(1, T + 1):
            tau = 0 if sched[t - 1] else tau + 1
            s = float(sigma[t - 1, tau])
            if s > theta:
                ok = False
                break
            acc += s
        if ok:
            key = (sum(sched), acc)
            if best is None or key < best[0]:
                best = (key, sched)
    return best


@pytest.mark.parametrize("horizon", [1, 3])
def test_planner_matches_per_pair_loop(horizon):
    g = torch.Generator().manual_seed(horizon)
    E, R, K, D, P = 2, 4, 3, 6, 5
    cov = Coverage(torch.rand(D, generator=g, dtype=torch.float64))
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.4
    views = rand_dist((E, R, R, K), g)
    planner = BeliefPlanner(cov, horizon, theta=2e-3, num_particles=P, alpha=0.3, noise_scale=0.2)
    state = rand_dist((E, R, R, P, K), g)
    betas = torch.full((horizon,), 0.3, dtype=torch.float64)
    d = planner.decide(state, views, cover, betas=betas, generator=torch.Generator().manual_seed(11))
    noise = torch.randn(E, 1, R, horizon, P, K, generator=torch.Generator().manual_seed(11), dtype=torch.float64)
    for e in range(E):
        sig = uncertainty_table_loop(views[e], state[e], cov, (cover[e],), 0.3, betas, 0.2, horizon, noise[e])
        torch.testing.assert_close(d.sigma[e], sig)
        for i in range(R):
            for j in range(R):
                if i == j:
                    assert not d.requests[e, i, j]
                    continue
                (cost, acc), sched = brute_force_first_request(sig[i, j], 2e-3)
                assert int(d.cost[e, i, j]) == cost
                assert bool(d.requests[e, i, j]) == bool(sched[0]) or _tied(sig[i, j], 2e-3, cost, acc)


def _tied(sigma, theta, cost, acc):
    # another schedule with the same (cost, acc) and the other first action exists
    T = sigma.shape[0]
    firsts = set()
    for sched in itertools.product([0, 1], repeat=T):
        tau, a, ok = 0, 0.0, True
        for t in range(1, T + 1):
            tau = 0 if sched[t - 1] else tau + 1
            s = float(sigma[t - 1, tau])
            ok &= s <= theta
            a += s
        if ok and sum(sched) == cost and abs(a - acc) < 1e-12:
            firsts.add(sched[0])
    return len(firsts) == 2


def test_observe_resets_delivered_and_advances_the_rest():
    g = torch.Generator().manual_seed(3)
    E, R = 3, 4
    views = rand_dist((E, R, R, R), g)
    planner = BeliefPlanner(Chain(R, R), 2, theta=1e-3, num_particles=6, alpha=0.5, noise_scale=0.1)
    state = planner.init(views)
    assert torch.equal(state, point_belief(views, 6))
    d = planner.decide(state, views, betas=0.2, generator=g)
    delivered = torch.rand(E, R, R, generator=g) < 0.5
    new_views = rand_dist((E, R, R, R), g)
    new = planner.observe(state, d, delivered, new_views)
    for e, i, j in itertools.product(range(E), range(R), range(R)):
        if delivered[e, i, j]:
            assert torch.equal(new[e, i, j], new_views[e, i, j].expand(6, R))
        else:
            assert torch.equal(new[e, i, j], d.advanced[e, i, j])


def test_stateless_policies():
    g = torch.Generator().manual_seed(4)
    views = torch.full((200, 5, 5, 3), 1 / 3)
    eye = torch.eye(5, dtype=torch.bool)
    a = AllToAll().decide(None, views)
    assert torch.equal(a.requests, ~eye.expand(200, 5, 5))
    assert not NoComm().decide(None, views).requests.any()
    r = RandomRequests(0.2).decide(None, views, generator=g).requests
    assert not r[:, eye].any()
    n = 200 * 20
    rate = float(r.sum()) / n
    assert abs(rate - 0.2) < 4 * (0.2 * 0.8 / n) ** 0.5


def test_greedy_is_horizon_one_and_extremes():
    g = torch.Generator().manual_seed(5)
    R = 4
    views = rand_dist((2, R, R, R), g)
    gr = greedy(Chain(R, R), 1e-3, num_particles=4, alpha=0.5, noise_scale=0.1)
    assert gr.horizon == 1 and gr.name == "greedy"
    st = gr.init(views)
    d0 = BeliefPlanner(Chain(R, R), 3, theta=0.0, num_particles=4, alpha=0.5, noise_scale=0.1).decide(st, views, betas=0.2, generator=g)
    near = torch.tensor([[abs(i - j) == 1 for j in range(R)] for i in range(R)])
    assert torch.equal(d0.requests, near.expand(2, R, R))  # theta = 0: every neighbour, nobody else
    dinf = BeliefPlanner(Chain(R, R), 3, theta=float("inf"), num_particles=4, alpha=0.5, noise_scale=0.1).decide(st, views, betas=0.2, generator=g)
    assert not dinf.requests.any()


def test_channels():
    g = torch.Generator().manual_seed(6)
    req = torch.rand(400, 6, 6, generator=g) < 0.5
    assert torch.equal(PerfectChannel().deliver(req), req)
    assert not NoChannel().deliver(req).any()
    d = BernoulliChannel(0.3).deliver(req, generator=g)
    assert not (d & ~req).any()
    kept = float(d.sum()) / float(req.sum())
    assert abs(kept - 0.7) < 4 * (0.21 / float(req.sum())) ** 0.5
    c = ContentionChannel(3.0).deliver(req, generator=g)
    assert not (c & ~req).any()
    n = req.sum((-1, -2)).double()
    expected = (3.0 / n).clamp(max=1) * n
    assert abs(float(c.sum((-1, -2)).double().sum() - expected.sum())) < 4 * float(expected.sum()) ** 0.5
    assert torch.equal(ContentionChannel(1e9).deliver(req, generator=g), req)


def test_factories_and_bad_input():
    assert make_policy("all-to-all").name == "all-to-all"
    assert make_policy("random", p=0.3).p == 0.3
    assert make_policy("greedy", objective=Chain(3, 3), theta=0.1).horizon == 1
    assert make_channel("bernoulli", loss=0.1).loss == 0.1
    with pytest.raises(ValueError, match="name"):
        make_policy("sometimes")
    with pytest.raises(ValueError, match="random"):
        make_policy("random", q=0.3)
    with pytest.raises(ValueError, match="p"):
        RandomRequests(1.5)
    with pytest.raises(ValueError, match="theta"):
        BeliefPlanner(Chain(3, 3), 2, theta=-1.0)
    with pytest.raises(ValueError, match="horizon"):
        BeliefPlanner(Chain(3, 3), 0, theta=0.1)
    with pytest.raises(ValueError, match="num_particles"):
        BeliefPlanner(Chain(3, 3), 2, theta=0.1, num_particles=0)
    with pytest.raises(ValueError, match="name"):
        make_channel("radio")
    with pytest.raises(ValueError, match="loss"):
        BernoulliChannel(-0.1)
    with pytest.raises(ValueError, match="capacity"):
        ContentionChannel(0.0)
    with pytest.raises(ValueError, match="requests"):
        PerfectChannel().deliver(torch.ones(3, 3))
    with pytest.raises(ValueError, match="views"):
        AllToAll().decide(None, torch.ones(3, 2, 2))
