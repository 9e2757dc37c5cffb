"""The all-pairs uncertainty table against the per-pair loop, and σ's statistical properties."""

import pytest
import torch

from torchcomm._reference import uncertainty_table_loop
from torchcomm.belief import point_belief, predict, uncertainty_table
from torchcomm.objectives import Chain, Coverage, Sampled
from torchcomm.update import q_update


def rand_dist(shape, g, dtype=torch.float64):
    q = torch.rand(shape, generator=g, dtype=dtype) + 0.01
    return q / q.sum(-1, keepdim=True)


def chain_case(g, dtype, batch=()):
    R = K = 4
    return Chain(R, K), (), rand_dist((*batch, R, R, K), g, dtype), R, K


def coverage_case(g, dtype, batch=()):
    R, K, D = 4, 3, 6
    cov = Coverage(torch.rand(D, generator=g, dtype=dtype))
    cover = torch.rand(*batch, R, R, K, D, generator=g) < 0.4
    return cov, (cover,), rand_dist((*batch, R, R, K), g, dtype), R, K


def coverage_shared_case(g, dtype, batch=()):
    # one cover shared by every observer (expanded: the planner's usual context), so the
    # objective takes its teammate-major bmm path
    R, K, D = 4, 3, 6
    cov = Coverage(torch.rand(D, generator=g, dtype=dtype))
    cover = (torch.rand(R, K, D, generator=g) < 0.4).expand(*batch, R, R, K, D)
    return cov, (cover,), rand_dist((*batch, R, R, K), g, dtype), R, K


@pytest.mark.parametrize("case", [chain_case, coverage_case, coverage_shared_case])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [(1,), (3,), (2, 3)])
def test_batched_table_matches_per_pair_loop(case, dtype, batch):
    g = torch.Generator().manual_seed(hash((case.__name__, str(dtype), batch)) % 2**31)
    obj, ctx, views, R, K = case(g, dtype, batch)
    P, T = 5, 4
    particles = rand_dist((*batch, R, R, P, K), g, dtype)
    noise = torch.randn(*batch, R, R, T, P, K, generator=g, dtype=dtype)  # per-pair draws
    betas = torch.tensor([0.5, 0.4, 0.3, 0.25], dtype=dtype)
    out = uncertainty_table(views, particles, obj, *ctx, alpha=0.3, betas=betas, noise_scale=0.2, horizon=T, noise=noise)
    flat = lambda x: x.reshape(-1, *x.shape[len(batch):])
    refs = []
    for b in range(views.reshape(-1, R, R, K).shape[0]):
        ctx_b = tuple(flat(c)[b] for c in ctx)
        refs.append(uncertainty_table_loop(flat(views)[b], flat(particles)[b], obj, ctx_b, 0.3, betas, 0.2, T, flat(noise)[b]))
    ref = torch.stack(refs).reshape(out.sigma.shape)
    tol = dict(rtol=2e-3, atol=2e-5) if dtype == torch.float32 else {}
    torch.testing.assert_close(out.sigma, ref, **tol)
    # the advanced beliefs are the belief's first noisy step under the step-0 prediction
    pred = predict(views, obj, *ctx, alpha=0.3, betas=betas, horizon=1)
    adv = q_update(particles, pred.cond[0].unsqueeze(-2) + 0.2 * noise[..., 0, :, :], 0.3, betas[0])
    torch.testing.assert_close(out.advanced, adv, **tol)


def test_shared_noise_default_is_per_peer():
    g = torch.Generator().manual_seed(1)
    obj, ctx, views, R, K = coverage_case(g, torch.float64)
    P, T = 6, 3
    parts = point_belief(views, P)
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    a = uncertainty_table(views, parts, obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.1, horizon=T, generator=g1)
    noise = torch.randn(1, R, T, P, K, generator=g2, dtype=torch.float64)
    b = uncertainty_table(views, parts, obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.1, horizon=T, noise=noise)
    assert torch.equal(a.sigma, b.sigma)
    ref = uncertainty_table_loop(views, parts, obj, ctx, 0.3, torch.full((T,), 0.3, dtype=torch.float64), 0.1, T, noise)
    torch.testing.assert_close(a.sigma, ref)


def test_zero_right_after_reply_and_structure():
    g = torch.Generator().manual_seed(2)
    obj, ctx, views, R, K = coverage_case(g, torch.float64)
    out = uncertainty_table(views, point_belief(views, 8), obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.1, horizon=5, generator=g)
    s = out.sigma
    assert bool((s[..., 0] == 0).all())  # column tau = 0: a reply just arrived
    T = 5
    upper = torch.ones(T, T + 1, dtype=torch.bool).triu(2)  # tau > t entries
    assert bool((s[..., upper] == 0).all())
    idx = torch.arange(R)
    assert bool((s[idx, idx] == 0).all())  # no uncertainty about oneself
    off = ~torch.eye(R, dtype=torch.bool)
    assert bool((s[off][..., 0, 1] > 0).all())  # one noisy step from a point: uncertain
    # no noise: a point belief stays a point
    z = uncertainty_table(views, point_belief(views, 8), obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.0, horizon=4)
    assert bool((z.sigma == 0).all())


def test_predict_influence_is_predict_and_centred_influence():
    g = torch.Generator().manual_seed(21)
    for case in (chain_case, coverage_case, coverage_shared_case):
        obj, ctx, views, R, K = case(g, torch.float64, (2,))
        ctx = obj.prepare(*ctx, dtype=views.dtype) if hasattr(obj, "prepare") else ctx
        betas = torch.tensor([0.5, 0.4, 0.3], dtype=torch.float64)
        pred, infl = F.predict_influence(views, obj, ctx, 0.3, betas, 3)
        ref = F.predict(views, obj, ctx, 0.3, betas, 3)
        torch.testing.assert_close(pred.views, ref.views, rtol=1e-12, atol=1e-14)
        torch.testing.assert_close(pred.cond, ref.cond, rtol=1e-12, atol=1e-14)
        ref_i = obj.influence(ref.views[1:], *ctx)
        torch.testing.assert_close(infl, ref_i - ref_i[..., :1], rtol=1e-12, atol=1e-14)


def test_sigma_grows_with_time_since_reply():
    # Statistical: over many random teams, the mean uncertainty of "no reply for t steps"
    # increases with t, and so does the persistent belief's one-step-ahead sigma.
    g = torch.Generator().manual_seed(3)
    E = 64
    obj, ctx, views, R, K = coverage_case(g, torch.float64, (E,))
    T = 6
    out = uncertainty_table(views, point_belief(views, 32), obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.1, horizon=T, generator=g)
    no_reply = out.sigma[..., torch.arange(T), torch.arange(1, T + 1)]  # [E, R, R, T]
    off = ~torch.eye(R, dtype=torch.bool)
    mean_t = no_reply[:, off].mean((0, 1))
    assert bool((mean_t[1:] > mean_t[:-1]).all()), mean_t
    # the persistent belief, advanced iteration after iteration without a reply
    parts = point_belief(views, 32)
    first = []
    for _ in range(4):
        o = uncertainty_table(views, parts, obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.1, horizon=1, generator=g)
        first.append(o.sigma[:, off][..., 0, 1].mean())
        parts = o.advanced
    first = torch.stack(first)
    assert bool((first[1:] > first[:-1]).all()), first


def test_chain_non_neighbours_exactly_zero_forever():
    g = torch.Generator().manual_seed(4)
    obj, ctx, views, R, K = chain_case(g, torch.float32, (5,))
    parts = point_belief(views, 10)
    far = torch.tensor([[abs(i - j) > 1 for j in range(R)] for i in range(R)])
    near = torch.tensor([[abs(i - j) == 1 for j in range(R)] for i in range(R)])
    for _ in range(10):
        o = uncertainty_table(views, parts, obj, alpha=0.5, betas=0.2, noise_scale=0.3, horizon=4, generator=g)
        assert bool((o.sigma[:, far] == 0).all())
        parts = o.advanced
    assert bool((o.sigma[:, near][..., 1:] > 0).any())


def test_degenerate_inputs():
    g = torch.Generator().manual_seed(5)
    # K = 1: nothing to be uncertain about
    cov = Coverage(torch.rand(3, generator=g, dtype=torch.float64))
    views = torch.ones(2, 3, 3, 1, dtype=torch.float64)
    cover = torch.rand(2, 3, 3, 1, 3, generator=g) < 0.5
    o = uncertainty_table(views, point_belief(views, 4), cov, cover, alpha=0.3, betas=0.3, noise_scale=0.5, horizon=3, generator=g)
    assert bool((o.sigma == 0).all())
    # P = 1: population std of one particle is 0
    obj, ctx, views, R, K = coverage_case(g, torch.float64)
    o = uncertainty_table(views, point_belief(views, 1), obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.5, horizon=3, generator=g)
    assert bool((o.sigma == 0).all())
    # one-hot distributions: finite everywhere
    onehot = torch.zeros(R, R, K, dtype=torch.float64)
    onehot[..., 0] = 1
    o = uncertainty_table(onehot, point_belief(onehot, 4), obj, *ctx, alpha=0.3, betas=0.05, noise_scale=0.5, horizon=3, generator=g)
    assert torch.isfinite(o.sigma).all() and torch.isfinite(o.advanced).all()


def test_batch_independence():
    g = torch.Generator().manual_seed(6)
    obj, ctx, views, R, K = coverage_case(g, torch.float64, (3,))
    P, T = 4, 3
    parts = rand_dist((3, R, R, P, K), g)
    noise = torch.randn(3, 1, R, T, P, K, generator=g, dtype=torch.float64)
    full = uncertainty_table(views, parts, obj, *ctx, alpha=0.3, betas=0.3, noise_scale=0.1, horizon=T, noise=noise)
    for b in range(3):
        one = uncertainty_table(views[b:b + 1], parts[b:b + 1], obj, ctx[0][b:b + 1], alpha=0.3, betas=0.3, noise_scale=0.1, horizon=T, noise=noise[b:b + 1])
        torch.testing.assert_close(full.sigma[b:b + 1], one.sigma)


def test_bad_input():
    g = torch.Generator().manual_seed(7)
    obj, ctx, views, R, K = chain_case(g, torch.float64)
    parts = point_belief(views, 3)
    kw = dict(alpha=0.3, betas=0.3, noise_scale=0.1, horizon=2)
    with pytest.raises(ValueError, match="views"):
        uncertainty_table(views[..., :3, :, :], parts, obj, **kw)
    with pytest.raises(ValueError, match="views"):
        uncertainty_table(views * 2, parts, obj, **kw)
    with pytest.raises(ValueError, match="particles"):
        uncertainty_table(views, parts[..., :3], obj, **kw)
    bad = parts.clone()
    bad[0, 1, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="particles"):
        uncertainty_table(views, bad, obj, **kw)
    with pytest.raises(ValueError, match="particles"):
        uncertainty_table(views, -parts, obj, **kw)
    with pytest.raises(ValueError, match="horizon"):
        uncertainty_table(views, parts, obj, **{**kw, "horizon": 0})
    with pytest.raises(ValueError, match="noise_scale"):
        uncertainty_table(views, parts, obj, **{**kw, "noise_scale": -1.0})
    with pytest.raises(ValueError, match="betas"):
        uncertainty_table(views, parts, obj, **{**kw, "betas": torch.tensor([0.3])})
    with pytest.raises(ValueError, match="alpha"):
        uncertainty_table(views, parts, obj, **{**kw, "alpha": 0.0})
    with pytest.raises(ValueError, match="noise"):
        uncertainty_table(views, parts, obj, **kw, noise=torch.zeros(5, 2))
    with pytest.raises(ValueError, match="objective"):
        uncertainty_table(views, parts, Sampled(lambda x: x.sum(-1).double()), **kw)
    with pytest.raises(ValueError, match="views"):
        uncertainty_table(views[..., :3, :3, :], parts[..., :3, :3, :, :], obj, **kw)  # R != the objective's
    with pytest.raises(ValueError, match="particles"):
        uncertainty_table(views, parts.to("meta"), obj, **kw)


def test_device(device):
    g = torch.Generator(device=device).manual_seed(0)
    views = torch.full((4, 4, 4), 0.25, device=device)
    o = uncertainty_table(views, point_belief(views, 5), Chain(4, 4), alpha=0.3, betas=0.3, noise_scale=0.1, horizon=2, generator=g)
    assert o.sigma.device.type == device.type


# -- issue #11: the blocked fast path gives today's sigma on the same draws; issue #10 items --

from torchcomm import functional as F  # noqa: E402
from torchcomm._reference import uncertainty_table_frozen  # noqa: E402
from torchcomm.comm import make_policy  # noqa: E402


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("batch", [(1,), (3,), (2, 3)])
def test_same_sigma_as_before_on_same_draws(dtype, batch):
    g = torch.Generator().manual_seed(hash(("frozen", str(dtype), batch)) % 2**31)
    R, K, D, P, T = 6, 4, 8, 7, 4
    cov = Coverage(torch.rand(D, generator=g, dtype=dtype))
    cover = torch.rand(*batch, R, R, K, D, generator=g) < 0.4
    views = rand_dist((*batch, R, R, K), g, dtype)
    particles = rand_dist((*batch, R, R, P, K), g, dtype)
    betas = torch.tensor([0.5, 0.4, 0.3, 0.25], dtype=dtype)
    one_cover = cover[(0,) * len(batch)][0].expand(cover.shape)  # shared by observers and trials
    for shared, cover in ((True, cover), (False, cover), (True, one_cover)):  # noise shared by observers or per pair
        noise = torch.randn(*batch, 1 if shared else R, R, T, P, K, generator=g, dtype=dtype)
        ref_s, ref_a = uncertainty_table_frozen(views, particles, cov, (cover,), 0.3, betas, 0.2, T, None, noise)
        tol = dict(rtol=1e-4, atol=1e-6) if dtype == torch.float32 else dict(rtol=1e-10, atol=1e-13)
        for block in (None, 1, 2, 3, R):
            ctx = cov.prepare(cover, dtype=dtype)
            out = F.uncertainty_table_blocked(views, particles, cov, ctx, 0.3, betas, 0.2, T, None, noise, block=block)
            torch.testing.assert_close(out.sigma, ref_s, **tol)
            torch.testing.assert_close(out.advanced, ref_a, **tol)
        # the checked API (fast path, no grad) and the pure kernel agree with it too
        chk = uncertainty_table(views, particles, cov, cover, alpha=0.3, betas=betas, noise_scale=0.2, horizon=T, noise=noise)
        torch.testing.assert_close(chk.sigma, ref_s, **tol)
        pure = F.uncertainty_table(views, particles, cov, cov.prepare(cover, dtype=dtype), 0.3, betas, 0.2, T, None, noise)
        torch.testing.assert_close(pure.sigma, ref_s, **tol)


def test_same_sigma_as_before_masked():
    g = torch.Generator().manual_seed(11)
    obj, ctx, views, R, K = chain_case(g, torch.float64, (2,))
    mask = torch.tensor([True, True, False, True])
    views = torch.where(mask, views, 0.0)
    views = views / views.sum(-1, keepdim=True)
    parts = point_belief(views, 6)
    T = 3
    noise = torch.randn(2, 1, R, T, 6, K, generator=g, dtype=torch.float64)
    betas = torch.full((T,), 0.3, dtype=torch.float64)
    ref_s, ref_a = uncertainty_table_frozen(views, parts, obj, (), 0.5, betas, 0.3, T, mask, noise)
    out = uncertainty_table(views, parts, obj, alpha=0.5, betas=0.3, noise_scale=0.3, horizon=T, mask=mask, noise=noise)
    torch.testing.assert_close(out.sigma, ref_s)
    torch.testing.assert_close(out.advanced, ref_a)
    assert bool((out.advanced[..., 2] == 0).all())


def test_sigma_gradcheck_for_a_fixed_draw():
    g = torch.Generator().manual_seed(12)
    R, K, D, P, T = 3, 3, 4, 4, 2
    obj = Coverage(torch.rand(D, generator=g, dtype=torch.float64))
    logits = torch.randn(R, R, K, generator=g, dtype=torch.float64, requires_grad=True)
    plog = torch.randn(R, R, P, K, generator=g, dtype=torch.float64, requires_grad=True)
    cover = torch.rand(R, R, K, D, generator=g, dtype=torch.float64, requires_grad=True)
    noise = torch.randn(1, R, T, P, K, generator=g, dtype=torch.float64)

    def f(lg, pl, cv):
        out = uncertainty_table(torch.softmax(lg, -1), torch.softmax(pl, -1), obj, cv, alpha=0.3, betas=0.4,
                                noise_scale=0.2, horizon=T, noise=noise)
        return out.sigma, out.advanced

    assert torch.autograd.gradcheck(f, (logits, plog, cover))
    # with grad the pure kernel runs; its values are the fast path's
    with torch.no_grad():
        fast = f(logits, plog, cover)[0]
    torch.testing.assert_close(f(logits, plog, cover)[0].detach(), fast)


def test_candidate_major_layout_same_numbers():
    g = torch.Generator().manual_seed(16)
    R, K, P, T = 3, 4, 5, 3
    parts = rand_dist((2, R, R, P, K), g)
    pviews = rand_dist((T + 1, 2, R, R, K), g)
    cond = torch.rand(T, 2, R, R, K, generator=g, dtype=torch.float64)
    infl = torch.rand(T, 2, R, R, K, generator=g, dtype=torch.float64)
    noise = torch.randn(2, 1, R, T, P, K, generator=g, dtype=torch.float64)
    mask = torch.tensor([True, False, True, True])
    parts = torch.where(mask, parts, 0.0)
    parts = parts / parts.sum(-1, keepdim=True)
    betas = torch.tensor([0.4, 0.3, 0.2], dtype=torch.float64)
    a = F.particle_sigma(parts, pviews, cond, infl, noise, 0.3, betas, 0.2, mask)
    b = F.particle_sigma(parts, pviews, cond, infl, noise.transpose(-1, -2), 0.3, betas, 0.2, mask, candidate_major=True)
    torch.testing.assert_close(a.sigma, b.sigma)
    torch.testing.assert_close(a.advanced, b.advanced)


def test_vmap_matches_batched():
    g = torch.Generator().manual_seed(13)
    obj, ctx, views, R, K = coverage_case(g, torch.float64, (3,))
    cover = obj.prepare(*ctx, dtype=torch.float64)[0]
    P, T = 5, 3
    parts = rand_dist((3, R, R, P, K), g)
    noise = torch.randn(3, 1, R, T, P, K, generator=g, dtype=torch.float64)
    betas = torch.full((T,), 0.3, dtype=torch.float64)
    batched = F.uncertainty_table(views, parts, obj, (cover,), 0.3, betas, 0.2, T, None, noise)
    mapped = torch.func.vmap(lambda v, p, c, n: F.uncertainty_table(v, p, obj, (c,), 0.3, betas, 0.2, T, None, n))(
        views, parts, cover, noise)
    torch.testing.assert_close(mapped.sigma, batched.sigma)
    torch.testing.assert_close(mapped.advanced, batched.advanced)


@pytest.mark.slow
def test_compile_fullgraph_matches_eager():
    # the one compile test (tiny): the particle core under torch.compile(fullgraph=True)
    g = torch.Generator().manual_seed(14)
    R, K, P, T = 3, 3, 4, 2
    parts = rand_dist((R, R, P, K), g, torch.float32)
    pviews = rand_dist((T + 1, R, R, K), g, torch.float32)
    cond = torch.rand(T, R, R, K, generator=g)
    infl = torch.rand(T, R, R, K, generator=g)
    noise_kp = torch.randn(1, R, T, K, P, generator=g)
    betas = torch.tensor([0.4, 0.3])
    eager = F.particle_sigma(parts, pviews, cond, infl, noise_kp.transpose(-1, -2), 0.3, betas, 0.2)
    compiled = torch.compile(F.particle_sigma, fullgraph=True, dynamic=False)(parts, pviews, cond, infl, noise_kp, 0.3, betas, 0.2,
                                                                              candidate_major=True)
    torch.testing.assert_close(compiled.sigma, eager.sigma, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(compiled.advanced, eager.advanced, rtol=1e-4, atol=1e-6)


def test_objective_boundary_check_and_missing_objective():
    g = torch.Generator().manual_seed(15)
    obj, ctx, views, R, K = coverage_case(g, torch.float64)
    parts = point_belief(views, 3)
    kw = dict(alpha=0.3, betas=0.3, noise_scale=0.1, horizon=2)
    # cover whose K does not match the views'
    with pytest.raises(ValueError, match="cover"):
        uncertainty_table(views, parts, obj, ctx[0][..., :2, :], **kw)
    # an objective with other disks than the cover
    other = Coverage(torch.rand(5, generator=g, dtype=torch.float64))
    with pytest.raises(ValueError, match="cover"):
        uncertainty_table(views, parts, other, *ctx, **kw)
    with pytest.raises(ValueError, match="objective"):
        make_policy("planned", objective=None, horizon=2, theta=0.1)
