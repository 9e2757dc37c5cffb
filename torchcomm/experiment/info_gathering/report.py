"""The run folder's outputs (:func:`write_outputs`): ``results.md`` with the σ calibration table,
the figures, TensorBoard runs, and ``results.json`` last."""

from __future__ import annotations

from pathlib import Path

from torchcomm.experiment.outputs import write_run_outputs
from torchcomm.experiment import config as _config
from torchcomm.experiment import logging as _log
from torchcomm.experiment.info_gathering.claims import CALIBRATION_TARGETS
from torchcomm.experiment.info_gathering.config import EXPERIMENT, REFERENCES
from torchcomm.experiment.info_gathering.plots import plot_paths, plot_reward
from torchcomm.experiment.info_gathering.results import InfoGatheringResults
from torchcomm.staleness import plot_calibration

__all__ = ["write_outputs", "calibration_table", "fmt", "calibrations", "write_tensorboard", "strength_lines"]


def fmt(x, spec: str = ".3f") -> str:
    return "—" if x is None else format(x, spec)


def write_outputs(results: InfoGatheringResults, out, *, worlds=None, tensorboard: bool = True,
                  figures: bool = True) -> Path:
    """Write ``config.json``, ``results.json``, ``results.md``, ``reward.png``, ``paths.png``,
    ``requests_<scenario>.png``, ``calibration.png`` (σ calibration of planned / greedy) and
    TensorBoard runs ``tb/<scenario>/`` into ``out``."""
    cfg = results.config
    md = [f"# {results.run_name}", "", "Reward collected (% of total, mean ± std over "
          f"{cfg.trials} trials) after each count of robot-iterations.", "", results.table(), ""]
    strength = strength_lines(results)
    if strength:
        md += strength + [""]
    cal = calibrations(results)
    if cal:
        md += [f"Calibration of σ at the delivered replies (belief `{cfg.belief}`; targets: z_std in "
               f"{list(CALIBRATION_TARGETS['z_std'])}, coverage in {list(CALIBRATION_TARGETS['coverage_1sigma'])}).",
               "", calibration_table(results), ""]

    def make_figures() -> dict:
        nonlocal worlds
        figs = {"reward": plot_reward(results)}
        if worlds is None:
            from sims.info_world import make_world

            worlds = {cfg.example_trial: make_world(cfg.world, cfg.world_seed(cfg.example_trial))}
        figs["paths"] = plot_paths(results, worlds[cfg.example_trial])
        for s, r in results.scenarios.items():
            if s != "none" and s not in REFERENCES:
                figs[f"requests_{s}"] = _log.matrix_figure(r.request_rates, fmt="{:.2f}",
                                                           title=f"{s}: request rate (requester x replier)")
        if cal:
            figs["calibration"] = plot_calibration(
                cal, title=f"{results.run_name}: z = e / σ at delivered replies (belief {cfg.belief!r})")
        return figs

    tb = (lambda o, figs: write_tensorboard(results, o / "tb", figs)) if tensorboard else None
    return write_run_outputs(out, cfg, EXPERIMENT, results.run_name, results.to_dict(),
                             texts={"results.md": "\n".join(md)}, make_figures=make_figures, figures=figures,
                             tensorboard=tb)


def strength_lines(results: InfoGatheringResults) -> list:
    """Markdown lines: issue #8's ``none`` strength measures (empty when not measured): its plans
    ÷ the best solo path and ÷ the best path under its own never-heard view, each against the
    0.95 target, and the view's ceiling."""
    st = results.claims.get("strength", {})
    solo, own = st.get("none_solo_target"), st.get("none_own_view_target")
    if solo is None and own is None:
        return []
    parts = []
    if solo is not None:
        parts.append(f"none ÷ best solo path {fmt(solo['ratio'])} (target {solo['target']}: "
                     f"{'met' if solo['holds'] else 'not met'})")
    if own is not None:
        ceil = st.get("none_own_view_ceiling", {}).get("mean")
        bw = results.claims.get("none_own_view", {}).get("beam_width")
        parts.append(f"none ÷ best path under its own never-heard view {fmt(own['ratio'])} (target {own['target']}: "
                     f"{'met' if own['holds'] else 'not met'}; min {fmt(st['none_own_view_ratio']['min'])}; "
                     f"beam width {bw}); the view's ceiling (best own-view path as a solo path ÷ best solo "
                     f"path) {fmt(ceil)}")
    return ["Strength of `none` (per-robot plans, mean over robots and trials): " + "; ".join(parts) + "."]


def calibrations(results: InfoGatheringResults) -> dict:
    """``{scenario: sigma_calibration}`` of the scenarios that measured at least one reply."""
    return {s: r.sigma_calibration for s, r in results.scenarios.items()
            if getattr(r, "sigma_calibration", None) and r.sigma_calibration.get("n")}


def calibration_table(results: InfoGatheringResults, taus: int = 8) -> str:
    """Markdown: per measured scenario the calibration totals and ``z_std / coverage / n`` by τ."""
    cal = calibrations(results)
    head = ("| scenario | z_std | z_rms | coverage | share σ=0 | σ=0, e≠0 | n | first action ≠ greedy | "
            + " | ".join(f"τ={t}" for t in range(1, taus + 1)) + " |")
    lines = [head, "|" + "---|" * (8 + taus)]
    for s, c in cal.items():
        bt = {b["tau"]: b for b in c["by_tau"]}
        fa = (c.get("first_action") or {}).get("rate")
        cells = ["—" if t not in bt else f"{fmt(bt[t]['z_std'], '.2f')} / {fmt(bt[t]['coverage_1sigma'], '.2f')} / "
                 f"{bt[t]['n']}" for t in range(1, taus + 1)]
        lines.append(f"| {s} | {fmt(c['z_std'], '.2f')} | {fmt(c['z_rms'], '.2f')} | {fmt(c['coverage_1sigma'], '.2f')} | "
                     f"{fmt(c['share_sigma0'], '.3f')} | {fmt(c['share_sigma0_e_nonzero'], '.3f')} | {c['n']} | "
                     f"{'—' if fa is None else format(fa, '.2%')} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_tensorboard(results: InfoGatheringResults, logdir: Path, figs: dict) -> None:
    cfg = results.config
    R = cfg.robots
    hp = _config.to_dict(cfg)
    for s, r in results.scenarios.items():
        w = _log.open_writer(logdir / s)
        try:
            for n, (m, sd) in enumerate(zip(r.reward_percent_curve_mean, r.reward_percent_curve_std)):
                w.add_scalar("reward/percent", m, R * (n + 1))
                w.add_scalar("reward/percent_std", sd, R * (n + 1))
                if r.comm_rate is not None:  # step = robot-iterations; perfect channel: delivered = requested
                    w.add_scalar("comm/rate", r.requests_per_iteration[n] / (R * (R - 1)), R * (n + 1))
            for i in range(R):
                for j in range(R):
                    if i != j and r.comm_rate is not None:
                        w.add_scalar(f"comm/requests/{i}_{j}", r.request_rates[i][j], 0)
            for k, v in r.time_s.items():
                w.add_scalar(f"time/{k}", v, 0)
            sc = getattr(r, "sigma_calibration", None)
            if sc and sc.get("n"):  # step 0: the totals; step tau: the staleness bins
                for k in ("z_std", "z_rms", "z_mean", "coverage_1sigma", "share_sigma0", "share_sigma0_e_nonzero"):
                    if sc.get(k) is not None:
                        w.add_scalar(f"calibration/{k}", sc[k], 0)
                w.add_scalar("calibration/n", sc["n"], 0)
                for b in sc["by_tau"]:
                    for k in ("z_std", "coverage_1sigma"):
                        if b.get(k) is not None:
                            w.add_scalar(f"calibration/{k}_by_tau", b[k], b["tau"])
                    w.add_scalar("calibration/n_by_tau", b["n"], b["tau"])
                fa = (sc.get("first_action") or {}).get("rate")
                if fa is not None:
                    w.add_scalar("calibration/first_action_differs_from_greedy", fa, 0)
            if f"requests_{s}" in figs:
                _log.log_figure(w, "requests/matrix", figs[f"requests_{s}"])
            if s == "none":  # issue #8's strength measures of the no-communication plans
                st = results.claims.get("strength", {})
                for key, tag in (("none_solo_ratio", "solo_ratio"), ("none_own_view_ratio", "own_view_ratio"),
                                 ("none_own_view_ceiling", "own_view_ceiling")):
                    if (st.get(key) or {}).get("mean") is not None:
                        w.add_scalar(f"strength/{tag}", st[key]["mean"], 0)
            metrics = {"reward/final_percent": r.reward_percent_mean[-1]}
            if r.comm_rate is not None:
                metrics["comm/rate_overall"] = r.comm_rate
            _log.log_hparams(w, {**hp, "policy": s, "theta": -1.0 if r.theta is None else r.theta,
                                 "run_name": results.run_name}, metrics)
        finally:
            w.close()
    if figs:
        w = _log.open_writer(logdir / "summary")
        try:
            for k in ("reward", "paths", "calibration"):
                if k in figs:
                    _log.log_figure(w, f"figures/{k}", figs[k])
        finally:
            w.close()
