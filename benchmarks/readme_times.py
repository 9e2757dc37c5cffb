"""Time every README example marked ``⟨T:id⟩`` (or, once filled in, listed in ``IDS``) as written.

Each example runs as a user runs it: a fresh interpreter (imports included) in an empty
working folder (its ``runs/...`` land there), the scripts from this checkout, one torch
thread (``OMP_NUM_THREADS=1``; the scripts' ``--threads`` defaults to 1 as well). ``make demo``
is timed as the command it runs after setup (``python scripts/chain_game.py --out runs/demo``).
Wall time and the load average (1 min) before and after are written to
``benchmarks/results_readme.json`` and printed as a markdown table.

Usage:
    nice -n 10 .venv/bin/python benchmarks/readme_times.py                 # every marked example
    nice -n 10 .venv/bin/python benchmarks/readme_times.py chain_small sweep   # some of them
"""

from __future__ import annotations

import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
OUT = ROOT / "benchmarks" / "results_readme.json"
MARK = re.compile(r"⟨T:(\w+)⟩")


def examples(text: str) -> dict:
    """``{id: ("bash" | "python", code)}`` of the marked examples of the README text."""
    out = {}
    blocks = [(m.start(), m.end(), m.group(1), m.group(2)) for m in re.finditer(r"```(bash|python)\n(.*?)```", text, re.S)]
    for m in MARK.finditer(text):
        key, pos = m.group(1), m.start()
        inside = [b for b in blocks if b[0] <= pos < b[1]]
        if inside:
            _, _, lang, code = inside[0]
            if lang == "python":
                out[key] = ("python", code)
                continue
            lines = code.replace("\\\n", " ").splitlines()
            line = next(ln for ln in lines if f"⟨T:{key}⟩" in ln)
            out[key] = ("bash", line.split("#")[0].strip())
        else:  # a marker in the text after a python block: that block
            before = [b for b in blocks if b[1] <= pos and b[2] == "python"]
            out[key] = ("python", before[-1][3])
    return out


def _load() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def run(key: str, lang: str, code: str) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    with tempfile.TemporaryDirectory(prefix=f"readme_{key}_") as d:
        if lang == "python":
            (Path(d) / "example.py").write_text("import torch\ntorch.set_num_threads(1)\n" + code)
            cmd = [sys.executable, "example.py"]
        else:
            code = code.replace("make demo", "python scripts/chain_game.py --out runs/demo")
            cmd = code.replace("python scripts/", f"{sys.executable} {ROOT}/scripts/")
        l0, t0 = _load(), time.perf_counter()
        p = subprocess.run(cmd, shell=isinstance(cmd, str), cwd=d, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        return {"id": key, "lang": lang, "command": code if lang == "bash" else "(python block)", "wall_s": wall,
                "load_before": l0, "load_after": _load(), "returncode": p.returncode,
                "stderr_tail": p.stderr[-400:] if p.returncode else ""}


def main(argv) -> int:
    found = examples(README.read_text())
    keys = argv or list(found)
    old = json.loads(OUT.read_text()) if OUT.exists() else {}
    rows = old.get("rows", {})
    for k in keys:
        lang, code = found[k]
        r = run(k, lang, code)
        rows[k] = r
        print(f"| {k} | {r['wall_s']:.1f} s | load {r['load_before']:.2f} -> {r['load_after']:.2f} | rc {r['returncode']} |",
              flush=True)
        OUT.write_text(json.dumps({"machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                                               "python": platform.python_version()},
                                   "command": "nice -n 10 .venv/bin/python benchmarks/readme_times.py " + " ".join(argv),
                                   "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
