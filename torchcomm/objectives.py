"""Team objectives and their exact expectations under independent plan distributions.

Shape letters (DESIGN.md §4): ``R`` robots, ``K`` candidates per robot, ``D`` reward disks,
``S`` Monte-Carlo samples; every other leading dim is batch (trials, views, ...).

Every objective answers, for distributions ``q: [..., R, K]`` (robots independent):

- :meth:`~Objective.conditional` — ``E[f^i | x^i = k]``, ``[..., R, K]``;
- :meth:`~Objective.expected_local` — ``E[f^i]``, ``[..., R]``;
- :meth:`~Objective.expected_global` — ``E[g]``, ``[...]``;
- :meth:`~Objective.influence` — for *views*: ``views[..., i, :, :]`` is robot ``i``'s view of
  the team, and ``influence(views)[..., i, j, k] = E_i[f^i | x^j = k]`` under that view. The
  expected local utility is multilinear in the robots' distributions, so with the others
  fixed ``E[f^i]`` is the linear function ``q^j · influence[i, j]`` of ``q^j``: that is what
  makes the uncertainty ``σ`` cheap (DESIGN §1.4).

``f^i`` is the difference reward ``g(x^i ∪ x^(i)) − g(∅ ∪ x^(i))``.

The closed forms live in :mod:`torchcomm.functional.objectives` as plain functions of
tensors; the classes here check their input once and call them. ``kernel_*`` methods are the
unchecked entry points for generic code (team runner, belief planner) that holds an
``Objective`` of any kind; subclasses implement the ``_conditional`` / ``_expected_global``
(and optionally ``_influence``) hooks behind them.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch import Tensor

from torchcomm import functional as F
from torchcomm._checks import (
    broadcast_shapes,
    check_callable,
    check_distribution,
    check_finite,
    check_generator,
    check_int,
    check_same_device,
    check_shape,
    check_tensor,
)
from torchcomm.functional.objectives import coverage_conditional_influence, exclusive_prod

__all__ = ["Objective", "Chain", "Coverage", "Sampled", "exclusive_prod"]


def _unexpand(x: Tensor) -> Tensor:
    """A view of ``x`` with every broadcast (stride-0) dim narrowed to size 1."""
    for d, (n, st) in enumerate(zip(x.shape, x.stride())):
        if st == 0 and n > 1:
            x = x.narrow(d, 0, 1)
    return x


class Objective:
    """Base class of team objectives.

    Subclasses implement the kernel hooks ``_conditional`` and ``_expected_global`` (and may
    override ``_influence`` with a closed form); the public methods validate their input at
    the boundary (``ValueError`` with expected vs got) and call them. Code that validated
    once and then loops (the team runner, the belief planner) calls the unchecked
    ``kernel_*`` methods.

    ``*ctx`` are the objective's extra per-call tensors (e.g. coverage matrices), passed
    through unchanged; they broadcast against ``q``'s leading dims.
    """

    #: True when the expectations are Monte-Carlo estimates (they take a ``generator``).
    stochastic = False

    def check(self, q: Tensor, *ctx) -> None:
        """Validate ``q: [..., R, K]`` (and context) at the boundary; raises ``ValueError``."""
        check_tensor("q", q, min_dim=2, floating=True)
        check_distribution("q", q)

    def check_views(self, views: Tensor, *ctx) -> None:
        """Validate team views ``[..., R, R, K]`` (and context broadcastable against them)."""
        check_tensor("views", views, min_dim=3, floating=True)
        if views.shape[-3] != views.shape[-2]:
            raise ValueError(f"views: expected shape [..., R, R, K], got {tuple(views.shape)}")
        try:
            self.check(views, *ctx)
        except ValueError as e:
            msg = str(e)
            raise ValueError("views" + msg[1:] if msg.startswith("q:") else msg) from None

    def conditional(self, q: Tensor, *ctx, generator: torch.Generator | None = None) -> Tensor:
        """``E[f^i | x^i = k]`` for every robot and candidate.

        Args:
            q: ``[..., R, K]`` distributions.
            *ctx: objective context (see the subclass).
            generator: random generator (stochastic objectives only).

        Returns:
            ``[..., R, K]``.
        """
        self.check(q, *ctx)
        check_generator("generator", generator, device=q.device)
        return self._conditional(q, *ctx, generator=generator)

    def expected_local(self, q: Tensor, *ctx, generator: torch.Generator | None = None) -> Tensor:
        """``E[f^i] = sum_k q^i[k] E[f^i | x^i = k]``: ``[..., R, K] -> [..., R]``."""
        self.check(q, *ctx)
        check_generator("generator", generator, device=q.device)
        return self._expected_local(q, *ctx, generator=generator)

    def expected_global(self, q: Tensor, *ctx, generator: torch.Generator | None = None) -> Tensor:
        """``E[g]``: ``[..., R, K] -> [...]``."""
        self.check(q, *ctx)
        check_generator("generator", generator, device=q.device)
        return self._expected_global(q, *ctx, generator=generator)

    def influence(self, views: Tensor, *ctx, generator: torch.Generator | None = None) -> Tensor:
        """``E_i[f^i | x^j = k]`` under each robot's own view.

        Args:
            views: ``[..., R, R, K]``; ``views[..., i, :, :]`` is robot ``i``'s view.
            *ctx: context broadcastable against ``views`` with the view dim (e.g. coverage
                ``[..., R, R, K, D]`` or ``[..., 1, R, K, D]``).
            generator: random generator (stochastic objectives only).

        Returns:
            ``[..., R, R, K]``: ``out[..., i, j, k] = E[f^i | x^j = k]`` under view ``i``.
        """
        self.check(views, *ctx)
        if views.dim() < 3 or views.shape[-3] != views.shape[-2]:
            raise ValueError(f"views: expected shape [..., R, R, K], got {tuple(views.shape)}")
        check_generator("generator", generator, device=views.device)
        return self._influence(views, *ctx, generator=generator)

    def prepare(self, *ctx, dtype: torch.dtype) -> tuple:
        """Context in the form the kernels use fastest, computed once per team step.

        The default only "un-expands" broadcast dims (stride 0, e.g. one coverage tensor
        expanded over the observers) to size 1, so that the kernels broadcast them instead of
        materialising copies. Subclasses may also convert dtypes.
        """
        return tuple(_unexpand(c) if isinstance(c, Tensor) else c for c in ctx)

    # -- unchecked entry points (validate once with check / check_views, then loop) -----

    def kernel_conditional(self, q: Tensor, *ctx, generator=None) -> Tensor:
        """Unchecked :meth:`conditional`: ``[..., R, K] -> [..., R, K]``."""
        return self._conditional(q, *ctx, generator=generator)

    def kernel_expected_local(self, q: Tensor, *ctx, generator=None) -> Tensor:
        """Unchecked :meth:`expected_local`: ``[..., R, K] -> [..., R]``."""
        return self._expected_local(q, *ctx, generator=generator)

    def kernel_expected_global(self, q: Tensor, *ctx, generator=None) -> Tensor:
        """Unchecked :meth:`expected_global`: ``[..., R, K] -> [...]``."""
        return self._expected_global(q, *ctx, generator=generator)

    def kernel_influence(self, views: Tensor, *ctx, generator=None) -> Tensor:
        """Unchecked :meth:`influence`: ``[..., R, R, K] -> [..., R, R, K]``."""
        return self._influence(views, *ctx, generator=generator)

    def kernel_conditional_influence(self, views: Tensor, *ctx, influence: bool = True, generator=None):
        """Unchecked conditional utilities and influence vectors of team views at once.

        Args:
            views: ``[..., R, R, K]``; ``views[..., i, :, :]`` is robot ``i``'s view.
            *ctx: context broadcastable against ``views`` with the view dim.
            influence: also compute the influence (else ``None`` is returned for it).

        Returns:
            ``(cond, infl)``: :meth:`kernel_conditional` of the views (``E_i[f^j | x^j = k]``)
            and :meth:`kernel_influence`, each ``[..., R, R, K]``. The default calls the two;
            objectives override it where the two share work (:class:`Coverage`).
        """
        cond = self._conditional(views, *ctx, generator=generator)
        return cond, (self._influence(views, *ctx, generator=generator) if influence else None)

    # -- kernel hooks (no validation; subclasses implement these) ----------------------

    def _conditional(self, q: Tensor, *ctx, generator=None) -> Tensor:
        raise NotImplementedError

    def _expected_global(self, q: Tensor, *ctx, generator=None) -> Tensor:
        raise NotImplementedError

    def _expected_local(self, q: Tensor, *ctx, generator=None) -> Tensor:
        return (q * self._conditional(q, *ctx, generator=generator)).sum(-1)

    def _influence(self, views: Tensor, *ctx, generator=None) -> Tensor:
        # Generic: differentiate E[f^i] (multilinear, so its gradient with respect to q^j
        # is E[f^i | x^j = .] up to a constant per (i, j), which the identity
        # E[f^i] = sum_k q^j[k] E[f^i | x^j = k] fixes). Subclasses override with closed forms.
        with torch.enable_grad():
            v = views.detach().requires_grad_(True)
            loc = self._expected_local(v, *ctx, generator=generator)  # [..., R(view), R]
            own = loc.diagonal(dim1=-2, dim2=-1)  # [..., R]: E[f^i] under view i
            (grad,) = torch.autograd.grad(own.sum(), v)
        const = own.detach().unsqueeze(-1) - (views * grad).sum(-1)  # [..., R, R]
        return grad + const.unsqueeze(-1)


class Chain(Objective):
    """The chain game (DESIGN §1.2): ``g = sum_{i<R-1} 1(x^{i+1} = x^i + 1)``.

    Each robot picks one of ``A`` actions (``K = A``). Optimum ``g = R - 1`` (robot ``i``
    picks action ``i`` when ``A >= R``). ``E[f^i | x^i = a] = q^{i-1}[a-1] + q^{i+1}[a+1]``.

    Args:
        num_robots: ``R >= 2``.
        num_actions: ``A >= 1``.

    Example:
        >>> chain = Chain(3, 3)
        >>> q = torch.eye(3)  # robot i surely picks action i
        >>> chain.expected_global(q)
        tensor(2.)
    """

    def __init__(self, num_robots: int, num_actions: int):
        self.num_robots = check_int("num_robots", num_robots, minimum=2)
        self.num_actions = check_int("num_actions", num_actions, minimum=1)

    def __repr__(self) -> str:
        return f"Chain(num_robots={self.num_robots}, num_actions={self.num_actions})"

    def check(self, q: Tensor, *ctx) -> None:
        super().check(q)
        check_shape("q", q, [self.num_robots, self.num_actions])

    def _conditional(self, q, *ctx, generator=None):
        return F.chain_conditional(q)

    def _expected_global(self, q, *ctx, generator=None):
        return F.chain_expected_global(q)

    def _influence(self, views, *ctx, generator=None):
        return F.chain_influence(views)


class Coverage(Objective):
    """Weighted coverage / team orienteering (DESIGN §1.2), exact expectations.

    Candidate ``k`` of robot ``j`` covers the disks ``cover[..., j, k, :]``; ``g`` is the
    total weight of the disks covered by at least one robot. With
    ``p^j_d = sum_k q^j[k] cover[j, k, d]``:
    ``E[f^i | x^i = k] = sum_d w_d cover[i, k, d] prod_{j != i} (1 - p^j_d)``, ``O(R K D)``,
    the product over ``j != i`` taken without division.

    Args:
        weights: ``[D]`` non-negative disk weights, or ``[E, D]`` per trial; per-trial weights
            align with the *first* dim of ``cover`` (the trial dim, also in team views
            ``[E, R, R, K, D]`` and with extra leading dims on ``q``).
        normalize: divide utilities by the total weight, so they lie in ``[0, 1]`` and
            ``expected_global`` is the fraction of the available reward (DESIGN §1.1
            choice).

    The context of every method is ``cover``: ``[..., R, K, D]`` (bool or float in ``[0, 1]``),
    broadcastable against ``q``'s leading dims.

    Example:
        >>> cov = Coverage(torch.tensor([1.0, 1.0]))
        >>> q = torch.tensor([[1.0], [1.0]])            # two robots, one candidate each
        >>> cover = torch.tensor([[[True, False]], [[True, False]]])
        >>> cov.expected_global(q, cover)                # both cover disk 0 only
        tensor(0.5000)
    """

    def __init__(self, weights: Tensor, normalize: bool = True):
        check_tensor("weights", weights, min_dim=1, floating=True)
        if weights.dim() > 2:
            raise ValueError(f"weights: expected shape [D] or [E, D], got {tuple(weights.shape)}")
        check_finite("weights", weights)
        if bool((weights < 0).any()):
            raise ValueError(f"weights: expected non-negative weights, got min {float(weights.min()):.3g}")
        total = weights.sum(-1, keepdim=True)
        if normalize:
            if bool((total <= 0).any()):
                raise ValueError("weights: expected a positive total weight to normalise by, got 0")
            weights = weights / total
        self.weights = weights
        self.normalize = normalize

    def __repr__(self) -> str:
        return f"Coverage(D={self.weights.shape[-1]}, normalize={self.normalize})"

    def check(self, q: Tensor, *ctx) -> None:
        super().check(q)
        if len(ctx) != 1:
            raise ValueError(f"cover: expected one context tensor cover [..., R, K, D], got {len(ctx)}")
        (cover,) = ctx
        check_tensor("cover", cover, min_dim=3)
        check_same_device(q=q, cover=cover, weights=self.weights)
        check_shape("cover", cover, [q.shape[-2], q.shape[-1], self.weights.shape[-1]])
        E = self.weights.shape[0]
        if self.weights.dim() == 2 and E != 1 and (cover.dim() < 4 or cover.shape[0] != E):
            raise ValueError(f"cover: per-trial weights [E={E}, D] need cover with the trial dim first "
                             f"([E, R, K, D] or [E, R, R, K, D]), got {tuple(cover.shape)}")
        try:
            broadcast_shapes(q.shape[:-2], cover.shape[:-3])
        except RuntimeError:
            raise ValueError(f"cover: leading dims {tuple(cover.shape[:-3])} do not broadcast with q's {tuple(q.shape[:-2])}") from None
        if q.dtype != self.weights.dtype:
            raise ValueError(f"q: expected dtype {self.weights.dtype} (that of the weights), got {q.dtype}; "
                             f"build Coverage with weights.to({q.dtype}) or convert q")
        _check_cover(cover)

    def prepare(self, cover, *, dtype):
        """``cover`` un-expanded and converted to ``dtype`` once (the kernels convert bools on
        every call otherwise)."""
        return (_unexpand(cover).to(dtype),)

    def _w(self, cover: Tensor) -> Tensor:
        # [D], or per-trial [E, D] viewed as [E, 1.., D] so E lines up with cover's first dim
        w = self.weights
        if w.dim() == 1:
            return w
        return w.view(w.shape[0], *([1] * (cover.dim() - 4)), w.shape[-1])

    def miss_others(self, q: Tensor, cover: Tensor) -> Tensor:
        """``prod_{j != i} (1 - p^j_d)``: probability no other robot covers disk d.

        Args:
            q: ``[..., R, K]``.
            cover: ``[..., R, K, D]``.

        Returns:
            ``[..., R, D]``.
        """
        self.check(q, cover)
        return F.coverage_miss_others(q, cover)

    def value_weights(self, q: Tensor, cover: Tensor) -> Tensor:
        """Per-disk value of covering it, for robot ``i``: ``w_d prod_{j != i}(1 - p^j_d)``.

        ``E[f^i | x^i = path] = sum_d value_weights[i, d] covered(path)[d]`` for any path,
        which is the rollout reward of Dec-MCTS.

        Returns:
            ``[..., R, D]``.
        """
        self.check(q, cover)
        return self._value_weights(q, cover)

    def kernel_value_weights(self, q: Tensor, cover: Tensor) -> Tensor:
        """Unchecked :meth:`value_weights`: ``[..., R, K], [..., R, K, D] -> [..., R, D]``."""
        return self._value_weights(q, cover)

    def _value_weights(self, q: Tensor, cover: Tensor) -> Tensor:
        return F.coverage_value_weights(q, cover, self._w(cover))

    def _conditional(self, q, cover, generator=None):
        return F.coverage_conditional(q, cover, self._w(cover))

    def _expected_global(self, q, cover, generator=None):
        return F.coverage_expected_global(q, cover, self._w(cover))

    def _influence(self, views, cover, generator=None):
        return F.coverage_influence(views, cover, self._w(cover))

    def kernel_conditional_influence(self, views, cover, influence=True, generator=None):
        """Unchecked ``(conditional, influence)`` of team views in one pass
        (:func:`torchcomm.functional.objectives.coverage_conditional_influence`)."""
        return coverage_conditional_influence(views, cover, self._w(cover), influence=influence)


def _check_cover(cover: Tensor) -> None:
    # bool, or real values in [0, 1] (a probability of covering); NaN fails both bounds
    if cover.dtype == torch.bool:
        return
    if cover.is_complex():
        raise ValueError(f"cover: expected bool or real values in [0, 1], got dtype {cover.dtype}")
    bad = ~((cover >= 0) & (cover <= 1))
    if bool(bad.any()):
        v = cover[bad].flatten()[0]
        raise ValueError(f"cover: expected bool or values in [0, 1], got {int(bad.sum())} entries outside "
                         f"(e.g. {float(v):.3g})")


class Sampled(Objective):
    """A user-defined batched objective, expectations by Monte-Carlo sampling.

    Args:
        g: callable ``g(x) -> reward``: ``x`` is ``int64 [..., S, R]`` joint choices, with
            ``-1`` meaning "the robot does nothing"; returns ``[..., S]``.
        num_samples: joint plans ``S`` drawn from ``q`` per call.

    Conditional utilities use common random numbers: the same joint samples for every
    substituted candidate. Every method takes ``generator``.
    """

    stochastic = True

    def __init__(self, g: Callable[[Tensor], Tensor], num_samples: int = 256):
        check_callable("g", g)
        self.g = g
        self.num_samples = check_int("num_samples", num_samples, minimum=1)

    def _sample(self, q, generator):
        S = self.num_samples
        flat = q.reshape(-1, q.shape[-1])
        x = torch.multinomial(flat, S, replacement=True, generator=generator)  # [B*R, S]
        x = x.reshape(*q.shape[:-1], S)  # [..., R, S]
        return x.movedim(-1, -2)  # [..., S, R]

    def _substituted(self, x: Tensor, who: int, K: int) -> Tensor:
        # rewards of g with robot `who` set to each k in 0..K-1 and to nothing (-1)
        choices = torch.arange(-1, K, device=x.device)  # [K+1]
        xs = x.unsqueeze(-3).repeat_interleave(K + 1, dim=-3).clone()  # [..., K+1, S, R]
        xs[..., who] = choices.view(-1, 1).expand(xs.shape[:-1])
        return self.g(xs)  # [..., K+1, S]

    def _conditional(self, q, *ctx, generator=None):
        x = self._sample(q, generator)
        R, K = q.shape[-2:]
        outs = []
        for i in range(R):  # R evaluations of g, each batched over candidates and samples
            r = self._substituted(x, i, K)
            outs.append((r[..., 1:, :] - r[..., :1, :]).mean(-1))
        return torch.stack(outs, -2)

    def _expected_global(self, q, *ctx, generator=None):
        return self.g(self._sample(q, generator)).to(q.dtype).mean(-1)

    def _influence(self, views, *ctx, generator=None):
        # views: [..., R(i), R, K]. f^i = g(x) - g(x with i -> nothing); condition on x^j = k.
        x = self._sample(views, generator)  # [..., R(i), S, R]
        R, K = views.shape[-2:]
        out = torch.zeros_like(views)
        idx = torch.arange(R, device=views.device)
        for i in range(R):
            xi = x[..., i, :, :]  # robot i's view samples [..., S, R]
            none_i = xi.clone()
            none_i[..., i] = -1
            for j in range(R):
                r = self._substituted(xi, j, K)[..., 1:, :]  # [..., K, S]
                if j == i:
                    r0 = self._substituted(xi, i, K)[..., :1, :]
                    out[..., i, j, :] = (r - r0).mean(-1)
                else:
                    r_none = self._substituted(none_i, j, K)[..., 1:, :]
                    out[..., i, j, :] = (r - r_none).mean(-1)
        return out
