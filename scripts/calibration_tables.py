"""The report tables of ``docs/belief_calibration.md`` (helper of ``scripts/calibration_info.py``).

Reads run folders and prints markdown: :func:`markdown` (a ``calibration_info.py`` run),
:func:`ig_tables` (information-gathering runs, ``scripts/info_gathering.py --set belief=...``),
:func:`cg_tables` (chain-game runs), :func:`ig_figure` (one calibration figure of several runs),
:func:`claims_table` (the paper's claims side by side per belief, with the requester / replier
starvation statistics and the budget planners' own first-action record).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["fmt", "markdown", "ig_tables", "cg_tables", "ig_figure", "claims_table", "starvation", "versus_table"]

def fmt(x, form="{:.3f}"):
    """``form.format(x)``, or a dash for ``None``."""
    return "—" if x is None else form.format(x)


_f = fmt  # the name inside calibration_info.py before the split


def markdown(out: Path) -> str:
    """The tables of ``docs/belief_calibration.md`` from ``out/results.json``."""
    res = json.loads((out / "results.json").read_text())
    counts = res["counts"]
    show = sorted({min(1, len(counts) - 1), min(3, len(counts) - 1), len(counts) - 1})
    lines = ["| scenario | θ | comm rate | reward @ " + " / ".join(str(counts[i]) for i in show)
             + " | z_std | z_rms | coverage ±1σ | share σ=0 | σ=0, e≠0 | n | first actions ≠ greedy | "
             "rate: top-quartile overlap / zero overlap (n pairs), Spearman | requests 1st / 2nd half |",
             "|---" * 12 + "|"]
    for name, sc in res["scenarios"].items():
        c = sc.get("sigma_calibration") or {}
        rw = sc["reward_mean"]
        lines.append(
            f"| {name} | {_f(sc['theta'], '{:.3g}')} | {100 * sc['comm_rate']:.1f}% | "
            f"{' / '.join(f'{rw[i]:.2f}' for i in show)} | {_f(c.get('z_std'), '{:.2f}')} | {_f(c.get('z_rms'), '{:.2f}')} | "
            f"{_f(c.get('coverage_1sigma'), '{:.2f}')} | {_f(c.get('share_sigma0'), '{:.2f}')} | "
            f"{_f(c.get('share_sigma0_e_nonzero'), '{:.2f}')} | {c.get('n', '—')} | "
            f"{_f(sc['first_action_diff_rate'], '{:.2%}')} | {sc['request_rate_top_quartile_overlap']:.3f} / "
            f"{_f(sc['request_rate_zero_overlap'])} ({sc['n_zero_overlap_pairs']}), "
            f"{_f(sc['request_rate_overlap_spearman'], '{:.2f}')} | "
            f"{sc['requests_first_half']:.1f} / {sc['requests_second_half']:.1f} |")
    lines += ["", "Paired differences (percentage points of the total reward, mean ± SE over the evaluation worlds):", "",
              "| pair | " + " | ".join(str(c) for c in counts) + " |", "|---" * (len(counts) + 1) + "|"]
    for k, v in res["paired_differences"].items():
        lines.append(f"| {k} | " + " | ".join(f"{d['mean']:+.2f} ± {_f(d['se'], '{:.2f}')}" for d in v) + " |")
    lines += ["", "Calibration by staleness τ (z_std / coverage / n):", "",
              "| scenario | " + " | ".join(f"τ={t}" for t in range(1, 9)) + " |", "|---" * 9 + "|"]
    for name, sc in res["scenarios"].items():
        c = sc.get("sigma_calibration")
        if not c:
            continue
        bt = {b["tau"]: b for b in c["by_tau"]}
        cells = []
        for t in range(1, 9):
            b = bt.get(t)
            cells.append("—" if b is None else f"{_f(b['z_std'], '{:.2f}')} / {b['coverage_1sigma']:.2f} / {b['n']}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ig_tables(folders, random_from=None, greedy=True) -> str:
    """The claims and calibration tables of ``docs/belief_calibration.md`` from information-gathering
    run folders (``scripts/info_gathering.py --set belief=...``), one row per folder.

    ``random_from``: the folder whose ``random`` scenario every planned row is paired with (the
    random scenario reads the same seeds in every run, so it is the same whatever the belief);
    default: each folder's own.
    """
    import torch as _t

    def load(f):
        return json.loads((Path(f) / "results.json").read_text())

    ref = load(random_from) if random_from else None
    lines = []
    first = load(folders[0])
    counts = first["counts"]
    head = ("| belief | θ | comm rate | planned reward @ 400 | " + " | ".join(f"planned − random @ {c}" for c in counts)
            + " | planned − greedy @ 400 | first action ≠ greedy | asked: most isolated / mean | Spearman(overlap, rate) "
              "| requests 1st / 2nd half |")
    lines += [head, "|" + "---|" * (9 + len(counts))]
    cal_rows = []
    for f in folders:
        d = load(f)
        b = d["config"]["belief"]
        sc = d["scenarios"]
        if "planned" not in sc:
            continue
        p = sc["planned"]
        rnd = (ref or d)["scenarios"].get("random")
        cells = []
        for k in range(len(counts)):
            if rnd is None:
                cells.append("—")
                continue
            x = _t.tensor(p["reward_percent_by_trial"][k], dtype=_t.float64) - _t.tensor(
                rnd["reward_percent_by_trial"][k], dtype=_t.float64)
            cells.append(f"{float(x.mean()):+.2f} ± {float(x.std() / math.sqrt(x.numel())):.2f}")
        g = sc.get("greedy")
        if g is not None:
            x = _t.tensor(p["reward_percent_final_by_trial"], dtype=_t.float64) - _t.tensor(
                g["reward_percent_final_by_trial"], dtype=_t.float64)
            hg = f"{float(x.mean()):+.2f} ± {float(x.std() / math.sqrt(x.numel())):.2f}"
        else:
            hg = "—"
        c = p.get("sigma_calibration") or {}
        fa = (c.get("first_action") or {}).get("rate")
        ov = d["claims"].get("planned_overlap_vs_requests", {})
        early = d["claims"].get("planned_more_requests_early", {})
        sp = (ov.get("pair_corr") or {}).get("spearman")
        lines.append(
            f"| {b} | {_f(p['theta'], '{:.3g}')} | {100 * p['comm_rate']:.1f}% | {p['reward_percent_mean'][-1]:.2f} | "
            + " | ".join(cells) + f" | {hg} | {_f(fa, '{:.2%}')} | {_f(ov.get('asked_rate_most_isolated'))} / "
            f"{_f(ov.get('asked_rate_mean'))} | {_f(sp, '{:.2f}')} | "
            f"{_f(early.get('requests_per_iteration_first_half_excl_iteration0'), '{:.1f}')} / "
            f"{_f(early.get('requests_per_iteration_second_half'), '{:.1f}')} |")
        cal_rows.append((b, c))
    if ref is not None or "random" in first["scenarios"]:
        r = (ref or first)["scenarios"]["random"]
        lines.append(f"| random p = {(ref or first)['config']['random_p']} | — | {100 * r['comm_rate']:.1f}% | "
                     f"{r['reward_percent_mean'][-1]:.2f} |" + " |" * (len(counts) + 5))
    lines += ["", "| belief | z_std | z_rms | coverage ±1σ | share σ=0 | σ=0, e≠0 | n | τ=1 | τ=2 | τ=3 | τ=4 | τ=5–8 |",
              "|" + "---|" * 12]
    for b, c in cal_rows:
        if not c.get("n"):
            lines.append(f"| {b} | — | — | — | — | — | 0 |" + " |" * 5)
            continue
        bt = {x["tau"]: x for x in c["by_tau"]}
        cells = []
        for t in (1, 2, 3, 4):
            x = bt.get(t)
            cells.append("—" if x is None else f"{_f(x['z_std'], '{:.2f}')} / {x['coverage_1sigma']:.2f} / {x['n']}")
        late = [x for x in c["by_tau"] if 5 <= x["tau"] <= 8]
        n_late = sum(x["n"] for x in late)
        cov_late = sum(x["coverage_1sigma"] * x["n"] for x in late) / n_late if n_late else None
        cells.append("—" if not n_late else f"cov {cov_late:.2f} / {n_late}")
        lines.append(f"| {b} | {_f(c['z_std'], '{:.2f}')} | {_f(c['z_rms'], '{:.2f}')} | {_f(c['coverage_1sigma'], '{:.2f}')} | "
                     f"{_f(c['share_sigma0'], '{:.3f}')} | {_f(c['share_sigma0_e_nonzero'], '{:.3f}')} | {c['n']} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def cg_tables(folders, near: float = 0.2) -> str:
    """Chain-game rows (``scripts/chain_game.py --set calibration=true`` / ``calibrated=true``): per
    folder the θ with traffic nearest ``near``, its utility against ``random``, calibration, and
    the chain claims (non-neighbours never asked, ends asked more per neighbour, fewer requests
    late, the largest traffic cut keeping >= 99% of θ = 0's final utility)."""
    lines = ["| belief | θ (traffic ≈ 20%) | comm rate | E[g] final | AUC | random: E[g] final / AUC | z_std | coverage | n "
             "| non-neighbours asked | asked per neighbour: ends / middle | requests 1st / 2nd half | "
             "largest cut with ≥ 99% utility |", "|" + "---|" * 13]
    for f in folders:
        d = json.loads((Path(f) / "results.json").read_text())
        cfg = d["config"]
        label = Path(f).name.replace("chain_", "")
        rows = {r["name"]: r for r in d["results"]}
        planned = [r for r in d["results"] if r["policy"] == "planned"]
        rnd = next((r for r in d["results"] if r["policy"] == "random"), None)
        best = min(planned, key=lambda r: abs(r["comm_rate"] - near))
        cal = (d.get("sigma_calibration") or {}).get("rows", {}).get(best["name"], {})
        req = best["requests"]
        R = len(req)
        non = sum(req[i][j] for i in range(R) for j in range(R) if abs(i - j) > 1)
        # how often robot j is asked, per neighbour asking (requests are requester x replier)
        ends = [sum(req[i][j] for i in range(R) if abs(i - j) == 1) / (1 if j in (0, R - 1) else 2) for j in range(R)]
        e_mean = (ends[0] + ends[-1]) / 2
        m_mean = sum(ends[1:-1]) / max(1, R - 2)
        rpi = best["requests_per_iteration"]
        h = len(rpi) // 2
        base = next(r for r in planned if r["theta"] == 0)
        cut = None
        for r in planned:
            if r["utility_final"] >= 0.99 * base["utility_final"]:
                c = 1 - r["comm_rate"] / base["comm_rate"]
                cut = c if cut is None or c > cut else cut
        lines.append(
            f"| {label} | {best['theta']:.3g} | {100 * best['comm_rate']:.1f}% | {best['utility_final']:.3f} | "
            f"{best['utility_auc']:.3f} | {_f(rnd and rnd['utility_final'])} / {_f(rnd and rnd['utility_auc'])} | "
            f"{_f(cal.get('z_std'), '{:.2f}')} | {_f(cal.get('coverage_1sigma'), '{:.2f}')} | {cal.get('n', '—')} | "
            f"{non:.0f} | {e_mean:.1f} / {m_mean:.1f} | {sum(rpi[:h]):.1f} / {sum(rpi[h:]):.1f} | "
            f"{'—' if cut is None else format(cut, '.0%')} |")
    return "\n".join(lines)


def ig_figure(folders, out: Path, title: str) -> Path:
    """One calibration figure (z std and coverage by τ) of the planned scenario of every folder."""
    from torchcomm.staleness import plot_calibration

    summ = {}
    for f in folders:
        d = json.loads((Path(f) / "results.json").read_text())
        c = (d["scenarios"].get("planned") or {}).get("sigma_calibration")
        if c and c.get("n"):
            summ[d["config"]["belief"]] = c
    fig = plot_calibration(summ, title=title)
    fig.savefig(out)
    return out


def starvation(rates, overlap) -> dict:
    """Request-rate statistics of one scenario (``rates``, ``overlap``: ``[E][R][R]`` requester x replier).

    Returns ``{"starved_pairs"``: share of the off-diagonal pairs asked in < 1% of the iterations
    (rates averaged over the trials), ``"silent_requesters"``: robots whose requests to everyone
    are < 1%, ``"rate_isolated_pairs"`` / ``"rate_top_quartile_pairs"``: mean request rate of the
    pairs with reachable overlap in the bottom / top quartile, ``"n_isolated_pairs"`` (bottom quartile),
    ``"rate_most_isolated_requester"``: the request rate of the robot of least total overlap}``.
    """
    import torch

    r = torch.tensor(rates, dtype=torch.float64).mean(0)  # [R, R]
    ov = torch.tensor(overlap, dtype=torch.float64).mean(0)
    R = r.shape[-1]
    off = ~torch.eye(R, dtype=torch.bool)
    ro, oo = r[off], ov[off]
    zero, top = oo <= oo.quantile(0.25), oo >= oo.quantile(0.75)
    per_req = (r * off).sum(-1) / (R - 1)
    iso = int((ov * off).sum(-1).argmin())
    return {"starved_pairs": float((ro < 0.01).double().mean()), "silent_requesters": int((per_req < 0.01).sum()),
            "rate_isolated_pairs": float(ro[zero].mean()) if bool(zero.any()) else None,
            "n_isolated_pairs": int(zero.sum()), "rate_top_quartile_pairs": float(ro[top].mean()),
            "rate_most_isolated_requester": float(per_req[iso])}


def claims_table(folders, counts=(100, 200, 300, 400)) -> str:
    """The paper's claims per belief, one row per information-gathering run folder (each with its
    own ``random``, ``planned`` and ``greedy``; paired per trial within the folder).

    Columns: traffic of planned / random, planned − random at ``counts`` (mean ± SE over the
    trials), horizon − greedy at the last count, how often the first actions differ (a budget
    planner's own record — the one-step budget plan of the same table — else the experiment's
    θ-rule probe), requests of overlapping / isolated pairs, requests early / late, the
    starvation statistics of :func:`starvation`, and z_std / coverage of planned.
    """
    import torch

    def pm(a, b):
        x = torch.tensor(a, dtype=torch.float64) - torch.tensor(b, dtype=torch.float64)
        return f"{float(x.mean()):+.2f} ± {float(x.std() / math.sqrt(x.numel())):.2f}"

    head = ("| belief | traffic planned / random | " + " | ".join(f"planned − random @{c}" for c in counts)
            + " | horizon − greedy @" + str(counts[-1]) + " | first action ≠ greedy | asked: top-quartile overlap /"
            " bottom-quartile | most isolated robot asks / is asked | Spearman(overlap, rate) | requests 1st / 2nd half"
            " | pairs asked < 1% | z_std | coverage ±1σ |")
    lines = [head, "|" + "---|" * (11 + len(counts))]
    for f in folders:
        d = json.loads((Path(f) / "results.json").read_text())
        sc, cl = d["scenarios"], d["claims"]
        p, rnd, g = sc["planned"], sc.get("random"), sc.get("greedy")
        idx = [d["counts"].index(c) for c in counts]
        diffs = [pm(p["reward_percent_by_trial"][k], rnd["reward_percent_by_trial"][k]) if rnd else "—" for k in idx]
        hg = pm(p["reward_percent_final_by_trial"], g["reward_percent_final_by_trial"]) if g else "—"
        c = p.get("sigma_calibration") or {}
        fa = ((c.get("planner") or {}).get("budget_first_action") or c.get("first_action") or {}).get("rate")
        st = starvation(p["request_rates_by_trial"], d["overlap"])
        ov = cl.get("planned_overlap_vs_requests", {})
        early = cl.get("planned_more_requests_early", {})
        lines.append(
            f"| {d['config']['belief']} | {100 * p['comm_rate']:.1f}% / {100 * rnd['comm_rate']:.1f}% | "
            + " | ".join(diffs) + f" | {hg} | {fmt(fa, '{:.2%}')} | {fmt(st['rate_top_quartile_pairs'])} / "
            f"{fmt(st['rate_isolated_pairs'])} | {fmt(st['rate_most_isolated_requester'])} / "
            f"{fmt(ov.get('asked_rate_most_isolated'))} | {fmt((ov.get('pair_corr') or {}).get('spearman'), '{:.2f}')} | "
            f"{fmt(early.get('requests_per_iteration_first_half_excl_iteration0'), '{:.1f}')} / "
            f"{fmt(early.get('requests_per_iteration_second_half'), '{:.1f}')} | {st['starved_pairs']:.0%} | "
            f"{fmt(c.get('z_std'), '{:.2f}')} | {fmt(c.get('coverage_1sigma'), '{:.2f}')} |")
    return "\n".join(lines)


def versus_table(folders, base, counts=(100, 200, 300, 400)) -> str:
    """Planned of every folder minus planned of ``base``, paired per trial — only where both runs'
    ``random`` are identical per trial (the same seeds and code: the trials are the same draws)."""
    import torch

    b = json.loads((Path(base) / "results.json").read_text())
    lines = ["| planned − planned of " + b["config"]["belief"] + " | " + " | ".join(f"@{c}" for c in counts) + " |",
             "|" + "---|" * (1 + len(counts))]
    for f in folders:
        d = json.loads((Path(f) / "results.json").read_text())
        same = d["scenarios"]["random"]["reward_percent_by_trial"] == b["scenarios"]["random"]["reward_percent_by_trial"]
        cells = []
        for c in counts:
            k = d["counts"].index(c)
            if not same:
                cells.append("not paired")
                continue
            x = (torch.tensor(d["scenarios"]["planned"]["reward_percent_by_trial"][k], dtype=torch.float64)
                 - torch.tensor(b["scenarios"]["planned"]["reward_percent_by_trial"][k], dtype=torch.float64))
            cells.append(f"{float(x.mean()):+.2f} ± {float(x.std() / math.sqrt(x.numel())):.2f}")
        lines.append(f"| {d['config']['belief']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
