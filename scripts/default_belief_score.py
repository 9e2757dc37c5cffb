"""Issue #9 deliver 4: pick the information-gathering default belief by the rule of ``docs/default_belief.md``.

Candidates are the beliefs whose :data:`~torchcomm.staleness.CALIBRATED_VARIANTS` row has no
first-contact rule (``unheard_sigma`` unset, and not a ``*first_contact*`` / particles row, whose
rule the experiment adds) and no never-heard floor (``unheard_floor`` unset). A belief's score is
``planned - random`` at the last reported count (400 robot-iterations), paired per trial, averaged
over the two protocols::

    score = (d_paper + d_worlds) / 2,  SE = sqrt(SE_paper^2 + SE_worlds^2) / 2

(the protocols' trials are independent). The pick is the candidate of largest score, except that
among the candidates within one SE of it — the SE of the paired difference ``planned_A -
planned_B``, averaged over the protocols the same way — the simplest is taken (fewest keyword
arguments in its row; ties: the larger score). Non-candidates (today's ``particles``, the rule
``calibrated_budget_first_contact``) are reported beside, never picked.

Every run of one protocol must have ``random`` identical per trial (paired), else the script
stops.

Usage::

    .venv/bin/python scripts/default_belief_score.py \\
        --paper runs/h30/paper_calibrated_budget_stale_first runs/h27/paper_default ... \\
        --worlds runs/h35/worlds100_calibrated_budget_stale_first runs/h31/worlds100_particles ...
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

#: the beliefs whose first-contact rule is the experiment's (not a keyword of their row)
RULE_BELIEFS = ("particles", "gaussian", "calibrated_first_contact")


def mean_se(xs) -> tuple:
    """``(mean, standard error)`` of a list.

    >>> mean_se([1.0, 2.0, 3.0])
    (2.0, 0.5773502691896257)
    """
    n = len(xs)
    m = sum(xs) / n
    return m, (math.sqrt(sum((x - m) ** 2 for x in xs) / (n - 1) / n) if n > 1 else float("nan"))


def is_candidate(belief: str, variants: dict) -> bool:
    """Whether ``belief`` uses no first-contact rule and no never-heard floor.

    >>> v = {"a": dict(budget_share=0.2), "b": dict(unheard_sigma=1.0), "c": dict(unheard_floor=0.5)}
    >>> [is_candidate(b, v) for b in ("a", "b", "c", "particles")]
    [True, False, False, False]
    """
    if belief in RULE_BELIEFS or belief not in variants:
        return False
    row = variants[belief]
    return row.get("unheard_sigma") is None and row.get("unheard_floor") is None


def combine(per_protocol) -> tuple:
    """``(mean, SE)`` averaged over protocols from ``[(mean, SE), ...]``.

    >>> combine([(1.0, 0.3), (3.0, 0.4)])
    (2.0, 0.25)
    """
    k = len(per_protocol)
    return (sum(m for m, _ in per_protocol) / k, math.sqrt(sum(s * s for _, s in per_protocol)) / k)


def pick(scores: dict, pair_se, simplicity: dict):
    """The chosen belief: the largest score, or the simplest within one paired SE of it.

    Args:
        scores: ``{belief: (mean, SE)}`` of the candidates.
        pair_se: ``pair_se(a, b) -> (mean, SE)`` of ``planned_a - planned_b`` over the protocols.
        simplicity: ``{belief: number of keyword arguments}`` (smaller is simpler).

    >>> s = {"x": (1.0, 0.3), "y": (0.9, 0.3), "z": (0.0, 0.3)}
    >>> pick(s, lambda a, b: (s[a][0] - s[b][0], 0.2), {"x": 9, "y": 8, "z": 1})
    ('y', 'x', ['x', 'y'])
    """
    best = max(scores, key=lambda b: scores[b][0])
    close = [b for b in scores if b == best or abs(pair_se(best, b)[0]) <= pair_se(best, b)[1]]
    chosen = min(close, key=lambda b: (simplicity[b], -scores[b][0]))
    return chosen, best, sorted(close, key=lambda b: -scores[b][0])


def load(folder) -> dict:
    p = Path(folder)
    return json.loads((p / "results.json" if p.is_dir() else p).read_text())


def by_trial(r, scenario, count_index=-1) -> list:
    return r["scenarios"][scenario]["reward_percent_by_trial"][count_index]


def main(argv=None) -> int:
    from torchcomm.staleness import CALIBRATED_VARIANTS

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--paper", nargs="+", required=True, help="paper-protocol run folders")
    ap.add_argument("--worlds", nargs="+", required=True, help="worlds-protocol run folders")
    a = ap.parse_args(argv)
    runs = {}
    for proto, folders in (("paper", a.paper), ("worlds", a.worlds)):
        rs = {}
        for f in folders:
            r = load(f)
            b = r["config"]["belief"]
            if b in rs:
                raise SystemExit(f"two {proto} runs of belief {b}: {f}")
            rs[b] = (f, r)
        ref = None
        for b, (f, r) in rs.items():
            rand = r["scenarios"]["random"]["reward_percent_by_trial"]
            if ref is None:
                ref = (f, rand)
            elif rand != ref[1]:
                raise SystemExit(f"{proto}: random differs per trial between {ref[0]} and {f}: not paired")
        runs[proto] = rs
    beliefs = [b for b in runs["paper"] if b in runs["worlds"]]
    missing = sorted(set(runs["paper"]) ^ set(runs["worlds"]))

    def diff(b, other=None):
        out = []
        for proto in ("paper", "worlds"):
            r = runs[proto][b][1]
            base = by_trial(runs[proto][other][1], "planned") if other else by_trial(r, "random")
            out.append(mean_se([p - q for p, q in zip(by_trial(r, "planned"), base)]))
        return out

    scores = {b: combine(diff(b)) for b in beliefs}
    counts = runs["paper"][beliefs[0]][1]["counts"] if beliefs else []
    cand = [b for b in beliefs if is_candidate(b, CALIBRATED_VARIANTS)]
    print("| belief | candidate | keywords | paper: planned − random @400 | worlds: planned − random @400 | "
          "mean of the two |")
    print("|---|---|---|---|---|---|")
    for b in sorted(beliefs, key=lambda b: -scores[b][0]):
        (mp, sp), (mw, sw) = diff(b)
        kw = len(CALIBRATED_VARIANTS.get(b, {})) if b in CALIBRATED_VARIANTS else "—"
        print(f"| `{b}` | {'yes' if b in cand else 'no'} | {kw} | {mp:+.2f} ± {sp:.2f} | {mw:+.2f} ± {sw:.2f} | "
              f"**{scores[b][0]:+.2f} ± {scores[b][1]:.2f}** |")
    if missing:
        print(f"\nnot on both protocols (not scored): {', '.join(missing)}")
    if not cand:
        print("\nno candidate on both protocols")
        return 1

    def pair(x, y):
        return combine(diff(x, y))

    chosen, best, close = pick({b: scores[b] for b in cand}, pair, {b: len(CALIBRATED_VARIANTS[b]) for b in cand})
    print(f"\nlargest score: `{best}`; within one paired SE of it: {', '.join(f'`{b}`' for b in close)}; "
          f"**chosen: `{chosen}`**\n")
    print("| planned − planned (paired), mean over the protocols | paper @400 | worlds @400 | mean |")
    print("|---|---|---|---|")
    for b in sorted(beliefs, key=lambda b: -scores[b][0]):
        if b == chosen:
            continue
        (mp, sp), (mw, sw) = diff(chosen, b)
        m, s = combine([(mp, sp), (mw, sw)])
        print(f"| `{chosen}` − `{b}` | {mp:+.2f} ± {sp:.2f} | {mw:+.2f} ± {sw:.2f} | {m:+.2f} ± {s:.2f} |")
    print("\nplanned − random at every reported count from 100 (paired, points, mean ± SE):")
    print("\n| belief | protocol | " + " | ".join(f"@{c}" for c in counts if c >= 100) + " |")
    print("|---|---|" + "---|" * sum(c >= 100 for c in counts))
    for b in sorted(beliefs, key=lambda b: -scores[b][0]):
        for proto in ("paper", "worlds"):
            r = runs[proto][b][1]
            cells = []
            for i, c in enumerate(r["counts"]):
                if c >= 100:
                    m, s = mean_se([p - q for p, q in zip(by_trial(r, "planned", i), by_trial(r, "random", i))])
                    cells.append(f"{m:+.2f} ± {s:.2f}")
            print(f"| `{b}` | {proto} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
