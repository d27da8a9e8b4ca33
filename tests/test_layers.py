"""The package's import graph runs only downward through its layers (ARCHITECTURE.md).

Every ``import nvsmask3d.…`` / ``from nvsmask3d… import …`` in ``nvsmask3d/`` — at module top or inside a
function — must target a module of the same or a lower layer. The core (render, nvs, features, eval/ap) must not
import nerfstudio at all.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Dict, Iterator, List, Sequence, Tuple

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "nvsmask3d"

#: Lowest first. A module may import from its own layer or any layer below it.
LAYERS: Sequence[Tuple[str, ...]] = (
    ("nvsmask3d", "nvsmask3d.console"),
    ("nvsmask3d.settings",),
    ("nvsmask3d.render",),
    ("nvsmask3d.data", "nvsmask3d.demo"),
    ("nvsmask3d.datasets",),
    ("nvsmask3d.model",),
    ("nvsmask3d.nvs", "nvsmask3d.features"),
    ("nvsmask3d.scene",),
    ("nvsmask3d.eval",),
    ("nvsmask3d.viewer",),
    ("nvsmask3d.pipeline",),
    ("nvsmask3d.trainer",),
    ("nvsmask3d.method_configs",),
    ("nvsmask3d.train_run",),
    ("nvsmask3d.benchmark",),
    ("nvsmask3d.scripts",),
    ("nvsmask3d.api",),
    ("nvsmask3d.testing",),
)

#: Plain tensor code: no nerfstudio import statement, no trainer (nerfstudio lives at the edges).
CORE = ("nvsmask3d.render", "nvsmask3d.nvs", "nvsmask3d.features", "nvsmask3d.eval.ap")

#: What must import with nerfstudio blocked, as Python runs it (every module of these packages): the tensor core,
#: the plain data formats, the labelling and scoring, and the trained-scene record they read.
NERFSTUDIO_FREE = ("nvsmask3d.console", "nvsmask3d.settings", "nvsmask3d.offline", "nvsmask3d.render", "nvsmask3d.data", "nvsmask3d.nvs",
                   "nvsmask3d.features", "nvsmask3d.eval", "nvsmask3d.scene", "nvsmask3d.datasets.profile",
                   "nvsmask3d.datasets.registry")


def module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer_of(module: str, layers: Sequence[Tuple[str, ...]] = LAYERS) -> int:
    """Index of the layer owning ``module`` (the longest matching prefix wins)."""
    best, best_len = -1, -1
    for i, prefixes in enumerate(layers):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = i, len(prefix)
    if best < 0:
        raise AssertionError(f"{module}: in no layer; add it to LAYERS in {Path(__file__).name} and ARCHITECTURE.md")
    return best


def imports_of(path: Path, module: str) -> Iterator[Tuple[int, str]]:
    """(line, imported module) for every import in a file, relative imports resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            yield node.lineno, target
            # `from nvsmask3d.data import io` imports the submodule nvsmask3d.data.io.
            for alias in node.names:
                yield node.lineno, f"{target}.{alias.name}"


def upward_imports(root: Path, layers: Sequence[Tuple[str, ...]] = LAYERS) -> List[str]:
    """Every import in the package under ``root`` that targets a higher layer, as 'file:line: a -> b'."""
    known: Dict[str, int] = {}
    files = sorted(root.rglob("*.py"))
    for path in files:
        name = module_name(path, root)
        known[name] = layer_of(name, layers)
    bad = []
    for path in files:
        name = module_name(path, root)
        # Third-party modules and `from pkg import function` names are not package modules: skipped.
        found = {(line, t) for line, t in imports_of(path, name) if t in known}
        for line, target in sorted(found):
            # `from pkg import sub` is reported once, as the submodule it imports.
            if any(ln == line and t.startswith(target + ".") for ln, t in found):
                continue
            if known[target] > known[name]:
                bad.append(f"{path.relative_to(root.parent)}:{line}: {name} -> {target}")
    return bad


def test_no_module_imports_a_higher_layer():
    bad = upward_imports(PACKAGE)
    assert not bad, "imports that run up a layer:\n" + "\n".join(bad)


def test_core_does_not_import_nerfstudio():
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = module_name(path, PACKAGE)
        if not any(name == c or name.startswith(c + ".") for c in CORE):
            continue
        for line, target in imports_of(path, name):
            if target.split(".")[0] in ("nerfstudio", "nvsmask3d.model"):
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{line}: {target}")
    assert not bad, "the tensor core imports nerfstudio:\n" + "\n".join(bad)


#: Circles inside one package that are known and not yet opened, as the sorted modules of each. A dataset's profile
#: (its package) imports its dataparser when called (the dataparser imports nerfstudio), and the dataparser reads the
#: profile back.
KNOWN_CIRCLES = tuple(
    (f"nvsmask3d.datasets.{name}", f"nvsmask3d.datasets.{name}.dataparser")
    for name in ("capture", "replica", "scannet", "scannetpp")
)


def package_of(path: Path, module: str) -> str:
    """The package a module belongs to (a package's ``__init__`` belongs to itself)."""
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def package_circles(root: Path) -> List[Tuple[str, ...]]:
    """Every circle of imports among the modules of one package (at module top, inside a function or under
    ``TYPE_CHECKING``): each strongly connected group of two or more modules, its names sorted."""
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    edges: Dict[str, List[str]] = {}
    for name, path in files.items():
        found = {(line, t) for line, t in imports_of(path, name) if t in files and t != name}
        edges[name] = sorted({t for line, t in found
                              if package_of(files[t], t) == package_of(path, name)
                              # `from pkg import sub` imports the submodule (as upward_imports reads it)
                              and not any(ln == line and u.startswith(t + ".") for ln, u in found)})
    # Tarjan's strongly connected components.
    index: Dict[str, int] = {}
    low: Dict[str, int] = {}
    stack: List[str] = []
    circles: List[Tuple[str, ...]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                circles.append(tuple(sorted(group)))

    for v in edges:
        if v not in index:
            visit(v)
    return sorted(circles)


def test_no_import_circle_inside_a_package():
    circles = [c for c in package_circles(PACKAGE) if c not in KNOWN_CIRCLES]
    assert not circles, "modules of one package that import each other:\n" + "\n".join(map(" <-> ".join, circles))


def test_the_check_catches_a_circle_inside_a_package(tmp_path):
    """The checker itself: two modules of one package importing each other (one inside a function, one only for
    type checking) are a circle; a package's modules importing another package's are not."""
    root = tmp_path / "nvsmask3d"
    (root / "viewer").mkdir(parents=True)
    (root / "data").mkdir()
    for init in (root / "__init__.py", root / "viewer" / "__init__.py", root / "data" / "__init__.py"):
        init.write_text("")
    (root / "viewer" / "panel.py").write_text("from nvsmask3d.viewer.colour import ColourBy\nimport nvsmask3d.data.io\n")
    (root / "viewer" / "colour.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                               "    from .panel import Panel\n")
    (root / "data" / "io.py").write_text("def f():\n    from nvsmask3d.viewer import panel\n")
    assert package_circles(root) == [("nvsmask3d.viewer.colour", "nvsmask3d.viewer.panel")]
    (root / "viewer" / "colour.py").write_text("")
    assert package_circles(root) == []


def test_the_check_catches_an_upward_import(tmp_path):
    """The checker itself: a lower layer importing a higher one is reported, a downward import is not."""
    root = tmp_path / "nvsmask3d"
    (root / "render").mkdir(parents=True)
    (root / "scripts").mkdir()
    (root / "__init__.py").write_text("")
    (root / "render" / "__init__.py").write_text("")
    (root / "scripts" / "__init__.py").write_text("")
    (root / "scripts" / "cli.py").write_text("from nvsmask3d.render import raster\n")
    (root / "render" / "raster.py").write_text("def f():\n    from ..scripts import cli\n")
    assert upward_imports(root) == ["nvsmask3d/render/raster.py:2: nvsmask3d.render.raster -> nvsmask3d.scripts.cli"]


def test_every_module_has_a_layer():
    for path in PACKAGE.rglob("*.py"):
        layer_of(module_name(path, PACKAGE))


@pytest.mark.parametrize("limit", [600])
def test_no_module_is_over_the_size_limit(limit):
    sizes = {str(p.relative_to(PACKAGE.parent)): len(p.read_text().splitlines()) for p in PACKAGE.rglob("*.py")}
    long = {p: n for p, n in sizes.items() if n > limit}
    assert not long, f"modules over {limit} lines: {long}"


def test_no_two_modules_share_a_name():
    """A module's name says what it holds, once: no two files of one name in different folders. The dataset
    folders (nvsmask3d/datasets/<name>/) share one shape on purpose (each has its dataparser.py), so a name repeated
    only across them is fine."""
    seen: Dict[str, List[str]] = {}
    for path in PACKAGE.rglob("*.py"):
        if path.parent.parent == PACKAGE / "datasets" and path.name == "dataparser.py":
            continue
        if path.name != "__init__.py":
            seen.setdefault(path.name, []).append(str(path.relative_to(PACKAGE.parent)))
    assert not {n: p for n, p in seen.items() if len(p) > 1}


def test_the_core_imports_with_nerfstudio_blocked():
    """Every module of :data:`NERFSTUDIO_FREE` imports in a fresh interpreter where ``import nerfstudio`` fails:
    the rule as Python runs it (a module-top import anywhere in the chain would break it), not as the source reads."""
    import subprocess
    import sys

    modules = sorted(
        name for name in (module_name(p, PACKAGE) for p in PACKAGE.rglob("*.py"))
        if any(name == m or name.startswith(m + ".") for m in NERFSTUDIO_FREE)
    )
    assert len(modules) > 40, modules
    script = (
        "import importlib, sys\n"
        "sys.modules['nerfstudio'] = None  # every import of nerfstudio or a submodule raises ImportError\n"
        "bad = []\n"
        f"for name in {modules!r}:\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except ImportError as err:\n"
        "        bad.append(f'{name}: {err}')\n"
        "print('\\n'.join(bad))\n"
        "sys.exit(1 if bad else 0)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=PACKAGE.parent)
    assert out.returncode == 0, "modules that need nerfstudio:\n" + out.stdout + out.stderr[-2000:]


def test_no_module_outside_datasets_branches_on_a_dataset():
    """What differs between datasets lives in their profiles (nvsmask3d/datasets/): no comparison of a ``dataset``
    value (a name or attribute called dataset) with a string anywhere else."""
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if module_name(path, PACKAGE).startswith("nvsmask3d.datasets"):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Compare):
                continue
            sides = [node.left, *node.comparators]
            names = {s.id if isinstance(s, ast.Name) else s.attr for s in sides if isinstance(s, (ast.Name, ast.Attribute))}
            if "dataset" in names and any(isinstance(s, (ast.Constant, ast.Tuple, ast.List, ast.Set)) for s in sides):
                bad.append(f"{path.relative_to(PACKAGE.parent)}:{node.lineno}")
    assert not bad, "dataset branches outside nvsmask3d/datasets/:\n" + "\n".join(bad)
