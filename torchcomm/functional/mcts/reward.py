"""Reward of full sequences: :func:`assemble_sequence` (tree path, then the walk) and the
default :func:`coverage_reward` (bitset OR along the sequence, one nibble-table lookup per
4 disks).

B trees, H max sequence length, M walk steps, V graph vertices, D4 nibble bytes.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchcomm.functional.mcts.context import SearchContext
from torchcomm.functional.mcts.indexing import flat_take

__all__ = ["assemble_sequence", "coverage_reward"]


def assemble_sequence(path_vertices: Tensor, start: Tensor, roll: Tensor) -> Tensor:
    """Full sequence ``[B, H]``: the tree path up to depth ``start``, then the walk.

    Args:
        path_vertices: int64 ``[B, H]`` vertex of the path node at each depth.
        start: int64 ``[B]`` depth of the node the walk starts from.
        roll: int64 ``[B, M]`` walk vertices (``M >= H - 1``).
    """
    H = path_vertices.shape[1]
    j = torch.arange(H, device=start.device)[None, :]
    idx = (j - start[:, None] - 1).clamp(min=0)
    return torch.where(j <= start[:, None], path_vertices, roll.gather(1, idx))


def coverage_reward(ctx: SearchContext, seq: Tensor) -> Tensor:
    """``sum_d value_weights[b, d] * covered[d]`` over the disks of ``seq``'s vertices.

    Args:
        seq: int64 ``[B, H]`` vertices, ``V`` (sink) as padding.

    Returns:
        float ``[B]``.
    """
    B, H = seq.shape
    V = ctx.prep.cover_bits.shape[0] - 1
    Hp = 1 << (H - 1).bit_length()
    if Hp > H:
        seq = torch.cat([seq, seq.new_full((B, Hp - H), V)], 1)
    # OR the disk bitsets by halving over a power-of-two length, split each byte into its two
    # nibbles (4 disks each), then one table lookup per nibble
    x = ctx.prep.cover_bits.index_select(0, seq.reshape(-1)).view(B, Hp, -1)
    while x.shape[1] > 1:
        h = x.shape[1] // 2
        x = x[:, :h] | x[:, h:]
    by = x[:, 0].view(torch.uint8)
    D4 = ctx.reward_table.shape[1]
    nib = torch.stack([by & 15, by >> 4], -1).view(B, -1)[:, :D4].long()
    # the same numbers as reward_table[b, j, nib] (a transposed copy), summed in the same order
    return flat_take(ctx.nibble_table, torch.add(ctx.nibble_index, nib, alpha=D4)).sum(-1)
