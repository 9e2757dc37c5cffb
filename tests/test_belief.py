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


@pytest.mark.parametrize("case", [chain_case, coverage_case])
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
