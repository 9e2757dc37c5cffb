"""Eq. 2 against a per-element loop; validity, masks, noise statistics, bad input."""

import math

import pytest
import torch

from torchcomm.update import FLOOR, entropy, noisy_q_update, q_update, uniform


def loop_q_update(q, c, alpha, beta, mask=None):
    """Eq. 2 one element at a time (DESIGN §1.1), with the floor and renormalisation."""
    K = len(q)
    valid = [True] * K if mask is None else [bool(m) for m in mask]
    E = sum(q[k] * c[k] for k in range(K) if valid[k])
    H = -sum(q[k] * math.log(q[k]) for k in range(K) if valid[k] and q[k] > 0)
    new = []
    for k in range(K):
        if not valid[k]:
            new.append(0.0)
            continue
        lq = math.log(max(q[k], FLOOR))
        v = q[k] - alpha * q[k] * ((E - c[k]) / beta + H + lq)
        new.append(max(v, FLOOR))
    s = sum(new)
    return [v / s for v in new]


def rand_dist(shape, g, dtype=torch.float64):
    q = torch.rand(shape, generator=g, dtype=dtype) + 0.01
    return q / q.sum(-1, keepdim=True)


@pytest.mark.parametrize("batch", [(1,), (3,), (2, 3)])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_q_update_matches_loop(batch, dtype):
    g = torch.Generator().manual_seed(0)
    K = 5
    q = rand_dist((*batch, K), g, dtype)
    c = torch.rand((*batch, K), generator=g, dtype=dtype)
    out = q_update(q, c, 0.3, 0.7)
    ref = torch.tensor([loop_q_update(a, b, 0.3, 0.7) for a, b in zip(q.reshape(-1, K).tolist(), c.reshape(-1, K).tolist())], dtype=dtype).reshape(out.shape)
    torch.testing.assert_close(out, ref)


def test_q_update_tensor_beta_per_row_and_large_steps():
    g = torch.Generator().manual_seed(1)
    q = rand_dist((4, 3), g)
    c = torch.rand(4, 3, generator=g, dtype=torch.float64)
    beta = torch.tensor([0.01, 0.1, 1.0, 10.0], dtype=torch.float64)
    out = q_update(q, c, 0.9, beta)  # beta = 0.01 gives a huge step: clamped, not negative
    for r in range(4):
        ref = loop_q_update(q[r].tolist(), c[r].tolist(), 0.9, float(beta[r]))
        torch.testing.assert_close(out[r], torch.tensor(ref, dtype=torch.float64))
    # clamped at the floor, then renormalised: strictly positive, rows sum to 1
    assert bool((out > 0).all()) and torch.allclose(out.sum(-1), torch.ones(4, dtype=torch.float64))


def test_q_update_one_hot_k1_and_mask():
    one_hot = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    out = q_update(one_hot, torch.tensor([0.0, 1.0, 0.5], dtype=torch.float64), 0.5, 0.1)
    assert torch.isfinite(out).all() and abs(float(out.sum()) - 1) < 1e-12
    assert bool((out[1:] >= FLOOR * 0.99).all())  # zero entries come back at the floor
    k1 = q_update(torch.ones(2, 1), torch.rand(2, 1), 0.5, 0.1)
    assert torch.equal(k1, torch.ones(2, 1))
    mask = torch.tensor([True, False, True])
    q = torch.tensor([0.4, 0.0, 0.6], dtype=torch.float64)
    c = torch.tensor([1.0, 5.0, 0.0], dtype=torch.float64)
    out = q_update(q, c, 0.2, 0.5, mask)
    assert out[1] == 0.0
    torch.testing.assert_close(out, torch.tensor(loop_q_update(q.tolist(), c.tolist(), 0.2, 0.5, mask.tolist()), dtype=torch.float64))


def test_q_update_moves_towards_better_candidates():
    q = torch.full((4,), 0.25, dtype=torch.float64)
    c = torch.tensor([0.0, 0.1, 0.2, 0.9], dtype=torch.float64)
    for _ in range(200):
        q = q_update(q, c, 0.2, 0.05)
    assert int(q.argmax()) == 3 and float(q[3]) > 0.9


def test_entropy_and_uniform():
    assert float(entropy(torch.tensor([1.0, 0.0]))) == 0.0
    assert math.isclose(float(entropy(torch.full((4,), 0.25))), math.log(4), rel_tol=1e-6)
    u = uniform(torch.tensor([[True, False, True], [True, True, True]]))
    torch.testing.assert_close(u, torch.tensor([[0.5, 0.0, 0.5], [1 / 3, 1 / 3, 1 / 3]]))


def test_noisy_update_with_given_noise_equals_shifted_cond():
    g = torch.Generator().manual_seed(2)
    q = rand_dist((3, 6, 4), g)
    c = torch.rand(3, 1, 4, generator=g, dtype=torch.float64)
    noise = torch.randn(3, 6, 4, generator=g, dtype=torch.float64)
    out = noisy_q_update(q, c, 0.3, 0.5, 0.2, noise=noise)
    torch.testing.assert_close(out, q_update(q, c + 0.2 * noise, 0.3, 0.5))
    assert torch.equal(noisy_q_update(q, c, 0.3, 0.5, 0.0, noise=noise), q_update(q, c.expand_as(q), 0.3, 0.5))


def test_noisy_update_statistics():
    # First-order effect of the noise on q'[k]: alpha/beta * q[k] (eps_k - <eps>_q). Its
    # variance is known in closed form; compare with many draws.
    g = torch.Generator().manual_seed(3)
    q = torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=torch.float64)
    c = torch.zeros(4, dtype=torch.float64)
    alpha, beta, s, n = 0.01, 1.0, 0.1, 40000
    out = noisy_q_update(q.expand(n, 4), c, alpha, beta, s, generator=g)
    base = q_update(q, c, alpha, beta)
    dev = out - base
    # mean-zero noise: no drift beyond sampling error
    assert bool((dev.mean(0).abs() < 4 * dev.std(0) / math.sqrt(n)).all())
    # variance: (alpha s / beta)^2 q_k^2 * ((1 - q_k)^2 + sum_{l != k} q_l^2)
    var = []
    for k in range(4):
        a = (1 - q[k]) ** 2 + (q ** 2).sum() - q[k] ** 2
        var.append((alpha * s / beta) ** 2 * q[k] ** 2 * a)
    torch.testing.assert_close(dev.var(0), torch.stack(var), rtol=0.05, atol=0)
    # the generator makes it reproducible
    g1, g2 = torch.Generator().manual_seed(5), torch.Generator().manual_seed(5)
    assert torch.equal(noisy_q_update(q, c, 0.1, 1.0, 0.1, generator=g1), noisy_q_update(q, c, 0.1, 1.0, 0.1, generator=g2))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(q=torch.tensor([0.5, 0.6])), "q"),
        (dict(q=torch.tensor([1.5, -0.5])), "q"),
        (dict(q=torch.tensor([float("nan"), 1.0])), "q"),
        (dict(cond=torch.tensor([1.0, float("inf")])), "cond"),
        (dict(cond=torch.tensor([1.0, 0.0, 0.0])), "cond"),
        (dict(alpha=0.0), "alpha"),
        (dict(alpha=-1.0), "alpha"),
        (dict(beta=0.0), "beta"),
        (dict(beta=float("nan")), "beta"),
        (dict(q=torch.tensor([1, 0])), "q"),
        (dict(mask=torch.tensor([False, False])), "mask"),
        (dict(mask=torch.tensor([1, 1])), "mask"),
        (dict(q=torch.tensor([0.5, 0.5]), mask=torch.tensor([True, False])), "q"),
    ],
)
def test_q_update_bad_input(kwargs, match):
    args = dict(q=torch.tensor([0.5, 0.5]), cond=torch.tensor([1.0, 0.0]), alpha=0.1, beta=1.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        q_update(args["q"], args["cond"], args["alpha"], args["beta"], args.get("mask"))


def test_noisy_update_bad_input():
    q, c = torch.tensor([0.5, 0.5]), torch.tensor([1.0, 0.0])
    with pytest.raises(ValueError, match="noise_scale"):
        noisy_q_update(q, c, 0.1, 1.0, -0.1)
    with pytest.raises(ValueError, match="noise"):
        noisy_q_update(q, c, 0.1, 1.0, 0.1, noise=torch.zeros(3))
    with pytest.raises(ValueError, match="noise"):
        noisy_q_update(q, c, 0.1, 1.0, 0.1, noise=torch.tensor([float("nan"), 0.0]))


def test_q_update_device(device):
    q = torch.full((2, 3), 1 / 3, device=device)
    out = q_update(q, torch.rand(2, 3, device=device), 0.1, 0.5)
    assert out.device.type == device.type


def test_update_rejects_meta_generators_and_dtype_mismatch():
    q, c = torch.tensor([0.5, 0.5]), torch.tensor([1.0, 0.0])
    with pytest.raises(ValueError, match="q: .*meta"):
        q_update(q.to("meta"), c.to("meta"), 0.1, 1.0)
    with pytest.raises(ValueError, match="cond: expected dtype torch.float32"):
        q_update(q, c.double(), 0.1, 1.0)
    for bad in (0, "seed", torch.tensor(1)):
        with pytest.raises(ValueError, match="generator"):
            noisy_q_update(q, c, 0.1, 1.0, 0.1, generator=bad)
    with pytest.raises(ValueError, match="noise_scale"):
        noisy_q_update(q.expand(3, 2), c, 0.1, 1.0, torch.full((2,), 0.1))  # not broadcastable to [3]
    with pytest.raises(ValueError, match="noise: expected dtype torch.float32"):
        noisy_q_update(q, c, 0.1, 1.0, 0.1, noise=torch.zeros(2, dtype=torch.float64))
    with pytest.raises(ValueError, match="mask"):
        uniform(torch.tensor([1, 0]))


def test_old_private_aliases_are_gone():
    # issue #10: the unchecked kernels are torchcomm.functional.update's public names (belief.py and
    # _reference.py import them from there); the old private aliases of this module are gone
    import torchcomm.update as U
    from torchcomm import functional as F

    assert not [n for n in ("_q_update", "_noisy_q_update_fused", "_noisy_q_update") if hasattr(U, n)]
    assert F.q_update is F.update.q_update and F.noisy_q_update_nograd is F.update.noisy_q_update_nograd
