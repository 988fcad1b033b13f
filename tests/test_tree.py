"""The tree stays readable: no module over 700 lines, no function over 80 but those kept on purpose
(docs/architecture.md, "Size", says why each is kept)."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "landsite"
MODULE_LINES, FUNCTION_LINES = 700, 80
#: The functions allowed over FUNCTION_LINES: compiled kernels, argparse builders, fly_mission's docstring.
KEPT = {"world/raycast.py::cast_frame", "world/raycast.py::_trace", "segmentation/oracle.py::_degrade_kernel",
        "sensing/trials.py::_count_kernel", "cli/evaluation.py::_add_experiment", "cli/maps.py::_add_prior",
        "cli/maps.py::_add_capture", "cli/flying.py::_add_replay", "app/fly.py::fly_mission"}


def long_modules(root: Path) -> list[str]:
    return [f"{p.relative_to(root)} ({n} lines)" for p in sorted(root.rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > MODULE_LINES]


def long_functions(root: Path) -> dict[str, int]:
    out = {}
    for p in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > FUNCTION_LINES:
                    out[f"{p.relative_to(root).as_posix()}::{node.name}"] = n
    return out


def test_no_module_is_over_700_lines():
    assert long_modules(SRC) == []


def test_no_function_is_over_80_lines_but_those_kept():
    long = long_functions(SRC)
    assert set(long) <= KEPT, {k: v for k, v in long.items() if k not in KEPT}
    assert set(long) >= KEPT, f"no longer long, drop from KEPT: {sorted(KEPT - set(long))}"


def test_the_size_checks_can_fail(tmp_path):
    body = "\n".join(f"    x{n} = {n}" for n in range(FUNCTION_LINES))
    (tmp_path / "big.py").write_text("def big():\n" + body + "\n" + "\n" * MODULE_LINES)
    assert long_functions(tmp_path) == {"big.py::big": FUNCTION_LINES + 1}
    assert long_modules(tmp_path) == [f"big.py ({FUNCTION_LINES + 1 + MODULE_LINES} lines)"]
