"""Reduced chain-game and budget runs whose numbers must not change when the experiment code
is reorganised (issue #10: "same config -> same numbers in results.json").

The numbers of each case were recorded with the code before the experiments became packages
(commit c386f4f) into ``tests/data/equality_<experiment>.json``; ``tests/test_chain_game.py``
and ``tests/test_budget_experiment.py`` rerun the cases and compare. Only the wall-time and
machine entries (``timing``, ``environment``, the kernel-gap seconds, the information-gathering
``time_s`` entries) and the information-gathering claims added since the recording
(:data:`ADDED_INFO_CLAIMS`, :data:`ADDED_INFO_STRENGTH`, by name) are left out.

The information-gathering cases (:func:`info_cases`: the default config reduced, paper and
worlds protocol, and two tiny ones) were recorded with the single module of commit 383b198
(:data:`INFO_COMMIT`) into ``tests/data/equality_info_gathering.json``, before it became a
package; ``tests/test_info_gathering.py`` reruns the tiny ones.

Re-record (only when a change of the numbers is intended, and say so in the commit):

    .venv/bin/python tests/experiment_equality.py record        # writes tests/data/equality_*.json
    .venv/bin/python tests/experiment_equality.py compare       # reruns and compares, exit 1 on a difference
    .venv/bin/python tests/experiment_equality.py side-by-side  # the old modules (git) vs the packages, now
    .venv/bin/python tests/experiment_equality.py compare info_gathering   # one experiment only
    .venv/bin/python tests/experiment_equality.py side-by-side-info        # the single info-gathering module (git) vs the package
    .venv/bin/python tests/experiment_equality.py seed-scheme fixture      # info fixture: additive seeds (13fee86) vs hashed
    .venv/bin/python tests/experiment_equality.py seed-scheme BEFORE/results.json AFTER/results.json NAME
    .venv/bin/python tests/experiment_equality.py seed-scheme-budget BEFORE/results.json AFTER/results.json NAME

**The seed scheme changed once, on purpose** (hashed sub-seeds, commit after 13fee86): the
information-gathering fixture was re-recorded then (its configs unchanged; the comparison of
the old and new numbers is ``seed-scheme fixture`` and ``docs/seed_scheme_comparison.md``).
The chain-game and budget fixtures did not move (their streams were hashed already; the
budget's Dec-MCTS worlds, which were not, have no fixture).

**The information-gathering default moved once more, on purpose** (session 16: ``reinit`` is
``"carry_keep"``, commit 18c6cf8): the fixture was re-recorded; the one before it is kept as
``tests/data/equality_info_gathering_carry.json``, which ``--set reinit=carry`` reproduces
(``tests/test_info_gathering.py``) and which ``seed-scheme fixture`` compares.

**And once more, the default belief** (session 17, issue #9 deliver 4: ``belief`` is
``"calibrated_budget_stale_first_learned"``, chosen by measurement in ``docs/default_belief.md``;
the first-contact rule stays only as an ablation): the fixture was re-recorded; the one before it is kept
byte-identical as ``tests/data/equality_info_gathering_particles.json``, which ``--set
belief=particles`` reproduces (``tests/test_info_gathering.py``); the ``_carry`` fixture is
reproduced by ``--set reinit=carry --set belief=particles``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
VOLATILE = ("timing", "environment")
#: information-gathering ``claims`` entries added after the fixture was recorded (new measures,
#: every recorded number unchanged): left out of the comparison by name (``claims`` and
#: ``claims/strength``), so that any other key that appears or disappears is still flagged.
#: Session 15: ``none``'s plans against the best path under its own never-heard view.
ADDED_INFO_CLAIMS = ("none_own_view",)
ADDED_INFO_STRENGTH = ("none_own_view_ratio", "none_own_view_target", "none_plan_over_own_view_best",
                       "none_own_view_ceiling")


def chain_cases() -> dict:
    from torchcomm.experiment.chain_game import ChainGameConfig

    return {
        "plain": ChainGameConfig(trials=6, iterations=15, thetas=(0.0, 1e-3, 1e-2)),
        "calibration": ChainGameConfig(trials=6, iterations=15, thetas=(0.0, 1e-3, 1e-2), calibration=True),
        "calibrated": ChainGameConfig(trials=4, iterations=10, thetas=(1e-3,), references=("none",), calibrated=True),
    }


def budget_cases() -> dict:
    from torchcomm.experiment.budget import BudgetConfig, ChainBudgetConfig, GapConfig

    return {
        "chain": BudgetConfig(experiments=("chain",), budgets=(0.5, 1.0),
                              chain=ChainBudgetConfig(trials=4, iterations=8, channels=("perfect", "broadcast-contention"),
                                                      theta_grid=(1e-4, 1e-3, 1e-2), calibration_trials=2),
                              gap=GapConfig(sizes=((3, 2), (4, 3)), tables=6, dual_iterations=5)),
    }


def info_cases() -> dict:
    """Reduced runs of the default information-gathering config (every scenario and reference,
    the default paper world, θ calibrated): the paper protocol and the worlds protocol."""
    from torchcomm.experiment.info_gathering import TINY_WORLD, InfoGatheringConfig

    small = dict(trials=2, robot_iterations=48, report_every=24, calibration_trials=2, calibration_rounds=1,
                 reference_beam_width=64, reference_check=False)
    tiny = dict(world=TINY_WORLD, trials=2, robot_iterations=12, report_every=6, sims_per_iteration=4,
                calibration_trials=2, calibration_grid=3, calibration_rounds=1, reference_beam_width=32)
    return {
        "paper": InfoGatheringConfig(**small),
        "worlds": InfoGatheringConfig(protocol="worlds", **small),
        # small enough for the test suite: the reference check, and the calibrated belief's prior
        "tiny": InfoGatheringConfig(**tiny),
        "tiny_calibrated_worlds": InfoGatheringConfig(protocol="worlds", belief="calibrated", **tiny),
    }


def budget_info_case():
    """A tiny Dec-MCTS budget run: compared old code vs new code side by side only (its numbers
    follow torchcomm.decmcts, which other work changes, so no recorded fixture)."""
    from torchcomm.experiment.budget import BudgetConfig, ChainBudgetConfig, GapConfig, InfoBudgetConfig
    from torchcomm.experiment.info_gathering import TINY_WORLD

    return BudgetConfig(budgets=(0.5, 1.0), gap=GapConfig(sizes=((3, 2),), tables=4, dual_iterations=5),
                        chain=ChainBudgetConfig(trials=3, iterations=5, channels=("perfect",), theta_grid=(1e-3, 1e-1),
                                                calibration_trials=2, references=("none",)),
                        info=InfoBudgetConfig(world=TINY_WORLD, trials=2, iterations=3, sims_per_iteration=3, horizon=2,
                                              channels=("contention",), capacity=2.0, theta_grid=(1e-4, 1e-2),
                                              calibration_trials=1, references=(), dual_iterations=3))


def old_module(commit: str, path: str, name: str):
    """The module ``path`` as it was at ``commit`` (imported under ``name``, beside today's code)."""
    import importlib.util
    import subprocess
    import tempfile

    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "show", f"{commit}:{path}"], cwd=root, capture_output=True, text=True, check=True).stdout
    f = Path(tempfile.mkdtemp(prefix="old_code_")) / f"{name}.py"
    f.write_text(src)
    spec = importlib.util.spec_from_file_location(name, f)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses resolve their annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


def side_by_side(commit: str = "c386f4f") -> list:
    """Run every case with the single-module experiments of ``commit`` and with today's
    packages, now, on the same library code: ``[(case, identical)]``."""
    import torch

    from torchcomm.experiment import config as C
    from torchcomm.experiment.budget import run_budget
    from torchcomm.experiment.chain_game import run_chain_game

    torch.set_num_threads(1)
    old_cg = old_module(commit, "torchcomm/experiment/chain_game.py", "old_chain_game")
    old_bu = old_module(commit, "torchcomm/experiment/budget.py", "old_budget")
    out = []
    cases = [("chain_game", k, c) for k, c in chain_cases().items()]
    cases += [("budget", k, c) for k, c in budget_cases().items()] + [("budget", "info", budget_info_case())]
    for experiment, name, cfg in cases:
        rn = f"equality_{experiment}_{name}"
        if experiment == "chain_game":
            new = run_chain_game(cfg, progress=False, run_name=rn).to_dict()
            old = old_cg.run_chain_game(C.from_dict(old_cg.ChainGameConfig, C.identity_dict(cfg)), progress=False,
                                        run_name=rn).to_dict()
        else:
            new = run_budget(cfg, progress=False, run_name=rn).to_dict()
            old = old_bu.run_budget(C.from_dict(old_bu.BudgetConfig, C.identity_dict(cfg)), progress=False,
                                    run_name=rn).to_dict()
        out.append((f"{experiment}/{name}", without_sums(numbers(new)) == numbers(old)))
    return out


#: the last commit with the information-gathering experiment as one module (before the package)
INFO_COMMIT = "383b198"


def info_side_by_side(commit: str = INFO_COMMIT, names=None) -> list:
    """Run the information-gathering cases with the single module of ``commit`` and with
    today's package, now, on the same library code: ``[(case, identical)]``."""
    import torch

    from torchcomm.experiment import config as C
    from torchcomm.experiment.info_gathering import run_info_gathering

    torch.set_num_threads(1)
    old = old_module(commit, "torchcomm/experiment/info_gathering.py", "old_info_gathering")
    out = []
    for name, cfg in info_cases().items():
        if names and name not in names:
            continue
        rn = f"equality_info_gathering_{name}"
        new = numbers(run_info_gathering(cfg, progress=False, run_name=rn).to_dict())
        was = numbers(old.run_info_gathering(C.from_dict(old.InfoGatheringConfig, C.identity_dict(cfg)), progress=False,
                                             run_name=rn).to_dict())
        out.append((f"info_gathering/{name}", new == was))
    return out


def _config_class(experiment):
    if experiment == "chain_game":
        from torchcomm.experiment.chain_game import ChainGameConfig as cls
    elif experiment == "info_gathering":
        from torchcomm.experiment.info_gathering import InfoGatheringConfig as cls
    elif experiment == "budget":
        from torchcomm.experiment.budget import BudgetConfig as cls
    else:
        return None
    return cls


def numbers(d: dict) -> dict:
    """A results dict without its wall-time and machine entries; its ``config`` as the config's
    identity (fields added since the recording, at their defaults, left out:
    :func:`torchcomm.experiment.config.added_field`)."""
    out = {k: v for k, v in d.items() if k not in VOLATILE}
    cls = _config_class(out.get("experiment"))
    if cls is not None and isinstance(out.get("config"), dict):
        from torchcomm.experiment.config import stored_identity

        out["config"] = stored_identity(cls, json.loads(json.dumps(out["config"])))
    if "kernel_gap" in out:  # the budget's gap rows carry their own seconds
        out["kernel_gap"] = [{k: v for k, v in g.items() if k not in ("lagrangian_s", "exact_s")}
                             for g in out["kernel_gap"]]
    if out.get("experiment") == "info_gathering":  # wall times inside: scenarios, calibrations, references
        out = _without(out, "time_s")
        if isinstance(out.get("claims"), dict):  # measures added since the recording
            cl = {k: v for k, v in out["claims"].items() if k not in ADDED_INFO_CLAIMS}
            if isinstance(cl.get("strength"), dict):
                cl["strength"] = {k: v for k, v in cl["strength"].items() if k not in ADDED_INFO_STRENGTH}
            out["claims"] = cl
    return json.loads(json.dumps(out))


def _without(d, key: str):
    """``d`` with every entry ``key`` removed, at any depth."""
    if isinstance(d, dict):
        return {k: _without(v, key) for k, v in d.items() if k != key}
    if isinstance(d, list):
        return [_without(v, key) for v in d]
    return d


def without_sums(d: dict) -> dict:
    """``d`` without the summed calibration statistics (``"sums"``) that the chain game's
    ``sigma_calibration`` gained after the recording, so that sweeps merge it exactly; every
    number recorded before is still there, unchanged."""
    if isinstance(d, dict):
        return {k: without_sums(v) for k, v in d.items() if k != "sums"}
    if isinstance(d, list):
        return [without_sums(v) for v in d]
    return d


def without_new_config_defaults(got: dict, want: dict, cls) -> dict:
    """``got`` without the top-level config keys that ``want`` (the recording) lacks and that
    are at the config class's default — fields added after the recording (the chain game's
    ``calibrated_variant``), the rule of :func:`torchcomm.experiment.config.added_field`. Any
    other extra key, or an added key away from its default, is still a difference."""
    import dataclasses

    cfg, old = got.get("config"), want.get("config")
    if not isinstance(cfg, dict) or not isinstance(old, dict):
        return got
    defaults = {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}
    drop = {k for k in cfg.keys() - old.keys() if k in defaults and cfg[k] == defaults[k]}
    return {**got, "config": {k: v for k, v in cfg.items() if k not in drop}} if drop else got


def run_case(experiment: str, name: str, out=None) -> dict:
    """Run one case (single thread, fixed run name) and return its numbers."""
    import torch

    torch.set_num_threads(1)
    run_name = f"equality_{experiment}_{name}"
    if experiment == "chain_game":
        from torchcomm.experiment.chain_game import run_chain_game

        res = run_chain_game(chain_cases()[name], out=out, progress=False, run_name=run_name)
    elif experiment == "info_gathering":
        from torchcomm.experiment.info_gathering import run_info_gathering

        res = run_info_gathering(info_cases()[name], out=out, progress=False, run_name=run_name)
    else:
        from torchcomm.experiment.budget import run_budget

        res = run_budget(budget_cases()[name], out=out, progress=False, run_name=run_name)
    return numbers(res.to_dict())


def close(a, b, rel: float = 1e-12) -> list:
    """Where ``a`` and ``b`` differ: the same structure, keys, strings, ints and bools exactly,
    floats to ``rel`` (relative). Returns the differing paths (empty: equal).

    The recorded numbers must survive the reorganisation exactly (``side-by-side`` checks that:
    old and new experiment code, run now, are bit-identical); the kernels under them are
    changed by other work, which moves the last bits of σ-derived statistics (1e-15 relative
    seen) without changing a decision, so the fixture comparison allows float rounding.
    """
    out = []

    def walk(x, y, path):
        if isinstance(x, dict) and isinstance(y, dict):
            if set(x) != set(y):
                out.append(f"{path}: keys {sorted(set(x) ^ set(y))}")
            for k in set(x) & set(y):
                walk(x[k], y[k], f"{path}/{k}")
        elif isinstance(x, list) and isinstance(y, list):
            if len(x) != len(y):
                out.append(f"{path}: length {len(x)} != {len(y)}")
            for i, (u, v) in enumerate(zip(x, y)):
                walk(u, v, f"{path}[{i}]")
        elif isinstance(x, float) and isinstance(y, float) and type(x) is type(y):
            if not (x == y or abs(x - y) <= rel * max(abs(x), abs(y))):
                out.append(f"{path}: {x!r} != {y!r}")
        elif x != y or type(x) is not type(y):
            out.append(f"{path}: {x!r} != {y!r}")

    walk(a, b, "")
    return out


def recorded(experiment: str) -> dict:
    return json.loads((DATA / f"equality_{experiment}.json").read_text())


#: the last commit with the additive seeds (``seed + t``, ``seed + 1``, ``seed + 2 + k``, ...)
SEED_SCHEME_COMMIT = "13fee86"
#: paired differences compared by :func:`seed_scheme_comparison` (when both scenarios ran)
PAIRS = (("all-to-all", "planned"), ("planned", "random"), ("planned", "greedy"), ("greedy", "random"),
         ("random", "none"), ("planned", "none"), ("all-to-all", "random"))


def _mean_se(xs) -> tuple:
    n = len(xs)
    m = sum(xs) / n
    if n < 2:
        return m, float("nan")
    var = sum((x - m) ** 2 for x in xs) / (n - 1)
    return m, (var / n) ** 0.5


def _z(a: tuple, b: tuple) -> float:
    se = (a[1] ** 2 + b[1] ** 2) ** 0.5
    if se != se:  # nan: a single trial
        return float("nan")
    if se == 0:
        return 0.0 if a[0] == b[0] else float("inf")
    return (b[0] - a[0]) / se


def seed_scheme_comparison(before: dict, after: dict, name: str = "") -> tuple:
    """Compare an information-gathering result of the additive seeds (``before``) with the same
    config's result under the hashed sub-seeds (``after``): ``(markdown lines, summary dict)``.

    Checked: the configs' identities are equal (only the seeds changed, never a setting); every
    scenario's reward at every reported count, its communication rate, and the paired
    per-trial differences of :data:`PAIRS`, as ``after - before`` in units of the combined
    standard error (independent draws: ``z = (m_a - m_b) / sqrt(se_a² + se_b²)``). With
    different random numbers the two are independent samples of the same distribution, so
    about 5% of the |z| exceed 2 by chance; ``summary["over_2"]`` counts them.
    """
    nb, na = numbers(before), numbers(after)
    same_config = nb.get("config") == na.get("config")
    lines = [f"### {name or na.get('run_name', '')}", "",
             f"config identical (only the seed scheme differs): **{same_config}**", "",
             "| what | count | before mean ± SE | after mean ± SE | z (after − before) |", "|---|---|---|---|---|"]
    zs, zp = [], []
    sb, sa = nb["scenarios"], na["scenarios"]
    counts = na.get("counts") or []
    for s in [k for k in sa if k in sb]:
        rb, ra = sb[s].get("reward_percent_by_trial"), sa[s].get("reward_percent_by_trial")
        if not rb or not ra:
            continue
        for i, c in enumerate(counts):
            a, b = _mean_se(rb[i]), _mean_se(ra[i])
            z = _z(a, b)
            zs.append(z)
            if i in (0, len(counts) // 2, len(counts) - 1):
                lines.append(f"| {s} | {c} | {a[0]:.2f} ± {a[1]:.2f} | {b[0]:.2f} ± {b[1]:.2f} | {z:+.2f} |")
        if sb[s].get("comm_rate") is not None and sb[s].get("request_rates_by_trial"):
            def rate(d):
                return [sum(sum(r) for r in m) / (len(m) * (len(m) - 1)) for m in d["request_rates_by_trial"]]
            a, b = _mean_se(rate(sb[s])), _mean_se(rate(sa[s]))
            z = _z(a, b)
            zs.append(z)
            lines.append(f"| {s} request rate | — | {a[0]:.4f} ± {a[1]:.4f} | {b[0]:.4f} ± {b[1]:.4f} | {z:+.2f} |")
    for x, y in PAIRS:
        if not all(k in sb and k in sa and sb[k].get("reward_percent_by_trial") for k in (x, y)):
            continue
        for i, c in enumerate(counts):
            d_b = [u - v for u, v in zip(sb[x]["reward_percent_by_trial"][i], sb[y]["reward_percent_by_trial"][i])]
            d_a = [u - v for u, v in zip(sa[x]["reward_percent_by_trial"][i], sa[y]["reward_percent_by_trial"][i])]
            a, b = _mean_se(d_b), _mean_se(d_a)
            z = _z(a, b)
            zs.append(z)
            zp.append(z)
            if i in (0, len(counts) // 2, len(counts) - 1):
                lines.append(f"| {x} − {y} (paired) | {c} | {a[0]:+.2f} ± {a[1]:.2f} | {b[0]:+.2f} ± {b[1]:.2f} | {z:+.2f} |")
    finite = [z for z in zs if z == z]
    over = sum(abs(z) > 2 for z in finite)
    summary = {"config_identical": same_config, "comparisons": len(finite), "over_2": over,
               "max_abs_z": max((abs(z) for z in finite), default=float("nan"))}
    if nb.get("config", {}).get("protocol") == "paper":
        # the paper protocol's environment (paper_seed) is kept: its deterministic references
        # (beam searches on the one world) must be bit-identical
        refs = [k for k in ("centralised", "independent") if k in sb and k in sa]
        same = all(sb[k]["reward_percent_by_trial"] == sa[k]["reward_percent_by_trial"] for k in refs)
        summary["paper_references_identical"] = same
        lines += ["", f"paper protocol, the references on the kept environment ({', '.join(refs) or 'none run'}): "
                  f"**{'bit-identical' if same else 'DIFFERENT'}**"]
    trials = len(next((v["reward_percent_final_by_trial"] for v in sa.values()
                       if v.get("reward_percent_final_by_trial")), []))
    if trials < 10:
        lines += ["", f"({trials} trials: the standard errors of so few trials are not informative; the z "
                  "column is shown for completeness, the 50-trial reruns are the statistical comparison.)"]
    pf = [z for z in zp if z == z and abs(z) != float("inf")]
    summary.update(mean_z=sum(finite) / len(finite) if finite else float("nan"), paired_comparisons=len(pf),
                   paired_over_2=sum(abs(z) > 2 for z in pf), paired_mean_z=sum(pf) / len(pf) if pf else float("nan"))
    lines += ["", f"{len(finite)} comparisons (every count; the table shows the first, middle and last): "
              f"{over} with |z| > 2 (expected by chance: about {0.05 * len(finite):.1f}), max |z| "
              f"{summary['max_abs_z']:.2f}, mean z {summary['mean_z']:+.2f}; of them the paired differences "
              f"between scenarios: {summary['paired_over_2']} of {len(pf)} with |z| > 2, mean z "
              f"{summary['paired_mean_z']:+.2f}.", ""]
    return lines, summary


def budget_seed_scheme_comparison(before: dict, after: dict, name: str = "", env: str = "info") -> tuple:
    """:func:`seed_scheme_comparison` for the budget experiment's rows of ``env``: per (channel,
    policy, budget) the final utility and the AUC (means over trials), and the paired AUC
    difference to ``budgeted``, ``after - before`` in combined standard errors. θ of ``planned``
    is calibrated per run, so its rows compare two calibrations as well."""
    nb, na = numbers(before), numbers(after)
    same_config = nb.get("config") == na.get("config")

    def rows(d):
        return {(r["channel"], r["policy"], r["budget"]): r for r in d["rows"] if r["experiment"] == env}

    rb, ra = rows(nb), rows(na)
    lines = [f"### {name}", "", f"config identical (only the seed scheme differs): **{same_config}**", "",
             "| channel | policy | b | final before | final after | z | AUC before | AUC after | z | AUC − budgeted before "
             "| after | z |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    zs, zp = [], []
    for key in [k for k in ra if k in rb]:
        b, a = rb[key], ra[key]
        cells = []
        for what in ("utility_final", "utility_auc"):
            mb, ma = _mean_se(b[what]), _mean_se(a[what])
            z = _z(mb, ma)
            zs.append(z)
            cells += [f"{mb[0]:.2f} ± {mb[1]:.2f}", f"{ma[0]:.2f} ± {ma[1]:.2f}", f"{z:+.2f}"]
        base_b, base_a = rb.get((key[0], "budgeted", key[2])), ra.get((key[0], "budgeted", key[2]))
        if key[1] != "budgeted" and base_b and base_a and key[2] is not None:
            db = _mean_se([u - v for u, v in zip(b["utility_auc"], base_b["utility_auc"])])
            da = _mean_se([u - v for u, v in zip(a["utility_auc"], base_a["utility_auc"])])
            z = _z(db, da)
            zs.append(z)
            zp.append(z)
            cells += [f"{db[0]:+.2f} ± {db[1]:.2f}", f"{da[0]:+.2f} ± {da[1]:.2f}", f"{z:+.2f}"]
        else:
            cells += ["—", "—", "—"]
        lines.append(f"| {key[0]} | {key[1]} | {key[2] if key[2] is not None else '—'} | " + " | ".join(cells) + " |")
    finite = [z for z in zs if z == z and z not in (float("inf"), float("-inf"))]
    over = sum(abs(z) > 2 for z in finite)
    summary = {"config_identical": same_config, "comparisons": len(finite), "over_2": over,
               "max_abs_z": max((abs(z) for z in finite), default=float("nan"))}
    pf = [z for z in zp if z == z and abs(z) != float("inf")]
    summary.update(paired_comparisons=len(pf), paired_over_2=sum(abs(z) > 2 for z in pf),
                   paired_mean_z=sum(pf) / len(pf) if pf else float("nan"),
                   mean_z=sum(finite) / len(finite) if finite else float("nan"))
    lines += ["", f"{len(finite)} comparisons: {over} with |z| > 2 (expected by chance: about "
              f"{0.05 * len(finite):.1f}), max |z| {summary['max_abs_z']:.2f}, mean z {summary['mean_z']:+.2f} "
              "(every row of a run shares its worlds, so a world sample shifts all rows together); "
              f"the paired differences to budgeted (the worlds cancel): {summary['paired_over_2']} of "
              f"{len(pf)} with |z| > 2, mean z {summary['paired_mean_z']:+.2f}.", ""]
    return lines, summary


def _recorded_at(commit: str, experiment: str) -> dict:
    import subprocess

    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "show", f"{commit}:tests/data/equality_{experiment}.json"], cwd=root,
                         capture_output=True, text=True, check=True).stdout
    return json.loads(src)


def _main(argv) -> int:
    mode = argv[0] if argv else "compare"
    bad = 0
    if mode == "side-by-side-info":
        for case, same in info_side_by_side(names=argv[1:]):
            bad += not same
            print(f"{case}: {'identical' if same else 'DIFFERENT'} (old single-module code vs the package, now)")
        return 1 if bad else 0
    if mode == "seed-scheme-budget":
        # seed-scheme-budget BEFORE AFTER [NAME]: two budget results.json of one config
        lines, summary = budget_seed_scheme_comparison(json.loads(Path(argv[1]).read_text()),
                                                       json.loads(Path(argv[2]).read_text()),
                                                       argv[3] if len(argv) > 3 else argv[2])
        print("\n".join(lines))
        return 0 if summary["config_identical"] else 1
    if mode == "seed-scheme":
        # seed-scheme BEFORE AFTER [NAME]: two results.json of one config, additive vs hashed seeds;
        # seed-scheme-fixture: the info-gathering fixture of SEED_SCHEME_COMMIT vs today's file
        if argv[1:2] == ["fixture"]:
            # the hashed-seed fixture of that change is kept as equality_info_gathering_carry.json (the
            # reinit default moved to carry_keep afterwards, a second deliberate re-record)
            was = _recorded_at(SEED_SCHEME_COMMIT, "info_gathering")
            now = json.loads((DATA / "equality_info_gathering_carry.json").read_text())
            pairs = [(f"fixture {k}", was[k], now[k]) for k in sorted(now)]
        else:
            pairs = [(argv[3] if len(argv) > 3 else argv[2], json.loads(Path(argv[1]).read_text()),
                      json.loads(Path(argv[2]).read_text()))]
        for name, b, a in pairs:
            lines, summary = seed_scheme_comparison(b, a, name)
            print("\n".join(lines))
            bad += not summary["config_identical"] or not summary.get("paper_references_identical", True)
        return 1 if bad else 0
    if mode == "side-by-side":
        for case, same in side_by_side(*argv[1:]):
            bad += not same
            print(f"{case}: {'identical' if same else 'DIFFERENT'} (old single-module code vs the package, now)")
        return 1 if bad else 0
    only = argv[1:]  # optional experiment names
    for experiment, cases in (("chain_game", chain_cases), ("budget", budget_cases), ("info_gathering", info_cases)):
        if only and experiment not in only:
            continue
        cases = cases()
        got = {name: run_case(experiment, name) for name in cases}
        if mode == "record":
            DATA.mkdir(exist_ok=True)
            (DATA / f"equality_{experiment}.json").write_text(json.dumps(got, sort_keys=True) + "\n")
            print(f"recorded {experiment}: {sorted(got)}")
        else:
            want = recorded(experiment)
            for name in cases:
                # the chain game's calibration gained "sums" after its recording; the information
                # gathering's had them when it was recorded
                g = got[name] if experiment == "info_gathering" else without_sums(got[name])
                if experiment == "chain_game":
                    from torchcomm.experiment.chain_game import ChainGameConfig

                    g = without_new_config_defaults(g, want[name], ChainGameConfig)
                exact = g == want[name]
                diff = close(g, want[name])
                bad += bool(diff)
                print(f"{experiment}/{name}: {'identical' if exact else 'equal to 1e-12' if not diff else 'DIFFERENT'}"
                      + "".join(f"\n    {d}" for d in diff[:5]))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(_main(sys.argv[1:]))
