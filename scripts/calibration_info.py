"""Calibration of σ and the claims of the paper in the Dec-MCTS experiment, today's belief vs issue #9's.

Reduced setting of the information-gathering experiment (DESIGN §3 B), built from the library
(``DecMCTS`` + ``run_team`` + ``make_world`` + ``stack_graphs``; the setup mirrors ``_run`` of
``torchcomm/experiment/info_gathering.py`` at commit 5e64522 without importing its helpers).
Scenarios (all on the same evaluation worlds, the same tree-search random numbers):

- ``random``: each pair with p = ``target_rate`` (equal traffic by construction);
- ``today``  / ``today_greedy``: ``FirstContact(BeliefPlanner(T))`` / ``T = 1``, measured by
  :class:`torchcomm.staleness.MeasuredPolicy` (no decision changes);
- ``calibrated`` / ``calibrated_greedy``: :class:`torchcomm.staleness.CalibratedPlanner`;
- ablations ``calibrated_no_change``, ``calibrated_no_fit``, ``calibrated_no_prior``.

Every planned scenario's θ is calibrated to ``target_rate`` on separate worlds (seeds
``seed + 100000 + c``) by a batched G-ary search in log θ; evaluation worlds are ``seed + t``.

Usage:
    nice -n 10 python scripts/calibration_info.py --out runs/calib_default --trials 12
    nice -n 10 python scripts/calibration_info.py --out runs/calib_coupled --trials 12 \
        --set world.start_spread=0.15 --set world.budget=120 --set sims_per_iteration=64

Writes ``results.json`` (per scenario: reward at every count, paired differences, rates,
``sigma_calibration``, first-action differences) and ``calibration.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from sims.info_world import WorldConfig, make_world  # noqa: E402
from torchcomm.comm import BeliefPlanner, RandomRequests  # noqa: E402
from torchcomm.decmcts import DecMCTS, FirstContact, TrialCoverage, plan_reward, stack_graphs  # noqa: E402
from torchcomm.experiment.info_gathering import reachable_overlap as overlap  # noqa: E402  (the experiment's definition)
from torchcomm.schedule import plan  # noqa: E402
from torchcomm.staleness import CalibratedPlanner, MeasuredPolicy, calibration_summary, random_walk_cover  # noqa: E402
from torchcomm.team import BetaSchedule, run_team  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the report helper beside this script
from calibration_tables import cg_tables, claims_table, ig_figure, ig_tables, markdown, versus_table  # noqa: E402,F401
from calibration_tables import fmt as _f  # noqa: E402

SCENARIOS = ("random", "today", "calibrated", "calibrated_greedy", "today_greedy", "calibrated_no_fit",
             "calibrated_no_change", "calibrated_no_prior", "calibrated_first_contact")


@dataclasses.dataclass(frozen=True)
class Config:
    """The experiment's defaults at commit 5e64522 (InfoGatheringConfig), reduced trials."""

    world: WorldConfig = WorldConfig()
    trials: int = 12
    seed: int = 0
    robot_iterations: int = 400
    report_every: int = 50
    sims_per_iteration: int = 16
    num_candidates: int = 10
    max_depth: int = 10
    duct_gamma: float = 0.9
    c_p: float = 0.1
    alpha: float = 0.5
    beta0: float = 0.05
    beta_gamma: float = 0.9
    beta_min: float = 0.002
    noise_scale: float = 0.01
    particles: int = 10
    horizon: int = 4
    target_rate: float = 0.2
    calibration_trials: int = 6
    calibration_grid: int = 4
    calibration_rounds: int = 3
    theta_range: tuple = (1e-8, 1.0)
    prior_walks: int = 64
    scenarios: tuple = SCENARIOS
    dtype: str = "float32"
    fixed_theta: float = -1.0  # >= 0: use this θ for every planned scenario (no calibration)
    random_p: float = -1.0  # >= 0: request probability of "random" (default: target_rate)
    protocol: str = "worlds"  # "worlds": world seed + t per trial; "paper": one world (PAPER_WORLD, PAPER_SEED), planner seeds


def apply_set(cfg: Config, items) -> Config:
    for it in items:
        k, v = it.split("=", 1)
        if k.startswith("world."):
            f = k[6:]
            typ = type(getattr(cfg.world, f))
            cfg = dataclasses.replace(cfg, world=dataclasses.replace(cfg.world, **{f: typ(v)}))
        elif k == "scenarios":
            cfg = dataclasses.replace(cfg, scenarios=tuple(v.split(",")))
        elif k == "protocol" and v == "paper":
            from sims.info_world import PAPER_WORLD

            cfg = dataclasses.replace(cfg, protocol="paper", world=PAPER_WORLD)
        else:
            typ = type(getattr(cfg, k))
            cfg = dataclasses.replace(cfg, **{k: typ(v)})
    return cfg


class Batch:
    """Stacked worlds: graph, roots [E, R], weights [E, D], budget [E, R]."""

    def __init__(self, worlds, repeat, dtype):
        ws = [w for _ in range(repeat) for w in worlds]
        g, V = stack_graphs([w.succ for w in ws], [w.edge_len.to(dtype) for w in ws], [w.vertex_cover for w in ws])
        self.graph, self.V = g, V
        self.roots = torch.stack([w.starts + e * V for e, w in enumerate(ws)])
        self.weights = torch.stack([w.weights for w in ws]).to(dtype)
        self.budget = torch.tensor([[w.budget] * w.starts.numel() for w in ws], dtype=dtype)
        self.E = len(ws)


def prior_cover(batch: Batch, walks: int, max_depth: int, seed: int) -> torch.Tensor:
    """``[E, R, D]``: mean cover of random walks within budget (:func:`torchcomm.staleness.random_walk_cover`)."""
    g = batch.graph
    return random_walk_cover(g.succ, g.edge_len, g.vertex_cover, batch.roots, batch.budget, walks=walks,
                             max_depth=max_depth, generator=torch.Generator().manual_seed(seed))


class Probe:
    """Pass-through policy wrapper: per decide, how often the horizon-T DP's first action differs
    from the T = 1 DP on the same table's first row (off-diagonal pairs), and time."""

    def __init__(self, policy):
        self.policy, self.diff, self.pairs, self.seconds = policy, 0.0, 0.0, 0.0
        self.name = getattr(policy, "name", "policy")

    def init(self, views):
        return self.policy.init(views)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        t = time.perf_counter()
        d = self.policy.decide(state, views, *ctx, betas=betas, generator=generator)
        self.seconds += time.perf_counter() - t
        if d.sigma is not None and d.sigma.shape[-2] > 1 and d.schedule is not None:
            theta = self.theta
            g, _ = plan(d.sigma[..., :1, :2], theta)
            R = views.shape[1]
            off = ~torch.eye(R, dtype=torch.bool)
            self.diff += float(((g[..., 0] != d.schedule[..., 0]) & off).sum())
            self.pairs += float(off.sum()) * views.shape[0]
        return d

    @property
    def theta(self):
        p = self.policy
        while not hasattr(p, "theta") or isinstance(p, (FirstContact, MeasuredPolicy)):
            p = p.policy
        return p.theta

    def observe(self, *a, **k):
        return self.policy.observe(*a, **k)


def make_policy(name, cfg: Config, objective, theta, batch: Batch):
    T = 1 if name.endswith("greedy") else cfg.horizon
    common = dict(num_particles=cfg.particles, alpha=cfg.alpha, noise_scale=cfg.noise_scale)
    if name == "random":
        return RandomRequests(cfg.target_rate if cfg.random_p < 0 else cfg.random_p)
    if name.startswith("today"):
        inner = FirstContact(BeliefPlanner(objective, T, theta, **common))
        return MeasuredPolicy(inner, objective, cfg.alpha)
    kw = dict(change=name != "calibrated_no_change", fit_noise=name != "calibrated_no_fit",
              prior=name != "calibrated_no_prior")
    first = name == "calibrated_first_contact"  # ablation: the calibrated belief plus the first-contact rule
    p0 = prior_cover(batch, cfg.prior_walks, cfg.max_depth, cfg.seed + 7)
    K = cfg.num_candidates
    pctx = (p0.unsqueeze(2).expand(*p0.shape[:2], K, p0.shape[-1]).contiguous(),)
    pol = CalibratedPlanner(objective, T, theta, prior_ctx=pctx, **common, **kw)
    return FirstContact(pol) if first else pol


def run(cfg: Config, batch: Batch, name: str, theta, policy_seed: int, share: int = 1, search_seed: int | None = None):
    objective = TrialCoverage(batch.weights)
    planner = DecMCTS(batch.graph, batch.roots, batch.budget, objective, iterations=-(-cfg.robot_iterations // cfg.world.num_robots),
                      sims_per_iteration=cfg.sims_per_iteration, num_candidates=cfg.num_candidates, alpha=cfg.alpha,
                      max_depth=cfg.max_depth, gamma=cfg.duct_gamma, c_p=cfg.c_p, share_draws=share,
                      generator=torch.Generator().manual_seed(cfg.seed + 1 if search_seed is None else search_seed))
    policy = Probe(make_policy(name, cfg, objective, theta, batch))
    T = 1 if (name.endswith("greedy") or name == "random") else cfg.horizon
    q0, ctx = planner.initial()
    rewards = []
    res = run_team(objective, q0, policy, iterations=planner.iterations, local_step=planner.local_step,
                   beta_schedule=BetaSchedule(cfg.beta0, cfg.beta_gamma, cfg.beta_min), horizon=T, own_ctx=ctx,
                   callback=lambda n, state, *_: rewards.append(plan_reward(state.q, state.own_ctx[0], batch.weights)),
                   generator=torch.Generator().manual_seed(policy_seed))
    return torch.stack(rewards), res, policy


def rates(res):
    I, E, R, _ = res.delivered.shape
    return res.delivered.double().sum((0, 2, 3)) / (R * (R - 1) * I)


def calibrate(cfg: Config, name: str, worlds, log) -> dict:
    G, C = cfg.calibration_grid, len(worlds)
    dt = getattr(torch, cfg.dtype)
    batch = Batch(worlds, G, dt)
    lo, hi = math.log(cfg.theta_range[0]), math.log(cfg.theta_range[1])
    r_lo = r_hi = None
    hist = []
    for rnd in range(cfg.calibration_rounds):
        logs = [lo + (hi - lo) * (g + 1) / (G + 1) for g in range(G)]
        theta = torch.tensor([math.exp(x) for x in logs], dtype=dt).repeat_interleave(C).view(G * C, 1, 1)
        _, res, _ = run(cfg, batch, name, theta, cfg.seed + 50000 + rnd, share=G, search_seed=cfg.seed + 70000 + rnd)
        rs = rates(res).view(G, C).mean(1).tolist()
        hist += [[math.exp(x), r] for x, r in zip(logs, rs)]
        log(f"  calib {name} round {rnd}: " + ", ".join(f"{math.exp(x):.2e}->{r:.3f}" for x, r in zip(logs, rs)))
        pts = [(lo, r_lo)] + list(zip(logs, rs)) + [(hi, r_hi)]
        k = next((k for k in range(len(pts) - 1) if (pts[k][1] is None or pts[k][1] >= cfg.target_rate)
                  and (pts[k + 1][1] is None or pts[k + 1][1] <= cfg.target_rate)
                  and (pts[k][1] is not None or pts[k + 1][1] is not None)), None)
        if k is None:
            best = min(zip(logs, rs), key=lambda p: abs(p[1] - cfg.target_rate))
            k = min(pts.index(best), len(pts) - 2)
        (lo, r_lo), (hi, r_hi) = pts[k], pts[k + 1]
    if r_lo is not None and r_hi is not None and r_lo != r_hi:
        x = lo + (hi - lo) * (r_lo - cfg.target_rate) / (r_lo - r_hi)
    elif r_lo is None:
        x = hi
    elif r_hi is None:
        x = lo
    else:
        x = 0.5 * (lo + hi)
    return {"theta": math.exp(x), "history": hist}


def paired(a: torch.Tensor, b: torch.Tensor) -> dict:
    d = (a - b).double()
    n = d.numel()
    return {"mean": float(d.mean()), "se": float(d.std() / math.sqrt(n)) if n > 1 else None, "n": n}


def spearman(x, y):
    x, y = x.double().flatten(), y.double().flatten()
    if x.numel() < 3 or float(x.std()) == 0 or float(y.std()) == 0:
        return None
    rx, ry = x.argsort().argsort().double(), y.argsort().argsort().double()
    return float(torch.corrcoef(torch.stack([rx, ry]))[0, 1])


def figure(out: Path, title: str = "") -> Path:
    """``out/calibration.png`` from ``out/results.json``: z std and coverage by τ per planned scenario."""
    from torchcomm.experiment.chain_game import plot_calibration

    res = json.loads((out / "results.json").read_text())
    summ = {k: v["sigma_calibration"] for k, v in res["scenarios"].items()
            if v.get("sigma_calibration") and v["sigma_calibration"]["n"] > 0}
    fig = plot_calibration(summ, title=title or f"Dec-MCTS ({out.name}): z = e / σ at delivered replies")
    fig.savefig(out / "calibration.png")
    return out / "calibration.png"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--trials", type=int, default=None)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--figure-only", action="store_true", help="redraw calibration.png from out/results.json")
    ap.add_argument("--markdown", action="store_true", help="print the report tables from out/results.json")
    ap.add_argument("--ig-report", nargs="+", type=Path, default=None,
                    help="print the claims / calibration tables of information-gathering run folders")
    ap.add_argument("--random-from", type=Path, default=None, help="with --ig-report: the folder of the random row")
    ap.add_argument("--ig-figure", type=Path, default=None, help="with --ig-report: also write this calibration figure")
    ap.add_argument("--claims", nargs="+", type=Path, default=None,
                    help="print the claims table (per belief, paired within each run) of information-gathering runs")
    ap.add_argument("--versus", type=Path, default=None,
                    help="with --claims: also the planned differences against this run's planned (paired per trial)")
    ap.add_argument("--cg-report", nargs="+", type=Path, default=None,
                    help="print the chain-game claims / calibration table of chain-game run folders")
    args = ap.parse_args(argv)
    if args.claims:
        print(claims_table(args.claims))
        if args.versus:
            print()
            print(versus_table(args.claims, args.versus))
        return 0
    if args.cg_report:
        print(cg_tables(args.cg_report))
        return 0
    if args.ig_report:
        print(ig_tables(args.ig_report, args.random_from))
        if args.ig_figure:
            ig_figure(args.ig_report, args.ig_figure, title="Dec-MCTS, planned: z = e / σ at delivered replies")
        return 0
    if args.figure_only:
        print(figure(args.out))
        return 0
    if args.markdown:
        print(markdown(args.out))
        return 0
    torch.set_num_threads(1)
    cfg = Config()
    if args.trials:
        cfg = dataclasses.replace(cfg, trials=args.trials)
    cfg = apply_set(cfg, args.sets)
    args.out.mkdir(parents=True, exist_ok=True)
    logf = open(args.out / "log.txt", "a")

    def log(msg):
        print(msg, flush=True)
        logf.write(msg + "\n")
        logf.flush()

    t0 = time.perf_counter()
    log(f"config {cfg}  load {open('/proc/loadavg').read().strip()}")
    dt = getattr(torch, cfg.dtype)
    if cfg.protocol == "paper":  # one environment; trials differ by planner draws (calibration: other draws)
        from sims.info_world import PAPER_SEED

        w = make_world(cfg.world, PAPER_SEED)
        worlds, cworlds = [w] * cfg.trials, [w] * cfg.calibration_trials
        ov = overlap([w]).expand(cfg.trials, -1, -1)
    else:
        worlds = [make_world(cfg.world, cfg.seed + t) for t in range(cfg.trials)]
        cworlds = [make_world(cfg.world, cfg.seed + 100000 + c) for c in range(cfg.calibration_trials)]
        ov = overlap(worlds)
    log(f"worlds made in {time.perf_counter() - t0:.1f} s")
    batch = Batch(worlds, 1, dt)
    R = cfg.world.num_robots
    idx = [-(-c // R) - 1 for c in range(cfg.report_every, cfg.robot_iterations + 1, cfg.report_every)]
    counts = list(range(cfg.report_every, cfg.robot_iterations + 1, cfg.report_every))
    out = {"config": json.loads(json.dumps(dataclasses.asdict(cfg), default=str)), "counts": counts, "scenarios": {},
           "command": " ".join(sys.argv), "load_start": open("/proc/loadavg").read().strip()}
    rewards = {}
    off = ~torch.eye(R, dtype=torch.bool)
    for k, name in enumerate(cfg.scenarios):
        ts = time.perf_counter()
        theta, cal = None, None
        if name != "random" and cfg.fixed_theta >= 0:
            theta = cfg.fixed_theta
        elif name != "random":
            cal = calibrate(cfg, name, cworlds, log)
            theta = cal["theta"]
        rew, res, pol = run(cfg, batch, name, theta, cfg.seed + 2 + k)
        pct = 100 * rew.double()  # [I, E]
        rewards[name] = pct
        req = res.requests.double()  # [I, E, R, R]
        rate_pair = req.mean(0)  # [E, R, R]
        ovo = ov[off.expand_as(ov)]
        rpo = rate_pair[off.expand_as(rate_pair)]
        zero = ovo == 0
        top = ovo >= ovo.quantile(0.75)
        I = req.shape[0]
        sc = {"theta": theta, "calibration": cal, "comm_rate": float(res.comm_rate),
              "reward_mean": pct.mean(1)[idx].tolist(), "reward_std": pct.std(1)[idx].tolist(),
              "reward_by_trial": pct[idx].tolist(),  # [counts][E]: pair scenarios across runs
              "request_rate_overlap_spearman": spearman(ovo, rpo),
              "request_rate_top_quartile_overlap": float(rpo[top].mean()),
              "request_rate_bottom_quartile_overlap": float(rpo[ovo <= ovo.quantile(0.25)].mean()),
              "request_rate_pairs": rate_pair.mean(0).tolist(), "overlap_pairs": ov.mean(0).tolist(),
              "request_rate_zero_overlap": float(rpo[zero].mean()) if bool(zero.any()) else None,
              "n_zero_overlap_pairs": int(zero.sum()),
              "requests_first_half": float(req[: I // 2].sum((-1, -2)).mean()),
              "requests_second_half": float(req[I // 2:].sum((-1, -2)).mean()),
              "first_action_diff_rate": (pol.diff / pol.pairs) if pol.pairs else None,
              "planner_s": pol.seconds, "run_s": time.perf_counter() - ts}
        inner, st = pol.policy, res.final.comm
        if isinstance(inner, FirstContact):
            inner, st = inner.policy, st.inner
        if hasattr(inner, "stats"):
            sc["sigma_calibration"] = calibration_summary(inner.stats(st))
        out["scenarios"][name] = sc
        c = sc.get("sigma_calibration", {})
        log(f"{name}: θ={theta} rate={sc['comm_rate']:.3f} reward@400={sc['reward_mean'][-1]:.2f} "
            f"z_std={c.get('z_std')} cov={c.get('coverage_1sigma')} s0e={c.get('share_sigma0_e_nonzero')} "
            f"n={c.get('n')} fa_diff={sc['first_action_diff_rate']} ({sc['run_s']:.0f} s)")
        pairs = {}
        for a, b in (("today", "random"), ("calibrated", "random"), ("today", "today_greedy"),
                     ("calibrated", "calibrated_greedy"), ("calibrated", "today"), ("calibrated_no_fit", "random"),
                     ("calibrated_first_contact", "random")):
            if a in rewards and b in rewards:
                pairs[f"{a}-{b}"] = [paired(rewards[a][i], rewards[b][i]) for i in idx]
        out["paired_differences"] = pairs
        out["time_s"] = time.perf_counter() - t0
        out["load_end"] = open("/proc/loadavg").read().strip()
        out["complete"] = k == len(cfg.scenarios) - 1
        (args.out / "results.json").write_text(json.dumps(out, indent=1))  # after every scenario
    log(f"done in {out['time_s']:.0f} s; load {out['load_end']}")
    figure(args.out)
    for k, v in pairs.items():
        log(f"{k}: " + ", ".join(f"{c}:{d['mean']:+.2f}±{_f(d['se'], '{:.2f}')}" for c, d in zip(counts, v)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
