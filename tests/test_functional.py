"""The public unchecked kernels of torchcomm.functional (issue #10).

Each kernel against a plain-loop reference and against the checked API (bitwise), then under
torch.func.vmap (equal to the batched call), autograd / torch.func.grad (gradcheck in float64
on small sizes) and torch.compile(fullgraph=True) (equal to eager). A last test runs the team
loop under a TorchFunctionMode that fails any factory call without ``device=``.
"""

from __future__ import annotations

import itertools
import math
import time

import pytest
import torch
from torch.overrides import TorchFunctionMode

from torchcomm import functional as F
from torchcomm.comm import AllToAll, BeliefPlanner, BernoulliChannel, RandomRequests
from torchcomm.objectives import Chain, Coverage
from torchcomm.team import BetaSchedule, gradient_step, run_team
from torchcomm.update import noisy_q_update, q_update

BATCHES = [(1,), (3,), (2, 3)]
DTYPES = [torch.float32, torch.float64]


def rand_dist(shape, g, dtype=torch.float64):
    q = torch.rand(shape, generator=g, dtype=dtype) + 0.05
    return q / q.sum(-1, keepdim=True)


# ----------------------------------------------------------------------------- loop references


def loop_q_update(q, c, alpha, beta):
    """Eq. 2 one element at a time (DESIGN §1.1), floor and renormalisation."""
    K = len(q)
    E = sum(q[k] * c[k] for k in range(K))
    H = -sum(q[k] * math.log(q[k]) for k in range(K) if q[k] > 0)
    new = [max(q[k] - alpha * q[k] * ((E - c[k]) / beta + H + math.log(max(q[k], F.FLOOR))), F.FLOOR) for k in range(K)]
    s = sum(new)
    return [v / s for v in new]


def loop_chain(q):
    """(conditional [R][K], local [R], global) of the chain game for one q [R][K]."""
    R, K = len(q), len(q[0])
    cond = [[(q[i - 1][a - 1] if i > 0 and a > 0 else 0.0) + (q[i + 1][a + 1] if i < R - 1 and a < K - 1 else 0.0)
             for a in range(K)] for i in range(R)]
    local = [sum(q[i][a] * cond[i][a] for a in range(K)) for i in range(R)]
    glob = sum(q[i][a] * q[i + 1][a + 1] for i in range(R - 1) for a in range(K - 1))
    return cond, local, glob


def loop_coverage(q, cover, w):
    """(conditional [R][K], value weights [R][D], global) of coverage for one q [R][K]."""
    R, K, D = len(q), len(q[0]), len(w)
    p = [[sum(q[j][k] * cover[j][k][d] for k in range(K)) for d in range(D)] for j in range(R)]
    vw = [[w[d] * math.prod(1 - p[j][d] for j in range(R) if j != i) for d in range(D)] for i in range(R)]
    cond = [[sum(vw[i][d] * cover[i][k][d] for d in range(D)) for k in range(K)] for i in range(R)]
    glob = sum(w[d] * (1 - math.prod(1 - p[j][d] for j in range(R))) for d in range(D))
    return cond, vw, glob


def brute_influence(views, local_fn):
    """``out[i][j][k] = E_i[f^i | x^j = k]``: view ``i`` with ``q^j`` set to the one-hot ``k``."""
    R, K = views.shape[-2:]
    out = torch.zeros_like(views)
    for i, j, k in itertools.product(range(R), range(R), range(K)):
        v = views[i].clone()
        v[j] = 0.0
        v[j, k] = 1.0
        out[i, j, k] = local_fn(v)[i]
    return out


# ----------------------------------------------------------------------------- values


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_update_kernels_match_loop_and_checked_api(batch, dtype):
    g = torch.Generator().manual_seed(0)
    K = 4
    q = rand_dist((*batch, K), g, dtype)
    c = torch.rand((*batch, K), generator=g, dtype=dtype)
    out = F.q_update(q, c, 0.3, 0.7)
    ref = [loop_q_update(a, b, 0.3, 0.7) for a, b in zip(q.reshape(-1, K).tolist(), c.reshape(-1, K).tolist())]
    torch.testing.assert_close(out, torch.tensor(ref, dtype=dtype).reshape(out.shape))
    assert torch.equal(out, q_update(q, c, 0.3, 0.7))
    noise = F.sample_noise(q.shape, q, generator=g)
    assert noise.dtype == dtype and noise.shape == q.shape
    noisy = F.noisy_q_update(q, c, 0.3, 0.7, 0.2, noise)
    assert torch.equal(noisy, noisy_q_update(q, c, 0.3, 0.7, 0.2, noise=noise))
    torch.testing.assert_close(noisy, F.q_update(q, c + 0.2 * noise, 0.3, 0.7))
    # the fused fast path: same equation, different rounding only; inputs untouched
    q0, c0, n0 = q.clone(), c.clone(), noise.clone()
    fused = F.noisy_q_update_nograd(q, c, 0.3, 0.7, 0.2, noise)
    torch.testing.assert_close(fused, noisy)
    assert torch.equal(q, q0) and torch.equal(c, c0) and torch.equal(noise, n0)
    torch.testing.assert_close(F.entropy(q), -(q * q.log()).sum(-1))


def test_noisy_nograd_particles_mask_and_grad_path_bitwise():
    g = torch.Generator().manual_seed(1)
    mask = torch.tensor([True, True, False, True])
    parts = rand_dist((2, 3, 5, 4), g) * mask
    parts = parts / parts.sum(-1, keepdim=True)
    cond = torch.rand(2, 3, 1, 4, generator=g, dtype=torch.float64)  # broadcast over particles
    noise = torch.randn(2, 3, 5, 4, generator=g, dtype=torch.float64)
    fast = F.noisy_q_update_nograd(parts, cond, 0.5, 0.2, 0.1, noise, mask)
    assert bool((fast[..., 2] == 0).all())
    torch.testing.assert_close(fast, F.noisy_q_update(parts, cond, 0.5, 0.2, 0.1, noise, mask))
    # with autograd recording, the same operations run out of place: bitwise equal, differentiable
    p = parts.clone().requires_grad_(True)
    slow = F.noisy_q_update_nograd(p, cond, 0.5, 0.2, 0.1, noise, mask)
    assert torch.equal(slow.detach(), fast) and slow.requires_grad
    assert torch.autograd.gradcheck(lambda x: F.noisy_q_update_nograd(x, cond[:1, :1], 0.5, 0.2, 0.1, noise[:1, :1], mask),
                                    (parts[:1, :1].clone().requires_grad_(True),))


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_chain_kernels_match_loop(batch, dtype):
    g = torch.Generator().manual_seed(2)
    R, K = 4, 3
    q = rand_dist((*batch, R, K), g, dtype)
    cond, local, glob = F.chain_conditional(q), F.chain_expected_local(q), F.chain_expected_global(q)
    for b in itertools.product(*map(range, batch)):
        rc, rl, rg = loop_chain(q[b].tolist())
        torch.testing.assert_close(cond[b], torch.tensor(rc, dtype=dtype))
        torch.testing.assert_close(local[b], torch.tensor(rl, dtype=dtype))
        torch.testing.assert_close(glob[b], torch.tensor(rg, dtype=dtype))
    ch = Chain(R, K)
    assert torch.equal(cond, ch.conditional(q)) and torch.equal(glob, ch.expected_global(q))
    assert torch.equal(local, ch.expected_local(q))
    views = rand_dist((*batch, R, R, K), g, dtype)
    infl = F.chain_influence(views)
    assert torch.equal(infl, ch.influence(views))
    for b in itertools.product(*map(range, batch)):
        ref = brute_influence(views[b].double(), lambda v: torch.tensor(loop_chain(v.tolist())[1], dtype=torch.float64))
        torch.testing.assert_close(infl[b], ref.to(dtype))


@pytest.mark.parametrize("batch", BATCHES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_coverage_kernels_match_loop(batch, dtype):
    g = torch.Generator().manual_seed(3)
    R, K, D = 3, 2, 5
    q = rand_dist((*batch, R, K), g, dtype)
    cover = torch.rand(*batch, R, K, D, generator=g) < 0.5
    w = torch.rand(D, generator=g, dtype=dtype)
    cond = F.coverage_conditional(q, cover, w)
    vw = F.coverage_value_weights(q, cover, w)
    glob = F.coverage_expected_global(q, cover, w)
    for b in itertools.product(*map(range, batch)):
        rc, rv, rg = loop_coverage(q[b].tolist(), cover[b].tolist(), w.tolist())
        torch.testing.assert_close(cond[b], torch.tensor(rc, dtype=dtype))
        torch.testing.assert_close(vw[b], torch.tensor(rv, dtype=dtype))
        torch.testing.assert_close(glob[b], torch.tensor(rg, dtype=dtype))
    torch.testing.assert_close(F.coverage_miss_others(q, cover) * w.unsqueeze(-2), vw)
    # the checked class (normalize=False keeps the raw weights) gives the very same bits
    cov = Coverage(w, normalize=False)
    assert torch.equal(cond, cov.conditional(q, cover)) and torch.equal(glob, cov.expected_global(q, cover))
    assert torch.equal(vw, cov.value_weights(q, cover))
    assert torch.equal(F.coverage_expected_local(q, cover, w), cov.expected_local(q, cover))
    views = rand_dist((*batch, R, R, K), g, dtype)
    copies = torch.rand(*batch, R, R, K, D, generator=g) < 0.5
    infl = F.coverage_influence(views, copies, w)
    assert torch.equal(infl, cov.influence(views, copies))
    for b in itertools.product(*map(range, batch)):
        for i in range(R):  # view i with its own copies of the covers
            ref = brute_influence(views[b].double(), lambda v: torch.tensor(
                loop_coverage(v.tolist(), copies[b][i].tolist(), w.tolist())[0], dtype=torch.float64).mul(v).sum(-1))
            torch.testing.assert_close(infl[b][i], ref[i].to(dtype))


def test_exclusive_prod_matches_loop_with_zeros():
    x = torch.tensor([[2.0, 0.0, 3.0, 0.5], [0.0, 0.0, 1.0, 4.0]], dtype=torch.float64)
    out = F.exclusive_prod(x, -1)
    ref = [[math.prod(r[j] for j in range(4) if j != i) for i in range(4)] for r in x.tolist()]
    assert torch.equal(out, torch.tensor(ref, dtype=torch.float64))


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("layout", ["shared", "shared_batch", "per_view", "per_trial_weights", "expanded"])
def test_coverage_conditional_influence_matches_loop(layout, dtype):
    # the joint kernel (teammate-major bmm, slab products, row chunks) against the plain loops,
    # for every cover / weights layout it maps to (group / row dims), and any chunk size
    g = torch.Generator().manual_seed(13)
    E, R, K, D = 2, 4, 3, 5
    views = rand_dist((E, R, R, K), g, dtype)
    views[0, 1, 2] = torch.tensor([1.0, 0.0, 0.0], dtype=dtype)  # a one-hot copy: 1 - p can be 0
    w = torch.rand(D, generator=g, dtype=dtype)
    if layout == "shared":
        cover, wk = torch.rand(R, K, D, generator=g) < 0.5, w
    elif layout == "shared_batch":
        cover, wk = torch.rand(E, 1, R, K, D, generator=g) < 0.5, w
    elif layout == "per_view":
        cover, wk = torch.rand(E, R, R, K, D, generator=g).to(dtype), w
    elif layout == "per_trial_weights":
        cover, wk = torch.rand(E, 1, R, K, D, generator=g) < 0.5, torch.rand(E, 1, D, generator=g, dtype=dtype)
    else:  # a stride-0 expanded cover is un-expanded, not copied
        cover, wk = torch.rand(R, K, D, generator=g) < 0.5, w
    cover[..., 0, 0, :] = True  # robot 0's first candidate covers everything
    if layout == "expanded":
        cover = cover.expand(E, R, R, K, D)
    full = cover.expand(E, R, R, K, D)
    wf = wk.expand(E, R, D) if wk.dim() > 1 else wk.expand(E, R, D)
    ref_c = torch.zeros(E, R, R, K, dtype=torch.float64)
    ref_i = torch.zeros(E, R, R, K, dtype=torch.float64)
    for e in range(E):
        for i in range(R):
            wi = wf[e, i].double().tolist()
            ci = full[e, i].double().tolist()
            ref_c[e, i] = torch.tensor(loop_coverage(views[e, i].double().tolist(), ci, wi)[0], dtype=torch.float64)
            ref_i[e, i] = brute_influence(views[e].double(), lambda v: torch.tensor(
                loop_coverage(v.tolist(), ci, wi)[0], dtype=torch.float64).mul(v).sum(-1))[i]
    for chunk in (None, 1, 3):
        cond, infl = F.coverage_conditional_influence(views, cover, wk, chunk=chunk)
        torch.testing.assert_close(cond, ref_c.to(dtype))
        torch.testing.assert_close(infl, ref_i.to(dtype))
    only, none = F.coverage_conditional_influence(views, cover, wk, influence=False)
    assert none is None and torch.equal(only, cond)
    # the separate public kernels are the same numbers (coverage_influence is this kernel)
    torch.testing.assert_close(F.coverage_conditional(views, full, wk), cond)
    assert torch.equal(F.coverage_influence(views, cover, wk), infl)


def test_exclusive_prod_slabs_matches_loop_with_zeros():
    g = torch.Generator().manual_seed(14)
    for n in (1, 2, 3, 7):
        x = torch.rand(3, n, 4, generator=g, dtype=torch.float64)
        x[0, 0] = 0.0
        if n > 1:
            x[1, :2] = 0.0
        for dim in (1, -2):
            out = F.exclusive_prod_slabs(x, dim)
            ref = torch.stack([torch.stack([torch.prod(torch.cat([x[a, :j], x[a, j + 1:]]), 0) for j in range(n)])
                               for a in range(3)])
            torch.testing.assert_close(out, ref, rtol=1e-14, atol=0)
            torch.testing.assert_close(out, F.exclusive_prod(x, dim), rtol=1e-14, atol=0)


# ----------------------------------------------------------------------------- vmap


def test_vmap_equals_batched_call():
    g = torch.Generator().manual_seed(4)
    B, R, K, D = 3, 4, 3, 5
    q = rand_dist((B, R, K), g)
    c = torch.rand(B, R, K, generator=g, dtype=torch.float64)
    beta = torch.rand(B, R, generator=g, dtype=torch.float64) + 0.5
    noise = torch.randn(B, R, K, generator=g, dtype=torch.float64)
    vmap = torch.func.vmap
    assert torch.equal(vmap(F.q_update, in_dims=(0, 0, None, 0))(q, c, 0.3, beta), F.q_update(q, c, 0.3, beta))
    mask = torch.rand(B, R, K, generator=g) < 0.7
    mask[..., 0] = True
    qm = q * mask / (q * mask).sum(-1, keepdim=True)
    assert torch.equal(vmap(F.q_update, in_dims=(0, 0, None, None, 0))(qm, c, 0.3, 0.7, mask),
                       F.q_update(qm, c, 0.3, 0.7, mask))
    assert torch.equal(vmap(F.noisy_q_update, in_dims=(0, 0, None, None, None, 0))(q, c, 0.3, 0.7, 0.2, noise),
                       F.noisy_q_update(q, c, 0.3, 0.7, 0.2, noise))
    assert torch.equal(vmap(F.entropy)(q), F.entropy(q))
    views = rand_dist((B, R, R, K), g)
    for f, x in ((F.chain_conditional, q), (F.chain_expected_local, q), (F.chain_expected_global, q),
                 (F.chain_influence, views)):
        assert torch.equal(vmap(f)(x), f(x)), f.__name__
    # per-trial covers and weights: vmapped over the trial dim = weights aligned with cover's batch
    cover = torch.rand(B, R, K, D, generator=g) < 0.5
    copies = torch.rand(B, R, R, K, D, generator=g) < 0.5
    w = torch.rand(B, D, generator=g, dtype=torch.float64)
    for f in (F.coverage_conditional, F.coverage_expected_local, F.coverage_value_weights, F.coverage_expected_global):
        assert torch.equal(vmap(f)(q, cover, w), f(q, cover, w)), f.__name__
    assert torch.equal(vmap(F.coverage_miss_others)(q, cover), F.coverage_miss_others(q, cover))
    assert torch.equal(vmap(F.coverage_influence)(views, copies, w), F.coverage_influence(views, copies, w[:, None, :]))
    # the joint kernel with a cover shared by the observers (the bmm fast path)
    shared = torch.rand(B, 1, R, K, D, generator=g) < 0.5
    got = vmap(F.coverage_conditional_influence)(views, shared, w)
    want = F.coverage_conditional_influence(views, shared, w[:, None, :])
    torch.testing.assert_close(got, want, rtol=1e-14, atol=1e-16)


# ----------------------------------------------------------------------------- gradients


def test_gradcheck_update_and_objective_kernels():
    g = torch.Generator().manual_seed(5)
    R, K, D = 3, 3, 4
    req = lambda t: t.clone().requires_grad_(True)  # noqa: E731
    q = rand_dist((2, K), g)
    c = torch.rand(2, K, generator=g, dtype=torch.float64)
    beta = torch.tensor([0.5, 2.0], dtype=torch.float64)
    noise = torch.randn(2, K, generator=g, dtype=torch.float64)
    gc = torch.autograd.gradcheck
    assert gc(lambda q, c, b: F.q_update(q, c, 0.3, b), (req(q), req(c), req(beta)))
    assert gc(lambda q, c: F.noisy_q_update(q, c, 0.3, 0.7, 0.1, noise), (req(q), req(c)))
    qr = rand_dist((R, K), g)
    views = rand_dist((R, R, K), g)
    assert gc(F.chain_conditional, (req(qr),))
    assert gc(F.chain_expected_global, (req(qr),))
    assert gc(F.chain_influence, (req(views),))
    cover = torch.rand(R, K, D, generator=g, dtype=torch.float64)  # soft covers: differentiable too
    copies = torch.rand(R, R, K, D, generator=g, dtype=torch.float64)
    w = torch.rand(D, generator=g, dtype=torch.float64)
    assert gc(F.coverage_conditional, (req(qr), req(cover), req(w)))
    assert gc(F.coverage_expected_global, (req(qr), req(cover), req(w)))
    assert gc(F.coverage_value_weights, (req(qr), req(cover), req(w)))
    assert gc(F.coverage_influence, (req(views), req(copies), req(w)))


def test_func_grad_matches_autograd_and_per_sample_vmap():
    g = torch.Generator().manual_seed(6)
    R, K, D = 3, 2, 4
    q = rand_dist((5, R, K), g)
    cover = torch.rand(5, R, K, D, generator=g) < 0.5
    w = torch.rand(D, generator=g, dtype=torch.float64)

    def loss(q, cover):  # one Q step of every robot, then the expected global utility
        q1 = F.q_update(q, F.coverage_conditional(q, cover, w), 0.5, 0.3)
        return F.coverage_expected_global(q1, cover, w)

    per_sample = torch.func.vmap(torch.func.grad(loss))(q, cover)  # [5, R, K]
    x = q.clone().requires_grad_(True)
    loss(x, cover).sum().backward()
    torch.testing.assert_close(per_sample, x.grad)


# ----------------------------------------------------------------------------- compile


def test_compile_fullgraph_equals_eager():
    # Fast graph-capture check (dynamo with fullgraph=True, AOT autograd tracing, no codegen):
    # any graph break, .item() or data-dependent branch raises here.
    g = torch.Generator().manual_seed(7)
    q = rand_dist((3, 4, 5), g)
    c = torch.rand(3, 4, 5, generator=g, dtype=torch.float64)
    views = rand_dist((2, 4, 4, 5), g)
    copies = torch.rand(2, 4, 4, 5, 6, generator=g) < 0.5
    w = torch.rand(6, generator=g, dtype=torch.float64)
    torch._dynamo.reset()
    cq = torch.compile(F.q_update, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(cq(q, c, 0.3, 0.7), F.q_update(q, c, 0.3, 0.7), rtol=0, atol=1e-15)
    ci = torch.compile(F.coverage_influence, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(ci(views, copies, w), F.coverage_influence(views, copies, w), rtol=0, atol=1e-15)
    cc = torch.compile(F.chain_influence, fullgraph=True, backend="aot_eager")
    torch.testing.assert_close(cc(views), F.chain_influence(views), rtol=0, atol=1e-15)
    shared = copies[0, 0]  # [R, K, D], shared by the observers: the bmm fast path, chunked
    cj = torch.compile(lambda v, c, w: F.coverage_conditional_influence(v, c, w, chunk=3), fullgraph=True,
                       backend="aot_eager")
    for got, want in zip(cj(views, shared, w), F.coverage_conditional_influence(views, shared, w)):
        torch.testing.assert_close(got, want, rtol=0, atol=1e-15)


@pytest.mark.slow
def test_compile_inductor_equals_eager():
    # The real compiler (inductor, C++ codegen): cold compile ~30-45 s on a loaded 2-core machine.
    g = torch.Generator().manual_seed(8)
    q = rand_dist((3, 4, 5), g)
    c = torch.rand(3, 4, 5, generator=g, dtype=torch.float64)
    views = rand_dist((2, 4, 4, 5), g)
    torch._dynamo.reset()
    t = time.perf_counter()
    cq = torch.compile(F.q_update, fullgraph=True)
    torch.testing.assert_close(cq(q, c, 0.3, 0.7), F.q_update(q, c, 0.3, 0.7))
    cc = torch.compile(F.chain_influence, fullgraph=True)
    torch.testing.assert_close(cc(views), F.chain_influence(views))
    print(f"inductor compile + run: {time.perf_counter() - t:.1f} s")


# ----------------------------------------------------------------------------- devices


_FACTORIES = {
    torch.zeros, torch.ones, torch.empty, torch.full, torch.arange, torch.linspace, torch.logspace, torch.eye,
    torch.rand, torch.randn, torch.randint, torch.randperm, torch.tensor, torch.as_tensor,
}


class RequireDevice(TorchFunctionMode):
    """Fails every factory call that creates a tensor from nothing without ``device=``."""

    def __init__(self):
        super().__init__()
        self.calls = 0

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in _FACTORIES:
            self.calls += 1
            from_tensor = func is torch.as_tensor and args and isinstance(args[0], torch.Tensor)
            if not from_tensor and kwargs.get("device") is None:
                raise AssertionError(f"{func.__name__} called without device=")
        return func(*args, **kwargs)


def test_require_device_mode_catches_a_missing_device():
    with RequireDevice(), pytest.raises(AssertionError, match="arange"):
        torch.arange(3)


@pytest.mark.parametrize("kind", ["chain", "coverage"])
def test_team_and_kernels_create_tensors_on_the_inputs_device(kind):
    g = torch.Generator().manual_seed(9)
    E, R, K, D = 2, 3, 3, 4
    q0 = rand_dist((E, R, K), g)
    if kind == "chain":
        obj, ctx = Chain(R, K), ()
        step = gradient_step(obj, 0.5)
    else:
        cover = torch.rand(E, R, K, D, generator=g) < 0.5
        obj, ctx = Coverage(torch.rand(D, generator=g, dtype=torch.float64)), (cover,)

        def step(n, state, beta):  # a Coverage local step built from the public kernels
            idx = torch.arange(R, device=state.q.device)
            c = obj.kernel_conditional(state.views, *state.copies)[:, idx, idx, :]
            return F.q_update(state.q, c, 0.5, beta), state.own_ctx
    policies = [(AllToAll(), None), (RandomRequests(0.5), BernoulliChannel(0.3)),
                (BeliefPlanner(obj, 2, theta=1e-3, num_particles=4), None)]
    mode = RequireDevice()
    with mode:
        for policy, channel in policies:
            res = run_team(obj, q0, policy, iterations=3, local_step=step, beta_schedule=BetaSchedule(),
                           channel=channel, own_ctx=ctx, generator=g)
            assert res.utility.shape == (3, E)
        views = res.final.views
        F.noisy_q_update_nograd(views, views, 0.3, 0.7, 0.1, F.sample_noise(views.shape, views, generator=g))
        obj.kernel_influence(views, *res.final.copies)
    assert mode.calls > 0  # the mode saw the factory calls it checks
