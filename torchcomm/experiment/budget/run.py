"""Running the budget experiment inside the shared run folder
(:func:`torchcomm.experiment.runtime.run_in_folder`): a lock, a foreign folder refused before
anything is written, one checksummed checkpoint per environment x channel
(``partial/<env>_<channel>.json``) and one for the kernel-gap table (``partial/kernel_gap.json``),
``results.json`` written last; a killed run resumes from its checkpoints.

Every part draws from its own seeds (``subseed(seed, "<env>/<channel>/<policy>")``, the
environment's trials from ``"chain/eval"`` / ``"info/world", t``), so a part computed after a resume
is the part an uninterrupted run computes, and the checkpoints hold exactly the JSON the
results are built from.
"""

from __future__ import annotations

import time

import torch

from torchcomm.experiment import config as _config
from torchcomm.experiment import records as _records
from torchcomm.experiment.budget.config import EXPERIMENT, BudgetConfig, subseed
from torchcomm.experiment.budget.envs import Env
from torchcomm.experiment.budget.gap import gap_row, random_cases, recorded_gap_row
from torchcomm.experiment.budget.report import write_outputs
from torchcomm.experiment.budget.results import BudgetResults
from torchcomm.experiment.budget.stats import mean_se, paired, theta_for
from torchcomm.experiment.config import ConfigError
from torchcomm.experiment.environment import environment_info as machine_info
from torchcomm.experiment.environment import load_average
from torchcomm.experiment.runtime import run_in_folder

__all__ = ["run_budget", "environment_info", "load_average", "make_row"]


def make_row(env: str, channel: str, policy: str, budget, theta, m: dict, sl: slice, base: dict | None) -> dict:
    u = m["utility"][:, sl]  # [I, n]
    final, auc = u[-1], u.mean(0)
    row = {"experiment": env, "channel": channel, "policy": policy, "budget": budget, "theta": theta,
           "trials": int(final.numel())}
    for key in ("requests", "replies", "messages", "replies_per_robot", "requests_per_robot"):
        row[f"{key}_rate" if key in ("requests", "replies") else key] = float(m[key][sl].mean())
    row["utility_final_mean"], row["utility_final_se"] = mean_se(final)
    row["utility_auc_mean"], row["utility_auc_se"] = mean_se(auc)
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


def _run_channel(cfg: BudgetConfig, env: Env, which: str, ch: str, log, bar=None) -> dict:
    """Every policy of one environment on one channel: the checkpoint payload ``{"rows", "timing",
    "calibration", "recorded_gap"}`` (``recorded_gap``: the kernel-gap row of the tables the
    chain game's ``budgeted`` recorded on its first channel, else ``None``)."""
    p = env.part
    B, n = len(cfg.budgets), p.trials
    budget = torch.tensor(cfg.budgets, dtype=torch.float64).repeat_interleave(n).view(B * n, 1)
    rows, timing, calibration, tables = [], {}, None, None
    per = {}
    for pol in cfg.policies:
        t0 = time.perf_counter()
        m = env.run(pol, "eval", B, ch, subseed(cfg.seed, f"{which}/{ch}/{pol}"), budget=budget,
                    record=(pol == "budgeted" and ch == p.channels[0]), bar=bar)
        timing[f"{ch}/{pol}"] = time.perf_counter() - t0
        per[pol] = m
        if pol == "budgeted" and m["recorder"].tables:
            tables = (torch.cat(m["recorder"].tables), torch.cat(m["recorder"].budgets))
        log(f"{which} {ch} {pol}: {timing[f'{ch}/{pol}']:.1f} s")
    base_rows = {}
    for k, b in enumerate(cfg.budgets):
        sl = slice(k * n, (k + 1) * n)
        base_rows[k] = make_row(which, ch, "budgeted", b, None, per["budgeted"], sl, None)
    for pol in cfg.policies:
        for k, b in enumerate(cfg.budgets):
            sl = slice(k * n, (k + 1) * n)
            r = base_rows[k] if pol == "budgeted" else make_row(which, ch, pol, b, None, per[pol], sl, base_rows[k])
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
        thetas = [theta_for(cal_rates, list(p.theta_grid), t) for t in targets]
        calibration = {"theta_grid": list(p.theta_grid), "request_rate": cal_rates,
                                    "targets": targets, "thetas": thetas}
        th = torch.tensor(thetas, dtype=env.dtype).repeat_interleave(n).view(B * n, 1, 1)
        mp = env.run("planned", "eval", B, ch, subseed(cfg.seed, f"{which}/{ch}/planned"), theta=th, bar=bar)
        for k, b in enumerate(cfg.budgets):
            sl = slice(k * n, (k + 1) * n)
            rows.append(make_row(which, ch, "planned", b, thetas[k], mp, sl, base_rows[k]))
        timing[f"{ch}/planned"] = time.perf_counter() - t0
        log(f"{which} {ch} planned (calibration + run): {timing[f'{ch}/planned']:.1f} s")
    for ref in p.references:
        t0 = time.perf_counter()
        m = env.run(ref, "eval", 1, ch, subseed(cfg.seed, f"{which}/{ch}/{ref}"), bar=bar)
        rows.append(make_row(which, ch, ref, None, None, m, slice(0, n), None))
        timing[f"{ch}/{ref}"] = time.perf_counter() - t0
    recorded = recorded_gap_row(cfg.gap, tables) if which == "chain" and tables is not None else None
    return {"rows": rows, "timing": timing, "calibration": calibration, "recorded_gap": recorded}


def environment_info() -> dict:
    """``results.json["environment"]``: the shared machine record (no device: each environment
    has its own) with the load average at the start (``loadavg_end`` is added at the end)."""
    return machine_info(loadavg_start=load_average())


def run_budget(cfg: BudgetConfig | None = None, out=None, progress=None, *, run_name: str | None = None,
               log=None) -> BudgetResults:
    """Run the bandwidth-budget experiment; write the run folder if ``out`` is given.

    Args:
        cfg: the config (default: the full experiment).
        out: run folder (``config.json`` first, ``partial/`` checkpoints, ``results.csv``,
            ``tables.md``, figures, TensorBoard, ``results.json`` last); ``None`` writes nothing.
            A folder holding this very config resumes: every environment x channel and the
            kernel-gap table recorded in ``partial/`` is read back, not rerun.
        progress: ``False`` for no progress bar (``None``: on a TTY only).
        run_name: override the generated name.
        log: ``print``-like callable for progress lines (default: none).

    Returns:
        :class:`BudgetResults`, equal to ``out/results.json`` (``to_dict``); the same numbers
        whether the run was resumed or not.

    Raises:
        ConfigError: ``cfg`` is not a :class:`BudgetConfig`.
        RunFolderError: ``out`` is a file, not writable, locked by another process, or holds
            another experiment or config (nothing is written).
        RecordError: a checkpoint in ``out/partial`` is edited, truncated or foreign (named).
    """
    cfg = cfg or BudgetConfig()
    if not isinstance(cfg, BudgetConfig):
        raise ConfigError(f"cfg: expected a BudgetConfig, got {type(cfg).__name__}")
    log = log or (lambda s: None)
    name = run_name or _config.run_name(EXPERIMENT, cfg.scenario, cfg)
    # the shared run-folder tail: the checks and the lock, config.json first, results.json last
    return run_in_folder(out, EXPERIMENT, cfg, lambda run: _run(cfg, name, run, progress, log), write_outputs,
                         run_name=name)


def _checkpoint(run, key: str, compute, log) -> dict:
    """The payload of ``partial/<key>.json``, or ``compute()`` recorded there (normalised to its
    JSON form either way, so a fresh and a resumed run build their results from the same values)."""
    payload = run.read_record(key)
    if payload is not None:
        log(f"{key}: recorded, not rerun")
        return payload
    payload = _records.normalize(compute())
    run.write_record(key, payload)
    return payload


def _run(cfg: BudgetConfig, name: str, run, progress, log) -> BudgetResults:
    """The body of :func:`run_budget` (inside its open run folder)."""
    t_start = time.perf_counter()
    bar = None
    if progress is not False:
        from tqdm.auto import tqdm

        bar = tqdm(desc=EXPERIMENT, unit="it", disable=None if progress is None else False, leave=False)
    rows, timing, calibration, recorded = [], {}, {}, None
    env_info = environment_info()
    try:
        for which in cfg.experiments:
            t0 = time.perf_counter()
            part = cfg.chain if which == "chain" else cfg.info
            env, tm = None, {}
            calibration[which] = {}
            for ch in part.channels:
                def compute(ch=ch):
                    nonlocal env
                    env = env or Env(cfg, which)  # built only when a part must run (worlds are costly)
                    return _run_channel(cfg, env, which, ch, log, bar)

                payload = _checkpoint(run, f"{which}_{ch}", compute, log)
                rows += payload["rows"]
                tm.update(payload["timing"])
                if payload["calibration"] is not None:
                    calibration[which][ch] = payload["calibration"]
                if payload["recorded_gap"] is not None:
                    recorded = payload["recorded_gap"]
            timing[which] = {**tm, "total_s": time.perf_counter() - t0}
    finally:
        if bar is not None:
            bar.close()
    t0 = time.perf_counter()
    gap = _checkpoint(run, "kernel_gap", lambda: [gap_row(cfg.gap, *c) for c in random_cases(cfg.gap, cfg.seed)],
                      log)
    gap = gap + ([recorded] if recorded is not None else [])
    timing["kernel_gap_s"] = time.perf_counter() - t0
    timing["total_s"] = time.perf_counter() - t_start
    env_info["loadavg_end"] = load_average()
    return BudgetResults(name, cfg, rows, gap, calibration, timing, env_info)
