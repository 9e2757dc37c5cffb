"""The module layout reads as the architecture (issue #10): read from the source with ``ast``.

* no sideways import between planners (``torchcomm.decmcts``, ``torchcomm.centralised``,
  ``torchcomm.budgeted``, ``torchcomm.staleness``): a planner reaches another planner's
  algorithm through :mod:`torchcomm.functional` only (e.g. Dec-MCTS's beam champion runs
  ``torchcomm.functional.centralised``, not the checked ``torchcomm.centralised.best_paths``);
* a planner's loop calls kernels, not the checked API it validated once (the staleness budget
  planner calls ``torchcomm.functional.budget.plan_budget``, not ``torchcomm.schedule.plan_budget``);
* the functional layer imports no checked module (only ``torchcomm._checks`` and itself);
* no module imports a ``_private`` name of another module (a package's ``__init__`` re-exports
  its own submodules' old private aliases, this session only).

Every import counts: module level, inside functions, under ``TYPE_CHECKING``, relative, and
``import a.b as M`` followed by ``M.name``. The collector is tested on sources that break each
rule, so the rules can fail.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

import torchcomm

PKG = Path(torchcomm.__file__).resolve().parent
#: the planners, as module prefixes (a package or a module)
PLANNERS = ("torchcomm.decmcts", "torchcomm.centralised", "torchcomm.budgeted", "torchcomm.staleness")


def module_name(path: Path) -> str:
    """Dotted name of a source file of the package (``torchcomm/a/__init__.py`` -> ``torchcomm.a``)."""
    parts = list(path.resolve().relative_to(PKG.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    """``name`` is a module or package of torchcomm (a file on disk)."""
    if not name.startswith("torchcomm"):
        return False
    p = PKG.parent.joinpath(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def imports(source: str, module: str, *, is_package: bool = False) -> list[tuple[int, str, str | None]]:
    """Every name ``source`` (the module ``module``) imports, as ``(line, source module, name)``.

    ``import a.b`` gives ``("a.b", None)``; ``from a import b`` gives ``("a", "b")``; a relative
    import is resolved against ``module`` (a package's ``__init__``: ``is_package``); an attribute
    ``M.x`` of a module alias ``M`` (``import a.b as M``, ``from a import b as M`` with ``a.b`` a
    module) gives ``("a.b", "x")``.
    """
    tree = ast.parse(source)
    out, alias = [], {}
    pkg = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                out.append((node.lineno, a.name, None))
                if a.asname:
                    alias[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)]
                src = ".".join(base + ([node.module] if node.module else []))
            else:
                src = node.module or ""
            for a in node.names:
                out.append((node.lineno, src, a.name))
                if is_module(f"{src}.{a.name}"):
                    alias[a.asname or a.name] = f"{src}.{a.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in alias:
            out.append((node.lineno, alias[node.value.id], node.attr))
    return sorted(set(out))


def fqn(src: str, name: str | None) -> str:
    return src if name is None else f"{src}.{name}"


def within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def files(prefix: str) -> list[Path]:
    """The source files of the module or package ``prefix``."""
    p = PKG.parent.joinpath(*prefix.split("."))
    return sorted(p.rglob("*.py")) if p.is_dir() else [p.with_suffix(".py")]


def imports_of(path: Path) -> list[tuple[int, str, str | None]]:
    return imports(path.read_text(), module_name(path), is_package=path.name == "__init__.py")


def planner_of(name: str) -> str | None:
    return next((p for p in PLANNERS if within(name, p)), None)


def sideways(path: Path) -> list[str]:
    """Imports of ``path`` (a planner's file) that reach into another planner."""
    own = planner_of(module_name(path))
    bad = []
    for line, src, name in imports_of(path):
        other = planner_of(fqn(src, name)) or planner_of(src)
        if other is not None and other != own:
            bad.append(f"{path.relative_to(PKG.parent)}:{line}: {fqn(src, name)}")
    return bad


#: known exceptions, each to be removed with its fix
ALLOWED_PRIVATE: dict[str, set[str]] = {}  # none left (torchcomm/mcts.py's old aliases are gone, issue #10)


def private_imports(path: Path) -> list[str]:
    """``_private`` names ``path`` imports from another torchcomm module (private *modules*, such
    as ``torchcomm._checks``, are allowed; so are a package ``__init__``'s re-exports of its own
    submodules' names)."""
    me = module_name(path)
    bad = []
    for line, src, name in imports_of(path):
        if name is None or not src.startswith("torchcomm") or not name.startswith("_") or name.startswith("__"):
            continue
        if src == me or is_module(f"{src}.{name}"):
            continue
        if path.name == "__init__.py" and within(src, me):
            continue
        if f"{src}.{name}" in ALLOWED_PRIVATE.get(str(path.relative_to(PKG.parent)), ()):
            continue
        bad.append(f"{path.relative_to(PKG.parent)}:{line}: {src}.{name}")
    return bad


# ----------------------------------------------------------------------------- the collector


def test_collector_sees_every_form_of_import():
    src = '''
from __future__ import annotations
import torchcomm.centralised as CE
from torchcomm import budgeted
from typing import TYPE_CHECKING
if TYPE_CHECKING:
    from torchcomm.staleness.planner import CalibratedPlanner
from ..centralised import best_paths
from . import planner

def f():
    from torchcomm.schedule import plan_budget
    import torchcomm.schedule as S
    return S.plan_budget, CE.prepare_beam, budgeted.make_budget_policy
'''
    got = {fqn(s, n) for _, s, n in imports(src, "torchcomm.decmcts.candidates")}
    for want in ("torchcomm.centralised", "torchcomm.budgeted", "torchcomm.staleness.planner.CalibratedPlanner",
                 "torchcomm.centralised.best_paths", "torchcomm.decmcts.planner", "torchcomm.schedule.plan_budget",
                 "torchcomm.centralised.prepare_beam", "torchcomm.budgeted.make_budget_policy"):
        assert want in got, want
    # a package's __init__: "from . import x" is its own submodule
    got = {fqn(s, n) for _, s, n in imports("from . import planner\nfrom .planner import _grow", "torchcomm.decmcts",
                                             is_package=True)}
    assert got == {"torchcomm.decmcts.planner", "torchcomm.decmcts.planner._grow"}


def test_the_rules_catch_what_they_forbid(tmp_path, monkeypatch):
    # the rules applied to sources that break them (written as if they were package files)
    cases = {
        "decmcts/candidates.py": ("    from torchcomm.centralised import best_paths\n", sideways),  # the old beam rule
        "staleness/budget.py": ("from torchcomm.budgeted import step_budgets\n", sideways),
        "centralised.py": ("import torchcomm.decmcts as D\nx = D.DecMCTS\n", sideways),
        "comm.py": ("from torchcomm.centralised import _check_graph\n", private_imports),
    }
    root = tmp_path / "torchcomm"
    monkeypatch.setattr(sys.modules[__name__], "PKG", root)
    for rel, (text, rule) in cases.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("def f():\n" + text if text.startswith("    ") else text)
        assert rule(p), rel
    (root / "centralised.py").write_text("from torchcomm.functional.centralised import beam_graph\n")
    assert sideways(root / "centralised.py") == []


# ----------------------------------------------------------------------------- the rules


def test_no_planner_imports_another_planner():
    bad = [b for prefix in PLANNERS for p in files(prefix) for b in sideways(p)]
    assert bad == []


def test_decmcts_reaches_the_beam_search_through_the_functional_layer():
    # the beam champion (candidates="beam") runs the unchecked kernels
    names = {fqn(s, n) for _, s, n in imports_of(PKG / "decmcts" / "candidates.py")}
    assert "torchcomm.functional.centralised" in names
    assert not any(within(n, "torchcomm.centralised") for n in names)


@pytest.mark.parametrize("planner", ["torchcomm.staleness", "torchcomm.budgeted"])
def test_budget_loops_call_the_functional_budget_planner(planner):
    # the staleness and budgeted planners plan every iteration: the kernel, not the checked dispatcher
    bad = [f"{p.name}:{line}" for p in files(planner) for line, s, n in imports_of(p)
           if n == "plan_budget" and not within(s, "torchcomm.functional")]
    assert bad == []
    names = {fqn(s, n) for p in files(planner) for _, s, n in imports_of(p)}
    assert "torchcomm.functional.budget.plan_budget" in names


def test_functional_layer_imports_no_checked_module():
    bad = [f"{p.relative_to(PKG.parent)}:{line}: {fqn(s, n)}" for p in files("torchcomm.functional")
           for line, s, n in imports_of(p)
           if s.startswith("torchcomm") and not (within(s, "torchcomm.functional") or s == "torchcomm._checks"
                                                 or (s == "torchcomm" and n in ("functional", "_checks")))]
    assert bad == []


@pytest.mark.parametrize("sub", ["", "functional", "decmcts", "staleness", "experiment"])
def test_no_module_imports_a_private_name_of_another(sub):
    root = PKG / sub if sub else PKG
    paths = sorted(root.rglob("*.py")) if sub else sorted(PKG.glob("*.py"))
    bad = [b for p in paths for b in private_imports(p)]
    assert bad == []


def test_staleness_planner_calls_no_checked_schedule_api():
    # CalibratedPlanner plans every iteration: theta is checked at its construction, sigma is its own
    bad = [f"{p.name}:{line}: {fqn(s, n)}" for p in files("torchcomm.staleness") for line, s, n in imports_of(p)
           if within(s, "torchcomm.schedule") or fqn(s, n).startswith("torchcomm.schedule")]
    assert bad == []
