"""Running the chain game: the whole θ sweep as one batched ``run_team`` call, each reference
policy as one more, inside the shared run folder (:func:`torchcomm.experiment.runtime.run_in_folder`).

See the package docstring (:mod:`torchcomm.experiment.chain_game`) for the choices and seeds.
"""

from __future__ import annotations

import math
import time

import torch

from torchcomm.comm import make_channel, make_policy
from torchcomm.experiment.progress import iteration_bar
from torchcomm.experiment import config as _config
from torchcomm.experiment.chain_game.config import DTYPES, EXPERIMENT, ChainGameConfig, subseed, theta_label
from torchcomm.experiment.runtime import batch_subseed
from torchcomm.experiment.chain_game.claims import sweep_base
from torchcomm.experiment.chain_game.policies import (FirstActionCount, chain_budget_variant, first_action_record,
                                                      planned_policy)
from torchcomm.experiment.chain_game.report import write_outputs
from torchcomm.experiment.chain_game.results import ChainGameResults, PolicyResult
from torchcomm.experiment.config import ConfigError
from torchcomm.experiment.environment import environment_info as machine_info
from torchcomm.experiment.runtime import run_in_folder
from torchcomm.team import gradient_step, run_team

__all__ = ["run_chain_game", "check_device", "rows_from", "calibration_summary", "environment_info",
           "planned_policy", "progress_bar", "run_body", "budget_sweep", "chain_budget_variant", "FirstActionCount",
           "first_action_record"]  # planned_policy .. first_action_record: from chain_game.policies


def check_device(cfg: ChainGameConfig) -> torch.device:
    """The config's device, or :class:`ConfigError` if torch cannot use it here."""
    try:
        device = torch.device(cfg.device)
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"device: expected a torch device such as 'cpu' or 'cuda', got {cfg.device!r} ({e})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device: {cfg.device!r} requested but CUDA is not available (torch {torch.__version__})")
    return device


def progress_bar(progress, total: int):
    """``(bar, owned)``: ``None`` = tqdm on a TTY only, ``True`` always, ``False`` never, or a bar."""
    return iteration_bar(progress, total, EXPERIMENT)


def rows_from(name, policy, theta, utility, requests, delivered, confidence, R) -> PolicyResult:
    """Metrics of one group of trials: utility ``[I, E]``, requests/delivered ``bool [I, E, R, R]``,
    confidence ``[I, E, R]``."""
    u = utility.detach().to("cpu", torch.float64)
    req = requests.detach().to("cpu", torch.float64)
    dl = delivered.detach().to("cpu", torch.float64)
    I, E = u.shape
    mean = u.mean(1)
    std = u.std(1) if E > 1 else torch.zeros_like(mean)
    by_it = req.mean(1)  # [I, R, R]
    rate_it = dl.sum((-1, -2)).mean(1) / (R * (R - 1))  # [I]
    return PolicyResult(
        name=name, policy=policy, theta=theta,
        comm_rate=float(dl.sum() / (E * R * (R - 1) * I)),
        comm_rate_rel_theta0=None,
        utility_mean=mean.tolist(), utility_std=std.tolist(),
        utility_final=float(mean[-1]), utility_auc=float(mean.mean()),
        requests=req.sum(0).mean(0).tolist(),
        requests_per_iteration=req.sum((-1, -2)).mean(1).tolist(),
        comm_rate_per_iteration=rate_it.tolist(),
        requests_by_iteration=by_it.tolist(),
        confidence=confidence.detach().to("cpu", torch.float64).mean(1).tolist(),
    )


def calibration_summary(cfg: ChainGameConfig, stats, rows: list, n: int) -> dict:
    """``sigma_calibration``: per θ row (trials ``k*n .. (k+1)*n - 1`` of the batch) and the report θ's.

    Each summary carries its summed statistics per staleness bin (``"sums"``,
    :func:`torchcomm.staleness.calibration_record`), so the sweep merges the chunks of a point
    exactly (:func:`~torchcomm.experiment.chain_game.merge.merge_chain_game`); every other
    number is the one :func:`torchcomm.staleness.calibration_summary` gives.
    """
    from torchcomm.staleness import calibration_record

    G = len(rows)
    per = {}
    for k, r in enumerate(rows):
        sel = torch.zeros(G * n, 1, 1, dtype=torch.bool)
        sel[k * n:(k + 1) * n] = True
        per[r.name] = calibration_record(stats, select=sel.to(stats.n.device))
    nearest = min(rows, key=lambda r: abs(math.log(r.theta) - math.log(cfg.report_theta))
                  if r.theta > 0 and cfg.report_theta > 0 else (0.0 if r.theta == cfg.report_theta else math.inf))
    planner = f"today ({cfg.belief})"
    if cfg.calibrated:  # the first version keeps its old label
        planner = "calibrated" if cfg.calibrated_variant == "calibrated_v1" else f"calibrated ({cfg.calibrated_variant})"
    return {"planner": planner, "theta": nearest.theta, **per[nearest.name], "rows": per,
            "definition": "e = E_i[f^i | fresh q^j] - E_i[f^i | i's noiseless one-step prediction of q^j]; "
                          "z = e / sigma[i, j, t=1, tau=1] of the table decided the step the reply was requested; "
                          "tau = iterations since the copy in use was fresh"}


def environment_info(cfg: ChainGameConfig) -> dict:
    """``results.json["environment"]``: the shared machine record with the config's device."""
    return machine_info(cfg.device)


def run_chain_game(cfg: ChainGameConfig | None = None, out=None, progress=None, *,
                   run_name: str | None = None) -> ChainGameResults:
    """Run the chain-game experiment; write the run folder if ``out`` is given.

    Args:
        cfg: the config (default: the full experiment).
        out: run folder (``config.json`` first, then results, figures, TensorBoard; see
            :func:`write_outputs`); ``None`` writes nothing.
        progress: ``None`` — a tqdm bar over iterations on a TTY, quiet otherwise;
            ``True`` / ``False`` — force on / off; or a tqdm-like object with ``update``.
        run_name: override the generated ``<experiment>_<scenario>_<hash>_<date>`` name.

    Returns:
        :class:`ChainGameResults`, the same numbers as ``out/results.json``.
    """
    cfg = cfg or ChainGameConfig()
    if not isinstance(cfg, ChainGameConfig):
        raise ConfigError(f"cfg: expected a ChainGameConfig, got {type(cfg).__name__}")

    device = check_device(cfg)  # before the folder is touched
    name = run_name or _config.run_name(EXPERIMENT, cfg.scenario, cfg)
    # the shared run-folder tail: a lock, a foreign folder refused before anything is written,
    # config.json first, then the outputs with results.json last
    return run_in_folder(out, EXPERIMENT, cfg, lambda run: run_body(cfg, name, device, progress), write_outputs,
                         run_name=name)


def run_body(cfg: ChainGameConfig, name: str, device, progress) -> ChainGameResults:
    """The body of :func:`run_chain_game` (inside its open run folder)."""
    from sims.chain import initial_distributions, make_chain

    t_start = time.perf_counter()
    dtype = DTYPES[cfg.dtype]
    R, A, I, n = cfg.robots, cfg.actions, cfg.iterations, cfg.trials
    objective = make_chain(R, A)
    # the run's trials are rows trial_offset .. of the "q0" stream (a sweep chunk holds the whole
    # run's q0; torch.rand fills sequentially, so the first rows of a longer draw are a shorter one)
    o = cfg.trial_offset
    q0 = initial_distributions(o + n, R, A, kind=cfg.init, device=device, dtype=dtype,
                               generator=torch.Generator(device=device).manual_seed(subseed(cfg.seed, "q0")))[o:]
    beta = cfg.beta.schedule()
    local_step = gradient_step(objective, cfg.alpha)
    channel = make_channel(cfg.channel, **({"loss": cfg.channel_loss} if cfg.channel == "bernoulli" else {}))
    runs = (len(cfg.budget_shares) if cfg.budget_variant else 1 if cfg.thetas else 0) + len(cfg.references)
    bar, owned = progress_bar(progress, total=I * runs)
    rows, timing = [], {"sweep_s": None, "sweep_iteration_s": [], "references_s": {}}
    calib = None
    try:
        if cfg.budget_variant:
            calib = budget_sweep(cfg, objective, q0, local_step, beta, channel, bar, device, rows, timing)
        elif cfg.thetas:
            G = len(cfg.thetas)
            theta = torch.tensor(cfg.thetas, dtype=dtype, device=device).repeat_interleave(n).view(G * n, 1, 1)
            policy = planned_policy(cfg, objective, theta)
            if cfg.paired:
                policy = FirstActionCount(policy, theta)
            res, stamps, conf = run_planned(cfg, objective, q0.repeat(G, 1, 1), policy, local_step, beta, channel,
                                            bar, device, f"planned x{G} θ")
            timing["sweep_s"] = stamps[-1] - stamps[0]
            timing["sweep_iteration_s"] = [b - a for a, b in zip(stamps[:-1], stamps[1:])]
            u = res.utility.view(I, G, n)
            rq = res.requests.view(I, G, n, R, R)
            dl = res.delivered.view(I, G, n, R, R)
            cf = torch.stack(conf).view(I, G, n, R)
            for k, t in enumerate(cfg.thetas):
                rows.append(rows_from(f"planned_theta={theta_label(t)}", "planned", float(t),
                                       u[:, k], rq[:, k], dl[:, k], cf[:, k], R))
                if cfg.paired:
                    rows[-1].utility_trials = u[:, k].double().tolist()
                    c = None if policy.counts is None else policy.counts.view(G, n)[k]
                    rows[-1].first_action = first_action_record(c, I * R * (R - 1) if c is None else policy.pairs)
            if hasattr(policy, "stats"):
                calib = calibration_summary(cfg, policy.stats(res.final.comm), rows[-G:], n)
        for ref in cfg.references:
            kw = {"p": cfg.random_p} if ref == "random" else {}
            policy = make_policy(ref, **kw)
            if bar is not None and hasattr(bar, "set_description"):
                bar.set_description(f"{EXPERIMENT} {ref}")
            t0, conf = time.perf_counter(), []
            res = run_team(objective, q0, policy, iterations=I, local_step=local_step, beta_schedule=beta,
                           horizon=cfg.horizon, channel=channel, progress=bar,
                           callback=lambda n, state, *_: conf.append(state.q.amax(-1)),
                           generator=torch.Generator(device=device).manual_seed(batch_subseed(cfg.seed, ref, offset=o)))
            timing["references_s"][ref] = time.perf_counter() - t0
            label = f"random_p={cfg.random_p:g}" if ref == "random" else ref
            rows.append(rows_from(label, ref, None, res.utility, res.requests, res.delivered, torch.stack(conf), R))
            if cfg.paired:
                rows[-1].utility_trials = res.utility.detach().double().tolist()
    finally:
        if owned and bar is not None:
            bar.close()
    timing["total_s"] = time.perf_counter() - t_start
    base = sweep_base([r for r in rows if r.policy == "planned"])
    for r in rows:
        if base is not None and base.comm_rate > 0:
            r.comm_rate_rel_theta0 = r.comm_rate / base.comm_rate
    return ChainGameResults(name, cfg, rows, timing, environment_info(cfg), sigma_calibration=calib)


def run_planned(cfg: ChainGameConfig, objective, q0, policy, local_step, beta, channel, bar, device, label: str):
    """One :func:`run_team` of a planned policy on the ``"planned"`` stream (common random numbers
    across the θ rows and across a budget variant's shares), timed per iteration.

    Returns:
        ``(res, stamps, conf)``: the :class:`~torchcomm.team.TeamResult`, ``I + 1`` wall-clock
        stamps (before the first iteration, after each) and the ``I`` confidences ``q.amax(-1)``.
    """
    stamps, conf = [time.perf_counter()], []

    def tick(k, state, *_):
        conf.append(state.q.amax(-1))
        stamps.append(time.perf_counter())

    if bar is not None and hasattr(bar, "set_description"):
        bar.set_description(f"{EXPERIMENT} {label}")
    res = run_team(objective, q0, policy, iterations=cfg.iterations, local_step=local_step, beta_schedule=beta,
                   horizon=cfg.horizon, channel=channel, callback=tick, progress=bar,
                   generator=torch.Generator(device=device).manual_seed(
                       batch_subseed(cfg.seed, "planned", offset=cfg.trial_offset)))
    return res, stamps, conf


def budget_sweep(cfg: ChainGameConfig, objective, q0, local_step, beta, channel, bar, device, rows: list,
                 timing: dict) -> dict:
    """A budget variant's sweep: one :func:`run_team` per share of ``cfg.budget_shares`` (the
    planner's share is a number, not a per-trial tensor), each on the run's ``q0`` with the
    ``"planned"`` stream (common random numbers across shares); appends the rows to ``rows``,
    fills ``timing``'s sweep entries and returns ``sigma_calibration`` (per share, report row =
    the share nearest ``random_p``; each row's ``planner`` record holds the budget plan's own
    first-action count)."""
    from torchcomm.staleness import calibration_record

    R, I = cfg.robots, cfg.iterations
    per, its = {}, [0.0] * I
    t_sweep = 0.0
    for share in cfg.budget_shares:
        policy = planned_policy(cfg, objective, share)
        res, stamps, conf = run_planned(cfg, objective, q0, policy, local_step, beta, channel, bar, device,
                                        f"planned share={share:g}")
        t_sweep += stamps[-1] - stamps[0]
        its = [a + (c - b) for a, b, c in zip(its, stamps[:-1], stamps[1:])]
        row = rows_from(f"planned_share={share:g}", "planned", None, res.utility, res.requests, res.delivered,
                        torch.stack(conf), R)
        row.share = float(share)
        st = res.final.comm
        if cfg.paired:
            row.utility_trials = res.utility.detach().double().tolist()
            differ = st.fa_differ if cfg.horizon > 1 else None
            row.first_action = first_action_record(differ, I * R * (R - 1))
        rows.append(row)
        rec = calibration_record(policy.stats(st))
        rec["planner"] = policy.planner_record(st)
        per[row.name] = rec
    timing["sweep_s"], timing["sweep_iteration_s"] = t_sweep, its
    report = min(cfg.budget_shares, key=lambda s: abs(s - cfg.random_p))
    name = f"planned_share={report:g}"
    top = {k: v for k, v in per[name].items() if k != "planner"}  # its budget record stays in its row
    return {"planner": f"calibrated ({cfg.calibrated_variant})", "theta": None, "share": report, **top,
            "rows": per,
            "definition": "e = E_i[f^i | fresh q^j] - E_i[f^i | i's noiseless one-step prediction of q^j]; "
                          "z = e / sigma[i, j, t=1, tau=1] of the table decided the step the reply was requested; "
                          "tau = iterations since the copy in use was fresh"}

