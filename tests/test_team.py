"""The lock-step team runner: delivery semantics, rates, and end-to-end chain-game checks."""

import itertools

import pytest
import torch

from torchcomm.comm import AllToAll, BeliefPlanner, BernoulliChannel, CommPolicy, NoComm, RandomRequests, make_channel
from torchcomm.objectives import Chain, Coverage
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


class _Recording(CommPolicy):
    """All-to-all that records the temperatures it is given."""

    def __init__(self, horizon=None):
        if horizon is not None:
            self.horizon = horizon
        self.betas = []

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        self.betas.append(betas)
        return AllToAll().decide(state, views)


def test_run_team_takes_the_horizon_from_the_policy():
    for h, expected in ((None, 1), (3, 3)):
        pol = _Recording(h)
        _run(pol, iterations=2)  # _run passes horizon=getattr(policy, "horizon", 1) explicitly ...
        assert [b.shape[0] for b in pol.betas] == [expected] * 2
        pol = _Recording(h)
        ch = Chain(4, 4)
        run_team(ch, torch.full((2, 4, 4), 0.25, dtype=torch.float64), pol, iterations=2,
                 local_step=gradient_step(ch, 0.5), beta_schedule=BetaSchedule())  # ... and by default
        assert [b.shape[0] for b in pol.betas] == [expected] * 2
    pol = _Recording(2)
    ch = Chain(4, 4)
    kw = dict(iterations=1, local_step=gradient_step(ch, 0.5), beta_schedule=BetaSchedule())
    run_team(ch, torch.full((2, 4, 4), 0.25), pol, horizon=5, **kw)  # an explicit longer horizon works
    assert pol.betas[-1].shape[0] == 5
    with pytest.raises(ValueError, match="horizon"):
        run_team(ch, torch.full((2, 4, 4), 0.25), pol, horizon=1, **kw)  # shorter than the policy's


def test_same_numbers_with_explicit_or_policy_horizon():
    ch = Chain(4, 4)
    mk = lambda: BeliefPlanner(ch, 3, theta=1e-3, num_particles=5, alpha=0.5, noise_scale=0.1)  # noqa: E731
    q0 = rand_dist((3, 4, 4), torch.Generator().manual_seed(1))
    kw = dict(iterations=5, local_step=gradient_step(ch, 0.5), beta_schedule=BetaSchedule(1.0, 0.95, 0.05))
    a = run_team(ch, q0, mk(), horizon=3, generator=torch.Generator().manual_seed(2), **kw)
    b = run_team(ch, q0, mk(), generator=torch.Generator().manual_seed(2), **kw)
    assert torch.equal(a.utility, b.utility) and torch.equal(a.delivered, b.delivered)


def test_comm_rate_without_possible_messages_is_zero():
    # R = 1: a single robot has nobody to ask; E = 0: no trial. Defined as 0.0, never a ZeroDivisionError.
    cov = Coverage(torch.ones(3, dtype=torch.float64))
    q0 = torch.full((2, 1, 2), 0.5, dtype=torch.float64)
    cover = torch.ones(2, 1, 2, 3, dtype=torch.bool)

    def step(n, state, beta):
        return state.q, state.own_ctx

    res = run_team(cov, q0, AllToAll(), iterations=2, local_step=step, beta_schedule=BetaSchedule(), own_ctx=(cover,))
    assert res.comm_rate == 0.0 and res.delivered.shape == (2, 2, 1, 1)
    empty = res._replace(delivered=torch.zeros(2, 0, 3, 3, dtype=torch.bool))
    assert empty.comm_rate == 0.0


def test_run_team_bad_input_names_the_argument():
    ch = Chain(4, 4)
    q0 = torch.full((2, 4, 4), 0.25, dtype=torch.float64)
    kw = dict(iterations=2, local_step=gradient_step(ch, 0.5), beta_schedule=BetaSchedule())

    def bad(match, **over):
        with pytest.raises(ValueError, match=match):
            run_team(over.pop("objective", ch), over.pop("q0", q0), over.pop("policy", AllToAll()), **{**kw, **over})

    bad("horizon", horizon=0)
    bad("horizon", horizon=1.5)
    bad("channel", channel="perfect")
    bad("channel", channel=object())
    bad("beta_schedule", beta_schedule=0.9)
    bad("local_step", local_step=None)
    bad("generator", generator=42)
    bad("generator", generator="seed")
    bad("callback", callback="print")
    bad("progress", progress=3)
    bad("policy", policy="all-to-all")
    bad("q0", q0=q0.to("meta"))
    bad("q", q0=torch.full((2, 4, 5), 0.2, dtype=torch.float64))  # K = 5 for a 4-action chain
    bad("q", q0=torch.full((2, 3, 4), 0.25, dtype=torch.float64))  # R = 3 for a 4-robot chain
    with pytest.raises(ValueError, match="alpha"):
        gradient_step(ch, 0.0)
    with pytest.raises(ValueError, match="name"):
        make_channel(["perfect"])
    # Coverage: a cover outside [0, 1] and float32 q with float64 weights are caught before the loop
    cov = Coverage(torch.ones(3, dtype=torch.float64))
    cover = torch.rand(2, 4, 4, 3, dtype=torch.float64)
    cover[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="cover"):
        run_team(cov, q0, AllToAll(), own_ctx=(cover,), **kw)
    with pytest.raises(ValueError, match="dtype"):
        run_team(cov, q0.float(), AllToAll(), own_ctx=(cover.nan_to_num(0.5).float(),), **kw)


def test_channel_input_checks():
    req = torch.rand(2, 3, 3) < 0.5
    for ch in (BernoulliChannel(0.5), make_channel("perfect"), make_channel("none"), make_channel("contention", capacity=2)):
        with pytest.raises(ValueError, match="generator"):
            ch.deliver(req, generator=7)
        with pytest.raises(ValueError, match="requests"):
            ch.deliver(req[..., :2])  # not [..., R, R]
        with pytest.raises(ValueError, match="requests"):
            ch.deliver(req.to("meta"))
        with pytest.raises(ValueError, match="requests"):
            ch.deliver(req.long())


def test_check_views_against_the_objective():
    from torchcomm.comm import _check_views

    _check_views(torch.full((2, 4, 4, 4), 0.25), Chain(4, 4))
    _check_views(torch.full((2, 4, 4, 5), 0.2), Coverage(torch.ones(3)))  # no declared R/K: shapes only
    with pytest.raises(ValueError, match="views: expected K=4"):
        _check_views(torch.full((2, 4, 4, 5), 0.2), Chain(4, 4))
    with pytest.raises(ValueError, match="views: expected R=4"):
        _check_views(torch.full((2, 3, 3, 4), 0.25), Chain(4, 4))
    with pytest.raises(ValueError, match="views: .*meta"):
        _check_views(torch.full((2, 4, 4, 4), 0.25, device="meta"))


def test_run_team_carries_a_functional_planner_state():
    # local_state: the planner state lives in TeamState.local, local_step returns it; same
    # numbers as the stateful form (a step counter in a closure), and old 5-field TeamStates work
    ch = Chain(3, 3)
    q0 = torch.full((2, 3, 3), 1 / 3, dtype=torch.float64)
    inner = gradient_step(ch, 0.5)
    seen = []

    def functional(n, state, beta):
        seen.append(int(state.local))
        q, ctx = inner(n, state, beta * (1 + state.local))  # the state changes the numbers
        return q, ctx, state.local + 1

    count = [0]

    def stateful(n, state, beta):
        q, ctx = inner(n, state, beta * (1 + count[0]))
        count[0] += 1
        return q, ctx

    args = dict(iterations=4, beta_schedule=BetaSchedule(1.0, 0.9, 0.05), generator=torch.Generator().manual_seed(0))
    a = run_team(ch, q0, RandomRequests(0.5), local_step=functional, local_state=torch.tensor(0), **args)
    args["generator"] = torch.Generator().manual_seed(0)
    b = run_team(ch, q0, RandomRequests(0.5), local_step=stateful, **args)
    assert seen == [0, 1, 2, 3] and int(a.final.local) == 4 and b.final.local is None
    assert torch.equal(a.utility, b.utility) and torch.equal(a.final.q, b.final.q)
    s = init_team(q0, NoComm())
    assert s.local is None and s._replace(local=1).local == 1
    from torchcomm.team import TeamState

    assert TeamState(*s[:5]).local is None  # the five-field constructor of before
