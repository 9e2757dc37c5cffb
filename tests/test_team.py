"""The lock-step team runner: delivery semantics, rates, and end-to-end chain-game checks."""

import itertools

import pytest
import torch

from torchcomm.comm import AllToAll, BeliefPlanner, BernoulliChannel, NoComm, RandomRequests
from torchcomm.objectives import Chain
from torchcomm.team import BetaSchedule, apply_delivery, gradient_step, init_team, run_team


def rand_dist(shape, g, dtype=torch.float64):
    q = torch.rand(shape, generator=g, dtype=dtype) + 0.01
    return q / q.sum(-1, keepdim=True)


def test_apply_delivery_matches_loop():
    g = torch.Generator().manual_seed(0)
    E, R, K = 2, 4, 3
    copies = rand_dist((E, R, R, K), g)
    own = rand_dist((E, R, K), g)
    delivered = torch.rand(E, R, R, generator=g) < 0.5
    out = apply_delivery(copies, own, delivered)
    for e, i, j in itertools.product(range(E), range(R), range(R)):
        exp = own[e, j] if (delivered[e, i, j] or i == j) else copies[e, i, j]
        assert torch.equal(out[e, i, j], exp)


def test_beta_schedule():
    b = BetaSchedule(1.0, 0.5, 0.2)
    torch.testing.assert_close(b(0, 4, dtype=torch.float64), torch.tensor([1.0, 0.5, 0.25, 0.2], dtype=torch.float64))
    with pytest.raises(ValueError, match="gamma"):
        BetaSchedule(1.0, 1.5, 0.1)
    with pytest.raises(ValueError, match="beta_min"):
        BetaSchedule(1.0, 0.9, 0.0)


def _run(policy, iterations=40, E=20, channel=None, seed=0):
    ch = Chain(4, 4)
    g = torch.Generator().manual_seed(seed)
    q0 = rand_dist((E, 4, 4), g)
    return run_team(ch, q0, policy, iterations=iterations, local_step=gradient_step(ch, 0.5),
                    beta_schedule=BetaSchedule(1.0, 0.95, 0.05), horizon=getattr(policy, "horizon", 1),
                    channel=channel, generator=g)


def test_rates_and_utilities_of_reference_policies():
    full = _run(AllToAll(), iterations=100)
    none = _run(NoComm(), iterations=100)
    assert full.comm_rate == 1.0 and none.comm_rate == 0.0
    assert float(full.utility[-1].mean()) > 2.9  # converges to the optimum 3
    assert float(none.utility[-1].mean()) < float(full.utility[-1].mean()) - 0.5
    rnd = _run(RandomRequests(0.2))
    assert abs(rnd.comm_rate - 0.2) < 0.03
    lossy = _run(AllToAll(), channel=BernoulliChannel(0.5))
    assert abs(lossy.comm_rate - 0.5) < 0.03


def test_planned_extremes_and_chain_claims():
    ch = Chain(4, 4)
    mk = lambda th: BeliefPlanner(ch, 3, theta=th, num_particles=10, alpha=0.5, noise_scale=0.1)
    never = _run(mk(float("inf")))
    none = _run(NoComm())
    assert never.comm_rate == 0.0
    torch.testing.assert_close(never.utility, none.utility)  # nothing delivered: the same trajectory
    zero = _run(mk(0.0))
    far = torch.tensor([[abs(i - j) > 1 for j in range(4)] for i in range(4)])
    assert not zero.requests[..., far].any()  # non-neighbours never
    mid = _run(mk(1e-2))
    assert 0 < mid.comm_rate < zero.comm_rate
    # the first iteration starts from exact copies: the planner must not need everything at once
    assert float(zero.utility[-1].mean()) > 2.9


def test_tensor_theta_batches_a_sweep():
    ch = Chain(4, 4)
    thetas = torch.tensor([0.0, 1e-2, float("inf")], dtype=torch.float64).repeat_interleave(10).view(-1, 1, 1)
    res = _run(BeliefPlanner(ch, 3, theta=thetas, num_particles=10, alpha=0.5, noise_scale=0.1), E=30)
    per = res.delivered.double().sum((0, 2, 3)).view(3, 10).mean(1)
    assert per[0] > per[1] > per[2] and per[2] == 0


def test_init_team_bad_input():
    with pytest.raises(ValueError, match="q0"):
        init_team(torch.ones(3, 3), AllToAll())
    with pytest.raises(ValueError, match="q0"):
        init_team(torch.ones(2, 3, 3), AllToAll())
    with pytest.raises(ValueError, match="iterations"):
        _run(AllToAll(), iterations=0)
