"""The worlds of a run and their batch: generated (and cached) worlds, the trials' batch
:class:`TrialBatch` (graph, roots, weights, budgets), the reachable-set overlap and the calibrated
beliefs' never-heard prior."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from torchcomm.decmcts import stack_graphs
from torchcomm.experiment import config as _config
from torchcomm.experiment.info_gathering.config import InfoGatheringConfig
from torchcomm.experiment.records import read_file
from torchcomm.mcts import Graph
from torchcomm.staleness import random_walk_cover

__all__ = ["reachable_overlap", "prior_cover", "load_worlds", "TrialBatch"]


def load_worlds(cfg: InfoGatheringConfig, seeds, cache: Path | None):
    """The worlds of ``seeds`` (generated from ``cfg.world``, cached under ``cache``)."""
    from sims.info_world import load_world, make_world, save_world

    out = []
    for s in seeds:
        path = None if cache is None else cache / f"world_{s}_{_config.config_hash(cfg.world)}.pt"
        if path is not None and path.exists():
            w = read_file(path, load_world, what="world file")
            if w.config == cfg.world:
                out.append(w)
                continue
        w = make_world(cfg.world, s)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            save_world(w, tmp)
            os.replace(tmp, path)
        out.append(w)
    return out


class TrialBatch:
    """The trials of one run: graph, roots ``[E, R]``, weights ``[E, D]``, budget ``[E, R]``.

    Different worlds are stacked into one disjoint graph (trial ``e``'s vertex ``v`` is
    ``offset[e] + v``); ``E`` trials of one world (``shared``: the paper protocol, or copies of
    one calibration world) all index that world's own graph (``offset = 0``): no stacking.
    """

    def __init__(self, worlds, repeat: int, dtype, device, *, trials: int | None = None):
        ws = [w for _ in range(repeat) for w in worlds]
        if trials is not None:  # one world, `trials` trials of it
            ws = ws * trials
        self.shared = all(w is ws[0] for w in ws)
        if self.shared:
            w = ws[0]
            g = Graph(w.succ, w.edge_len.to(dtype), w.vertex_cover)
            self.offset = [0] * len(ws)
        else:
            g, V = stack_graphs([w.succ for w in ws], [w.edge_len.to(dtype) for w in ws], [w.vertex_cover for w in ws])
            self.offset = [e * V for e in range(len(ws))]
        self.graph = type(g)(*(x.to(device) for x in g))
        self.roots = torch.stack([w.starts + o for o, w in zip(self.offset, ws)]).to(device)
        self.weights = torch.stack([w.weights for w in ws]).to(dtype=dtype, device=device)
        self.budget = torch.tensor([[w.budget] * w.starts.numel() for w in ws], dtype=dtype, device=device)
        self.E = len(ws)
        self.worlds = ws


def reachable_overlap(worlds) -> torch.Tensor:
    """``[E, R, R]`` Jaccard overlap ``|A_i ∩ A_j| / |A_i ∪ A_j|`` of the vertex sets each robot
    reaches within its budget (diagonal 1)."""
    import networkx as nx

    out = []
    for w in worlds:
        sets = [set(nx.single_source_dijkstra_path_length(w.graph, int(s), cutoff=w.budget, weight="length"))
                for s in w.starts.tolist()]
        R = len(sets)
        m = torch.ones(R, R, dtype=torch.float64)
        for i in range(R):
            for j in range(R):
                if i != j:
                    m[i, j] = len(sets[i] & sets[j]) / max(1, len(sets[i] | sets[j]))
        out.append(m)
    return torch.stack(out)


def prior_cover(cfg: InfoGatheringConfig, batch: "TrialBatch") -> torch.Tensor:
    """``[E, R, D]``: the calibrated beliefs' never-heard prior, the mean cover of
    ``cfg.prior_walks`` random walks of every robot within its budget
    (:func:`torchcomm.staleness.random_walk_cover`; its own generator,
    :meth:`InfoGatheringConfig.prior_seed`, so no other random stream moves)."""
    g = batch.graph
    return random_walk_cover(g.succ, g.edge_len, g.vertex_cover, batch.roots, batch.budget, walks=cfg.prior_walks,
                             max_depth=cfg.depth,
                             generator=torch.Generator(device=batch.weights.device).manual_seed(cfg.prior_seed()))
