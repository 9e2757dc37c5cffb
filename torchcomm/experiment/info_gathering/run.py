"""Running the experiment: :func:`run_info_gathering` in the shared run folder (lock, checksummed
partial records, resume, results last): worlds, calibrations, references, scenarios, claims."""

from __future__ import annotations

import dataclasses
import platform
import time
from pathlib import Path

import torch

from torchcomm.experiment.progress import iteration_bar
from torchcomm.experiment import config as _config
from torchcomm.experiment.config import ConfigError
from torchcomm.experiment.environment import environment_info as machine_info
from torchcomm.experiment.info_gathering.calibration import calibrate
from torchcomm.experiment.info_gathering.claims import compute_claims
from torchcomm.experiment.info_gathering.config import EXPERIMENT, SCENARIOS, InfoGatheringConfig
from torchcomm.experiment.info_gathering.own_view import own_view_measures
from torchcomm.experiment.info_gathering.references import run_references
from torchcomm.experiment.info_gathering.report import fmt, write_outputs
from torchcomm.experiment.info_gathering.results import InfoGatheringResults, ScenarioResult
from torchcomm.experiment.info_gathering.scenario import plan_solo, run_scenario, scenario_result
from torchcomm.experiment.info_gathering.worlds import TrialBatch, load_worlds, reachable_overlap
from torchcomm.experiment.runtime import run_in_folder

__all__ = ["run_info_gathering", "environment_info", "progress_bar", "run_all"]


def environment_info(cfg) -> dict:
    """``results.json["environment"]``: the shared machine record with the device and the processor."""
    return machine_info(cfg.device, processor=platform.processor())


def progress_bar(progress, total: int):
    """``(bar, owned)``: ``None`` = tqdm on a TTY only, ``True`` always, ``False`` never, or a bar."""
    return iteration_bar(progress, total, EXPERIMENT)


def run_info_gathering(cfg: InfoGatheringConfig | None = None, out=None, progress=None, *,
                       run_name: str | None = None, log=None) -> InfoGatheringResults:
    """Run the information-gathering experiment; write the run folder if ``out`` is given.

    A killed run resumes: finished calibrations, references and scenarios are kept in
    ``out/partial`` as checksummed records (:mod:`torchcomm.experiment.runtime`) and are not
    redone. The folder is locked while the run holds it; a folder of another experiment or
    config is refused before anything is written; an edited, truncated or foreign record, or
    a damaged cached world, raises an error naming the file; ``results.json`` is written last.

    Args:
        cfg: the config (default: the full experiment).
        out: run folder (``config.json``, ``results.json``, ``results.md``, PNGs, ``tb/``).
        progress: ``None`` (tqdm on a TTY), ``True``/``False``, or a tqdm-like object.
        run_name: override the generated run name.
        log: optional ``print``-like callable for progress lines.

    Returns:
        :class:`InfoGatheringResults` (the same numbers as ``out/results.json``).
    """
    cfg = cfg or InfoGatheringConfig()
    if not isinstance(cfg, InfoGatheringConfig):
        raise ConfigError(f"cfg: expected an InfoGatheringConfig, got {type(cfg).__name__}")
    name = run_name or _config.run_name(EXPERIMENT, cfg.scenario, cfg)
    out = None if out is None else Path(out)
    # the shared run-folder tail: a lock; a folder of another experiment or config refused before
    # anything is written; config.json first; checksummed checkpoint records (an edited,
    # truncated or foreign one is an error naming the file); results.json last
    results, _ = run_in_folder(out, EXPERIMENT, cfg, lambda run: run_all(cfg, name, out, run, progress, log),
                               lambda got, path: write_outputs(got[0], path, worlds=got[1]), run_name=name)
    return results


def run_all(cfg: InfoGatheringConfig, name: str, out, run, progress, log):
    """The body of :func:`run_info_gathering` inside its open run folder ``run``."""
    cache = (out / "worlds") if (out is not None and cfg.cache_worlds) else None
    t_start = time.perf_counter()
    timing = {"worlds_s": 0.0, "calibration_s": {}, "scenarios_s": {}}
    dtype, dev = getattr(torch, cfg.dtype), torch.device(cfg.device)
    load_partial, save_partial = run.read_record, run.write_record

    t = time.perf_counter()
    eval_seeds = cfg.world_seeds()
    worlds = load_worlds(cfg, eval_seeds, cache)
    timing["worlds_s"] += time.perf_counter() - t
    calib_seeds = cfg.calibration_seeds()
    # paper: the same environment, other streams (subseed(seed, "calibration", name, ...))
    assert cfg.protocol == "paper" or not set(calib_seeds) & set(eval_seeds)
    need_cal = [s for s in ("planned", "greedy") if s in cfg.scenarios and getattr(cfg, f"{s}_theta") is None
                and not cfg.budgeted_belief]
    n_runs = len(cfg.policies) + len(need_cal) * (cfg.calibration_rounds + 1)
    bar, owned = progress_bar(progress, total=cfg.iterations * n_runs)
    calibration, scen, solo, own_view = {}, {}, {}, {}
    references = {}
    try:
        if need_cal:
            t = time.perf_counter()
            cal_worlds = load_worlds(cfg, calib_seeds, cache)
            timing["worlds_s"] += time.perf_counter() - t
            for s in need_cal:
                got = load_partial(f"calibration_{s}")
                if got is None:
                    if bar is not None and hasattr(bar, "set_description"):
                        bar.set_description(f"{EXPERIMENT} calibrate {s}")
                    got = calibrate(cfg, s, cal_worlds, bar=bar, log=log)
                    save_partial(f"calibration_{s}", got)
                elif bar is not None:
                    bar.update(cfg.iterations * (cfg.calibration_rounds + 1))
                calibration[s] = got
                timing["calibration_s"][s] = got["time_s"]
        batch = TrialBatch(worlds, 1, dtype, dev, trials=cfg.trials if cfg.protocol == "paper" else None)
        if cfg.references:
            got = load_partial("references")
            if got is None:
                if bar is not None and hasattr(bar, "set_description"):
                    bar.set_description(f"{EXPERIMENT} references")
                got = run_references(cfg, batch, log=log)
                save_partial("references", got)
            references = got
            for s in cfg.references:
                scen[s] = ScenarioResult.from_dict(got["scenarios"][s])
                timing["scenarios_s"][s] = scen[s].time_s
        for s in SCENARIOS:
            if s not in cfg.scenarios:
                continue
            got = load_partial(f"scenario_{s}")
            if got is not None and ("plan_solo_fraction" not in got
                                    or (s in ("planned", "greedy") and not got.get("sigma_calibration"))
                                    or (s == "none" and cfg.references and "own_view" not in got)):
                got = None  # a record of an older version: redo it
            if got is None:
                theta = None
                if s in ("planned", "greedy"):
                    theta = getattr(cfg, f"{s}_theta")
                    if cfg.budgeted_belief:
                        theta = None  # the budget sets the traffic: no θ
                    elif theta is None:
                        theta = calibration[s]["theta"]
                if bar is not None and hasattr(bar, "set_description"):
                    bar.set_description(f"{EXPERIMENT} {s}")
                measured = {} if s in ("planned", "greedy") else None
                reward, res, planner, tm = run_scenario(cfg, batch, s, theta, cfg.policy_seed(s), bar=bar,
                                                        measure=measured)
                got = dataclasses.asdict(scenario_result(cfg, s, theta, reward, res, planner, tm, batch))
                if measured:
                    got["sigma_calibration"] = measured["sigma_calibration"]
                got["plan_solo_fraction"] = plan_solo(planner, res.final.q, batch.weights).tolist()
                if s == "none" and cfg.references:
                    # the never-heard view is the same at every iteration: the final state's is the one
                    # every step planned with (tests/test_info_ablation.py checks it against the last step's)
                    t_ov = time.perf_counter()
                    got["own_view"] = own_view_measures(planner, res.final, res.final.q,
                                                        beam_width=cfg.reference_beam_width, max_depth=cfg.depth)
                    got["own_view"]["time_s"] = time.perf_counter() - t_ov
                save_partial(f"scenario_{s}", got)
                if log is not None:
                    sc = got.get("sigma_calibration") or {}
                    extra = "" if not sc else (f"; σ calibration z_std {fmt(sc.get('z_std'))} coverage "
                                               f"{fmt(sc.get('coverage_1sigma'))} n {sc.get('n')}")
                    log(f"{s}: final {got['reward_percent_mean'][-1]:.1f}% rate {100 * got['comm_rate']:.1f}% "
                        f"in {tm['run_s']:.0f} s{extra}")
            elif bar is not None:
                bar.update(cfg.iterations)
            got = dict(got)
            solo[s] = got.pop("plan_solo_fraction")
            if "own_view" in got:
                own_view[s] = got.pop("own_view")
            scen[s] = ScenarioResult.from_dict(got)
            timing["scenarios_s"][s] = scen[s].time_s
    finally:
        if owned and bar is not None:
            bar.close()
    for s in calibration:
        calibration[s]["evaluation_rate"] = scen[s].comm_rate
        calibration[s]["within_tolerance"] = abs(scen[s].comm_rate - cfg.target_rate) <= cfg.rate_tolerance
    t = time.perf_counter()
    overlap = reachable_overlap(worlds)
    if overlap.shape[0] != cfg.trials:  # paper protocol: every trial has the one world's overlaps
        overlap = overlap.expand(cfg.trials, -1, -1)
    timing["overlap_s"] = time.perf_counter() - t
    ref_solo = references.get("solo_fraction") if references else None
    claims = compute_claims(cfg, scen, overlap, solo=solo, reference_solo=ref_solo,
                            own_view=own_view.get("none"))
    if references:
        claims["references"] = {k: v for k, v in references.items() if k != "scenarios"}
    sc = timing["scenarios_s"].values()
    timing["breakdown_s"] = {
        "worlds": timing["worlds_s"],
        "calibration": sum(timing["calibration_s"].values()),
        "tree_search": sum(v["search_s"] for v in sc),
        "candidates_and_q_update": sum(v["select_update_s"] for v in sc),
        "comm_planner": sum(v["planner_s"] for v in sc),
        "scenario_runs": sum(v["run_s"] for v in sc),
        "references": sum(timing["scenarios_s"][s]["run_s"] for s in cfg.references),
    }
    timing["total_s"] = time.perf_counter() - t_start
    results = InfoGatheringResults(name, cfg, cfg.counts, cfg.count_iterations, scen, calibration,
                                   overlap.tolist(), claims, timing, environment_info(cfg))
    return results, worlds
