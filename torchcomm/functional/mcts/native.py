"""Native CPU backend of the search (numba): one compiled loop per tree over its simulations.

B trees, N nodes, A max actions, H max sequence length, D reward disks, D4 nibbles, C max
disks per vertex, S simulations.

:func:`native_simulations` grows the trees *in place*, bit-identically to ``S`` calls of
:func:`torchcomm.functional.mcts.simulate` with the same uniforms (same tree fields, every
integer and every float), working on zero-copy numpy views of the tree's tensors (see
:mod:`torchcomm.functional.mcts.native_kernels` for how torch's summation order and ``log`` are
matched). Supported: CPU tensors without gradients, the coverage reward, the rollout policies
``uniform``, ``greedy`` and ``ratio`` (a policy callable says it has a native twin with its
``native`` attribute, ``("greedy", epsilon)`` / ``("ratio", epsilon)``), both expansions,
``normalise_uct``. :func:`unsupported` names what is not; ``search(backend="auto")`` then runs
the torch kernels.

Why (issue #8, ``benchmarks/results_mcts.md``): a torch simulation is ~580 aten dispatches;
here it is one pass of plain loops per tree, the tree's rows staying in cache across its
simulations.
"""

from __future__ import annotations

import math
import os
from typing import Callable, NamedTuple

import numpy as np
import torch
from torch import Tensor

from torchcomm.functional.mcts.context import Scratch, SearchContext, SimOptions
from torchcomm.functional.mcts.graph import PreparedGraph
from torchcomm.functional.mcts.tree import Tree

__all__ = ["native_available", "unsupported", "native_simulations", "NATIVE_POLICIES"]

#: rollout policies with a native twin (``policy.native[0]``); ``None`` is the uniform policy
NATIVE_POLICIES = ("uniform", "greedy", "ratio")
_CODES = {"uniform": 0, "greedy": 1, "ratio": 2}
_MAX_SUM = 64  # torch_sum emulates rows shorter than this many SIMD vectors
_STATE: dict = {}  # the kernels, self-check results, counters "paused" / "resolved" (trees / choices sent to torch.log)
CHUNK_BYTES = 32 << 20  # generator draws: simulations per kernel call such that [chunk, B, H] fits this


class _Kernels(NamedTuple):
    run_trees: Callable
    resolve: Callable
    torch_sum: Callable


def _kernels():
    if "kernels" not in _STATE:
        try:
            from torchcomm.functional.mcts import native_kernels
        except ImportError as exc:  # numba missing or broken
            _STATE["kernels"] = None
            _STATE["error"] = f"numba is not importable ({exc}); install it with `pip install numba`"
        else:
            _STATE["kernels"] = _Kernels(native_kernels.run_trees, native_kernels.resolve, native_kernels.torch_sum)
    return _STATE["kernels"]


def lanes(dt: torch.dtype) -> int:
    """SIMD lanes of torch's CPU sum kernel for ``dt``: 32-byte vectors (measured: also on an
    AVX-512 machine, torch 2.13; :func:`native_available` checks it on the machine it runs on)."""
    return 32 // dt.itemsize


def _self_check(dt: torch.dtype) -> str | None:
    """Check once per dtype that the kernels' torch emulation holds on this machine: sums of
    random rows (lengths 1..200) equal ``Tensor.sum``, and libm's ``log`` is within 2 ulps of
    ``torch.log``. Returns ``None`` or why not."""
    key = ("check", dt)
    if key not in _STATE:
        k = _kernels()
        if k is None:
            _STATE[key] = _STATE["error"]
            return _STATE[key]
        g = torch.Generator(device="cpu").manual_seed(1234)
        W = lanes(dt)
        why = None
        for n in list(range(1, 201)) + [W * 63 + 7]:
            x = (torch.rand(8, n, generator=g, dtype=dt, device="cpu") - 0.3) * 10 ** (
                torch.rand(8, n, generator=g, dtype=dt, device="cpu") * 6)
            zero = torch.zeros((), dtype=dt, device="cpu")
            x = torch.where(torch.rand(8, n, generator=g, device="cpu") < 0.3, zero, x)
            want = x.sum(-1)
            xn = x.numpy()
            got = [k.torch_sum(xn[i], n, W) for i in range(8)]
            if not all(float(a) == float(w) for a, w in zip(got, want.tolist())):
                why = f"torch.sum order differs from the emulated one (n = {n}, {dt})"
                break
        if why is None:
            v = 1.0 + torch.rand(20000, generator=g, dtype=dt, device="cpu") ** 3 * 1e4
            lib = torch.from_numpy(np.log(v.numpy()))
            ref = torch.log(v)
            lo = torch.nextafter(torch.nextafter(lib, torch.full_like(lib, -math.inf)), torch.full_like(lib, -math.inf))
            hi = torch.nextafter(torch.nextafter(lib, torch.full_like(lib, math.inf)), torch.full_like(lib, math.inf))
            if not bool(((ref >= lo) & (ref <= hi)).all()):
                why = f"torch.log is not within 2 ulps of libm's log ({dt})"
        _STATE[key] = why
    return _STATE[key]


def native_available(dt: torch.dtype = torch.float32) -> str | None:
    """``None`` if the native backend runs here for float dtype ``dt``, else the reason."""
    if _kernels() is None:
        return _STATE["error"]
    return _self_check(dt)


def unsupported(tree: Tree, ctx: SearchContext, opts: SimOptions, *, compile: bool = False,
                grad: bool = False) -> str | None:
    """The first option the native backend does not support (``"name: why"``), or ``None``."""
    if tree.cost.device.type != "cpu":
        return f"device: the native backend runs on CPU tensors, got {tree.cost.device}"
    if compile:
        return "compile: compile=True runs the torch kernels through torch.compile"
    if grad:
        return "value_weights: requires grad (the native backend does not track gradients)"
    if opts.reward is not None:
        return "reward: a custom reward callable runs on the torch kernels"
    if _policy_code(opts.policy) is None:
        return ("rollout: the native backend implements 'uniform', 'greedy' and the Dec-MCTS 'ratio' "
                f"rollouts, got {getattr(opts.policy, '__name__', opts.policy)!r}")
    dt = tree.cost.dtype
    if dt not in (torch.float32, torch.float64):
        return f"dtype: the native backend runs float32 and float64 trees, got {dt}"
    ints = (tree.vertex, tree.parent, tree.action_from_parent, tree.depth, tree.children, tree.n_visits, tree.stamp,
            tree.rollout, tree.num_nodes, tree.n_untried, tree.best)
    if any(x.dtype != torch.int64 for x in ints) or any(x.dtype != dt for x in (tree.edge_count, tree.edge_reward,
                                                                               tree.budget)):
        return f"tree: the native backend expects int64 index fields and {dt} statistics (as init_tree makes them)"
    W = lanes(dt)
    A, D4, C = tree.children.shape[2], ctx.reward_table.shape[1], ctx.prep.vertex_disks.shape[1]
    if max(A, D4, C) >= _MAX_SUM * W:
        return f"graph: rows of up to {_MAX_SUM * W - 1} actions / nibbles / disks per vertex, got {max(A, D4, C)}"
    return None


def _policy_code(policy) -> tuple[int, float] | None:
    if policy is None:
        return 0, 0.0
    tag = getattr(policy, "native", None)
    if isinstance(tag, tuple) and len(tag) == 2 and tag[0] in _CODES:
        return _CODES[tag[0]], float(tag[1])
    return None


def native_simulations(tree: Tree, ctx: SearchContext, scratch: Scratch, opts: SimOptions, num_simulations: int, *,
                       uniforms: Tensor | None = None, generator: torch.Generator | None = None) -> None:
    """``num_simulations`` simulations of every tree, in place (the trees' contiguous tensors).

    Args:
        tree, ctx, scratch, opts: as for :func:`torchcomm.functional.mcts.simulate` (``scratch``
            from :func:`tree_scratch`: its ``n_untried`` / ``best`` are the tree's own).
        num_simulations: ``S``.
        uniforms: float ``[S, B, H]`` in the tree dtype (``< 1``), or None: drawn from
            ``generator`` as the torch search draws them (``torch.rand(B, H)`` per simulation).
    """
    k = _kernels()
    if not all(x.is_contiguous() for x in (*tree, scratch.n_untried, scratch.best)):
        raise ValueError("tree: expected contiguous tensors (as init_tree makes them) for the native backend")
    B, N, A = tree.children.shape
    H = tree.rollout.shape[-1]
    dt = tree.cost.dtype
    code, eps = _policy_code(opts.policy)
    finfo = torch.finfo(dt)
    consts = np.array([opts.two_cp, eps, 1e-6, 1.0, finfo.max, 4 * finfo.eps],
                      dtype=np.float32 if dt == torch.float32 else np.float64)
    prep: PreparedGraph = ctx.prep
    # read-only tables: contiguous copies if need be (one compiled layout); the tree is written in place
    g = [x.contiguous().numpy() for x in (prep.len_nan, prep.succ0, prep.walk_inf, prep.walk_succ, prep.walk_len,
                                          prep.cover_bits, prep.vertex_disks, ctx.value_weights, ctx.reward_table,
                                          ctx.gamma_pow)]
    t = [x.numpy() for x in (tree.vertex, tree.parent, tree.action_from_parent, tree.depth, tree.cost, tree.children,
                             tree.edge_count, tree.edge_reward, tree.n_visits, tree.stamp, tree.rollout,
                             tree.num_nodes, tree.budget, scratch.n_untried, scratch.best)]
    pend_n = np.zeros(B, dtype=np.int64)
    pend_p = np.zeros((B, H), dtype=np.int64)
    pend_tot = np.zeros((B, H), dtype=consts.dtype)
    S = int(num_simulations)
    # a tree's rows stay in cache over the simulations of one call: given draws, one call; drawn
    # ones, calls of as many simulations as CHUNK_BYTES of draws hold (at least 8)
    chunk = S if uniforms is not None else max(8, CHUNK_BYTES // max(1, B * H * dt.itemsize))
    for s0 in range(0, S, chunk):
        s1 = min(S, s0 + chunk)
        if uniforms is not None:
            u = uniforms[s0:s1].contiguous()
        else:
            u = torch.empty(s1 - s0, B, H, dtype=dt, device="cpu")
            for i in range(s1 - s0):
                torch.rand(B, H, generator=generator, dtype=dt, device="cpu", out=u[i])
        un = u.numpy()
        force = int(_STATE.get("force_pending", 0))
        ints = np.array([int(opts.first), int(opts.normalise), code, lanes(dt), s1, force], dtype=np.int64)
        start = np.full(B, s0, dtype=np.int64)
        while paused := k.run_trees(un, s0, start, *t, *g, consts, ints, pend_n, pend_p, pend_tot):
            # exact torch.log of the totals whose D-UCT choice the last bits decide
            mask = np.arange(H)[None, :] < pend_n[:, None]
            _STATE["paused"] = _STATE.get("paused", 0) + paused
            _STATE["resolved"] = _STATE.get("resolved", 0) + int(pend_n.sum())
            bb, _ = np.nonzero(mask)
            logs = torch.log(torch.from_numpy(pend_tot[mask])).numpy()
            k.resolve(bb.astype(np.int64), pend_p[mask], logs, t[5], t[6], t[7], t[8], t[9], g[9], consts, ints, t[14])


def resolve_backend(backend: str, tree: Tree, ctx: SearchContext, opts: SimOptions, *, compile: bool = False,
                    grad: bool = False) -> str:
    """``"numba"`` or ``"torch"``: the backend a search with these options runs on.

    ``"auto"`` picks ``"numba"`` when :func:`torchcomm.functional.mcts.native.unsupported` finds
    nothing and the native kernels pass their self-check here, else ``"torch"``; the environment
    variable ``TORCHCOMM_MCTS_BACKEND`` (``torch`` / ``numba``) overrides ``"auto"`` process-wide,
    for side-by-side checks of whole experiments. ``"numba"`` raises ``ValueError`` naming the
    unsupported option (or why numba cannot run).
    """
    if backend == "auto" and os.environ.get("TORCHCOMM_MCTS_BACKEND", "auto") in ("torch", "numba"):
        backend = os.environ["TORCHCOMM_MCTS_BACKEND"]  # a process-wide choice (A/B checks)
    if backend == "torch":
        return "torch"
    why = unsupported(tree, ctx, opts, compile=compile, grad=grad)
    if why is None:
        why = native_available(tree.cost.dtype)
        if why is not None:
            why = f"backend: {why}"
    if why is None:
        return "numba"
    if backend == "numba":
        raise ValueError(f"backend='numba': {why}")
    return "torch"
