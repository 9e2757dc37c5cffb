"""Bandwidth-budget experiment (issue #12): utility against a hard per-robot request budget.

Every robot may send at most ``b_n`` requests per iteration (fractional budgets by
alternating, :func:`torchcomm.budgeted.step_budgets`). At each budget ``b`` the four budget
policies of :mod:`torchcomm.budgeted` — ``budgeted`` (the kernel
:func:`torchcomm.schedule.plan_budget` over the horizon, first step executed), ``top-b``
(largest one-step σ), ``random-b``, ``round-robin`` — run on the same trials (common random
numbers), on each channel of the config; ``planned`` (θ, unbudgeted) runs at the **same
measured request rate** as ``budgeted`` (θ found on calibration trials disjoint from the
evaluation, per channel, by log-linear interpolation of the request rate over a θ grid);
``all-to-all`` and ``none`` bound them. Two environments:

- **chain** — the chain game (DESIGN §3 A): :func:`torchcomm.team.run_team` with
  :class:`~torchcomm.objectives.Chain` and :func:`~torchcomm.team.gradient_step`; utility =
  ``E_q[g]`` (max ``R - 1``).
- **info** — information gathering with batched Dec-MCTS (DESIGN §3 B) on a reduced setting
  (see :class:`InfoBudgetConfig`): one generated world per trial, stacked into one graph;
  utility = reward of the team's argmax plans in % of the total weight. The σ-based
  policies use ``first_contact`` (a never-heard teammate counts as uncertain, asked first
  within the budget); ``planned`` is wrapped in :class:`~torchcomm.decmcts.FirstContact` as
  in the information-gathering experiment (its first requests are counted as traffic).

**Batching.** All budgets of one policy and channel are one ``run_team`` call over
``E = len(budgets) * trials`` (trial ``e = k * trials + t`` has budget ``budgets[k]`` and
the initial state / world of trial ``t``), with a per-trial budget ``[E, 1]``; the Dec-MCTS
copies of a world share their search draws (``share_draws``).

**Metrics** per row (policy x budget x channel): request rate (requests / (R (R-1) I)),
delivered-reply rate, replies and messages per robot per iteration (a broadcast channel
sends one message per replier with ``>= 1`` delivered request; unicast: message = reply),
final utility and AUC (mean over iterations) per trial, mean ± SE, and the **paired
difference** to ``budgeted`` at the same budget and channel (mean ± SE over trials). For
``budgeted``, the kernel's relative gap ``(total - bound) / total`` over every decision.
``kernel_gap``: the gap of the Lagrangian method on random tables of several sizes and on
the realistic tables recorded from the chain runs (compared with the exact optimum there).

Example:
    >>> cfg = BudgetConfig(experiments=("chain",), budgets=(1.0,), policies=("budgeted", "random-b"),
    ...                    chain=ChainBudgetConfig(trials=2, iterations=4, channels=("perfect",), theta_grid=(1e-3,),
    ...                                            calibration_trials=2, references=()),
    ...                    gap=GapConfig(sizes=((3, 2),), tables=4))
    >>> res = run_budget(cfg, progress=False)
    >>> [r["policy"] for r in res.rows]
    ['budgeted', 'random-b', 'planned']
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import platform
import time
from pathlib import Path

import torch

from torchcomm.budgeted import (
    BUDGET_CHANNELS,
    BUDGET_POLICIES,
    make_budget_channel,
    make_budget_policy,
    messages,
    off_diagonal_index,
)
from torchcomm.comm import make_policy
from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.config import ConfigError
from torchcomm.experiment.config import require as _require
from torchcomm.functional import budget as FB
from torchcomm.team import BetaSchedule, gradient_step, run_team
from sims.info_world import WorldConfig

__all__ = [
    "EXPERIMENT",
    "ENVIRONMENTS",
    "Beta",
    "ChainBudgetConfig",
    "InfoBudgetConfig",
    "GapConfig",
    "BudgetConfig",
    "BudgetResults",
    "run_budget",
    "kernel_gap",
    "paired",
    "write_outputs",
    "plot_budget",
    "markdown_tables",
    "replace_rows",
]

EXPERIMENT = "budget"
ENVIRONMENTS = ("chain", "info")
REFERENCES = ("all-to-all", "none")


@dataclasses.dataclass(frozen=True)
class Beta:
    """Temperature schedule ``beta_n = max(beta_min, beta0 * gamma**n)``."""

    beta0: float = 1.0
    gamma: float = 0.95
    beta_min: float = 0.05


@dataclasses.dataclass(frozen=True)
class ChainBudgetConfig:
    """The chain-game part (defaults: the chain-game experiment's setup, R = 4, A = 4, T = 3, P = 10).

    Attributes:
        robots, actions, iterations, trials, horizon, particles, alpha, noise_scale, beta,
        init: as :class:`torchcomm.experiment.chain_game.ChainGameConfig`.
        channels: channels of :data:`torchcomm.budgeted.BUDGET_CHANNELS` to run.
        capacity: contention capacity, replies (or broadcast messages) per iteration of the
            team that get through without loss.
        theta_grid: θ values of the calibration of ``planned`` to the budgeted traffic.
        calibration_trials: calibration trials (initial distributions from another seed).
        references: reference policies (subset of ``("all-to-all", "none")``), per channel.
        dtype: ``"float64"`` (as the chain-game experiment).
    """

    robots: int = 4
    actions: int = 4
    iterations: int = 100
    trials: int = 100
    horizon: int = 3
    particles: int = 10
    alpha: float = 0.5
    noise_scale: float = 0.1
    beta: Beta = Beta()
    init: str = "random"
    channels: tuple[str, ...] = ("perfect", "contention", "broadcast-contention")
    capacity: float = 4.0
    theta_grid: tuple[float, ...] = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2, 1e-1)
    calibration_trials: int = 20
    references: tuple[str, ...] = REFERENCES
    dtype: str = "float64"


@dataclasses.dataclass(frozen=True)
class InfoBudgetConfig:
    """The Dec-MCTS information-gathering part, reduced (defaults: 10 worlds, 20 lock-step iterations).

    Attributes:
        world: the world generator's choices (the information-gathering defaults: R = 8, V = 1000).
        trials: evaluation worlds (seeds ``seed + t``); calibration worlds use
            ``seed + 100000 + c``.
        iterations: lock-step iterations (``R`` robot-iterations each).
        sims_per_iteration, num_candidates, reselect_every, reinit, max_depth, duct_gamma,
        c_p, alpha, beta, noise_scale, particles, horizon: as the information-gathering config.
        unheard_sigma: σ of a never-heard teammate for the σ-based budget policies.
        channels, capacity, theta_grid, calibration_trials, references: as the chain part.
        dual_iterations: rounds of the Lagrangian kernel (J = R - 1 = 7, T = 4: not exact).
        dtype: ``"float32"``.
    """

    world: WorldConfig = WorldConfig()
    trials: int = 10
    iterations: int = 20
    sims_per_iteration: int = 16
    num_candidates: int = 10
    reselect_every: int = 1
    reinit: str = "values"
    max_depth: int = 10
    duct_gamma: float = 0.9
    c_p: float = 0.1
    alpha: float = 0.5
    beta: Beta = Beta(0.05, 0.9, 0.002)
    noise_scale: float = 0.01
    particles: int = 10
    horizon: int = 4
    unheard_sigma: float = 1.0
    channels: tuple[str, ...] = ("perfect", "contention")
    capacity: float = 8.0
    theta_grid: tuple[float, ...] = (1e-7, 1e-6, 1e-5, 1e-4, 1e-3)
    calibration_trials: int = 4
    references: tuple[str, ...] = REFERENCES
    dual_iterations: int = 30
    dtype: str = "float32"


@dataclasses.dataclass(frozen=True)
class GapConfig:
    """Kernel gap table on random tables: ``sizes`` of ``(J, T)``, ``tables`` each, budgets 1 and 2."""

    sizes: tuple[tuple[int, ...], ...] = ((3, 3), (4, 4), (7, 4), (15, 8), (31, 8))
    tables: int = 200
    dual_iterations: int = 40


@dataclasses.dataclass(frozen=True)
class BudgetConfig:
    """Config of the bandwidth-budget experiment.

    Attributes:
        experiments: which of :data:`ENVIRONMENTS` to run.
        budgets: requests per robot per iteration (fractional: alternating).
        policies: budget policies (subset of :data:`torchcomm.budgeted.BUDGET_POLICIES`);
            ``budgeted`` must be in it (the paired differences are against it).
        planned: run ``planned`` at the measured traffic of ``budgeted``.
        method: kernel method of ``budgeted`` in the chain game (``"auto"``: exact there).
        seed: base seed (every stream: a hash of the seed and its purpose).
        chain, info: the two environments.
        gap: the kernel gap table.
    """

    experiments: tuple[str, ...] = ENVIRONMENTS
    budgets: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0, 3.0)
    policies: tuple[str, ...] = BUDGET_POLICIES
    planned: bool = True
    method: str = "auto"
    seed: int = 0
    chain: ChainBudgetConfig = ChainBudgetConfig()
    info: InfoBudgetConfig = InfoBudgetConfig()
    gap: GapConfig = GapConfig()

    def __post_init__(self):
        _require(self.experiments and all(e in ENVIRONMENTS for e in self.experiments),
                 f"experiments: expected a non-empty subset of {ENVIRONMENTS}, got {self.experiments!r}")
        _require(self.budgets and all(isinstance(b, (int, float)) and math.isfinite(b) and b >= 0
                                      for b in self.budgets),
                 f"budgets: expected finite numbers >= 0, got {self.budgets!r}")
        _require(len(set(self.budgets)) == len(self.budgets), f"budgets: duplicates in {self.budgets!r}")
        _require(all(p in BUDGET_POLICIES for p in self.policies) and "budgeted" in self.policies,
                 f"policies: expected a subset of {BUDGET_POLICIES} containing 'budgeted', got {self.policies!r}")
        _require(isinstance(self.seed, int) and self.seed >= 0, f"seed: expected an int >= 0, got {self.seed!r}")
        _require(self.method in ("auto", "exact", "lagrangian"), f"method: expected auto/exact/lagrangian, got {self.method!r}")
        for part in (self.chain, self.info):
            _require(all(c in BUDGET_CHANNELS for c in part.channels) and part.channels,
                     f"channels: expected a non-empty subset of {BUDGET_CHANNELS}, got {part.channels!r}")
            _require(part.capacity > 0, f"capacity: expected > 0, got {part.capacity!r}")
            _require(all(r in REFERENCES for r in part.references), f"references: expected a subset of {REFERENCES}")
            _require(part.theta_grid and all(t > 0 for t in part.theta_grid) and list(part.theta_grid) == sorted(part.theta_grid),
                     f"theta_grid: expected increasing θ > 0, got {part.theta_grid!r}")
            for name in ("trials", "iterations", "horizon", "particles", "calibration_trials"):
                v = getattr(part, name)
                _require(isinstance(v, int) and not isinstance(v, bool) and v >= 1,
                         f"{name}: expected an int >= 1, got {v!r}")
            _require(part.dtype in ("float32", "float64"), f"dtype: expected float32/float64, got {part.dtype!r}")
        _require(all(len(s) == 2 and s[0] >= 1 and s[1] >= 1 for s in self.gap.sizes),
                 f"gap.sizes: expected (J, T) pairs >= 1, got {self.gap.sizes!r}")

    @property
    def scenario(self) -> str:
        return "+".join(self.experiments)


def subseed(seed: int, purpose: str) -> int:
    """A seed per random stream: a hash of the base seed and the stream's name."""
    return int.from_bytes(hashlib.sha256(f"{seed}:{purpose}".encode()).digest()[:8], "little") & (2**63 - 1)


# ----------------------------------------------------------------------------- statistics


def _mean_se(x: torch.Tensor) -> tuple[float, float]:
    x = x.double()
    n = x.numel()
    m = float(x.mean()) if n else float("nan")
    se = float(x.std() / math.sqrt(n)) if n > 1 else 0.0
    return m, se


def paired(a, b) -> dict:
    """Paired difference ``a - b`` over trials: ``{"mean", "se", "n"}`` (SE = sample std / sqrt(n))."""
    d = torch.as_tensor(a, dtype=torch.float64) - torch.as_tensor(b, dtype=torch.float64)
    m, se = _mean_se(d)
    return {"mean": m, "se": se, "n": int(d.numel())}


class _Recorder:
    """Wraps a budget policy: records the kernel's totals and bounds, and a sample of tables."""

    def __init__(self, policy, keep_every: int = 0):
        self.policy, self.keep_every = policy, keep_every
        self.totals, self.bounds, self.tables, self.budgets, self.seconds, self.calls = [], [], [], [], 0.0, 0

    def __getattr__(self, k):
        return getattr(self.policy, k)

    def init(self, views):
        return self.policy.init(views)

    def decide(self, state, views, *ctx, **kw):
        t = time.perf_counter()
        d = self.policy.decide(state, views, *ctx, **kw)
        self.seconds += time.perf_counter() - t
        if getattr(d, "total_sigma", None) is not None:
            self.totals.append(d.total_sigma.detach().reshape(-1).to("cpu", torch.float64))
            self.bounds.append(d.lower_bound.detach().reshape(-1).to("cpu", torch.float64))
            if self.keep_every and self.calls % self.keep_every == 0:
                R = views.shape[-2]
                idx = off_diagonal_index(R, views.device)
                s = d.inner.sigma
                off = s.gather(-3, idx[..., None, None].expand(*s.shape[:-3], R - 1, *s.shape[-2:]))
                self.tables.append(off.detach().reshape(-1, *off.shape[-3:]).cpu())
                self.budgets.append(d.budget.detach().reshape(-1, d.budget.shape[-1]).cpu())
        self.calls += 1
        return d

    def observe(self, *a):
        return self.policy.observe(*a)

    def gap_stats(self) -> dict | None:
        if not self.totals:
            return None
        tot, lb = torch.cat(self.totals), torch.cat(self.bounds)
        return _gap_summary(tot, lb)


def _gap_summary(tot: torch.Tensor, lb: torch.Tensor) -> dict:
    pos = tot > 1e-12
    rel = ((tot - lb) / tot.clamp_min(1e-300))[pos]
    if rel.numel() == 0:
        return {"problems": int(tot.numel()), "nonzero": 0, "mean": 0.0, "median": 0.0, "p90": 0.0, "max": 0.0,
                "closed": 1.0}
    return {"problems": int(tot.numel()), "nonzero": int(pos.sum()), "mean": float(rel.mean()),
            "median": float(rel.median()), "p90": float(rel.quantile(0.9)), "max": float(rel.max()),
            "closed": float((rel <= 1e-9).double().mean())}


# ----------------------------------------------------------------------------- one environment


def _theta_for(rates: list, thetas: list, target: float) -> float:
    """θ whose request rate is ``target``, log-linear interpolation on the (monotone-ised) curve."""
    pts = sorted(zip(thetas, rates))
    # rate should fall with θ: enforce it (running min) so the interpolation is well defined
    xs, ys, run = [], [], float("inf")
    for t, r in pts:
        run = min(run, r)
        xs.append(math.log(t))
        ys.append(run)
    if target >= ys[0]:
        return math.exp(xs[0])
    if target <= ys[-1]:
        return math.exp(xs[-1])
    for k in range(len(xs) - 1):
        if ys[k] >= target >= ys[k + 1]:
            if ys[k] == ys[k + 1]:
                return math.exp(xs[k])
            w = (ys[k] - target) / (ys[k] - ys[k + 1])
            return math.exp(xs[k] + w * (xs[k + 1] - xs[k]))
    return math.exp(xs[-1])


class _Env:
    """One environment's runner: ``run(policy, budgets or None, channel, seed, ...) -> dict of per-trial metrics``."""

    def __init__(self, cfg: BudgetConfig, which: str):
        self.cfg, self.which = cfg, which
        self.part = cfg.chain if which == "chain" else cfg.info
        self.dtype = getattr(torch, self.part.dtype)
        if which == "chain":
            from sims.chain import initial_distributions, make_chain

            p = self.part
            self.R = p.robots
            self.objective = make_chain(p.robots, p.actions)
            self.q0 = {kind: initial_distributions(n, p.robots, p.actions, kind=p.init, dtype=self.dtype,
                                                   generator=torch.Generator().manual_seed(subseed(cfg.seed, f"chain/{kind}")))
                       for kind, n in (("eval", p.trials), ("cal", p.calibration_trials))}
        else:
            from sims.info_world import make_world

            p = self.part
            self.R = p.world.num_robots
            self.worlds = {"eval": [make_world(p.world, cfg.seed + t) for t in range(p.trials)],
                           "cal": [make_world(p.world, cfg.seed + 100000 + c) for c in range(p.calibration_trials)]}

    def policy(self, name, budget, theta=None):
        p = self.part
        if name in ("all-to-all", "none"):
            return make_policy(name)
        if name == "planned":
            pol = make_policy("planned", objective=self._objective, horizon=p.horizon, theta=theta,
                              num_particles=p.particles, alpha=p.alpha, noise_scale=p.noise_scale)
            if self.which == "info":
                from torchcomm.decmcts import FirstContact

                pol = FirstContact(pol)
            return pol
        kw = {"budget": budget}
        if name in ("budgeted", "top-b"):
            kw.update(objective=self._objective, num_particles=p.particles, alpha=p.alpha, noise_scale=p.noise_scale)
            if self.which == "info":
                kw.update(first_contact=True, unheard_sigma=p.unheard_sigma)
        if name == "budgeted":
            kw.update(horizon=p.horizon)
            if self.which == "info":
                kw.update(method="lagrangian", iterations=p.dual_iterations)
            else:
                kw.update(method=self.cfg.method)
        return make_budget_policy(name, **kw)

    def run(self, name, split, copies, channel, seed, *, budget=None, theta=None, record=False, bar=None):
        """Run ``copies`` copies of the ``split`` trials; returns per-trial tensors ``[copies * n]``."""
        p = self.part
        cname = channel
        ch = make_budget_channel(cname, p.capacity if "contention" in cname else None)
        T = p.horizon if name in ("budgeted", "planned") else 1
        gen = torch.Generator().manual_seed(seed)
        beta = BetaSchedule(p.beta.beta0, p.beta.gamma, p.beta.beta_min)
        curve = []
        if self.which == "chain":
            self._objective = self.objective
            q0 = self.q0[split].repeat(copies, 1, 1)
            pol = self.policy(name, budget, theta)
            rec = _Recorder(pol, keep_every=10 if record else 0)
            res = run_team(self.objective, q0, rec if hasattr(pol, "budget") else pol, iterations=p.iterations,
                           local_step=gradient_step(self.objective, p.alpha), beta_schedule=beta, horizon=T,
                           channel=ch, generator=gen, progress=bar)
            utility = res.utility.double()  # [I, E]
        else:
            from torchcomm.decmcts import DecMCTS, TrialCoverage, plan_reward, stack_graphs

            ws = [w for _ in range(copies) for w in self.worlds[split]]
            g, V = stack_graphs([w.succ for w in ws], [w.edge_len.to(self.dtype) for w in ws], [w.vertex_cover for w in ws])
            roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
            weights = torch.stack([w.weights for w in ws]).to(self.dtype)
            bud = torch.tensor([[w.budget] * w.starts.numel() for w in ws], dtype=self.dtype)
            objective = TrialCoverage(weights)
            self._objective = objective
            planner = DecMCTS(g, roots, bud, objective, iterations=p.iterations, sims_per_iteration=p.sims_per_iteration,
                              num_candidates=p.num_candidates, alpha=p.alpha, reselect_every=p.reselect_every,
                              reinit=p.reinit, max_depth=p.max_depth, gamma=p.duct_gamma, c_p=p.c_p,
                              share_draws=copies, generator=torch.Generator().manual_seed(subseed(self.cfg.seed, "info/search")))
            pol = self.policy(name, budget, theta)
            rec = _Recorder(pol, keep_every=0)
            q0, ctx = planner.initial()
            res = run_team(objective, q0, rec if hasattr(pol, "budget") else pol, iterations=p.iterations,
                           local_step=planner.local_step, beta_schedule=beta, horizon=T, own_ctx=ctx, channel=ch,
                           generator=gen, progress=bar,
                           callback=lambda n, state, *_: curve.append(plan_reward(state.q, state.own_ctx[0], weights)))
            utility = 100.0 * torch.stack(curve).double()  # [I, E] percent of the total weight
        I, E, R, _ = res.requests.shape
        bc = getattr(ch, "broadcast", False)
        return {
            "utility": utility,
            "requests": res.requests.double().sum((0, 2, 3)) / (R * (R - 1) * I),  # [E]
            "replies": res.delivered.double().sum((0, 2, 3)) / (R * (R - 1) * I),
            "messages": messages(res.delivered, bc).double().sum(0) / (R * I),  # per robot per iteration
            "replies_per_robot": res.delivered.double().sum((0, 2, 3)) / (R * I),
            "requests_per_robot": res.requests.double().sum((0, 2, 3)) / (R * I),
            "gap": rec.gap_stats(),
            "recorder": rec,
            "planner_s": rec.seconds,
        }


def _row(env: str, channel: str, policy: str, budget, theta, m: dict, sl: slice, base: dict | None) -> dict:
    u = m["utility"][:, sl]  # [I, n]
    final, auc = u[-1], u.mean(0)
    row = {"experiment": env, "channel": channel, "policy": policy, "budget": budget, "theta": theta,
           "trials": int(final.numel())}
    for key in ("requests", "replies", "messages", "replies_per_robot", "requests_per_robot"):
        row[f"{key}_rate" if key in ("requests", "replies") else key] = float(m[key][sl].mean())
    row["utility_final_mean"], row["utility_final_se"] = _mean_se(final)
    row["utility_auc_mean"], row["utility_auc_se"] = _mean_se(auc)
    row["utility_curve_mean"] = u.mean(1).tolist()
    row["utility_final"] = final.tolist()
    row["utility_auc"] = auc.tolist()
    if base is not None:
        row["diff_vs_budgeted_final"] = paired(final, base["utility_final"])
        row["diff_vs_budgeted_auc"] = paired(auc, base["utility_auc"])
    else:
        row["diff_vs_budgeted_final"] = row["diff_vs_budgeted_auc"] = None
    row["gap"] = None
    return row


def _run_env(cfg: BudgetConfig, which: str, log, bar=None) -> tuple[list, dict, dict]:
    env = _Env(cfg, which)
    p = env.part
    B, n = len(cfg.budgets), p.trials
    budget = torch.tensor(cfg.budgets, dtype=torch.float64).repeat_interleave(n).view(B * n, 1)
    rows, timing, extra = [], {}, {"calibration": {}, "tables": None}
    for ch in p.channels:
        per = {}
        for pol in cfg.policies:
            t0 = time.perf_counter()
            m = env.run(pol, "eval", B, ch, subseed(cfg.seed, f"{which}/{ch}/{pol}"), budget=budget,
                        record=(pol == "budgeted" and ch == p.channels[0]), bar=bar)
            timing[f"{ch}/{pol}"] = time.perf_counter() - t0
            per[pol] = m
            if pol == "budgeted" and m["recorder"].tables:
                extra["tables"] = (torch.cat(m["recorder"].tables), torch.cat(m["recorder"].budgets))
            log(f"{which} {ch} {pol}: {timing[f'{ch}/{pol}']:.1f} s")
        base_rows = {}
        for k, b in enumerate(cfg.budgets):
            sl = slice(k * n, (k + 1) * n)
            base_rows[k] = _row(which, ch, "budgeted", b, None, per["budgeted"], sl, None)
        for pol in cfg.policies:
            for k, b in enumerate(cfg.budgets):
                sl = slice(k * n, (k + 1) * n)
                r = base_rows[k] if pol == "budgeted" else _row(which, ch, pol, b, None, per[pol], sl, base_rows[k])
                if pol == "budgeted":
                    r["diff_vs_budgeted_final"] = r["diff_vs_budgeted_auc"] = None
                    r["gap"] = per[pol]["gap"]  # over all budgets of this channel
                rows.append(r)
        if cfg.planned:
            t0 = time.perf_counter()
            G, C = len(p.theta_grid), p.calibration_trials
            theta = torch.tensor(p.theta_grid, dtype=env.dtype).repeat_interleave(C).view(G * C, 1, 1)
            mc = env.run("planned", "cal", G, ch, subseed(cfg.seed, f"{which}/{ch}/calibration"), theta=theta, bar=bar)
            cal_rates = mc["requests"].view(G, C).mean(1).tolist()
            targets = [base_rows[k]["requests_rate"] for k in range(B)]
            thetas = [_theta_for(cal_rates, list(p.theta_grid), t) for t in targets]
            extra["calibration"][ch] = {"theta_grid": list(p.theta_grid), "request_rate": cal_rates,
                                        "targets": targets, "thetas": thetas}
            th = torch.tensor(thetas, dtype=env.dtype).repeat_interleave(n).view(B * n, 1, 1)
            mp = env.run("planned", "eval", B, ch, subseed(cfg.seed, f"{which}/{ch}/planned"), theta=th, bar=bar)
            for k, b in enumerate(cfg.budgets):
                sl = slice(k * n, (k + 1) * n)
                rows.append(_row(which, ch, "planned", b, thetas[k], mp, sl, base_rows[k]))
            timing[f"{ch}/planned"] = time.perf_counter() - t0
            log(f"{which} {ch} planned (calibration + run): {timing[f'{ch}/planned']:.1f} s")
        for ref in p.references:
            t0 = time.perf_counter()
            m = env.run(ref, "eval", 1, ch, subseed(cfg.seed, f"{which}/{ch}/{ref}"), bar=bar)
            rows.append(_row(which, ch, ref, None, None, m, slice(0, n), None))
            timing[f"{ch}/{ref}"] = time.perf_counter() - t0
    return rows, timing, extra


# ----------------------------------------------------------------------------- kernel gap


def kernel_gap(gcfg: GapConfig, seed: int, realistic=None) -> list:
    """Gap of the Lagrangian kernel on random tables (and on recorded ``realistic`` ones).

    Random tables: ``sigma = cumsum`` of uniforms along ``tau`` (σ grows with the time since
    the last reply), column 0 zero; budgets 1 and 2 at every step. Where the exact DP is
    affordable (``(2T+1)^J <= 20000``) the Lagrangian total is compared with the optimum.

    Returns:
        rows ``{"source", "J", "T", "budget", "tables", "gap": {...}, "excess_over_exact": {...} | None,
        "lagrangian_s", "exact_s"}``.
    """
    out = []
    gen = torch.Generator().manual_seed(subseed(seed, "gap"))
    cases = []
    for J, T in gcfg.sizes:
        s = torch.rand(gcfg.tables, J, T, T + 1, generator=gen, dtype=torch.float64).cumsum(-1)
        s[..., 0] = 0.0
        for b in (1, 2):
            cases.append(("random", J, T, b, s, torch.full((gcfg.tables, T), b, dtype=torch.int64)))
    if realistic is not None:
        s, bud = realistic
        J, T = s.shape[-3], s.shape[-2]
        cases.append(("chain-recorded", J, T, "as run", s.double(), bud))
    for source, J, T, b, s, bud in cases:
        t0 = time.perf_counter()
        lg = FB.plan_budget_lagrangian(s, bud, iterations=gcfg.dual_iterations)
        tl = time.perf_counter() - t0
        row = {"source": source, "J": J, "T": T, "budget": b, "tables": int(s.shape[0]),
               "gap": _gap_summary(lg.total_sigma, lg.lower_bound), "excess_over_exact": None,
               "lagrangian_s": tl, "exact_s": None}
        if FB.exact_size(J, T) <= 20000:
            t0 = time.perf_counter()
            ex = FB.plan_budget_exact(s, bud)
            row["exact_s"] = time.perf_counter() - t0
            pos = ex.total_sigma > 1e-12
            exc = ((lg.total_sigma - ex.total_sigma) / ex.total_sigma.clamp_min(1e-300))[pos]
            lbg = ((ex.total_sigma - lg.lower_bound) / ex.total_sigma.clamp_min(1e-300))[pos]
            row["excess_over_exact"] = {
                "mean": float(exc.mean()) if exc.numel() else 0.0, "max": float(exc.max()) if exc.numel() else 0.0,
                "optimal": float((exc <= 1e-9).double().mean()) if exc.numel() else 1.0,
                "bound_below_optimum_max": float(lbg.max()) if lbg.numel() else 0.0,
                "bound_valid": bool((lg.lower_bound <= ex.total_sigma + 1e-9).all())}
        out.append(row)
    return out


# ----------------------------------------------------------------------------- results


@dataclasses.dataclass
class BudgetResults:
    """Everything :func:`run_budget` measured — the content of ``results.json``."""

    run_name: str
    config: BudgetConfig
    rows: list  # dicts, see the module docstring
    kernel_gap: list
    calibration: dict  # env -> channel -> {theta_grid, request_rate, targets, thetas}
    timing: dict
    environment: dict
    experiment: str = EXPERIMENT

    def to_dict(self) -> dict:
        return _log.to_jsonable({"experiment": self.experiment, "run_name": self.run_name,
                                 "config": _config.to_dict(self.config), "rows": self.rows,
                                 "kernel_gap": self.kernel_gap, "calibration": self.calibration,
                                 "timing": self.timing, "environment": self.environment})

    @classmethod
    def from_dict(cls, d: dict) -> "BudgetResults":
        return cls(d["run_name"], _config.from_dict(BudgetConfig, d["config"]), d["rows"], d["kernel_gap"],
                   d["calibration"], d["timing"], d["environment"], d.get("experiment", EXPERIMENT))

    @classmethod
    def load(cls, path) -> "BudgetResults":
        return cls.from_dict(_log.read_results(path))

    def select(self, **kw) -> list:
        return [r for r in self.rows if all(r.get(k) == v for k, v in kw.items())]


def _environment() -> dict:
    return {"torch": torch.__version__, "threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
            "platform": platform.platform(), "python": platform.python_version(),
            "loadavg_start": _loadavg()}


def _loadavg():
    try:
        return Path("/proc/loadavg").read_text().split()[:3]
    except OSError:
        return None


def run_budget(cfg: BudgetConfig | None = None, out=None, progress=None, *, run_name: str | None = None,
               log=None) -> BudgetResults:
    """Run the bandwidth-budget experiment; write the run folder if ``out`` is given.

    Args:
        cfg: the config (default: the full experiment).
        out: run folder (``config.json``, ``results.json``, ``results.csv``, ``tables.md``,
            figures, TensorBoard); ``None`` writes nothing.
        progress: ``False`` for no progress bar (``None``: on a TTY only).
        run_name: override the generated name.
        log: ``print``-like callable for progress lines (default: none).

    Returns:
        :class:`BudgetResults`, equal to ``out/results.json`` (``to_dict``).
    """
    cfg = cfg or BudgetConfig()
    if not isinstance(cfg, BudgetConfig):
        raise ConfigError(f"cfg: expected a BudgetConfig, got {type(cfg).__name__}")
    log = log or (lambda s: None)
    name = run_name or _config.run_name(EXPERIMENT, cfg.scenario, cfg)
    if out is not None:
        _config.save_config(cfg, Path(out) / "config.json", experiment=EXPERIMENT, run_name=name)
    t_start = time.perf_counter()
    bar = None
    if progress is not False:
        from tqdm.auto import tqdm

        bar = tqdm(desc=EXPERIMENT, unit="it", disable=None if progress is None else False, leave=False)
    rows, timing, calibration, realistic = [], {}, {}, None
    env_info = _environment()
    try:
        for which in cfg.experiments:
            t0 = time.perf_counter()
            r, tm, extra = _run_env(cfg, which, log, bar)
            rows += r
            timing[which] = {**tm, "total_s": time.perf_counter() - t0}
            calibration[which] = extra["calibration"]
            if which == "chain" and extra["tables"] is not None:
                realistic = extra["tables"]
    finally:
        if bar is not None:
            bar.close()
    t0 = time.perf_counter()
    gap = kernel_gap(cfg.gap, cfg.seed, realistic)
    timing["kernel_gap_s"] = time.perf_counter() - t0
    timing["total_s"] = time.perf_counter() - t_start
    env_info["loadavg_end"] = _loadavg()
    results = BudgetResults(name, cfg, rows, gap, calibration, timing, env_info)
    if out is not None:
        write_outputs(results, out)
    return results


# ----------------------------------------------------------------------------- outputs


def _label(r: dict) -> str:
    b = "" if r["budget"] is None else f" b={r['budget']:g}"
    return f"{r['policy']}{b}"


def markdown_tables(res: BudgetResults) -> str:
    """Utility against budget per environment and channel, with paired differences, and the gap table."""
    lines = []
    unit = {"chain": "E[g] (max R-1)", "info": "reward % of total"}
    for env in res.config.experiments:
        part = res.config.chain if env == "chain" else res.config.info
        for ch in part.channels:
            lines += [f"### {env}, channel `{ch}` — utility {unit[env]}", "",
                      "| policy | b | requests/robot/it | replies/robot/it | messages/robot/it | final ± SE | "
                      "AUC ± SE | final − budgeted (paired) | AUC − budgeted (paired) |",
                      "|---|---|---|---|---|---|---|---|---|"]
            for r in res.select(experiment=env, channel=ch):
                b = "—" if r["budget"] is None else f"{r['budget']:g}"
                pol = r["policy"] + (f" (θ={r['theta']:.3g})" if r["theta"] is not None else "")

                def d(x):
                    return "—" if x is None else f"{x['mean']:+.4f} ± {x['se']:.4f}"

                lines.append(f"| {pol} | {b} | {r['requests_per_robot']:.3f} | {r['replies_per_robot']:.3f} | "
                             f"{r['messages']:.3f} | {r['utility_final_mean']:.4f} ± {r['utility_final_se']:.4f} | "
                             f"{r['utility_auc_mean']:.4f} ± {r['utility_auc_se']:.4f} | "
                             f"{d(r['diff_vs_budgeted_final'])} | {d(r['diff_vs_budgeted_auc'])} |")
            lines.append("")
    lines += ["### kernel gap (Lagrangian): relative gap (total − bound) / total", "",
              "| source | J | T | budget | tables | gap mean | median | p90 | max | closed | excess over exact (mean / max) | optimal | Lagrangian s | exact s |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for g in res.kernel_gap:
        q, e = g["gap"], g["excess_over_exact"]
        ex = "—" if e is None else f"{e['mean']:.2e} / {e['max']:.2e}"
        opt = "—" if e is None else f"{100 * e['optimal']:.1f}%"
        es = "—" if g["exact_s"] is None else f"{g['exact_s']:.3f}"
        lines.append(f"| {g['source']} | {g['J']} | {g['T']} | {g['budget']} | {g['tables']} | {q['mean']:.2e} | "
                     f"{q['median']:.2e} | {q['p90']:.2e} | {q['max']:.2e} | {100 * q['closed']:.1f}% | {ex} | {opt} | "
                     f"{g['lagrangian_s']:.3f} | {es} |")
    return "\n".join(lines) + "\n"


def plot_budget(res: BudgetResults, env: str, key: str = "final"):
    """Utility (final or AUC) against budget, one column per channel.

    Top row: mean ± SE over trials, a line per policy (all-to-all / none as horizontal lines).
    Bottom row: the paired difference to ``budgeted`` at the same budget, mean ± paired SE
    (the comparison the trials are designed for: common random numbers).
    """
    from matplotlib.figure import Figure

    part = res.config.chain if env == "chain" else res.config.info
    chans = list(part.channels)
    fig = Figure(figsize=(4.6 * len(chans), 7.0), dpi=90)
    top = [fig.add_subplot(2, len(chans), k + 1) for k in range(len(chans))]
    bot = [fig.add_subplot(2, len(chans), len(chans) + k + 1) for k in range(len(chans))]
    ylab = {"chain": "E[g]", "info": "reward (% of total)"}[env] + (" final" if key == "final" else " AUC")
    for ax, ax2, ch in zip(top, bot, chans):
        rows = res.select(experiment=env, channel=ch)
        pols = [p for p in [*res.config.policies, "planned"] if any(r["policy"] == p for r in rows)]
        for c, p in enumerate(pols):
            rr = [r for r in rows if r["policy"] == p]
            x = [r["budget"] for r in rr]
            lab = p + (" (θ at budgeted traffic)" if p == "planned" else "")
            ax.errorbar(x, [r[f"utility_{key}_mean"] for r in rr], yerr=[r[f"utility_{key}_se"] for r in rr],
                        marker="o", ms=4, capsize=2, label=lab, color=f"C{c}")
            d = [r[f"diff_vs_budgeted_{key}"] for r in rr]
            if p != "budgeted":
                ax2.errorbar(x, [v["mean"] for v in d], yerr=[v["se"] for v in d], marker="o", ms=4, capsize=2,
                             label=lab, color=f"C{c}")
        ax2.axhline(0.0, color="C0", lw=1)
        rr = [r for r in rows if r["policy"] == "all-to-all"]
        if rr:
            ax.axhline(rr[0][f"utility_{key}_mean"], ls="--", color="gray", lw=1, label="all-to-all")
        none = [r for r in rows if r["policy"] == "none"]  # far below: in the title, not the axes
        extra = f" (none: {none[0][f'utility_{key}_mean']:.3g})" if none else ""
        ax.set_ylabel(ylab)
        ax.set_title(f"{env}: {ch}{extra}", fontsize=10)
        ax2.set_xlabel("budget b (requests per robot per iteration)")
        ax2.set_ylabel("minus budgeted (paired, ± SE)")
        for a in (ax, ax2):
            a.grid(alpha=0.3)
    top[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def replace_rows(res: BudgetResults, other: BudgetResults, policy: str = "planned") -> BudgetResults:
    """``res`` with its ``policy`` rows replaced by ``other``'s (e.g. a rerun of ``planned`` on a
    wider θ grid), environment by environment and channel by channel.

    The paired differences of the new rows are against ``other``'s ``budgeted`` rows, so those
    must equal ``res``'s (same seeds): checked on the per-trial utilities, else ``ValueError``.
    """
    keys = {(r["experiment"], r["channel"]) for r in other.rows if r["policy"] == policy}
    for r in other.rows:
        if r["policy"] == "budgeted" and (r["experiment"], r["channel"]) in keys:
            mine = [m for m in res.rows if m["policy"] == "budgeted" and m["experiment"] == r["experiment"]
                    and m["channel"] == r["channel"] and m["budget"] == r["budget"]]
            if not mine or mine[0]["utility_auc"] != r["utility_auc"] or mine[0]["utility_final"] != r["utility_final"]:
                raise ValueError(f"other: budgeted rows differ from res's at {r['experiment']}/{r['channel']}/b={r['budget']}")
    rows, done = [], set()
    for r in res.rows:
        k = (r["experiment"], r["channel"])
        if r["policy"] == policy and k in keys:
            if k not in done:
                rows += [o for o in other.rows if o["policy"] == policy and (o["experiment"], o["channel"]) == k]
                done.add(k)
            continue
        rows.append(r)
    calibration = {e: {**res.calibration.get(e, {}), **other.calibration.get(e, {})} for e in res.calibration}
    return dataclasses.replace(res, rows=rows, calibration=calibration,
                               timing={**res.timing, "replaced": {"policy": policy, "from": other.run_name,
                                                                 "timing": other.timing}})


def write_outputs(res: BudgetResults, out) -> None:
    """``results.json`` (= ``res.to_dict()``), ``results.csv``, ``tables.md``, figures and TensorBoard."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _log.write_json(out / "results.json", res.to_dict())
    flat = [{k: v for k, v in r.items() if not isinstance(v, (list, dict))} |
            {"diff_final_mean": (r["diff_vs_budgeted_final"] or {}).get("mean"),
             "diff_final_se": (r["diff_vs_budgeted_final"] or {}).get("se"),
             "diff_auc_mean": (r["diff_vs_budgeted_auc"] or {}).get("mean"),
             "diff_auc_se": (r["diff_vs_budgeted_auc"] or {}).get("se")} for r in res.rows]
    _log.write_csv(out / "results.csv", flat)
    _log.write_text(out / "tables.md", markdown_tables(res))
    figs = {}
    for env in res.config.experiments:
        figs[f"budget_{env}"] = plot_budget(res, env, "final")
        figs[f"budget_{env}_auc"] = plot_budget(res, env, "auc")
    _log.write_figures(out, figs)
    w = _log.open_writer(out / "tensorboard")
    try:
        for r in res.rows:
            tag = f"utility/{r['experiment']}/{r['channel']}/{_label(r).replace(' ', '_')}"
            _log.log_curve(w, tag, r["utility_curve_mean"])
        for name, fig in figs.items():
            _log.log_figure(w, f"figures/{name}", fig)
        metrics = {}
        for r in res.rows:
            if r["policy"] == "budgeted":
                key = f"{r['experiment']}/{r['channel']}/b={r['budget']:g}"
                metrics[f"utility_final/{key}"] = r["utility_final_mean"]
                metrics[f"comm/requests_per_robot/{key}"] = r["requests_per_robot"]
        _log.log_hparams(w, _config.to_dict(res.config), metrics)
    finally:
        w.close()
