"""Tests of the budgeted request planner (torchcomm.schedule.plan_budget, functional.budget)
against brute force over all joint schedules."""

from __future__ import annotations

import itertools

import pytest
import torch
from torch.testing import assert_close

from torchcomm.functional import budget as FB
from torchcomm.schedule import EXACT_LIMIT, evaluate, plan_budget

BATCHES = [(1,), (3,), (2, 3)]
DTYPES = [torch.float32, torch.float64]


# --------------------------------------------------------------------------- references


def walk_ref(table, a):
    """Accumulated sigma of schedule ``a`` (tuple of bools) through one ``[T][T+1]`` table."""
    tau, acc = 0, 0.0
    for t in range(1, len(a) + 1):
        tau = 0 if a[t - 1] else tau + 1
        acc += table[t - 1][tau]
    return acc


def brute_budget(tables, budget):
    """Min (total, count) over all 2^(J T) joint schedules within ``budget[s]`` per step."""
    J, T = len(tables), len(tables[0])
    best = None
    for flat in itertools.product([False, True], repeat=J * T):
        a = [flat[j * T:(j + 1) * T] for j in range(J)]
        if any(sum(a[j][s] for j in range(J)) > budget[s] for s in range(T)):
            continue
        key = (sum(walk_ref(tables[j], a[j]) for j in range(J)), sum(flat))
        best = key if best is None or key < best else best
    return best


def brute_priced(table, price):
    """Min (value, count) over 2^T schedules of sum sigma + sum price * a."""
    T = len(table)
    best = None
    for a in itertools.product([False, True], repeat=T):
        key = (walk_ref(table, a) + sum(p for p, x in zip(price, a) if x), sum(a))
        best = key if best is None or key < best else best
    return best


def random_sigma(shape, J, T, gen, *, kind="uniform", dtype=torch.float64):
    """Random ``[*shape, J, T, T+1]`` tables, NaN above the diagonal (must be ignored)."""
    if kind == "uniform":
        s = torch.rand(*shape, J, T, T + 1, generator=gen, dtype=torch.float64)
    elif kind == "growing":  # realistic: sigma grows with the time since the last reply
        s = torch.rand(*shape, J, T, T + 1, generator=gen, dtype=torch.float64).cumsum(-1)
    else:  # small integers: many exact ties
        s = torch.randint(0, 3, (*shape, J, T, T + 1), generator=gen).to(torch.float64)
    s[..., 0] = 0.0
    t = torch.arange(1, T + 1)[:, None]
    tau = torch.arange(T + 1)[None, :]
    return s.masked_fill(tau > t, float("nan")).to(dtype)


def check_rows(sigma, budget, out, *, exact=True):
    """Every row vs brute force: feasibility, total, count (exact) / bound (any method)."""
    J, T = sigma.shape[-3], sigma.shape[-2]
    flat_s = sigma.double().reshape(-1, J, T, T + 1)
    flat_b = budget.expand(*sigma.shape[:-3], T).reshape(-1, T)
    flat_r = out.requests.reshape(-1, J, T)
    tot = out.total_sigma.double().reshape(-1)
    lb = out.lower_bound.double().reshape(-1)
    tol = 1e-5 if sigma.dtype == torch.float32 else 1e-10
    for i in range(flat_s.shape[0]):
        tables = flat_s[i].tolist()
        b = flat_b[i].tolist()
        ref_total, ref_count = brute_budget(tables, b)
        a = flat_r[i].tolist()
        assert all(sum(a[j][s] for j in range(J)) <= b[s] for s in range(T)), (i, a, b)
        mine = sum(walk_ref(tables[j], a[j]) for j in range(J))
        assert abs(mine - tot[i].item()) <= tol * max(1.0, abs(mine)), (i, mine, tot[i])
        assert lb[i].item() <= ref_total + tol * max(1.0, ref_total), (i, lb[i], ref_total)
        if exact:
            assert abs(mine - ref_total) <= tol * max(1.0, ref_total), (i, tables, b, a, ref_total)
            assert sum(map(sum, a)) == ref_count, (i, tables, b, a, ref_count)
            assert_close(lb[i], tot[i])
        else:
            assert mine >= ref_total - tol * max(1.0, ref_total)


# --------------------------------------------------------------------------- exact vs brute force


@pytest.mark.parametrize("J,T", [(1, 1), (1, 4), (2, 2), (2, 3), (3, 2), (3, 3), (4, 2)])
@pytest.mark.parametrize("kind", ["uniform", "growing", "int"])
def test_exact_matches_brute_force(J, T, kind):
    gen = torch.Generator().manual_seed(100 * J + 10 * T + len(kind))
    sigma = random_sigma((6,), J, T, gen, kind=kind)
    budget = torch.randint(0, J + 1, (6, T), generator=gen)
    out = plan_budget(sigma, budget, method="exact")
    assert out.requests.shape == (6, J, T) and out.requests.dtype == torch.bool
    assert out.total_sigma.shape == (6,) and out.lower_bound.shape == (6,)
    check_rows(sigma, budget, out, exact=True)


@pytest.mark.parametrize("J,T", [(2, 3), (3, 3), (4, 2), (3, 4)])
@pytest.mark.parametrize("kind", ["uniform", "growing", "int"])
def test_lagrangian_feasible_bounded(J, T, kind):
    """Lagrangian: feasible, its total is a schedule's total, its bound is below the optimum."""
    gen = torch.Generator().manual_seed(7 * J + T + len(kind))
    sigma = random_sigma((8,), J, T, gen, kind=kind)
    budget = torch.randint(0, J + 1, (8, T), generator=gen)
    out = plan_budget(sigma, budget, method="lagrangian")
    check_rows(sigma, budget, out, exact=False)


def test_lagrangian_gap_small_and_often_zero():
    """On growing (realistic-shaped) tables the repaired primal is near the exact optimum."""
    gen = torch.Generator().manual_seed(3)
    sigma = random_sigma((200,), 3, 3, gen, kind="growing")
    budget = torch.randint(1, 3, (200, 3), generator=gen)
    ex = plan_budget(sigma, budget, method="exact")
    lg = plan_budget(sigma, budget, method="lagrangian")
    excess = (lg.total_sigma - ex.total_sigma) / ex.total_sigma.clamp_min(1e-12)
    assert (excess >= -1e-12).all()
    assert float(excess.max()) < 0.02 and float((excess <= 1e-12).double().mean()) > 0.9
    assert (lg.lower_bound <= ex.total_sigma + 1e-12).all()


@pytest.mark.parametrize("shape", BATCHES)
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("method", ["exact", "lagrangian"])
def test_batches_and_dtypes(shape, dtype, method):
    gen = torch.Generator().manual_seed(len(shape) + (dtype == torch.float32))
    J, T = 3, 3
    sigma = random_sigma(shape, J, T, gen, kind="growing", dtype=dtype)
    budget = torch.randint(0, J + 1, (*shape, T), generator=gen)
    out = plan_budget(sigma, budget, method=method)
    assert out.requests.shape == (*shape, J, T)
    assert out.total_sigma.dtype == dtype and out.lower_bound.dtype == dtype
    check_rows(sigma, budget, out, exact=method == "exact")


@pytest.mark.parametrize("method", ["exact", "lagrangian"])
def test_batch_independence(method):
    gen = torch.Generator().manual_seed(11)
    sigma = random_sigma((2, 3), 3, 3, gen, kind="growing")
    budget = torch.randint(0, 4, (2, 3, 3), generator=gen)
    out = plan_budget(sigma, budget, method=method, iterations=10)
    for i, j in itertools.product(range(2), range(3)):
        one = plan_budget(sigma[i, j], budget[i, j], method=method, iterations=10)
        assert torch.equal(one.requests, out.requests[i, j])
        assert_close(one.total_sigma, out.total_sigma[i, j])
        assert_close(one.lower_bound, out.lower_bound[i, j])


# --------------------------------------------------------------------------- budgets, ties, special cases


@pytest.mark.parametrize("method", ["exact", "lagrangian"])
def test_budget_forms(method):
    gen = torch.Generator().manual_seed(5)
    sigma = random_sigma((2, 3), 3, 3, gen, kind="growing")
    it = 10  # the forms must agree, the quality does not matter here
    ref = plan_budget(sigma, torch.full((2, 3, 3), 1), method=method, iterations=it)
    for b in (1, torch.tensor(1), torch.ones(2, 3, dtype=torch.int64), torch.ones(3, dtype=torch.int32),
              torch.ones(1, 1, 3, dtype=torch.int64)):
        out = plan_budget(sigma, b, method=method, iterations=it)
        assert torch.equal(out.requests, ref.requests), b
    # a [...] budget is per requester, the same at every step
    per = torch.tensor([[0, 1, 2], [3, 2, 1]])
    out = plan_budget(sigma, per, method=method, iterations=it)
    full = plan_budget(sigma, per[..., None].expand(2, 3, 3), method=method, iterations=it)
    assert torch.equal(out.requests, full.requests)


def test_budget_zero_never_requests_and_large_budget_is_unconstrained():
    gen = torch.Generator().manual_seed(6)
    sigma = random_sigma((4,), 3, 4, gen, kind="growing")
    out = plan_budget(sigma, 0)
    assert not out.requests.any()
    acc, _ = evaluate(sigma, torch.zeros(4, 3, 4, dtype=torch.bool))
    assert_close(out.total_sigma, acc.sum(-1))
    # budget >= J: every pair on its own; sigma > 0 off column 0 -> request every step (total 0)
    big = plan_budget(sigma, 3)
    assert big.requests.all() and (big.total_sigma == 0).all()


def test_ties_fewer_requests():
    """Zero tables: no request has any value, none is made; all-zero column 1 likewise."""
    sigma = torch.zeros(3, 2, 3, 4, dtype=torch.float64)
    for method in ("exact", "lagrangian"):
        out = plan_budget(sigma, 2, method=method)
        assert not out.requests.any() and (out.total_sigma == 0).all()


def test_auto_picks_exact_on_small_problems():
    gen = torch.Generator().manual_seed(8)
    sigma = random_sigma((5,), 3, 3, gen, kind="growing")
    a = plan_budget(sigma, 1)
    e = plan_budget(sigma, 1, method="exact")
    assert torch.equal(a.requests, e.requests) and torch.equal(a.lower_bound, e.lower_bound)
    assert FB.exact_size(3, 3) <= EXACT_LIMIT < FB.exact_size(7, 4)


def test_nan_above_diagonal_ignored():
    gen = torch.Generator().manual_seed(9)
    sigma = random_sigma((4,), 3, 3, gen, kind="growing")
    other = torch.nan_to_num(sigma, nan=1e3)
    for method in ("exact", "lagrangian"):
        a, b = plan_budget(sigma, 1, method=method), plan_budget(other, 1, method=method)
        assert torch.equal(a.requests, b.requests) and torch.equal(a.total_sigma, b.total_sigma)


# --------------------------------------------------------------------------- the kernels


@pytest.mark.parametrize("T", [1, 2, 3, 5])
def test_plan_priced_matches_brute_force(T):
    gen = torch.Generator().manual_seed(20 + T)
    for kind in ("uniform", "int"):
        sigma = random_sigma((30,), 1, T, gen, kind=kind)[:, 0]
        price = torch.rand(30, T, generator=gen, dtype=torch.float64) * (2 if kind == "int" else 0.6)
        if kind == "int":
            price = price.round()
        req, val, cnt = FB.plan_priced(sigma, price)
        for i in range(30):
            tab = sigma[i].tolist()
            v_ref, c_ref = brute_priced(tab, price[i].tolist())
            a = tuple(req[i].tolist())
            assert abs(val[i].item() - v_ref) < 1e-10 and cnt[i].item() == c_ref == sum(a), (tab, a)
            assert abs(walk_ref(tab, a) + sum(p for p, x in zip(price[i].tolist(), a) if x) - v_ref) < 1e-10


def test_improve_columns_repairs_and_never_worsens():
    gen = torch.Generator().manual_seed(21)
    J, T = 4, 3
    sigma = random_sigma((50,), J, T, gen, kind="growing")
    budget = torch.randint(0, 3, (50, T), generator=gen)
    start = torch.rand(50, J, T, generator=gen) < 0.5
    fixed = FB.improve_columns(sigma, start, budget)
    assert (fixed.sum(-2) <= budget).all()
    feasible = (start.sum(-2) <= budget).all(-1)
    before, _ = FB.schedule_totals(sigma, start)
    after, _ = FB.schedule_totals(sigma, fixed)
    assert (after[feasible] <= before[feasible] + 1e-12).all()


def test_exact_kernel_traces_without_graph_breaks():
    gen = torch.Generator().manual_seed(22)
    sigma = random_sigma((4,), 2, 3, gen, kind="growing")
    budget = torch.ones(4, 3, dtype=torch.int64)
    compiled = torch.compile(FB.plan_budget_exact, fullgraph=True, backend="eager")
    a, b = compiled(sigma, budget), FB.plan_budget_exact(sigma, budget)
    assert torch.equal(a.requests, b.requests) and torch.equal(a.total_sigma, b.total_sigma)


def test_lagrangian_vmap():
    gen = torch.Generator().manual_seed(23)
    sigma = random_sigma((5,), 3, 3, gen, kind="growing").nan_to_num(0.0)
    budget = torch.ones(5, 3, dtype=torch.int64)
    f = lambda s, b: FB.plan_budget_lagrangian(s, b, iterations=5)  # noqa: E731
    v = torch.func.vmap(f)(sigma, budget)
    d = f(sigma, budget)
    assert torch.equal(v.requests, d.requests) and torch.equal(v.total_sigma, d.total_sigma)


# --------------------------------------------------------------------------- validation


@pytest.mark.parametrize("sigma", [
    torch.zeros(3, 4),  # fewer than 3 dims
    torch.zeros(2, 3, 3),  # last dim != T + 1
    torch.zeros(2, 3, 4, dtype=torch.int64),  # not floating
    torch.tensor([[[0.0, -1.0]]]),  # negative
    torch.tensor([[[0.0, float("nan")]]]),  # NaN in a used entry
    [[[0.0, 0.0]]],  # not a tensor
])
def test_bad_sigma(sigma):
    with pytest.raises(ValueError, match="sigma"):
        plan_budget(sigma, 1)


@pytest.mark.parametrize("budget", [
    -1, 1.5, True, "1", torch.tensor(1.0), torch.tensor([1, -1, 0]), torch.ones(4, dtype=torch.int64),
    torch.ones(2, 2, 3, dtype=torch.int64), torch.tensor(True),
])
def test_bad_budget(budget):
    with pytest.raises(ValueError, match="budget"):
        plan_budget(torch.zeros(2, 3, 3, 4), budget)


def test_bad_method_and_iterations():
    with pytest.raises(ValueError, match="method"):
        plan_budget(torch.zeros(2, 3, 4), 1, method="tree")
    for it in (0, 1.5, True):
        with pytest.raises(ValueError, match="iterations"):
            plan_budget(torch.zeros(2, 3, 4), 1, iterations=it)


@pytest.mark.parametrize("J,T", [(2, 2), (3, 3), (7, 4)])
@pytest.mark.parametrize("method", ["auto", "exact", "lagrangian"])
def test_functional_plan_budget_is_the_checked_one(J, T, method):
    """The unchecked dispatcher (what the staleness planner calls each iteration) gives the checked
    API's plan exactly, with an int64 budget of the batch shape, for every method and the auto rule."""
    if method == "exact" and FB.exact_size(J, T) > EXACT_LIMIT:
        pytest.skip("the exact joint DP is too large here")
    g = torch.Generator().manual_seed(J * 10 + T)
    sigma = torch.rand(3, J, T, T + 1, generator=g, dtype=torch.float64).cumsum(-1)
    sigma = torch.where(torch.ones(T, T + 1, dtype=torch.bool).tril(1), sigma, torch.zeros((), dtype=sigma.dtype))
    budget = torch.tensor([[1] * T, [2] * T, [0] + [1] * (T - 1)], dtype=torch.int64)
    want = plan_budget(sigma, budget, method=method)
    got = FB.plan_budget(sigma, budget, method=method)
    assert torch.equal(got.requests, want.requests)
    assert_close(got.total_sigma, want.total_sigma, rtol=0, atol=0)
    assert_close(got.lower_bound, want.lower_bound, rtol=0, atol=0)
    with pytest.raises(ValueError, match="method"):
        FB.plan_budget(sigma, budget, method="greedy")
