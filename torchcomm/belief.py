"""Particle beliefs about teammates' plan distributions, and the uncertainty table ``σ``.

DESIGN.md §1.3–1.4, for **all robot pairs at once**. Shape letters: ``R`` robots, ``K``
candidates, ``P`` particles, ``T`` horizon; ``...`` is any batch (trials).

- ``views: [..., R, R, K]`` — ``views[..., i, j, :]`` is robot ``i``'s copy of ``q^j``
  (``j = i``: its own distribution).
- ``particles: [..., R, R, P, K]`` — robot ``i``'s belief about the current ``q^j``.
- ``sigma: [..., R, R, T, T+1]`` — ``sigma[..., i, j, t-1, tau]``: std over particles of
  ``E[f^i]`` at future step ``t`` when ``j``'s last reply arrived ``tau`` steps before
  (``tau = t``: no reply within the horizon, particles from the current belief).

Structure exploited (DESIGN §1.4): the noisy update of a particle of ``q^j`` needs only
``j``'s conditional utilities under ``i``'s noiseless prediction, which do not depend on the
particle (computed once per pair and step); and with the others at their predictions
``E[f^i]`` is linear in ``q^j``, so a particle's utility is one dot product with the
objective's ``influence`` vector. No objective evaluation happens per particle.

Choices (DESIGN §1.3 leaves them open):

- **Common random numbers.** A noise draw ``eps[..., j, s, p, k]`` is shared by every
  trajectory that is active at step ``s`` and (by default) by every observer ``i``: each
  node's particle distribution is exactly as specified, and differences between nodes
  (what the DP compares) are less noisy. Pass ``noise`` with an observer dim to draw per pair.
- **Population std** (``P = 1`` gives ``σ = 0``), of the projections of the particles'
  differences from particle 0 (std is shift-invariant): identical particles give exactly 0,
  and tiny differences survive float32 rounding of the dominant entries.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm._checks import (
    broadcast_shapes,
    check_distribution,
    check_finite,
    check_int,
    check_positive,
    check_same_device,
    check_tensor,
)
from torchcomm.functional import belief as _fb
from torchcomm.functional.belief import Prediction, UncertaintyTable

__all__ = ["Prediction", "point_belief", "predict", "uncertainty_table", "UncertaintyTable"]


def point_belief(views: Tensor, num_particles: int) -> Tensor:
    """A belief that is exactly the copy: every particle equals ``views[..., i, j, :]``.

    Args:
        views: ``[..., R, R, K]`` team views.
        num_particles: ``P >= 1``.

    Returns:
        ``[..., R, R, P, K]`` particles (a new tensor).
    """
    check_int("num_particles", num_particles, minimum=1)
    return views.unsqueeze(-2).expand(*views.shape[:-1], num_particles, views.shape[-1]).clone()


def as_betas(betas, T: int, like: Tensor) -> Tensor:
    """The per-step temperatures ``[T]`` (a number is repeated) in ``like``'s dtype and device."""
    b = torch.as_tensor(betas, dtype=like.dtype, device=like.device)
    if b.dim() == 0:
        b = b.expand(T)
    return b


def check_views(views, objective, ctx, mask) -> None:
    """Boundary check of team views ``[..., R, R, K]`` against the objective and its context."""
    check_tensor("views", views, min_dim=3, floating=True)
    R = views.shape[-2]
    if views.shape[-3] != R:
        raise ValueError(f"views: expected shape [..., R, R, K], got {tuple(views.shape)}")
    check_distribution("views", views, mask=mask)
    if hasattr(objective, "num_robots") and objective.num_robots != R:
        raise ValueError(f"views: expected R={objective.num_robots} robots (the objective's), got {R}")
    for k, c in enumerate(ctx):
        if isinstance(c, Tensor):
            check_same_device(views=views, **{f"ctx[{k}]": c})
    check = getattr(objective, "check", None)
    if check is not None:
        # the objective's own boundary check on the views (as q [..., R, K] with the observer
        # dim leading) and its context; its "q" is our "views"
        try:
            check(views, *ctx)
        except ValueError as e:
            msg = str(e)
            if msg.startswith("q:"):
                msg = "views:" + msg[2:]
            raise ValueError(f"{msg} (checked by the objective {objective!r})") from None


def check_common(alpha, betas, horizon, like) -> None:
    """Boundary check of ``alpha``, the per-step ``betas`` and ``horizon``."""
    check_int("horizon", horizon, minimum=1)
    check_positive("alpha", alpha)
    b = torch.as_tensor(betas) if not isinstance(betas, Tensor) else betas
    if b.dim() > 1 or (b.dim() == 1 and b.shape[0] < horizon):
        raise ValueError(f"betas: expected a number or a 1-D tensor of >= {horizon} per-step values, got shape {tuple(b.shape)}")
    if isinstance(betas, Tensor):
        check_same_device(views=like, betas=betas)
    check_positive("betas", b)


def predict(
    views: Tensor,
    objective,
    *ctx,
    alpha: float,
    betas,
    horizon: int,
    mask: Tensor | None = None,
) -> Prediction:
    """Noiseless predictions: every observer applies ``Q`` to all robots of its view.

    Args:
        views: ``[..., R, R, K]`` team views.
        objective: an :class:`~torchcomm.objectives.Objective`.
        *ctx: objective context, broadcastable against ``views`` (e.g. coverage copies
            ``[..., R, R, K, D]``).
        alpha: step size of ``Q``.
        betas: temperature per future step: a number or ``[>= T]``.
        horizon: ``T >= 1`` steps.
        mask: optional ``bool`` valid-candidate mask broadcastable to ``views``.

    Returns:
        :class:`Prediction` with ``views: [T+1, ..., R, R, K]`` and ``cond: [T, ..., R, R, K]``.
    """
    check_views(views, objective, ctx, mask)
    check_common(alpha, betas, horizon, views)
    return _fb.predict(views, objective, ctx, alpha, as_betas(betas, horizon, views), horizon, mask)


def _needs_grad(*xs) -> bool:
    return torch.is_grad_enabled() and any(isinstance(x, Tensor) and x.requires_grad for x in xs)


def _uncertainty_table(views, particles, objective, ctx, alpha, betas, noise_scale, T, mask, noise, compile=False):
    ctx = objective.prepare(*ctx, dtype=views.dtype) if hasattr(objective, "prepare") else ctx
    if _needs_grad(views, particles, noise, *ctx):
        # differentiable path (pure ops, the whole team at once)
        return _fb.uncertainty_table(views, particles, objective, ctx, alpha, betas, noise_scale, T, mask, noise)
    # fast path: blocks of observers sized to stay in cache, optionally compiled
    return _fb.uncertainty_table_blocked(views, particles, objective, ctx, alpha, betas, float(noise_scale), T, mask,
                                         noise, compile=compile)


def uncertainty_table(
    views: Tensor,
    particles: Tensor,
    objective,
    *ctx,
    alpha: float,
    betas,
    noise_scale: float,
    horizon: int,
    mask: Tensor | None = None,
    noise: Tensor | None = None,
    generator: torch.Generator | None = None,
    compile: bool = False,
) -> UncertaintyTable:
    """The uncertainty table ``σ`` of every pair, and the beliefs advanced one noisy step.

    Node ``(t, tau)`` of pair ``(i, j)`` (DESIGN §1.4): for ``tau < t`` particles start at
    ``i``'s noiseless prediction of ``q^j`` at step ``t - tau`` and take ``tau`` noisy steps;
    for ``tau = t`` they start from the current belief and take ``t`` noisy steps. A noisy
    step of a particle of ``q^j`` is Eq. 2 with ``j``'s conditional utilities under ``i``'s
    prediction plus ``N(0, noise_scale^2)`` noise. ``σ`` is the std over particles of
    ``E[f^i]`` with the particle in place of ``q^j`` and the predictions for everyone else.

    Args:
        views: ``[..., R, R, K]`` team views (``i``'s copies; the diagonal is ``i``'s own).
        particles: ``[..., R, R, P, K]`` current beliefs.
        objective: an :class:`~torchcomm.objectives.Objective` (deterministic).
        *ctx: objective context broadcastable against ``views``.
        alpha: step size of ``Q``.
        betas: temperature per future step: a number or ``[>= T]``.
        noise_scale: std ``s >= 0`` of the noise on the conditional utilities.
        horizon: ``T >= 1``.
        mask: optional ``bool`` valid-candidate mask broadcastable to ``views``.
        noise: optional standard-normal draws broadcastable to ``[..., R, R, T, P, K]``
            (leading observer dim of size 1 = shared by observers); drawn as
            ``[..., 1, R, T, P, K]`` with ``generator`` when omitted.
        generator: random generator for the noise.
        compile: compile the blocked particle kernel with ``torch.compile`` (cached per
            block shape; the first call per shape takes tens of seconds). Same σ as eager
            to float rounding.

    Returns:
        :class:`UncertaintyTable`: ``sigma [..., R, R, T, T+1]`` (diagonal pairs and entries
        ``tau > t`` are 0) and ``advanced [..., R, R, P, K]``.

    Differentiable with respect to ``views``, ``particles`` and the context for a fixed
    noise draw: when autograd records, a pure all-at-once kernel runs
    (:func:`torchcomm.functional.belief.uncertainty_table`); otherwise the blocked fast path
    (:func:`torchcomm.functional.belief.uncertainty_table_blocked`), same numbers.

    Example:
        >>> from torchcomm.objectives import Chain
        >>> views = torch.full((4, 4, 4), 0.25)
        >>> table = uncertainty_table(views, point_belief(views, 10), Chain(4, 4), alpha=0.5,
        ...                           betas=0.1, noise_scale=0.1, horizon=3,
        ...                           generator=torch.Generator().manual_seed(0))
        >>> table.sigma.shape
        torch.Size([4, 4, 3, 4])
        >>> bool((table.sigma[0, 2:] == 0).all())  # robot 0 does not depend on robots 2, 3
        True
    """
    check_views(views, objective, ctx, mask)
    check_tensor("particles", particles, min_dim=4, floating=True)
    if particles.shape[:-2] != views.shape[:-1] or particles.shape[-1] != views.shape[-1]:
        raise ValueError(
            f"particles: expected shape [{', '.join(map(str, views.shape[:-1]))}, P, {views.shape[-1]}] "
            f"to match views {tuple(views.shape)}, got {tuple(particles.shape)}"
        )
    check_same_device(views=views, particles=particles)
    check_distribution("particles", particles, mask=None if mask is None else mask.unsqueeze(-2))
    check_common(alpha, betas, horizon, views)
    check_positive("noise_scale", noise_scale, allow_zero=True)
    if getattr(objective, "stochastic", False):
        raise ValueError("objective: expected a deterministic objective (closed-form expectations), got a sampled one")
    T = horizon
    R, P, K = views.shape[-2], particles.shape[-2], views.shape[-1]
    full = (*views.shape[:-3], R, R, T, P, K)
    if noise is None:
        noise = torch.randn((*views.shape[:-3], 1, R, T, P, K), generator=generator, dtype=views.dtype, device=views.device)
    else:
        check_tensor("noise", noise, floating=True)
        check_same_device(views=views, noise=noise)
        try:
            ok = broadcast_shapes(noise.shape, full) == torch.Size(full)
        except RuntimeError:
            ok = False
        if not ok:
            raise ValueError(f"noise: expected a shape broadcastable to {full}, got {tuple(noise.shape)}")
        check_finite("noise", noise)
    return _uncertainty_table(views, particles, objective, ctx, alpha, as_betas(betas, T, views), noise_scale, T, mask, noise,
                              compile=compile)
