"""Why a budget belief's horizon-4 plan wins or loses against greedy (issue #9, ``docs/belief_horizon.md``).

Runs the information-gathering experiment's ``planned`` (horizon ``T = 4``) and ``greedy``
(``T = 1``) scenarios of one or more :data:`~torchcomm.staleness.CALIBRATED_VARIANTS` budget rows
exactly as ``scripts/info_gathering.py`` does (the same worlds, streams and decisions: the policy is
wrapped in :class:`Recorder`, which changes no decision and no random draw), and records at every
decision of every trial (shape letters DESIGN §4: ``N`` decisions, ``E`` trials, ``R`` robots,
``T`` horizon, ``B`` staleness bins):

- the planner's learned staleness curve ``g_i(τ)`` ``[N, E, R, B]``, pair factors ``s_ij``,
  prior factor ``c_i`` and prior ``σ⁰²_ij``;
- the no-reply nodes of the σ table ``σ[t-1, t]`` ``[N, E, R, R, T]`` (what the plan expects of a
  copy left ``t`` more steps without a reply), the copy ages and the never-heard mask;
- every delivered reply's realised move ``e`` (:func:`~torchcomm.staleness.measure.measure_replies`,
  the calibration's own measurement), its staleness ``τ``, whether it was a first reply;
- the executed requests and, in the horizon run, the one-step budget plan of the same table
  (greedy's first action: the ``b_n`` teammates of largest one-step σ).

:func:`node_predictions` pairs every reply with the σ that each of the last ``T`` tables assigned to
it (the node ``(t-1, t)`` of the table ``t - 1`` decisions before the reply's, same ``τ``): how σ
predicts staleness growth ``t`` steps ahead. :func:`analyse` reduces the records to the tables of
``docs/belief_horizon.md``.

Usage (calibration seeds only; 8 trials, both scenarios, each belief given)::

    nice -n 10 .venv/bin/python scripts/horizon_diag.py --out runs/helper-34/diag \\
        --beliefs calibrated_budget_stale_current_or_reach_paths,calibrated_budget_stale_first
    .venv/bin/python scripts/horizon_diag.py --out runs/helper-34/diag --analyse-only   # tables again
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from torchcomm.experiment.info_gathering import scenario as _scenario  # noqa: E402
from torchcomm.experiment.info_gathering.config import InfoGatheringConfig  # noqa: E402
from torchcomm.experiment.info_gathering.worlds import TrialBatch, load_worlds, reachable_overlap  # noqa: E402
from torchcomm.staleness.budget import share_budgets, team_budget_plan  # noqa: E402
from torchcomm.staleness.measure import measure_replies  # noqa: E402

__all__ = ["Recorder", "node_predictions", "run_diag", "analyse"]


class Recorder:
    """Pass-through wrapper of a :class:`~torchcomm.staleness.CalibratedPlanner` (budget rows) that
    records what :mod:`scripts.horizon_diag` reports. No decision or random draw changes: ``decide``
    and ``observe`` are the wrapped planner's; the extra computations are pure functions of the
    state and the decision (the one-step plan is a second call of the deterministic budget kernel)."""

    def __init__(self, policy):
        self.policy = policy
        self.rec: list[dict] = []

    def __getattr__(self, k):
        if k == "policy":
            raise AttributeError(k)
        return getattr(self.policy, k)

    def init(self, views):
        return self.policy.init(views)

    def decide(self, state, views, *ctx, betas=1.0, generator=None):
        p = self.policy
        r: dict = {}
        if state.pending is not None and bool(state.pending.delivered.any()):
            m = measure_replies(p.objective, state.pending, views, ctx)
            r.update(e=m.e.double().clone(), tau=m.tau.clone(), mask=m.mask.clone(), changed=m.changed.clone(),
                     first=(m.mask & state.pending.unheard).clone() if state.pending.unheard is not None else None)
        n = state.n.clone()
        d = p.decide(state, views, *ctx, betas=betas, generator=generator)
        st, prior_m2 = d.memo[0], d.memo[-1]
        T = d.sigma.shape[-2]
        t = torch.arange(1, T + 1)
        r["node"] = d.sigma[..., t - 1, t].double().clone()  # [E, R, R, T] the no-reply nodes
        r["sigma_full"] = d.sigma.double().clone()  # [E, R, R, T, T+1]
        g, s = p.curve(st, prior_m2)
        R = views.shape[1]
        r["g"] = torch.stack([g[:, i, (i + 1) % R] for i in range(R)], 1).clone()  # [E, R, B] (the same for every j)
        r["s"] = s.clone()
        r["c"] = p.prior_factor(st)[:, :, 0].clone() if R > 1 else None
        r["prior_m2"] = None if prior_m2 is None else prior_m2.double().clone()
        r["age"] = state.age.clone()
        r["heard"] = state.heard.clone()
        r["requests"] = d.requests.clone()
        r["n"] = int(n)
        if T > 1 and p.budget_share is not None:  # greedy's first action on the same table
            bud = share_budgets(p.budget_share, n, d.sigma.shape[:-3], T, device=d.sigma.device)
            r["greedy"] = team_budget_plan(d.sigma[..., :1, :2], bud[..., :1], method=p.budget_method)[..., 0].clone()
        self.rec.append(r)
        return d

    def observe(self, state, decision, delivered, views):
        self.rec[-1]["delivered"] = delivered.clone()
        return self.policy.observe(state, decision, delivered, views)


def node_predictions(rec: list[dict], T: int) -> dict:
    """Every measured reply paired with the no-reply σ that each of the last ``T`` tables gave it.

    A reply measured at decision ``d`` (delivered after decision ``d - 1``) has staleness
    ``τ = age_{d-1} + 1``; the table of decision ``d - t`` (``t = 1..T``) gave the node "no reply
    for ``t`` steps" ``σ_{d-t}[t-1, t]`` to the same copy at the same ``τ`` when the copy was not
    refreshed in between (``age_{d-1} >= t - 1``).

    Returns:
        dict of 1-d tensors over the replies ``M``: ``e``, ``tau``, ``first`` (bool), ``d`` (the
        decision), ``i``, ``j``, ``trial``, and ``sigma [M, T]`` (NaN where no such table exists).
    """
    out = {k: [] for k in ("e", "tau", "first", "d", "trial", "i", "j", "sigma")}
    for d, r in enumerate(rec):
        if "e" not in r:
            continue
        idx = r["mask"].nonzero()  # [M, 3]
        if idx.numel() == 0:
            continue
        e_, i_, j_ = idx.unbind(-1)
        age = rec[d - 1]["age"][e_, i_, j_]
        sig = torch.full((idx.shape[0], T), float("nan"), dtype=torch.float64)
        for t in range(1, T + 1):
            if d - t < 0:
                continue
            ok = age >= t - 1
            node = rec[d - t]["node"]
            if node.shape[-1] < t:
                continue
            v = node[e_, i_, j_, t - 1]
            sig[:, t - 1] = torch.where(ok, v, sig[:, t - 1])
        first = r["first"][e_, i_, j_] if r.get("first") is not None else torch.zeros_like(e_, dtype=torch.bool)
        for k, v in (("e", r["e"][e_, i_, j_]), ("tau", r["tau"][e_, i_, j_]), ("first", first),
                     ("d", torch.full_like(e_, d)), ("trial", e_), ("i", i_), ("j", j_), ("sigma", sig)):
            out[k].append(v)
    return {k: (torch.cat(v) if v else torch.zeros(0)) for k, v in out.items()}


def _cfg(belief: str, seed: int, trials: int) -> InfoGatheringConfig:
    return dataclasses.replace(InfoGatheringConfig(), seed=seed, trials=trials, belief=belief, reinit="carry_keep",
                               reference_check=False, scenarios=("random", "planned", "greedy"))


def run_diag(belief: str, scenario: str, *, seed: int = 1000, trials: int = 8) -> dict:
    """One scenario (``"planned"`` / ``"greedy"`` / ``"random"``) of ``belief`` with its records:
    ``reward [I, E]``, ``requests``/``delivered [I, E, R, R]``, the :class:`Recorder` records."""
    cfg = _cfg(belief, seed, trials)
    worlds = load_worlds(cfg, cfg.world_seeds(), None)
    batch = TrialBatch(worlds, 1, torch.float32, torch.device("cpu"), trials=cfg.trials)
    rec_box = {}
    orig = _scenario.make_scenario_policy

    def make(name, cfg_, objective, theta, batch_=None):
        pol = orig(name, cfg_, objective, theta, batch_)
        if name in ("planned", "greedy"):
            pol = rec_box.setdefault("r", Recorder(pol))
        return pol

    _scenario.make_scenario_policy = make
    try:
        t0 = time.perf_counter()
        reward, res, _, _ = _scenario.run_scenario(cfg, batch, scenario, None, cfg.policy_seed(scenario))
        wall = time.perf_counter() - t0
    finally:
        _scenario.make_scenario_policy = orig
    return dict(belief=belief, scenario=scenario, reward=reward.double(), requests=res.requests.clone(),
                delivered=res.delivered.clone(), rec=rec_box["r"].rec if "r" in rec_box else None,
                overlap=reachable_overlap(worlds)[0], wall_s=wall, robots_per_iteration=cfg.robots)


# ----------------------------------------------------------------------------- analysis


def _zstats(e: torch.Tensor, s: torch.Tensor) -> dict:
    ok = torch.isfinite(s) & (s > 0)
    if int(ok.sum()) == 0:
        return dict(n=0)
    z = e[ok] / s[ok]
    return dict(n=int(ok.sum()), z_std=float(z.std()) if z.numel() > 1 else None,
                coverage=float((z.abs() <= 1).double().mean()),
                ratio_e2_s2=float((e[ok] ** 2).mean() / (s[ok] ** 2).mean()))


def analyse(runs: dict, T: int = 4) -> dict:
    """The tables of ``docs/belief_horizon.md`` from ``{(belief, scenario): run_diag(...)}``."""
    out = {}
    beliefs = list(dict.fromkeys(b for b, _ in runs))  # in the order given (the first is the baseline)
    for b in beliefs:
        ob = out[b] = {}
        pl, gr = runs.get((b, "planned")), runs.get((b, "greedy"))
        for name, run in (("planned", pl), ("greedy", gr)):
            if run is None:
                continue
            rec = run["rec"]
            o = ob[name] = {}
            # the staleness curve g_i(τ), mean over trials and observers, at some iterations
            o["g_by_iteration"] = {int(rec[n]["n"]): [float(x) for x in rec[n]["g"].mean((0, 1))]
                                   for n in (5, 10, 20, 30, 40, len(rec) - 1) if n < len(rec)}
            npred = node_predictions(rec, T)
            e, tau, first = npred["e"], npred["tau"], npred["first"].bool()
            B = rec[-1]["g"].shape[-1]
            # realised mean e² per τ bin (what g should be), all / heard-before / first replies
            real = {}
            for lab, sel in (("all", torch.ones_like(first)), ("later", ~first), ("first", first)):
                row = []
                for bb in range(1, B + 1):
                    m = sel & (tau.clamp(1, B) == bb)
                    row.append([int(m.sum()), float((e[m] ** 2).mean()) if m.any() else None])
                real[lab] = row
            o["realised_e2_by_tau"] = real
            # calibration of the no-reply node t steps ahead, by t and for first / later replies
            o["node_z"] = {}
            for t in range(1, npred["sigma"].shape[1] + 1 if npred["sigma"].numel() else 1):
                s = npred["sigma"][:, t - 1]
                o["node_z"][t] = {lab: _zstats(e[sel], s[sel]) for lab, sel in
                                  (("all", torch.ones_like(first)), ("later", ~first), ("first", first))}
                o["node_z"][t]["later_by_tau"] = {int(k): _zstats(e[(~first) & (tau.clamp(1, B) == k)],
                                                                  s[(~first) & (tau.clamp(1, B) == k)])
                                                  for k in range(1, B + 1)}
            # requests: to never-heard vs heard, by copy age
            req = torch.stack([r["requests"] for r in rec]).bool()  # [N, E, R, R]
            heard = torch.stack([r["heard"] for r in rec])
            age = torch.stack([r["age"] for r in rec])
            R = req.shape[-1]
            off = ~torch.eye(R, dtype=torch.bool)
            o["requests_total"] = int((req & off).sum())
            o["requests_never_heard"] = int((req & ~heard & off).sum())
            o["requests_age_hist"] = torch.bincount((age[req & heard & off] + 1).clamp(max=20), minlength=21).tolist()
            nev = (~heard & off).sum((1, 2, 3)).double() / req.shape[1]
            o["never_heard_pairs_by_iteration"] = [float(x) for x in nev[: min(len(nev), 50)]]
            # first contact iteration per pair (delivered)
            dl = run["delivered"].bool()  # [I, E, R, R]
            anyd = dl.cumsum(0) > 0
            firstc = torch.where(anyd.any(0), (~anyd).sum(0).double(), torch.full(anyd.shape[1:], float("nan")))
            o["first_contact_iteration_mean"] = float(firstc[:, off].nanmean())
            o["first_contact_iteration_quantiles"] = [float(x) for x in torch.nanquantile(
                firstc[:, off].flatten(), torch.tensor([0.25, 0.5, 0.75, 0.9, 1.0], dtype=torch.float64))]
            o["reward_final_mean"] = float(100 * run["reward"][-1].mean())
            if name == "planned" and "greedy" in rec[0]:
                gq = torch.stack([r["greedy"] for r in rec]).bool()
                diff = (gq != req) & off
                o["first_action_differs"] = float(diff.sum() / (off.sum() * req.shape[0] * req.shape[1]))
                add, drop = req & ~gq & off, gq & ~req & off  # the horizon asks / greedy would have asked
                o["horizon_adds"] = dict(n=int(add.sum()), never_heard=int((add & ~heard).sum()),
                                         age_mean=float((age[add & heard] + 1).double().mean()) if (add & heard).any() else None)
                o["horizon_drops"] = dict(n=int(drop.sum()), never_heard=int((drop & ~heard).sum()),
                                          age_mean=float((age[drop & heard] + 1).double().mean()) if (drop & heard).any() else None)
                o["differs_by_iteration"] = [float(x) for x in (diff.sum((1, 2, 3)).double()
                                                                 / (off.sum() * req.shape[1]))]
                node = torch.stack([r["node"] for r in rec])  # [N, E, R, R, T]
                # growth over the horizon of the pairs the horizon adds vs drops: σ[3,4] / σ[0,1]
                grow = node[..., -1] / node[..., 0].clamp_min(1e-300)
                o["horizon_adds"]["growth_t4_over_t1_median"] = float(grow[add].median()) if add.any() else None
                o["horizon_drops"]["growth_t4_over_t1_median"] = float(grow[drop].median()) if drop.any() else None
                o["horizon_adds"]["sigma1_median"] = float(node[..., 0][add].median()) if add.any() else None
                o["horizon_drops"]["sigma1_median"] = float(node[..., 0][drop].median()) if drop.any() else None
        if pl is not None and gr is not None:
            d = 100 * (pl["reward"] - gr["reward"])  # [I, E]
            I, E = d.shape
            rpi = runs[(b, "planned")]["robots_per_iteration"]
            pts = [n for n in (100, 200, 300, 400) if n // rpi - 1 < I]
            ob["horizon_minus_greedy"] = {n: [float(d[n // rpi - 1].mean()), float(d[n // rpi - 1].std() / E ** 0.5)]
                                          for n in pts}
            ob["horizon_minus_greedy_curve"] = [float(x) for x in d.mean(1)]
            ob["horizon_minus_greedy_by_trial_final"] = [float(x) for x in d[-1]]
        for name, run in (("planned", pl), ("greedy", gr)):  # against random and the first belief, paired per trial
            if run is None:
                continue
            rpi = run["robots_per_iteration"]
            for lab, other in (("random", runs.get((b, "random"))), ("first_belief", runs.get((beliefs[0], name)))):
                if other is None or (lab == "first_belief" and b == beliefs[0]):
                    continue
                d = 100 * (run["reward"] - other["reward"])
                E = d.shape[1]
                ob[f"{name}_minus_{lab}"] = {n: [float(d[n // rpi - 1].mean()), float(d[n // rpi - 1].std() / E ** 0.5)]
                                             for n in (100, 200, 300, 400) if n // rpi - 1 < d.shape[0]}
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--beliefs", default="calibrated_budget_stale_current_or_reach_paths,calibrated_budget_stale_first")
    ap.add_argument("--scenarios", default="planned,greedy")
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--analyse-only", action="store_true")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    a.out.mkdir(parents=True, exist_ok=True)
    runs = {}
    for b in a.beliefs.split(","):
        for s in a.scenarios.split(","):
            p = a.out / f"{b}__{s}.pt"
            if a.analyse_only or p.exists():
                if p.exists():
                    runs[(b, s)] = torch.load(p, weights_only=False)
                continue
            t0 = time.time()
            runs[(b, s)] = run_diag(b, s, seed=a.seed, trials=a.trials)
            torch.save(runs[(b, s)], p)
            print(f"{b} {s}: {time.time() - t0:.0f} s, final {100 * float(runs[(b, s)]['reward'][-1].mean()):.2f}",
                  flush=True)
    res = analyse(runs)
    (a.out / "analysis.json").write_text(json.dumps(res, indent=1))
    for b, r in res.items():
        for k in ("horizon_minus_greedy", "planned_minus_random", "greedy_minus_random", "planned_minus_first_belief"):
            if k in r:
                print(f"{b:50s} {k:28s}", "  ".join(f"@{n} {m:+.2f} ± {se:.2f}" for n, (m, se) in r[k].items()))


if __name__ == "__main__":
    main()
