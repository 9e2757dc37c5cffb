"""Tests of the request-schedule DP (torchcomm.schedule) against brute force over 2^T schedules."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from torch.testing import assert_close

from torchcomm.functional.schedule import plan as plan_kernel
from torchcomm.schedule import evaluate, plan

BATCHES = [(1,), (3,), (2, 3)]
DTYPES = [torch.float32, torch.float64]


# --------------------------------------------------------------------------- references


def walk_ref(table: list[list[float]], a: tuple[bool, ...]) -> tuple[float, float]:
    """Plain-loop walk of schedule ``a`` through one ``[T][T+1]`` table: (acc, max)."""
    tau, acc, mx = 0, 0.0, 0.0
    for t in range(1, len(a) + 1):
        tau = 0 if a[t - 1] else tau + 1
        s = table[t - 1][tau]
        acc += s
        mx = max(mx, s)
    return acc, mx


def brute_ref(table: list[list[float]], theta: float) -> tuple[int, float | None]:
    """Min cost over all 2^T schedules, and the min acc among the cheapest feasible ones."""
    T = len(table)
    best: tuple[int, float] | None = None
    for a in itertools.product([False, True], repeat=T):
        acc, mx = walk_ref(table, a)
        if mx <= theta:
            key = (sum(a), acc)
            best = key if best is None or key < best else best
    return (-1, None) if best is None else best


def random_table(shape, T, gen, *, dtype=torch.float64, kind="uniform") -> torch.Tensor:
    """Random ``[*shape, T, T+1]`` tables; entries tau > t are NaN (they must be ignored)."""
    if kind == "uniform":
        s = torch.rand(*shape, T, T + 1, generator=gen, dtype=torch.float64)
    elif kind == "int":
        s = torch.randint(0, 3, (*shape, T, T + 1), generator=gen).to(torch.float64)
    else:
        s = torch.zeros(*shape, T, T + 1, dtype=torch.float64)
    t = torch.arange(1, T + 1)[:, None]
    tau = torch.arange(T + 1)[None, :]
    s = s.masked_fill(tau > t, float("nan"))
    return s.to(dtype)


def check_against_brute(sigma: torch.Tensor, theta, requests, cost) -> None:
    """DP results vs brute force, row by row (theta: number or tensor broadcastable to rows)."""
    T = sigma.shape[-2]
    batch = sigma.shape[:-2]
    th = torch.as_tensor(theta, dtype=sigma.dtype).expand(batch)
    flat_s = sigma.reshape(-1, T, T + 1)
    flat_th = th.reshape(-1)
    flat_r = requests.reshape(-1, T)
    flat_c = cost.reshape(-1)
    for i in range(flat_s.shape[0]):
        table = flat_s[i].tolist()
        c_ref, acc_ref = brute_ref(table, flat_th[i].item())
        assert flat_c[i].item() == c_ref, (i, table)
        a = tuple(flat_r[i].tolist())
        if c_ref < 0:
            assert all(a)
            continue
        assert sum(a) == c_ref
        acc, mx = walk_ref(table, a)
        assert mx <= flat_th[i].item()
        assert_close(torch.tensor(acc, dtype=torch.float64), torch.tensor(acc_ref, dtype=torch.float64))


# --------------------------------------------------------------------------- brute force


@pytest.mark.parametrize("T", range(1, 9))
@pytest.mark.parametrize("shape", BATCHES)
def test_matches_brute_force(T, shape):
    gen = torch.Generator().manual_seed(1000 * T + len(shape))
    sigma = random_table(shape, T, gen)
    sigma[..., :, 0] = 0.0  # the usual case: a fresh reply is certain
    for theta in (0.2, 0.5, 0.8):
        requests, cost = plan(sigma, theta)
        assert requests.shape == (*shape, T) and requests.dtype == torch.bool
        assert cost.shape == shape and cost.dtype == torch.int64
        check_against_brute(sigma, theta, requests, cost)


@pytest.mark.parametrize("T", [1, 3, 6])
def test_matches_brute_force_column0_nonzero(T):
    """Column 0 is used as given: it adds to acc and may make rows infeasible."""
    gen = torch.Generator().manual_seed(7 + T)
    sigma = random_table((40,), T, gen)
    theta = torch.rand(40, generator=gen, dtype=torch.float64)
    requests, cost = plan(sigma, theta)
    check_against_brute(sigma, theta, requests, cost)
    assert (cost >= 0).any() and (cost == -1).any()  # both kinds of row are exercised


@pytest.mark.parametrize("kind", ["int", "zeros"])
@pytest.mark.parametrize("T", [1, 2, 4, 7])
def test_ties(kind, T):
    gen = torch.Generator().manual_seed(31 * T)
    sigma = random_table((2, 3), T, gen, kind=kind)
    sigma[..., :, 0] = 0.0
    for theta in (0.0, 1.0, 2.0):
        requests, cost = plan(sigma, theta)
        check_against_brute(sigma, theta, requests, cost)
    if kind == "zeros":
        assert (plan(sigma, 0.0)[1] == 0).all()


def test_batch_independence():
    gen = torch.Generator().manual_seed(5)
    T = 5
    sigma = random_table((2, 3), T, gen)
    sigma[..., :, 0] = 0.0
    theta = torch.tensor([0.3, 0.6, 0.9], dtype=torch.float64)
    requests, cost = plan(sigma, theta)
    for i, j in itertools.product(range(2), range(3)):
        r1, c1 = plan(sigma[i, j], theta[j])
        assert torch.equal(requests[i, j], r1) and torch.equal(cost[i, j], c1)
        r2, c2 = plan(sigma[i, j][None], theta[j : j + 1])
        assert torch.equal(requests[i, j], r2[0]) and torch.equal(cost[i, j], c2[0])


# --------------------------------------------------------------------------- special thresholds


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("T", [1, 4])
def test_theta_zero_requests_every_step(dtype, T):
    gen = torch.Generator().manual_seed(11)
    sigma = random_table((3,), T, gen, dtype=dtype) + 0.01  # strictly positive off column 0
    sigma[..., :, 0] = 0.0
    requests, cost = plan(sigma, 0.0)
    assert requests.all() and (cost == T).all()


@pytest.mark.parametrize("dtype", DTYPES)
def test_theta_inf_never_requests(dtype):
    gen = torch.Generator().manual_seed(12)
    sigma = random_table((2, 3), 6, gen, dtype=dtype) * 1e6
    requests, cost = plan(sigma, math.inf)
    assert not requests.any() and (cost == 0).all()


def test_greedy_T1():
    """T = 1: request iff waiting one step would exceed theta."""
    sigma = torch.tensor([[[0.0, 0.4]], [[0.0, 0.6]], [[0.0, 0.5]]], dtype=torch.float64)
    requests, cost = plan(sigma, 0.5)
    assert requests[:, 0].tolist() == [False, True, False]
    assert cost.tolist() == [0, 1, 0]


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("shape", BATCHES)
def test_dtypes_and_tensor_theta(dtype, shape):
    gen = torch.Generator().manual_seed(21)
    T = 5
    sigma64 = random_table(shape, T, gen)
    sigma64[..., :, 0] = 0.0
    theta = torch.rand(shape[-1:], generator=gen, dtype=torch.float64) * 0.8 + 0.1
    sigma = sigma64.to(dtype)
    requests, cost = plan(sigma, theta.to(dtype))
    assert requests.device == sigma.device
    check_against_brute(sigma.double(), theta.to(dtype).double(), requests, cost)


def test_infeasible_rows():
    sigma = torch.zeros(3, 3, 4, dtype=torch.float64)
    sigma[1, 1, 0] = 0.7  # a fresh reply at step 2 is already too uncertain ...
    sigma[1, 1, 1:3] = 0.9  # ... and so is waiting
    sigma[2] = 0.1
    requests, cost = plan(sigma, 0.5)
    assert cost.tolist() == [0, -1, 0]
    assert requests[1].all()
    assert not requests[0].any() and not requests[2].any()


def test_nan_above_diagonal_ignored():
    gen = torch.Generator().manual_seed(3)
    T = 6
    base = random_table((4,), T, gen)
    base[..., :, 0] = 0.0
    other = torch.nan_to_num(base, nan=123.0)
    for theta in (0.3, 0.7):
        r1, c1 = plan(base, theta)
        r2, c2 = plan(other, theta)
        assert torch.equal(r1, r2) and torch.equal(c1, c2)


def test_no_batch_dims_and_empty_batch():
    sigma = torch.tensor([[0.0, 0.3, 0.0], [0.0, 0.5, 0.9]])
    requests, cost = plan(sigma, 0.6)
    assert requests.tolist() == [False, True] and cost.item() == 1
    r, c = plan(torch.zeros(0, 2, 3), 0.5)
    assert r.shape == (0, 2) and c.shape == (0,)


# --------------------------------------------------------------------------- evaluate


@pytest.mark.parametrize("dtype", DTYPES)
def test_evaluate_matches_loop(dtype):
    gen = torch.Generator().manual_seed(4)
    T = 4
    sigma = random_table((2, 3), T, gen, dtype=dtype)
    schedules = torch.tensor(list(itertools.product([False, True], repeat=T)))  # [2^T, T]
    acc, mx = evaluate(sigma[..., None, :, :], schedules)
    assert acc.shape == (2, 3, 2**T) and acc.dtype == dtype
    for i, j, k in itertools.product(range(2), range(3), range(2**T)):
        a_ref, m_ref = walk_ref(sigma[i, j].double().tolist(), tuple(schedules[k].tolist()))
        assert_close(acc[i, j, k].double(), torch.tensor(a_ref, dtype=torch.float64), check_dtype=False)
        assert_close(mx[i, j, k].double(), torch.tensor(m_ref, dtype=torch.float64), check_dtype=False)


def test_evaluate_agrees_with_plan():
    gen = torch.Generator().manual_seed(8)
    sigma = random_table((5,), 5, gen)
    sigma[..., :, 0] = 0.0
    requests, cost = plan(sigma, 0.5)
    _, mx = evaluate(sigma, requests)
    assert (mx <= 0.5).all()


def test_core_traces_without_graph_breaks():
    """The unchecked kernel has no data-dependent Python control flow (dynamo fullgraph)."""
    gen = torch.Generator().manual_seed(9)
    sigma = random_table((4,), 5, gen)
    sigma[..., :, 0] = 0.0
    theta = torch.full((4,), 0.5, dtype=torch.float64)
    compiled = torch.compile(plan_kernel, fullgraph=True, backend="eager")
    r1, c1 = compiled(sigma, theta)
    r2, c2 = plan_kernel(sigma, theta)
    assert torch.equal(r1, r2) and torch.equal(c1, c2)


# --------------------------------------------------------------------------- validation


def good_sigma(T=3, shape=(2,)):
    return torch.zeros(*shape, T, T + 1)


@pytest.mark.parametrize(
    "sigma",
    [
        [[0.0, 0.1]],  # not a tensor
        torch.zeros(3, 4, dtype=torch.int64),  # not floating
        torch.zeros(4),  # fewer than 2 dims
        torch.zeros(3, 3),  # last dim != T + 1
        torch.zeros(2, 3, 5),
        torch.zeros(0, 1),  # T < 1
        torch.tensor([[0.0, float("nan")]]),  # NaN in a used entry
        torch.tensor([[0.0, float("inf")]]),  # inf in a used entry
        torch.tensor([[0.0, -0.1]]),  # negative used entry
        torch.tensor([[-1.0, 0.0]]),  # column 0 is used too
    ],
)
def test_bad_sigma(sigma):
    with pytest.raises(ValueError, match="sigma"):
        plan(sigma, 0.5)
    with pytest.raises(ValueError, match="sigma"):
        evaluate(sigma, torch.zeros(1, dtype=torch.bool))


@pytest.mark.parametrize(
    "theta",
    [
        -0.1,
        float("nan"),
        torch.tensor([0.5, -1.0]),
        torch.tensor([0.5, float("nan")]),
        torch.zeros(3),  # not broadcastable to (2,)
        torch.zeros(2, 2),  # would broadcast the batch up, not to it
        True,
        "0.5",
        torch.zeros(2, device="meta"),  # another device
    ],
)
def test_bad_theta(theta):
    with pytest.raises(ValueError, match="theta"):
        plan(good_sigma(), theta)


def test_good_theta_forms():
    sigma = good_sigma(shape=(2, 3))
    for theta in (0, 1, 0.5, math.inf, torch.tensor(0.5), torch.full((3,), 0.5), torch.full((2, 1), math.inf)):
        r, c = plan(sigma, theta)
        assert c.shape == (2, 3)


@pytest.mark.parametrize(
    "requests",
    [
        torch.zeros(3),  # not bool
        torch.zeros(2, dtype=torch.bool),  # wrong T
        torch.zeros(3, 3, dtype=torch.bool),  # batch not broadcastable with (2,)
        [False, True, False],  # not a tensor
    ],
)
def test_bad_requests(requests):
    with pytest.raises(ValueError, match="requests"):
        evaluate(good_sigma(), requests)
