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
            "print(','.join(sorted(m for m, v in sys.modules.items() if v is not None)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    return out.returncode, set(out.stdout.strip().split(",")), out.stderr


def test_config_imports_no_domain_module():
    # GIVEN the configuration schema WHEN its imports are read THEN only the bottom of the package
    imported = set().union(*(landsite_imports(p) for p in (SRC / "config").glob("*.py")))
    assert {m for m in imported if not m.startswith("landsite.config")} <= {
        "landsite.errors", "landsite.labels", "landsite.validate", "landsite.levels", "landsite.inputs"}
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


#: The layers of landsite, lowest first: a package may import its own modules and those of lower
#: layers only (docs/architecture.md), with no exception.
LAYERS = [("errors",), ("validate", "labels", "grid"), ("levels", "inputs"), ("config", "files"),
          ("belief",), ("sensing", "prior"), ("world", "segmentation"), ("mission",), ("sim",),
          ("report",), ("app",), ("experiments",), ("cli",)]
RANK = {name: rank for rank, names in enumerate(LAYERS) for name in names}


def _part(module: str) -> str:
    """'landsite.world.city' -> 'world'; 'landsite' itself -> 'errors' (the root holds only __version__)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "errors"


def upward_imports(root: Path = SRC) -> list[tuple[str, str]]:
    """(module, imported) pairs under ``root`` where a package imports one of a higher layer."""
    bad = []
    for path in sorted(root.rglob("*.py")):
        module = "landsite." + ".".join(path.relative_to(root).with_suffix("").parts)
        mine = _part(module.removesuffix(".__init__"))
        for name in landsite_imports(path):
            theirs = _part(name)
            if theirs != mine and RANK[theirs] >= RANK[mine]:
                bad.append((module, name))
    return bad


def test_every_package_imports_only_lower_layers():
    assert set(RANK) >= {p.name for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert upward_imports() == []


def import_graph(root: Path = SRC) -> dict[str, set[str]]:
    """Module -> the landsite modules it imports (at module level or in a function), under ``root``."""
    modules = {}
    for p in sorted(root.rglob("*.py")):
        name = "landsite." + ".".join(p.relative_to(root).with_suffix("").parts)
        modules[name.removesuffix(".__init__")] = p
    graph = {}
    for module, path in modules.items():
        deps = set()
        for name in landsite_imports(path):
            while name not in modules and "." in name:  # "landsite.x.y.Name" -> the module "landsite.x.y"
                name = name.rsplit(".", 1)[0]
            if name in modules and name != module:
                deps.add(name)
        graph[module] = deps
    return graph


def import_cycles(root: Path = SRC) -> list[list[str]]:
    """The modules under ``root`` that reach themselves through imports, one sorted list per cycle
    (the strongly connected components of more than one module)."""
    graph = import_graph(root)
    order, low, on_stack, stack, cycles = {}, {}, set(), [], []

    def visit(v: str) -> None:  # Tarjan's algorithm
        order[v] = low[v] = len(order)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in order:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            component = []
            while not component or component[-1] != v:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in order:
            visit(v)
    return cycles


def test_no_module_reaches_itself_through_imports():
    assert import_cycles() == []


def test_the_cycle_check_can_fail(tmp_path):
    (tmp_path / "a.py").write_text("from landsite.b import x\n")
    (tmp_path / "b.py").write_text("def f():\n    from landsite.c import y\n")
    (tmp_path / "c.py").write_text("import landsite.a\n")
    (tmp_path / "d.py").write_text("from landsite.a import z\n")
    assert import_cycles(tmp_path) == [["landsite.a", "landsite.b", "landsite.c"]]


def test_the_layer_check_can_fail(tmp_path):
    (tmp_path / "segmentation").mkdir()
    (tmp_path / "segmentation" / "dataset.py").write_text("def f():\n"
                                                           "    from landsite.world.city import load_city\n")
    (tmp_path / "config.py").write_text("from landsite.sensing.camera import Intrinsics\n")
    assert upward_imports(tmp_path) == [("landsite.config", "landsite.sensing.camera"),
                                        ("landsite.segmentation.dataset", "landsite.world.city")]


def test_segmentation_imports_only_torch_and_the_core():
    core = {"landsite.errors", "landsite.config", "landsite.files", "landsite.inputs", "landsite.labels",
            "landsite.validate", "landsite.sensing.camera", "landsite.sensing.ground"}
    for path in sorted((SRC / "segmentation").glob("*.py")):
        others = {m for m in landsite_imports(path) if not m.startswith("landsite.segmentation")}
        assert others <= core, f"{path.name} imports {sorted(others - core)}"


def test_torch_and_rasterio_come_only_through_require():
    # GIVEN the source WHEN its import statements are read THEN none imports torch or rasterio bare:
    # each goes through landsite.errors.require, whose error names the extra to install
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not [n for n in names if n.split(".")[0] in ("torch", "rasterio")], path


def test_the_core_imports_without_torch_rasterio_and_matplotlib():
    rc, loaded, err = loaded_after("import landsite.config, landsite.belief, landsite.sensing, "
                                   "landsite.mission", blocked=("torch", "rasterio", "matplotlib"))
    assert rc == 0, err
    assert not {"torch", "rasterio", "matplotlib"} & loaded


def test_fly_with_bisenet_without_torch_names_the_extra(tmp_path):
    out = tmp_path / "out"
    code = ("import sys\nsys.modules['torch'] = None\nfrom landsite.cli import main\n"
            f"sys.exit(main(['fly', '--sensor', 'bisenet', '--out', {str(out)!r}]))\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stderr
    assert run.stderr.strip() == ("landsite fly: error: 'torch' is not installed; install it with: "
                                  "pip install 'landsite[segmentation]'")
    assert not out.exists()  # refused before anything was built or written
    # and without it the default sensor is the oracle, not an error
    code = ("import sys\nsys.modules['torch'] = None\n"
            "from landsite.app.parts import default_sensor\nprint(default_sensor())\n")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "oracle"
