"""Objectives' closed forms against exact enumeration of every joint choice."""

import itertools

import pytest
import torch

from torchcomm.objectives import Chain, Coverage, Objective, Sampled, exclusive_prod


def rand_dist(shape, g, dtype=torch.float64):
    q = torch.rand(shape, generator=g, dtype=dtype) + 0.01
    return q / q.sum(-1, keepdim=True)


def enumerate_expectations(q, g_fn):
    """Exact E[f^i | x^j = k] (all i, j, k) and E[g] by summing over every joint choice.

    q: [R, K] (one batch row); g_fn(choices) -> float, with None = robot does nothing.
    Returns (infl [R, R, K], glob float).
    """
    R, K = q.shape
    infl = torch.zeros(R, R, K, dtype=torch.float64)
    glob = 0.0
    for x in itertools.product(range(K), repeat=R):
        p = 1.0
        for r in range(R):
            p *= float(q[r, x[r]])
        gx = g_fn(list(x))
        glob += p * gx
        for i in range(R):
            y = list(x)
            y[i] = None
            f = gx - g_fn(y)
            for j in range(R):
                infl[i, j, x[j]] += p * f / float(q[j, x[j]])
    return infl, glob


def chain_g(x):
    return float(sum(1 for i in range(len(x) - 1) if x[i] is not None and x[i + 1] is not None and x[i + 1] == x[i] + 1))


def coverage_g(cover, w):
    def g(x):
        covered = torch.zeros(cover.shape[-1], dtype=torch.bool)
        for r, k in enumerate(x):
            if k is not None:
                covered |= cover[r, k]
        return float((w * covered).sum())

    return g


@pytest.mark.parametrize("R, A", [(2, 2), (3, 3), (4, 4), (3, 1)])
def test_chain_matches_enumeration(R, A):
    g = torch.Generator().manual_seed(R * 10 + A)
    ch = Chain(R, A)
    q = rand_dist((R, A), g)
    infl, glob = enumerate_expectations(q, chain_g)
    idx = torch.arange(R)
    torch.testing.assert_close(ch.conditional(q), infl[idx, idx])
    torch.testing.assert_close(ch.expected_local(q), (q * infl[idx, idx]).sum(-1))
    assert abs(float(ch.expected_global(q)) - glob) < 1e-12
    views = q.expand(R, R, A)  # everyone's view is the truth
    torch.testing.assert_close(ch.influence(views), infl)


@pytest.mark.parametrize("R, K, D", [(2, 2, 3), (3, 2, 4), (3, 3, 5), (4, 2, 3), (2, 1, 2)])
def test_coverage_matches_enumeration(R, K, D):
    g = torch.Generator().manual_seed(R * 100 + K * 10 + D)
    w = torch.rand(D, generator=g, dtype=torch.float64)
    cover = torch.rand(R, K, D, generator=g) < 0.5
    cover[0, 0] = cover[1, 0]  # overlapping candidates, so the product matters
    q = rand_dist((R, K), g)
    cov = Coverage(w, normalize=False)
    infl, glob = enumerate_expectations(q, coverage_g(cover, w))
    idx = torch.arange(R)
    torch.testing.assert_close(cov.conditional(q, cover), infl[idx, idx])
    assert abs(float(cov.expected_global(q, cover)) - glob) < 1e-12
    torch.testing.assert_close(cov.influence(q.expand(R, R, K), cover), infl)
    # normalised version: everything divided by the total weight
    covn = Coverage(w)
    torch.testing.assert_close(covn.conditional(q, cover), infl[idx, idx] / w.sum())


def test_coverage_one_hot_and_certain_cover_are_stable():
    # p = 1 for some disk: the exclusive product must not divide by 1 - p = 0
    R, K, D = 3, 2, 2
    cover = torch.ones(R, K, D, dtype=torch.bool)
    q = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.5, 0.5]], dtype=torch.float64)
    cov = Coverage(torch.ones(D, dtype=torch.float64), normalize=False)
    infl, glob = enumerate_expectations(q.clamp_min(1e-300), coverage_g(cover, torch.ones(D, dtype=torch.float64)))
    out = cov.conditional(q, cover)
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, torch.zeros(R, K, dtype=torch.float64))  # someone else always covers
    assert float(cov.expected_global(q, cover)) == 2.0


def test_coverage_per_view_cover_and_batches():
    g = torch.Generator().manual_seed(7)
    E, R, K, D = 2, 3, 2, 4
    w = torch.rand(D, generator=g, dtype=torch.float64)
    views = rand_dist((E, R, R, K), g)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.5  # every observer has its own copies
    cov = Coverage(w)
    out = cov.influence(views, cover)
    for e in range(E):
        for i in range(R):
            one = cov.influence(views[e, i].expand(R, R, K), cover[e, i])
            torch.testing.assert_close(out[e, i], one[i])
    # generic autograd influence agrees with the closed form
    torch.testing.assert_close(out, Objective.influence(cov, views, cover))


def test_value_weights_is_rollout_reward():
    g = torch.Generator().manual_seed(8)
    R, K, D = 3, 2, 5
    w = torch.rand(D, generator=g, dtype=torch.float64)
    cover = torch.rand(R, K, D, generator=g) < 0.5
    q = rand_dist((R, K), g)
    cov = Coverage(w)
    vw = cov.value_weights(q, cover)  # [R, D]
    torch.testing.assert_close(torch.einsum("rkd,rd->rk", cover.double(), vw), cov.conditional(q, cover))


def test_exclusive_prod_with_zeros():
    x = torch.tensor([[2.0, 0.0, 3.0, 0.5], [0.0, 0.0, 1.0, 2.0]], dtype=torch.float64)
    out = exclusive_prod(x, -1)
    ref = torch.stack([torch.stack([torch.cat([r[:i], r[i + 1:]]).prod() for i in range(4)]) for r in x])
    torch.testing.assert_close(out, ref)


def test_sampled_objective_agrees_with_exact_statistically():
    g = torch.Generator().manual_seed(9)
    R, A = 3, 3

    def g_fn(x):  # batched chain game; -1 = nothing
        a, b = x[..., :-1], x[..., 1:]
        return ((b == a + 1) & (a >= 0) & (b >= 0)).sum(-1).double()

    q = rand_dist((R, A), g)
    ch = Chain(R, A)
    s = Sampled(g_fn, num_samples=20000)
    c = s.conditional(q, generator=g)
    # f^i given x^i is a sum of two Bernoullis: std <= 1, so 5 sigma = 5 / sqrt(S)
    tol = 5 / 20000 ** 0.5
    assert (c - ch.conditional(q)).abs().max() < tol
    assert abs(float(s.expected_global(q, generator=g) - ch.expected_global(q))) < 2 * tol
    infl = s.influence(q.expand(R, R, A), generator=g)
    assert (infl - ch.influence(q.expand(R, R, A))).abs().max() < 2 * tol


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_chain_batch_shapes(dtype):
    g = torch.Generator().manual_seed(10)
    ch = Chain(4, 4)
    for batch in [(1,), (3,), (2, 3)]:
        q = rand_dist((*batch, 4, 4), g, dtype)
        out = ch.conditional(q)
        flat = q.reshape(-1, 4, 4)
        ref = torch.stack([ch.conditional(r) for r in flat]).reshape(out.shape)
        torch.testing.assert_close(out, ref)
        assert out.dtype == dtype


def test_bad_input():
    with pytest.raises(ValueError, match="num_robots"):
        Chain(1, 3)
    with pytest.raises(ValueError, match="num_actions"):
        Chain(3, 0)
    with pytest.raises(ValueError, match="weights"):
        Coverage(torch.tensor([1.0, -1.0]))
    with pytest.raises(ValueError, match="weights"):
        Coverage(torch.tensor([float("nan"), 1.0]))
    with pytest.raises(ValueError, match="weights"):
        Coverage(torch.zeros(3))
    with pytest.raises(ValueError, match="q"):
        Chain(3, 3).check(torch.full((3, 2), 0.5))
    cov = Coverage(torch.ones(4))
    with pytest.raises(ValueError, match="cover"):
        cov.check(torch.full((3, 2), 0.5), torch.ones(3, 2, 5, dtype=torch.bool))
    with pytest.raises(ValueError, match="g"):
        Sampled("not callable")


def test_public_methods_validate():
    cov = Coverage(torch.ones(4))
    q = torch.full((3, 2), 0.5)
    cover = torch.ones(3, 2, 4, dtype=torch.bool)
    with pytest.raises(ValueError, match="q"):
        cov.conditional(q * 2, cover)  # unnormalised
    with pytest.raises(ValueError, match="q"):
        cov.expected_global(-q, cover)  # negative
    bad = q.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="q"):
        cov.expected_local(bad, cover)
    with pytest.raises(ValueError, match="cover"):
        cov.conditional(torch.full((3, 3), 1 / 3), cover)  # K mismatch
    with pytest.raises(ValueError, match="cover"):
        cov.value_weights(q, cover.to("meta"))  # device mismatch
    with pytest.raises(ValueError, match="views"):
        cov.influence(q, cover)
    with pytest.raises(ValueError, match="q"):
        Chain(3, 2).influence(torch.full((3, 3, 3), 1 / 3))


def test_per_trial_weights_align_with_the_trial_dim_of_cover():
    # weights [E, D] must line up with cover's first dim, also inside team views
    g = torch.Generator().manual_seed(11)
    E, R, K, D = 3, 3, 2, 5  # E == R: a right-aligned broadcast would silently mix them up
    w = torch.rand(E, D, generator=g, dtype=torch.float64)
    views = rand_dist((E, R, R, K), g)
    cover = torch.rand(E, R, R, K, D, generator=g) < 0.5
    cov = Coverage(w)
    out_c = cov.conditional(views, cover)
    out_i = cov.influence(views, cover)
    out_g = cov.expected_global(views, cover)
    for e in range(E):
        one = Coverage(w[e])
        torch.testing.assert_close(out_c[e], one.conditional(views[e], cover[e]))
        torch.testing.assert_close(out_i[e], one.influence(views[e], cover[e]))
        torch.testing.assert_close(out_g[e], one.expected_global(views[e], cover[e]))
    with pytest.raises(ValueError, match="cover"):
        cov.conditional(views[0], cover[0, 0])  # no trial dim
    with pytest.raises(ValueError, match="weights"):
        Coverage(torch.ones(2, 2, 3))


@pytest.mark.parametrize("bad", [float("nan"), 5.0, -0.5])
def test_cover_outside_unit_interval_is_rejected(bad):
    cov = Coverage(torch.ones(3))
    q = torch.full((2, 2), 0.5)
    cover = torch.rand(2, 2, 3)
    cover[1, 0, 2] = bad
    for method in (cov.conditional, cov.expected_global, cov.expected_local, cov.value_weights, cov.miss_others):
        with pytest.raises(ValueError, match="cover: expected bool or values in \\[0, 1\\]"):
            method(q, cover)
    cov.conditional(q, cover.clamp(0, 1).nan_to_num(0.5))  # soft covers in [0, 1] are fine
    cov.conditional(q, (cover > 0.5).long().clamp(0, 1))  # and 0/1 integers


def test_dtype_meta_generator_and_view_shape_mismatches():
    q = torch.full((2, 2), 0.5)
    cover = torch.ones(2, 2, 3, dtype=torch.bool)
    with pytest.raises(ValueError, match="q: expected dtype torch.float64 .*got torch.float32"):
        Coverage(torch.ones(3, dtype=torch.float64)).conditional(q, cover)
    with pytest.raises(ValueError, match="q: .*meta"):
        Chain(2, 2).conditional(q.to("meta"))
    with pytest.raises(ValueError, match="cover: .*meta"):
        Coverage(torch.ones(3)).conditional(q, cover.to("meta"))
    with pytest.raises(ValueError, match="generator"):
        Chain(2, 2).expected_global(q, generator=123)
    with pytest.raises(ValueError, match="generator"):
        Sampled(lambda x: x.sum(-1).double()).conditional(q, generator="0")
    chain = Chain(3, 4)
    chain.check_views(torch.full((3, 3, 4), 0.25))
    with pytest.raises(ValueError, match="views"):
        chain.check_views(torch.full((3, 3, 5), 0.2))  # K = 5, the objective has 4 actions
    with pytest.raises(ValueError, match="views"):
        chain.check_views(torch.full((2, 2, 4), 0.25))  # R = 2, the objective has 3 robots
    with pytest.raises(ValueError, match="views"):
        chain.check_views(torch.full((3, 2, 4), 0.25))  # not [R, R, K]


def test_kernel_methods_are_the_unchecked_public_kernels():
    from torchcomm import functional as F

    g = torch.Generator().manual_seed(11)
    q = rand_dist((2, 3, 4), g)
    views = rand_dist((2, 3, 3, 4), g)
    cover = torch.rand(2, 3, 3, 4, 5, generator=g) < 0.5
    w = torch.rand(2, 5, generator=g, dtype=torch.float64)
    cov = Coverage(w, normalize=False)  # per-trial weights: aligned with cover's trial dim
    assert torch.equal(cov.kernel_influence(views, cover), F.coverage_influence(views, cover, w[:, None, :]))
    assert torch.equal(cov.kernel_conditional(views, cover), F.coverage_conditional(views, cover, w[:, None, :]))
    assert torch.equal(cov.kernel_value_weights(views, cover), F.coverage_value_weights(views, cover, w[:, None, :]))
    assert torch.equal(Chain(3, 4).kernel_expected_global(q), F.chain_expected_global(q))
    assert torch.equal(Chain(3, 4).kernel_expected_local(q), F.chain_expected_local(q))
