"""Per-call state of a search: :class:`SearchContext` (constants: reward tables, discount
powers), :class:`Scratch` (working state beside the tree), :class:`SimOptions` (static
options), and :func:`make_context`.

B trees, N nodes, D reward disks, D4 nibble bytes, G discount powers, V graph vertices,
A max actions.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import torch
from torch import Tensor

from torchcomm.functional.mcts.graph import NIB_SHIFT, PreparedGraph

__all__ = ["SearchContext", "Scratch", "SimOptions", "make_context"]


class SearchContext(NamedTuple):
    """Per-call constants of a search (built by :func:`make_context`)."""

    prep: PreparedGraph
    walk_len_flat: Tensor  # [(V + 1) * A]
    walk_succ_flat: Tensor  # [(V + 1) * A]
    value_weights: Tensor  # [B, D + 1] value of each disk per tree; column D (dummy) = 0
    reward_table: Tensor  # [B, D4, 16] sum of value_weights over the disks of each nibble value
    table_base: Tensor  # [B, D4] flat offset of reward_table[b, j, 0]
    gamma_pow: Tensor  # [G] gamma ** k for k = 0 .. G - 1 (G > every n_p - stamp of this call)
    ar: Tensor  # [B] arange
    weight_scale: Tensor  # [B] largest |value_weights| of each tree (1 where all are 0): softmax units
    walk_inf: Tensor  # [V + 1, A] walk_len with inf (not NaN) where no edge: rows stay sorted
    walk_inf_flat: Tensor  # [(V + 1) * A]
    nibble_table: Tensor  # [B, 16, D4] reward_table with the nibble value first: the zero nibbles of a
    #   path (most of them) read one contiguous row, so a lookup touches few cache lines
    nibble_index: Tensor  # [B, D4] flat offset of nibble_table[b, 0, j]


class Scratch(NamedTuple):
    """Per-call working state beside the tree (built by :func:`make_scratch`).

    ``best`` caches each node's D-UCT choice: a node's scores change only when the node is
    visited (its ``n_p`` and one child's statistics change then), so :func:`backup`
    recomputes them for the nodes of the path and :func:`select` is a pointer chase.
    """

    n_untried: Tensor  # [B, N] int64 feasible actions of each node not expanded yet
    best: Tensor  # [B, N] int64 child D-UCT picks at each node, NO_NODE if it has no child
    max_depth: Tensor  # [] int64 depth of the deepest node of any tree (sizes eager loops)


class SimOptions(NamedTuple):
    """Static (Python-level) options of one simulation."""

    two_cp: float = 2.0 / math.sqrt(2.0)  # 2 * c_p
    first: bool = False  # expand the lowest untried action instead of a random one
    normalise: bool = False  # rescale the D-UCT means by the min and max of the siblings' means
    policy: Callable | None = None  # rollout policy (None: uniform_policy)
    reward: Callable | None = None  # reward of full sequences (None: coverage_reward)


def make_context(prep: PreparedGraph, value_weights: Tensor, gamma: float, max_exponent: int) -> SearchContext:
    """Per-call constants.

    Args:
        prep: the prepared graph.
        value_weights: float ``[B, D]`` in the tree dtype.
        gamma: D-UCT discount.
        max_exponent: ``G - 1``, a bound on every ``n_p - stamp`` of the call (the largest
            ``n_visits`` of the tree plus the call's number of simulations).
    """
    B, D = value_weights.shape
    dt, dev = value_weights.dtype, value_weights.device
    D4 = prep.cover_nib.shape[1] * 8
    shift = torch.tensor(NIB_SHIFT, device=dev)
    wp = torch.zeros(B, D4 * 4, dtype=dt, device=dev)
    wp[:, :D] = value_weights
    bits = ((torch.arange(16, device=dev)[:, None] >> shift) & 1).to(dt)  # [16, 4]
    table = wp.view(B, D4, 4) @ bits.T  # [B, D4, 16]
    g = torch.tensor(float(gamma), dtype=dt, device=dev)
    # the same pow kernel as a per-element g.pow(k): table lookups give identical numbers
    gamma_pow = g.pow(torch.arange(max_exponent + 1, device=dev).to(dt))
    w1 = torch.cat([value_weights, value_weights.new_zeros(B, 1)], 1)
    wmax = w1.abs().amax(1)  # column D is 0: defined for D = 0 too
    return SearchContext(
        prep=prep,
        walk_len_flat=prep.walk_len.reshape(-1),
        walk_succ_flat=prep.walk_succ.reshape(-1),
        value_weights=w1,
        reward_table=table.contiguous(),
        table_base=torch.arange(B * D4, device=dev).view(B, D4) * 16,
        nibble_table=table.transpose(1, 2).contiguous(),
        nibble_index=(torch.arange(B, device=dev) * (16 * D4))[:, None] + torch.arange(D4, device=dev)[None, :],
        gamma_pow=gamma_pow,
        ar=torch.arange(B, device=dev),
        weight_scale=torch.where(wmax > 0, wmax, torch.ones((), dtype=dt, device=dev)),
        walk_inf=prep.walk_inf,
        walk_inf_flat=prep.walk_inf.reshape(-1),
    )
