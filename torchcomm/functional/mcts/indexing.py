"""Flat-index primitives shared by the search kernels: :func:`flat_take` / :func:`flat_put` (one
dispatch for few indices), :func:`pick_allowed` (the ``floor(u * n)``-th allowed action) and the
feasible-prefix counters :func:`searchsorted_count` (eager) / :func:`compare_count` (compiled).

B trees, A actions per row.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["SMALL_INDEX_COUNT", "flat_take", "flat_put", "pick_allowed", "searchsorted_count", "compare_count"]

SMALL_INDEX_COUNT = 8192  # index counts up to which torch.take / put_ (one dispatch) beat index_select on CPU


def flat_take(x: Tensor, flat: Tensor) -> Tensor:
    """``x.view(-1)[flat]`` with ``flat``'s shape (contiguous ``x``): ``torch.take`` for few
    indices (one op), ``index_select`` for many (faster per element on CPU)."""
    if flat.numel() <= SMALL_INDEX_COUNT:
        return torch.take(x, flat)
    return x.view(-1).index_select(0, flat.reshape(-1)).view(flat.shape)


def flat_put(x: Tensor, flat: Tensor, value: Tensor) -> None:
    """``x.view(-1)[flat] = value`` in place (duplicates in ``flat`` must carry equal values)."""
    value = value.to(x.dtype)
    if flat.numel() <= SMALL_INDEX_COUNT and not torch.compiler.is_compiling():
        x.put_(flat, value if value.shape == flat.shape else value.expand(flat.shape))
    else:
        x.view(-1).index_copy_(0, flat.reshape(-1), value.reshape(-1))


def pick_allowed(allowed: Tensor, u: Tensor) -> Tensor:
    """Index of the ``floor(u * n)``-th True of each row of ``allowed [B, A]``, ``u [B]``
    (``u < 1``). The last column is left out so that an empty row gives an in-range index."""
    cs = allowed.cumsum(-1)
    return (cs[:, :-1] <= (u * cs[:, -1])[:, None]).sum(-1)


def searchsorted_count(cand: Tensor, bud: Tensor) -> Tensor:
    """Entries ``<= bud [B, 1]`` of each sorted row of ``cand [B, A]`` (int64 ``[B, 1]``)."""
    return torch.searchsorted(cand, bud, right=True)


def compare_count(cand: Tensor, bud: Tensor) -> Tensor:
    """:func:`searchsorted_count` as compare + sum (fuses under ``torch.compile``)."""
    return (cand <= bud).sum(-1, keepdim=True)
