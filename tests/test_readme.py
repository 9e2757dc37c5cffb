"""The README's library example runs as written and behaves as its comments say."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_library_example_runs():
    text = README.read_text()
    block = re.search(r"## The library in one example\n\n```python\n(.*?)```", text, re.S).group(1)
    ns: dict = {}
    exec(compile(block.replace("print(", "(lambda *a: None)("), "README.md", "exec"), ns)
    res = ns["result"]
    assert 0.1 < res.comm_rate < 0.4  # "0.22 of all replies"
    assert 0.458 < float(res.utility[-1].mean()) < 0.473  # between none and all-to-all
