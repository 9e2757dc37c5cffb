"""The Gaussian belief (DESIGN §6): Jacobians against autograd, σ against a per-pair forward
covariance loop and against many particles, gradients, and the planner with belief="gaussian"."""

import pytest
import torch

from torchcomm import functional as F
from torchcomm._reference import gaussian_table_loop
from torchcomm.belief import point_belief, uncertainty_table
from torchcomm.comm import make_policy
from torchcomm.functional.gaussian import gt_vec, jt_vec
from torchcomm.gaussian import gaussian_table, point_covariance
from torchcomm.objectives import Chain, Coverage
from torchcomm.team import BetaSchedule, gradient_step, run_team
from torchcomm.update import q_update


def rand_dist(shape, g, dtype=torch.float64):
    q = torch.rand(shape, generator=g, dtype=dtype) + 0.01
    return q / q.sum(-1, keepdim=True)


def coverage_case(g, dtype, batch=(), R=4, K=3, D=6):
    cov = Coverage(torch.rand(D, generator=g, dtype=dtype))
    cover = torch.rand(*batch, R, R, K, D, generator=g) < 0.4
    return cov, (cover,), rand_dist((*batch, R, R, K), g, dtype), R, K


def some_covariance(views, obj, ctx, g, steps=2, noise_scale=0.2):
    # a genuine belief covariance: the zero covariance advanced a few steps without replies
    C = point_covariance(views)
    for _ in range(steps):
        C = gaussian_table(views, C, obj, *ctx, alpha=0.3, betas=0.4, noise_scale=noise_scale, horizon=1).advanced
    return C


@pytest.mark.parametrize("masked", [False, True])
def test_jacobians_match_autograd(masked):
    g = torch.Generator().manual_seed(0)
    K = 5
    mask = torch.tensor([True, True, False, True, True]) if masked else None
    q = rand_dist((4, K), g)
    if masked:
        q = torch.where(mask, q, 0.0)
        q = q / q.sum(-1, keepdim=True)
    q[3] = torch.tensor([0.97, 1e-12, 0.0, 0.03 - 1e-12, 0.0]) if masked else torch.tensor([0.96, 1e-12, 0.02, 0.02 - 1e-12, 0.0])
    q[3] = q[3] / q[3].sum()
    if not masked:
        q[3, 4] = 1e-12  # a valid entry sitting at the floor
        q[3] = q[3] / q[3].sum()
    c = torch.rand(4, K, generator=g, dtype=torch.float64)
    c[3] = torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0], dtype=torch.float64)  # pushes the tiny entries
    c[2] = torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0], dtype=torch.float64)  # at beta = 0.02, 1 and 3 hit the floor
    for alpha, beta in [(0.3, 0.5), (0.9, 0.02)]:  # the second floors some entries (n < FLOOR)
        lin = F.linearise(q, c, alpha, beta, mask)
        torch.testing.assert_close(lin.new, q_update(q, c, alpha, beta, mask))
        J, G = F.jacobians(lin)
        for b in range(4):
            Jr = torch.func.jacrev(lambda x: q_update(x, c[b], alpha, beta, mask))(q[b])
            Gr = torch.func.jacrev(lambda y: q_update(q[b], y, alpha, beta, mask))(c[b])
            torch.testing.assert_close(J[b], Jr, rtol=1e-9, atol=1e-12)
            torch.testing.assert_close(G[b], Gr, rtol=1e-9, atol=1e-12)
        w = torch.randn(4, K, generator=g, dtype=torch.float64)
        torch.testing.assert_close(jt_vec(lin, w), (J.transpose(-1, -2) @ w.unsqueeze(-1)).squeeze(-1))
        torch.testing.assert_close(gt_vec(lin, w), (G.transpose(-1, -2) @ w.unsqueeze(-1)).squeeze(-1))
    # the second setting does floor an entry, so the floor branch was exercised
    u = 0.9 / 0.02 * c[2] - 0.9 * torch.log(q[2].clamp_min(1e-12))
    u = u if mask is None else torch.where(mask, u, 0.0)
    n = q[2] * (1 + u - (q[2] * u).sum())
    assert bool(((n < 1e-12) & (q[2] > 0)).any())


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [(1,), (3,), (2, 3)])
@pytest.mark.parametrize("shared", [False, True])
def test_table_matches_forward_covariance_loop(dtype, batch, shared):
    g = torch.Generator().manual_seed(hash((str(dtype), batch)) % 2**31)
    obj, ctx, views, R, K = coverage_case(g, torch.float64, batch)
    if shared:  # one cover for every observer and trial: the objective's teammate-major bmm path
        ctx = (ctx[0][(0,) * len(batch)][0].expand(ctx[0].shape),)
    T = 3
    betas = torch.tensor([0.5, 0.4, 0.3], dtype=torch.float64)
    C = some_covariance(views, obj, ctx, g)
    obj_d = Coverage(obj.weights.to(dtype), normalize=False)  # same (normalised) weights in the test dtype
    out = gaussian_table(views.to(dtype), C.to(dtype), obj_d, *ctx, alpha=0.3, betas=betas.to(dtype), noise_scale=0.2, horizon=T)
    flat = lambda x: x.reshape(-1, *x.shape[len(batch):])
    refs = [gaussian_table_loop(flat(views)[b], flat(C)[b], obj, tuple(flat(c)[b] for c in ctx), 0.3, betas, 0.2, T)
            for b in range(flat(views).shape[0])]
    ref = torch.stack(refs).reshape(out.sigma.shape)
    tol = dict(rtol=1e-3, atol=1e-6) if dtype == torch.float32 else {}
    torch.testing.assert_close(out.sigma.double(), ref, **tol)
    assert out.sigma.dtype == dtype and out.advanced.shape == (*batch, R, R, K, K)


def test_fused_prediction_and_adjoint_pieces():
    # predict_linearise = linearise along predict; adjoint_vecs = (jt_vec, gt_vec)
    g = torch.Generator().manual_seed(31)
    obj, ctx, views, R, K = coverage_case(g, torch.float64, (2,))
    ctx = obj.prepare(*ctx, dtype=views.dtype)
    betas = torch.tensor([0.5, 0.4, 0.3], dtype=torch.float64)
    lins, infl = F.predict_linearise(views, obj, ctx, 0.3, betas, 3)
    pred, infl_ref = F.predict_influence(views, obj, ctx, 0.3, betas, 3)
    torch.testing.assert_close(infl, infl_ref, rtol=0, atol=0)
    for s, lin in enumerate(lins):
        ref = F.linearise(pred.views[s], pred.cond[s], 0.3, betas[s])
        for a, b in zip(lin, ref):
            torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-15)
        w = torch.randn(4, *views.shape, generator=g, dtype=torch.float64)
        jw, gw = F.adjoint_vecs(lin, w)
        torch.testing.assert_close(jw, jt_vec(lin, w), rtol=1e-13, atol=1e-15)
        torch.testing.assert_close(gw, gt_vec(lin, w), rtol=1e-13, atol=1e-15)
    # the covariance advance in row chunks: the same bits for any chunk, = J C J^T + s^2 G G^T
    C = some_covariance(views, obj, ctx, g)
    J, G = F.jacobians(lins[1])
    want = J @ C @ J.transpose(-1, -2) + 0.04 * G @ G.transpose(-1, -2)
    full = F.advance_covariance(C, lins[1], 0.2)
    torch.testing.assert_close(full, want, rtol=1e-10, atol=1e-15)
    for chunk in (1, 5, 7):
        assert torch.equal(F.advance_covariance(C, lins[1], 0.2, chunk=chunk), full)
    # the adjoint sigma in pair chunks: the same bits for any chunk
    sig = F.gaussian_sigma(C, lins, infl, 0.2)
    for chunk in (1, 5, 7):
        assert torch.equal(F.gaussian_sigma(C, lins, infl, 0.2, chunk=chunk), sig)


def test_masked_candidates_and_chain_structure():
    g = torch.Generator().manual_seed(1)
    obj, ctx, views, R, K = coverage_case(g, torch.float64, K=4)
    mask = torch.tensor([True, False, True, True])
    views = torch.where(mask, views, 0.0)
    views = views / views.sum(-1, keepdim=True)
    C = point_covariance(views)
    out = gaussian_table(views, C, obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.2, horizon=3, mask=mask)
    ref = gaussian_table_loop(views, C, obj, ctx, 0.3, torch.full((3,), 0.3, dtype=torch.float64), 0.2, 3, mask)
    torch.testing.assert_close(out.sigma, ref)
    assert bool((out.advanced[..., 1, :] == 0).all() and (out.advanced[..., :, 1] == 0).all())
    # chain: non-neighbours exactly 0, neighbours not; no uncertainty about oneself; tau=0 is 0
    chain = Chain(4, 4)
    v = rand_dist((4, 4, 4), g)
    o = gaussian_table(v, point_covariance(v), chain, alpha=0.5, betas=0.2, noise_scale=0.3, horizon=4)
    far = torch.tensor([[abs(i - j) > 1 for j in range(4)] for i in range(4)])
    near = torch.tensor([[abs(i - j) == 1 for j in range(4)] for i in range(4)])
    assert bool((o.sigma[far] == 0).all()) and bool((o.sigma[near][..., 0, 1] > 0).all())
    assert bool((o.sigma[..., 0] == 0).all()) and bool((o.sigma[torch.arange(4), torch.arange(4)] == 0).all())
    z = gaussian_table(v, point_covariance(v), chain, alpha=0.5, betas=0.2, noise_scale=0.0, horizon=3)
    assert bool((z.sigma == 0).all())


def test_agrees_with_many_particles_at_small_noise():
    # The linearisation is exact as the noise goes to 0; with P = 20,000 the particle std has
    # a relative sampling error of ~1/sqrt(2P) = 0.5%.
    g = torch.Generator().manual_seed(2)
    obj, ctx, views, R, K = coverage_case(g, torch.float64)
    T, P, s = 3, 20_000, 0.02
    betas = torch.tensor([0.5, 0.4, 0.3], dtype=torch.float64)
    ga = gaussian_table(views, point_covariance(views), obj, *ctx, alpha=0.3, betas=betas, noise_scale=s, horizon=T)
    pa = uncertainty_table(views, point_belief(views, P), obj, *ctx, alpha=0.3, betas=betas, noise_scale=s, horizon=T,
                           generator=torch.Generator().manual_seed(3))
    big = pa.sigma > 1e-9
    assert int(big.sum()) > 50
    rel = (ga.sigma - pa.sigma).abs()[big] / pa.sigma[big]
    assert float(rel.max()) < 0.05, float(rel.max())
    assert bool((ga.sigma[~big] <= 1e-9).all())
    # the advanced covariance is the particles' covariance after one noisy step
    d = pa.advanced - pa.advanced.mean(-2, keepdim=True)
    emp = d.transpose(-1, -2) @ d / P
    off = ~torch.eye(R, dtype=torch.bool)
    err = (emp - ga.advanced)[off].norm(dim=(-1, -2)) / ga.advanced[off].norm(dim=(-1, -2))
    assert float(err.max()) < 0.05, err
    # from a non-zero belief: particles drawn from N(mean, C) (tau = t column)
    C = some_covariance(views, obj, ctx, g, noise_scale=s)
    ev, evec = torch.linalg.eigh(C)
    z = torch.randn(*views.shape[:-1], P, K, generator=g, dtype=torch.float64)
    parts = views.unsqueeze(-2) + (z * ev.clamp_min(0).sqrt().unsqueeze(-2)) @ evec.transpose(-1, -2)
    assert float((parts <= 0).double().mean()) < 1e-3  # the draws are (nearly all) on the simplex
    parts = parts.clamp_min(1e-9)
    parts = parts / parts.sum(-1, keepdim=True)
    gb = gaussian_table(views, C, obj, *ctx, alpha=0.3, betas=betas, noise_scale=s, horizon=T)
    pb = uncertainty_table(views, parts, obj, *ctx, alpha=0.3, betas=betas, noise_scale=s, horizon=T,
                           generator=torch.Generator().manual_seed(4))
    col = torch.arange(T), torch.arange(1, T + 1)
    a, b = gb.sigma[..., col[0], col[1]][off], pb.sigma[..., col[0], col[1]][off]
    assert float(((a - b).abs() / b).max()) < 0.05


def test_gradients_gradcheck():
    g = torch.Generator().manual_seed(5)
    R, K, D, T = 3, 3, 4, 2
    w = torch.rand(D, generator=g, dtype=torch.float64)
    obj = Coverage(w)
    logits = torch.randn(R, R, K, generator=g, dtype=torch.float64, requires_grad=True)
    cover = torch.rand(R, R, K, D, generator=g, dtype=torch.float64, requires_grad=True)
    base = some_covariance(torch.softmax(logits.detach(), -1), obj, (cover.detach(),), g, steps=1)
    A = (0.1 * torch.randn(R, R, K, K, generator=g, dtype=torch.float64)).requires_grad_(True)
    betas = torch.tensor([0.5, 0.4], dtype=torch.float64)

    def f(lg, cv, C):
        v = torch.softmax(lg, -1)
        C = C @ C.transpose(-1, -2)  # any PSD covariance
        out = F.gaussian_table(v, C, obj, (cv,), 0.3, betas, 0.2, T)
        return out.sigma, out.advanced

    assert torch.autograd.gradcheck(f, (logits, cover, A))
    # the noise scale too
    s = torch.tensor(0.2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda s: F.gaussian_table(torch.softmax(logits.detach(), -1), base, obj, (cover.detach(),), 0.3, betas, s, T).sigma, (s,))


def test_vmap_matches_batched():
    g = torch.Generator().manual_seed(6)
    obj, ctx, views, R, K = coverage_case(g, torch.float64, (3,))
    cover = ctx[0].double()
    C = some_covariance(views, obj, ctx, g)
    betas = torch.full((3,), 0.3, dtype=torch.float64)
    batched = F.gaussian_table(views, C, obj, (cover,), 0.3, betas, 0.2, 3)
    mapped = torch.func.vmap(lambda v, c, cv: F.gaussian_table(v, c, obj, (cv,), 0.3, betas, 0.2, 3))(views, C, cover)
    torch.testing.assert_close(mapped.sigma, batched.sigma)
    torch.testing.assert_close(mapped.advanced, batched.advanced)


def test_planner_with_gaussian_belief():
    g = torch.Generator().manual_seed(7)
    obj = Chain(4, 4)
    policy = make_policy("planned", objective=obj, horizon=3, theta=0.02, alpha=0.5, noise_scale=0.1, belief="gaussian")
    q0 = rand_dist((5, 4, 4), g, torch.float32)
    views = q0.unsqueeze(-3).expand(5, 4, 4, 4)
    state = policy.init(views)
    assert state.shape == (5, 4, 4, 4, 4) and bool((state == 0).all())
    d = policy.decide(state, views, betas=0.2)
    assert d.sigma.shape == (5, 4, 4, 3, 4) and d.advanced.shape == state.shape
    assert not bool(d.requests[:, 0, 2:].any())  # non-neighbours are never asked
    delivered = torch.zeros_like(d.requests)
    delivered[:, 0, 1] = True
    new = policy.observe(state, d, delivered, views)
    assert bool((new[:, 0, 1] == 0).all()) and torch.equal(new[:, 1, 0], d.advanced[:, 1, 0])
    # deterministic: the same decision without any generator
    assert torch.equal(policy.decide(state, views, betas=0.2).sigma, d.sigma)
    res = run_team(obj, q0, policy, iterations=6, local_step=gradient_step(obj, 0.5), beta_schedule=BetaSchedule(0.3, 0.95, 0.05))
    assert torch.isfinite(res.utility).all() and not bool(res.requests[:, :, 0, 2:].any())
    greedy = make_policy("greedy", objective=obj, theta=0.02, belief="gaussian")
    assert greedy.horizon == 1 and greedy.belief == "gaussian"


def test_bad_input():
    g = torch.Generator().manual_seed(8)
    obj, ctx, views, R, K = coverage_case(g, torch.float64)
    C = point_covariance(views)
    kw = dict(alpha=0.3, betas=0.3, noise_scale=0.1, horizon=2)
    with pytest.raises(ValueError, match="cov"):
        gaussian_table(views, C[..., :2], obj, *ctx, **kw)
    bad = C.clone()
    bad[0, 1, 0, 1] = 1.0
    with pytest.raises(ValueError, match="cov"):
        gaussian_table(views, bad, obj, *ctx, **kw)
    with pytest.raises(ValueError, match="noise_scale"):
        gaussian_table(views, C, obj, *ctx, **{**kw, "noise_scale": -1.0})
    with pytest.raises(ValueError, match="views"):
        gaussian_table(views * 2, C, obj, *ctx, **kw)
    with pytest.raises(ValueError, match="belief"):
        make_policy("planned", objective=obj, horizon=2, theta=0.1, belief="kalman")


def test_device(device):
    views = torch.full((4, 4, 4), 0.25, device=device)
    o = gaussian_table(views, point_covariance(views), Chain(4, 4), alpha=0.3, betas=0.3, noise_scale=0.1, horizon=2)
    assert o.sigma.device.type == device.type and o.advanced.device.type == device.type
    p = make_policy("planned", objective=Chain(4, 4), horizon=2, theta=0.01, belief="gaussian")
    d = p.decide(p.init(views), views, betas=0.3)
    assert d.requests.device.type == device.type


def test_covariance_stays_symmetric_over_many_steps():
    # float32 rounding made J C J^T slightly asymmetric, which the checked API then refused
    g = torch.Generator().manual_seed(9)
    obj, ctx, views, R, K = coverage_case(g, torch.float64, (2,), K=6)
    obj32 = Coverage(obj.weights.float(), normalize=False)
    v = views.float()
    p = make_policy("planned", objective=obj32, horizon=2, theta=1e9, alpha=0.5, noise_scale=0.3, belief="gaussian")
    state = p.init(v)
    for _ in range(30):
        d = p.decide(state, v, *ctx, betas=0.05)
        state = p.observe(state, d, torch.zeros_like(d.requests), v)
        assert torch.equal(state, state.transpose(-1, -2))


def test_covariance_bounded_without_replies():
    # A copy with an entry at the floor: the entropy term's -alpha ln q = 13.8 alpha makes that
    # entry's rate ~14 per step, so at the fixed copy (copies do not move between replies) the
    # unclipped J C J^T grows geometrically (inf in an information-gathering run); the advance
    # keeps trace(C) <= 1 - |q|^2, finite.
    q = torch.tensor([[0.5, 0.5 - 1e-12, 1e-12]], dtype=torch.float64)
    c = torch.tensor([[0.1, 0.0, 0.0]], dtype=torch.float64)
    lin = F.linearise(q, c, 0.5, 0.2)
    J, _ = F.jacobians(lin)
    assert float(torch.linalg.eigvals(J).abs().max()) > 1.5  # unstable at q
    C = torch.zeros(1, 3, 3, dtype=torch.float64)
    for _ in range(300):
        C = F.advance_covariance(C, lin, 0.1)
    tr = C.diagonal(dim1=-2, dim2=-1).sum(-1)
    assert torch.isfinite(C).all() and float(tr) <= float(1 - (q * q).sum()) + 1e-12
    assert float(tr) > 0.25  # it did grow to the bound (0.5 here)
