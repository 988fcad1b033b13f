"""Import hygiene, in one place: what each part of landsite may import, checked in the source and in
a fresh interpreter."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import landsite

SRC = Path(landsite.__file__).parent


def landsite_imports(path: Path) -> set[str]:
    """Every ``landsite.*`` module a file imports, at module level or inside a function."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("landsite"))
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("landsite"):
            found.add(node.module)
    return found


def loaded_after(statement: str, blocked: tuple[str, ...] = ()) -> tuple[int, set[str], str]:
    """Run ``statement`` in a fresh interpreter with the modules ``blocked`` made unimportable;
    return its exit status, the modules it loaded and its stderr."""
    code = ("import sys\n"
            f"for name in {blocked!r}:\n"
            "    sys.modules[name] = None\n"
            f"{statement}\n"
            "print(','.join(sorted(sys.modules)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    return out.returncode, set(out.stdout.strip().split(",")), out.stderr


def test_config_imports_no_domain_module():
    # GIVEN the configuration schema WHEN its imports are read THEN only the bottom of the package
    assert landsite_imports(SRC / "config.py") <= {"landsite.errors", "landsite.labels", "landsite.validate"}
    rc, loaded, err = loaded_after("import landsite.config")
    assert rc == 0, err
    domain = sorted(m for m in loaded if m.startswith(("landsite.belief", "landsite.sensing",
                                                        "landsite.world", "landsite.mission")))
    assert domain == []


def test_the_source_check_can_fail(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import landsite.world.city\n\ndef f():\n    from landsite.sensing.camera import Frame\n")
    assert landsite_imports(bad) == {"landsite.world.city", "landsite.sensing.camera"}
    rc, loaded, _ = loaded_after("import landsite.sensing.camera")
    assert rc == 0 and "landsite.sensing.camera" in loaded


def test_core_modules_import_without_torch():
    # GIVEN torch made unimportable WHEN the core, the sensing side and the oracle are imported THEN
    # none of them needs it, while the BiSeNet module does (the check itself works)
    rc, loaded, err = loaded_after(
        "import importlib, pkgutil\n"
        "import landsite.belief, landsite.grid, landsite.sensing, landsite.segmentation\n"
        "for pkg in (landsite.belief, landsite.sensing):\n"
        "    for m in pkgutil.iter_modules(pkg.__path__):\n"
        "        importlib.import_module(pkg.__name__ + '.' + m.name)\n"
        "import landsite.segmentation.metrics, landsite.segmentation.dataset, landsite.segmentation.oracle\n"
        "try:\n"
        "    import landsite.segmentation.bisenet\n"
        "except ImportError:\n"
        "    pass\n", blocked=("torch",))
    assert rc == 0, err
    assert "landsite.segmentation.oracle" in loaded and "landsite.segmentation.bisenet" not in loaded


def test_mission_code_cannot_reach_truth():
    # the planner and the closed loop import neither the world (truth), the simulator, a segmenter,
    # torch nor matplotlib: truth reaches them only as the simulator's touchdown verdict
    rc, loaded, err = loaded_after("import landsite.mission.planner, landsite.mission.run, "
                                   "landsite.mission.reachability")
    assert rc == 0, err
    above = ("landsite.world", "landsite.sim", "landsite.segmentation", "torch", "matplotlib")
    assert sorted(m for m in loaded if m.startswith(above)) == []
