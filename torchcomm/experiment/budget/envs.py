"""The budget experiment's two environments as runners: :class:`Env` runs one policy on
copies of the chain-game trials or of the Dec-MCTS worlds and returns per-trial metrics;
:class:`Recorder` wraps a budget policy to keep the kernel's totals, bounds and tables.
"""

from __future__ import annotations

import time

import torch

from torchcomm.budgeted import make_budget_channel, make_budget_policy, messages, off_diagonal_index
from torchcomm.comm import make_policy
from torchcomm.experiment.budget.config import BudgetConfig, subseed
from torchcomm.experiment.budget.stats import gap_summary
from torchcomm.team import gradient_step, run_team

__all__ = ["Env", "Recorder"]


class Recorder:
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
        return gap_summary(tot, lb)


class Env:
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
            # hashed sub-seeds (torchcomm.experiment.runtime): world t of the evaluation, world c of
            # the calibration (until commit 13fee86: seed + t and seed + 100000 + c)
            self.worlds = {"eval": [make_world(p.world, subseed(cfg.seed, "info/world", t)) for t in range(p.trials)],
                           "cal": [make_world(p.world, subseed(cfg.seed, "info/calibration_world", c))
                                   for c in range(p.calibration_trials)]}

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
        beta = p.beta.schedule()
        curve = []
        if self.which == "chain":
            self._objective = self.objective
            q0 = self.q0[split].repeat(copies, 1, 1)
            pol = self.policy(name, budget, theta)
            rec = Recorder(pol, keep_every=10 if record else 0)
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
            planner = DecMCTS(g, roots, bud, objective, iterations=p.iterations, alpha=p.alpha, **p.decmcts_kwargs(),
                              share_draws=copies, generator=torch.Generator().manual_seed(subseed(self.cfg.seed, "info/search")))
            pol = self.policy(name, budget, theta)
            rec = Recorder(pol, keep_every=0)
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
