"""Library code never imports Qt: only woolview/app/ may."""

import ast
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
QT = ("PySide6", "PyQt5", "PyQt6", "pyqtgraph", "qtpy", "shiboken6")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_no_qt_outside_app():
    offenders = []
    for path in (ROOT / "woolview").rglob("*.py"):
        rel = path.relative_to(ROOT / "woolview")
        if rel.parts[0] == "app":
            continue
        bad = _imports(path) & set(QT)
        if bad:
            offenders.append(f"{rel}: {sorted(bad)}")
    assert not offenders, "Qt imported outside woolview/app: " + "; ".join(offenders)


def test_import_linter_contract():
    exe = shutil.which("lint-imports")
    if exe is None:
        pytest.skip("import-linter is not installed")
    run = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr


def test_no_module_imports_one_that_imports_it_back():
    """No import cycle anywhere in the package, TYPE_CHECKING imports included."""
    grimp = pytest.importorskip("grimp")
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    graph = grimp.build_graph("woolview", exclude_type_checking_imports=False)
    modules = sorted(graph.modules)
    index = {m: i for i, m in enumerate(modules)}
    edges = [(index[m], index[t]) for m in modules
             for t in graph.find_modules_directly_imported_by(m) if t in index]
    rows, cols = zip(*edges)
    adjacency = csr_matrix(([1] * len(rows), (rows, cols)), shape=(len(modules),) * 2)
    n, label = connected_components(adjacency, directed=True, connection="strong")
    cycles = [sorted(m for m, k in zip(modules, label) if k == c) for c in range(n)]
    cycles = [c for c in cycles if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_layers_contract_lists_every_subpackage():
    """The layers contract is exhaustive: a new top-level module must be placed in a layer."""
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = next(c for c in contracts["contracts"] if c["type"] == "layers")
    assert layers.get("exhaustive") is True and not layers.get("ignore_imports")
    named = {n.strip() for layer in layers["layers"] for n in layer.replace(":", "|").split("|")}
    present = {p.stem if p.is_file() else p.name for p in (ROOT / "woolview").iterdir()
               if (p.suffix == ".py" and p.stem != "__init__") or (p / "__init__.py").is_file()}
    assert present - set(layers.get("exhaustive_ignores", [])) <= named
