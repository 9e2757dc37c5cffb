"""Merge statistics: combine per-chunk summaries into the summary of all their trials.

Chunks of ``n_k`` trials report means and sample standard deviations; these helpers give
the trial-weighted mean and the pooled sample std of the union, element by element over
equally shaped nested lists, with ``math.fsum`` in chunk order (the result depends only on
the chunk values). ``None`` (a statistic a chunk could not form) stays ``None``.

Example:
    >>> weighted_mean([1.0, 4.0], [1, 2])
    3.0
    >>> round(pooled_std([[1.0], [4.0]], [[0.0], [0.0]], [1, 1])[0], 6)  # sample std of {1, 4}
    2.12132
"""

from __future__ import annotations

import math
from typing import Sequence

from torchcomm.experiment.errors import SweepError

__all__ = ["weighted_mean", "pooled_std", "pooled_std_n1", "sum_or_none", "sum_tree", "merge_stacked"]


def weighted_mean(values: Sequence, weights: Sequence[int]):
    """Trial-weighted mean of numbers or of equally shaped nested lists (``None`` stays None).

    Raises:
        SweepError: lists of different shapes.
    """
    first = values[0]
    if isinstance(first, list):
        if any(not isinstance(v, list) or len(v) != len(first) for v in values):
            raise SweepError(f"cannot merge lists of different shapes: {[len(v) if isinstance(v, list) else v for v in values]}")
        return [weighted_mean([v[i] for v in values], weights) for i in range(len(first))]
    if any(v is None for v in values):
        return None
    return math.fsum(w * v for w, v in zip(weights, values)) / sum(weights)


def pooled_std(means: Sequence[list], stds: Sequence[list], weights: Sequence[int]) -> list:
    """Sample std of the union of groups from each group's (size, mean, sample std), per element."""
    n = sum(weights)
    out = []
    for i in range(len(means[0])):
        ms, ss = [m[i] for m in means], [s[i] for s in stds]
        if any(v is None for v in ms + ss):
            out.append(None)
            continue
        mu = math.fsum(w * m for w, m in zip(weights, ms)) / n
        sq = math.fsum((w - 1) * s * s + w * (m - mu) ** 2 for w, m, s in zip(weights, ms, ss))
        out.append(math.sqrt(sq / (n - 1)) if n > 1 else 0.0)
    return out


def pooled_std_n1(means, stds, weights) -> list:
    """:func:`pooled_std` where a one-trial group may report std ``0`` or ``None`` (its
    ``(n - 1) s^2`` term is 0 either way)."""
    stds = [[0.0 if w == 1 else x for x in st] for st, w in zip(stds, weights)]
    return pooled_std(means, stds, weights)


def sum_or_none(values):
    """``math.fsum`` of the non-``None`` values, ``None`` if there are none."""
    vals = [v for v in values if v is not None]
    return math.fsum(vals) if vals else None


def sum_tree(values: list):
    """Sum numbers leaf by leaf over equally shaped dicts (wall times); other leaves from the first."""
    first = values[0]
    if isinstance(first, dict):
        keys = list(dict.fromkeys(k for v in values if isinstance(v, dict) for k in v))
        return {k: sum_tree([v.get(k) for v in values if isinstance(v, dict) and k in v]) for k in keys}
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return math.fsum(values)
    return first


def merge_stacked(results: list, trials: list, cfg) -> dict:
    """Generic merge: the chunk results side by side (for experiments without a merge).

    Returns:
        ``{"chunks": [result, ...], "trials": [n, ...]}`` — one result unchanged.
    """
    if len(results) == 1:
        return results[0]
    return {"chunks": results, "trials": list(trials)}
