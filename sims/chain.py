"""The chain world (DESIGN §1.2, §3 A): the Chain objective and seeded initial distributions.

Shape letters: ``E`` trials, ``R`` robots, ``A`` actions (``K = A``).

Example:
    >>> import torch
    >>> world = make_chain(4, 4)
    >>> q0 = initial_distributions(3, 4, 4, generator=torch.Generator().manual_seed(0))
    >>> q0.shape, bool(torch.allclose(q0.sum(-1), torch.ones(3, 4)))
    (torch.Size([3, 4, 4]), True)
    >>> float(world.expected_global(torch.eye(4)))  # robot i picks action i: g = R - 1
    3.0
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm.objectives import Chain

__all__ = ["INITS", "make_chain", "initial_distributions"]

#: ``"random"``: each robot's ``q0`` drawn uniformly on the simplex (Dirichlet(1)), so trials
#: differ; ``"uniform"``: ``q0 = 1/A`` everywhere (every trial of a deterministic policy is
#: then identical, e.g. all-to-all).
INITS = ("random", "uniform")


def make_chain(num_robots: int = 4, num_actions: int = 4) -> Chain:
    """The chain objective ``g = sum_i 1(x^{i+1} = x^i + 1)`` for ``R`` robots and ``A`` actions."""
    return Chain(num_robots, num_actions)


def initial_distributions(trials: int, num_robots: int, num_actions: int, *, kind: str = "random",
                          generator: torch.Generator | None = None, device=None,
                          dtype: torch.dtype | None = None) -> Tensor:
    """Initial plan distributions of every trial.

    Args:
        trials: ``E >= 1``.
        num_robots: ``R``.
        num_actions: ``A``.
        kind: one of :data:`INITS`.
        generator: random generator (``"random"`` only); its device is used when ``device`` is None.
        device: device of the result.
        dtype: float dtype (default: torch's default).

    Returns:
        ``[E, R, A]`` distributions (rows sum to 1, all entries ``> 0``).
    """
    for name, v in (("trials", trials), ("num_robots", num_robots), ("num_actions", num_actions)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name}: expected an int >= 1, got {v!r}")
    if kind not in INITS:
        raise ValueError(f"kind: expected one of {INITS}, got {kind!r}")
    dtype = dtype or torch.get_default_dtype()
    if device is None:
        device = generator.device if generator is not None else "cpu"
    shape = (trials, num_robots, num_actions)
    if kind == "uniform":
        return torch.full(shape, 1.0 / num_actions, dtype=dtype, device=device)
    # Dirichlet(1) = normalised Exp(1); drawn in float64 so the sample does not depend on dtype.
    u = torch.rand(shape, generator=generator, dtype=torch.float64, device=device)
    e = -torch.log1p(-u)  # Exp(1); log1p(-u) is finite for u in [0, 1)
    e = e.clamp_min(1e-12)
    return (e / e.sum(-1, keepdim=True)).to(dtype)
