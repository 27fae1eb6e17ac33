"""The package's shape: no import cycles between any two modules, imports at module top, short
functions.  (`make lint`, which `make test` runs first, checks ruff and the import-linter
contracts of pyproject.toml; ``test_import_contracts_hold`` runs the contracts here too.)"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import grimp
import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "curbkit"
#: imported inside functions on purpose: heavy and needed by few verbs (torch and the segmenter
#: modules that import it, scikit-learn, Open3D; Ray, for the fleet's ray engine only; SciPy's
#: signal package, 1.3 s to import for one smoothing of the generator's path)
LAZY_OK = (
    "torch",
    "scipy.signal",
    "ray",
    "sklearn",
    "open3d",
    "curbkit.segmentation.infer",
    "curbkit.segmentation.train",
    "curbkit.segmentation.adapt",
)
#: argument-parser builders are long lists of options, not logic
LONG_OK = {"build_parser"}
MAX_LONG = 3


def _bin(name: str) -> str:
    exe = Path(sys.executable).with_name(name)
    found = str(exe) if exe.exists() else shutil.which(name)
    if not found:
        pytest.fail(f"{name} is not installed (environment.txt pins it)")
    return found


def _functions():
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield path.relative_to(REPO), node


def test_import_contracts_hold():
    out = subprocess.run([_bin("lint-imports"), "--no-cache"], cwd=REPO, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


def test_no_module_imports_itself_back():
    graph = grimp.build_graph("curbkit")
    modules = sorted(graph.modules)
    cycles = []
    for m in modules:
        for other in graph.find_modules_directly_imported_by(m):
            if other != m and graph.chain_exists(importer=other, imported=m):
                cycles.append((m, other))
    assert not cycles, f"import cycles: {cycles[:10]}"


def test_imports_are_at_module_top():
    lazy = []
    for path, fn in _functions():
        for node in ast.walk(fn):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            lazy += [f"{path}:{node.lineno} {n}" for n in names if not n.startswith(LAZY_OK)]
    assert not lazy, "function-local imports (move them to the module top): " + ", ".join(lazy)


def test_functions_are_short():
    long = [
        f"{path}:{fn.lineno} {fn.name} ({fn.end_lineno - fn.lineno + 1} lines)"
        for path, fn in _functions()
        if fn.end_lineno - fn.lineno + 1 > 60 and fn.name not in LONG_OK
    ]
    assert len(long) <= MAX_LONG, "functions longer than 60 lines: " + ", ".join(long)
