"""Dependencies point one way: module-level imports only, no cycle, every module importable.

The graph is read from the source (``ast``), so a cycle hidden by an import inside a
function is caught too; then a fresh interpreter imports every module in dependency
order.
"""

from __future__ import annotations

import ast
import graphlib
import json
import site
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Where each package's files live (``optimizers/`` and ``envs/`` are mapped into handsearch).
PACKAGES = {"handsearch": ROOT / "handsearch", "handsearch.optimizers": ROOT / "optimizers",
            "handsearch.envs": ROOT / "envs"}  # fmt: skip
#: Imports inside functions that are there on purpose (see docs/design.md): the command
#: line loads a command's module when it runs, and the policy optimizer loads PyTorch
#: models when first used.
LAZY_ALLOWED = {"handsearch.cli", "handsearch.optimizers.rl_policy"}


def _modules() -> dict[str, Path]:
    found = {}
    for package, root in PACKAGES.items():
        for path in root.rglob("*.py"):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__main__":  # runs the program when imported
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if package == "handsearch" and parts and parts[0] == "models":
                continue
            found[".".join([package, *parts])] = path
    return found


MODULES = _modules()


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if not node.level:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _targets(module: str, node: ast.AST, is_package: bool) -> list[str]:
    names = []
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom):
        base = _resolve(module, node, is_package)
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
    out = []
    for name in names:
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name and name != module:
            out.append(name)
    return out


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _graph() -> tuple[dict[str, set[str]], list[tuple[str, str, int]]]:
    """Module-level imports per module, and the imports made inside functions."""
    graph: dict[str, set[str]] = {}
    inner: list[tuple[str, str, int]] = []
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        is_package = path.name == "__init__.py"
        top: set[str] = set()

        def visit(body: list[ast.stmt], top: set[str] = top) -> None:
            for node in body:
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    top.update(_targets(module, node, is_package))  # noqa: B023
                elif isinstance(node, ast.If) and not _is_type_checking(node):
                    visit(node.body)
                    visit(node.orelse)
                elif isinstance(node, ast.Try):
                    visit(node.body)
                    for handler in node.handlers:
                        visit(handler.body)

        visit(tree.body)
        graph[module] = top
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                for inside in ast.walk(node):
                    if isinstance(inside, (ast.Import, ast.ImportFrom)):
                        inner += [(module, t, inside.lineno)
                                  for t in _targets(module, inside, is_package)]  # fmt: skip
    return graph, inner


def _dependency_order() -> list[str]:
    graph, _ = _graph()
    return list(graphlib.TopologicalSorter(graph).static_order())  # CycleError on a cycle


def test_module_level_imports_have_no_cycle():
    graph, _ = _graph()
    try:
        order = list(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as exc:
        pytest.fail(f"import cycle: {' -> '.join(exc.args[1])}")
    assert set(order) == set(MODULES)


def test_no_handsearch_import_hides_inside_a_function():
    _, inner = _graph()
    hidden = [f"{m}:{line} imports {t}" for m, t, line in inner
              if not any(m == a or m.startswith(a + ".") for a in LAZY_ALLOWED)]  # fmt: skip
    assert not hidden, "imports inside functions: " + "; ".join(hidden)


def test_every_module_imports_in_dependency_order_in_a_fresh_interpreter():
    order = json.dumps(_dependency_order())
    code = (
        f"import importlib, json\nfor name in json.loads({order!r}):\n"
        "    importlib.import_module(name)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-2000:]


def test_an_uninstalled_checkout_still_finds_the_mapped_subpackages(tmp_path):
    # -S: no .pth files, so the editable install's mapping is absent; the checkout is on the path
    code = (
        "import sys; sys.path[:0] = [sys.argv[1]]; sys.path += sys.argv[2:]\n"
        "import handsearch.optimizers, handsearch.envs\n"
        "print(handsearch.optimizers.__file__); print(handsearch.envs.__file__)\n"
    )
    args = [sys.executable, "-S", "-c", code, str(ROOT), *site.getsitepackages()]
    done = subprocess.run(args, capture_output=True, text=True, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == [str(ROOT / "optimizers" / "__init__.py"),
                                   str(ROOT / "envs" / "__init__.py")]  # fmt: skip


def test_every_package_is_in_the_pyproject_package_list():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                 ["packages"])  # fmt: skip
    packages = {m for m, p in MODULES.items() if p.name == "__init__.py"}
    assert packages - listed == set(), "not installed by pip install: add to pyproject"
