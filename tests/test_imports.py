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
