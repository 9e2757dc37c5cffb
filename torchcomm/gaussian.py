"""The Gaussian belief: the uncertainty table ``σ`` without particles (checked API).

DESIGN.md §6; equations in ``docs/gaussian_belief.md``. Robot ``i``'s belief about ``q^j``
is a Gaussian around the noiseless prediction, held as its covariance
``cov: [..., R, R, K, K]`` (0 right after a reply, one linearised noisy step further per
iteration without one) — the counterpart of the particle belief ``[..., R, R, P, K]``. Eq. 2 is
linearised along the prediction; ``σ`` at each DAG node is ``sqrt(infl^T Σ infl)``. No
sampling noise, deterministic, differentiable. Shape letters: ``R`` robots, ``K``
candidates, ``T`` horizon; ``...`` batch. The kernels are in
:mod:`torchcomm.functional.gaussian`.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm._checks import check_finite, check_positive, check_same_device, check_tensor
from torchcomm.belief import as_betas, check_common, check_views
from torchcomm.functional import gaussian as _fg
from torchcomm.functional.belief import UncertaintyTable

__all__ = ["point_covariance", "gaussian_table"]


def point_covariance(views: Tensor) -> Tensor:
    """A belief that is exactly the copy: zero covariance ``[..., R, R, K, K]``.

    Args:
        views: ``[..., R, R, K]`` team views.

    Returns:
        ``[..., R, R, K, K]`` zeros of ``views``' dtype and device.
    """
    check_tensor("views", views, min_dim=3, floating=True)
    return views.new_zeros((*views.shape, views.shape[-1]))


def gaussian_table(
    views: Tensor,
    cov: Tensor,
    objective,
    *ctx,
    alpha: float,
    betas,
    noise_scale: float,
    horizon: int,
    mask: Tensor | None = None,
) -> UncertaintyTable:
    """The Gaussian uncertainty table of every pair, and the covariances advanced one step.

    Node ``(t, tau)`` of pair ``(i, j)`` as in :func:`torchcomm.belief.uncertainty_table`,
    with the particles replaced by the linearised covariance: ``tau < t`` starts from ``0``
    at step ``t - tau``, ``tau = t`` from ``cov``.

    Args:
        views: ``[..., R, R, K]`` team views (the belief means).
        cov: ``[..., R, R, K, K]`` belief covariances (symmetric, PSD, 0 after a reply).
        objective: an :class:`~torchcomm.objectives.Objective` (deterministic).
        *ctx: objective context broadcastable against ``views``.
        alpha: step size of ``Q``.
        betas: temperature per future step: a number or ``[>= T]``.
        noise_scale: std ``s >= 0`` of the noise on the conditional utilities.
        horizon: ``T >= 1``.
        mask: optional ``bool`` valid-candidate mask broadcastable to ``views``.

    Returns:
        :class:`~torchcomm.belief.UncertaintyTable`: ``sigma [..., R, R, T, T+1]`` (diagonal
        pairs and entries ``tau > t`` are 0) and ``advanced [..., R, R, K, K]``.

    Example:
        >>> from torchcomm.objectives import Chain
        >>> views = torch.full((4, 4, 4), 0.25)
        >>> table = gaussian_table(views, point_covariance(views), Chain(4, 4), alpha=0.5,
        ...                        betas=0.1, noise_scale=0.1, horizon=3)
        >>> table.sigma.shape, table.advanced.shape
        (torch.Size([4, 4, 3, 4]), torch.Size([4, 4, 4, 4]))
        >>> bool((table.sigma[0, 2:] == 0).all())  # robot 0 does not depend on robots 2, 3
        True
    """
    check_views(views, objective, ctx, mask)
    check_tensor("cov", cov, min_dim=4, floating=True)
    K = views.shape[-1]
    if cov.shape != (*views.shape, K):
        raise ValueError(f"cov: expected shape {(*views.shape, K)} ([..., R, R, K, K] of views), got {tuple(cov.shape)}")
    check_same_device(views=views, cov=cov)
    check_finite("cov", cov)
    asym = float((cov - cov.transpose(-1, -2)).abs().amax()) if cov.numel() else 0.0
    scale = float(cov.abs().amax()) if cov.numel() else 0.0
    if asym > 1e-4 * scale + 1e-30:
        raise ValueError(f"cov: expected symmetric covariances, got max |C - C^T| = {asym:.3g} (max |C| = {scale:.3g})")
    check_common(alpha, betas, horizon, views)
    check_positive("noise_scale", noise_scale, allow_zero=True)
    if getattr(objective, "stochastic", False):
        raise ValueError("objective: expected a deterministic objective (closed-form expectations), got a sampled one")
    ctx = objective.prepare(*ctx, dtype=views.dtype) if hasattr(objective, "prepare") else ctx
    return _fg.gaussian_table(views, cov, objective, ctx, alpha, as_betas(betas, horizon, views), noise_scale, horizon, mask)
