"""Mission, planner and sensing code cannot reach truth (docs/conventions.md: truth reaches only the evaluator
and the oracle sensor, through ``simulator.truth(...)``, never through a Frame).

Checked two ways over every module of ``landsite.mission`` and ``landsite.sensing`` as they exist:
statically (no import of the truth modules or of the evaluator, no ``.truth(...)`` call, no read of a
verdict or of the prior map's staleness: ``.safe``, ``.failed``, ``.stale_share``, ``.touchdown_truth``
...) and at run time (importing them does not load the truth modules, even indirectly). The sensing
pipeline gets P from its segmenter only.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import landsite

SRC = Path(landsite.__file__).parent
GUARDED = ("mission", "sensing")
TRUTH_MODULES = ("landsite.world.truth", "landsite.world.city", "landsite.world.render",
                 "landsite.app", "landsite.experiments")
#: Attributes that carry truth (verdicts at touchdown, staleness of the prior map): never read here.
TRUTH_ATTRS = frozenset({"safe", "failed", "surface_label", "majority_label", "stale_share", "n_stale",
                         "n_pavement", "touchdown_truth", "cells_truth", "square_truth", "seen_ground"})


def _modules() -> list[Path]:
    return sorted(p for pkg in GUARDED for p in (SRC / pkg).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = path.relative_to(SRC.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imported(tree: ast.AST, module: str) -> list[str]:
    """Absolute names of everything ``module``'s source imports (relative imports resolved)."""
    package = module.rsplit(".", 1)[0]
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            names += [base] + [f"{base}.{a.name}" for a in node.names]
    return names


def _forbidden(name: str) -> bool:
    return any(name == t or name.startswith(t + ".") for t in TRUTH_MODULES)


def _truth_reads(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, name) of every ``x.<truth attribute>`` and every ``getattr(x, "<truth attribute>")``."""
    out = [(node.lineno, node.attr) for node in ast.walk(tree)
           if isinstance(node, ast.Attribute) and node.attr in TRUTH_ATTRS]
    out += [(node.lineno, node.args[1].value) for node in ast.walk(tree)
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "hasattr") and len(node.args) >= 2
            and isinstance(node.args[1], ast.Constant) and node.args[1].value in TRUTH_ATTRS]
    return sorted(out)


def test_there_are_modules_to_guard():
    names = {_module_name(p) for p in _modules()}
    assert {"landsite.sensing.trials", "landsite.sensing.ledger", "landsite.sensing.pipeline"} <= names


@pytest.mark.parametrize("path", _modules(), ids=lambda p: _module_name(p))
def test_no_truth_import_and_no_truth_call(path: Path):
    module = _module_name(path)
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    bad = [n for n in _imported(tree, module) if _forbidden(n)]
    assert not bad, f"{module} imports truth: {bad}"
    calls = [node.lineno for node in ast.walk(tree)
             if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
             and node.func.attr == "truth"]
    assert not calls, f"{module} calls .truth(...) on line(s) {calls}"
    reads = _truth_reads(tree)
    assert not reads, f"{module} reads truth (line, attribute): {reads}"


def test_importing_them_loads_no_truth_module():
    names = [_module_name(p) for p in _modules()]
    code = ("import importlib, sys\n"
            f"for n in {names!r}:\n"
            "    importlib.import_module(n)\n"
            f"bad = sorted(m for m in sys.modules if m in {TRUTH_MODULES!r})\n"
            "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "", f"importing mission/sensing loads {out.stdout.strip()}"


def test_the_pipeline_gets_p_only_from_its_segmenter():
    tree = ast.parse((SRC / "sensing" / "pipeline.py").read_text(encoding="utf-8"))
    attrs = {node.attr for node in ast.walk(tree) if isinstance(node, ast.Attribute)}
    names = {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}
    assert not {a for a in attrs | names if "truth" in a.lower()}
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)
             and isinstance(node.func, ast.Attribute) and node.func.attr == "segment"]
    assert len(calls) == 1 and ast.unparse(calls[0].func) == "self.segmenter.segment"


def test_the_checks_can_fail(tmp_path):
    # a module that does what is forbidden is caught by both static checks
    src = "from landsite.world import truth\nfrom ..world.render import Renderer\nx = sim.truth(frame)\n"
    tree = ast.parse(src)
    names = _imported(tree, "landsite.mission.bad")
    assert "landsite.world.truth" in names and "landsite.world.render.Renderer" in names
    assert any(isinstance(n, ast.Call) and getattr(n.func, "attr", "") == "truth" for n in ast.walk(tree))
    # reading a verdict or the prior's staleness is caught, however it is spelled
    leaky = ("ok = rep.safe\nwhy = rep.failed\ns = sim.prior_map().stale_share\n"
             "v = sim.touchdown_truth(rep)\nn = getattr(prior, 'n_stale')\n"
             "from landsite.app.verdict import evaluate_touchdown\n")
    tree = ast.parse(leaky)
    assert [a for _, a in _truth_reads(tree)] == ["safe", "failed", "stale_share", "touchdown_truth",
                                                  "n_stale"]
    assert any(_forbidden(n) for n in _imported(tree, "landsite.mission.bad"))
    # while the names of mission code's own things are not flagged
    assert not _truth_reads(ast.parse("ok = safe_viewpoints(h)\nrec['site_safe'] = None\n"))
