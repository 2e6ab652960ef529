"""The import graph keeps its layers: no cycles between modules or packages, and the
lower layers never reach up (read from the source with ``ast``, nothing imported)."""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "vinelpr"

#: package -> packages it must not import, even inside a function
FORBIDDEN = {
    "vinelpr.io": {"vinelpr.datasets", "vinelpr.training", "vinelpr.experiments"},
    "vinelpr.datasets": {"vinelpr.training", "vinelpr.experiments", "vinelpr.localize"},
    "vinelpr.sparse": {"vinelpr.models", "vinelpr.training", "vinelpr.experiments"},
    "vinelpr.localize": {"vinelpr.experiments"},
    "vinelpr.training": {"vinelpr.experiments", "vinelpr.localize"},
}


def _modules() -> dict[str, Path]:
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        found[".".join(parts)] = path
    return found


def _imports(modules: dict[str, Path]) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(module-level edges, function-local edges) between vinelpr modules; imports under
    ``if TYPE_CHECKING:`` are left out."""
    top: dict[str, set[str]] = defaultdict(set)
    local: dict[str, set[str]] = defaultdict(set)

    def target(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    for module, path in modules.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]

        def visit(
            nodes: list[ast.stmt], in_function: bool, module: str = module, package: str = package
        ) -> None:
            for node in nodes:
                names: list[str] = []
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom):
                    base = node.module or ""
                    if node.level:
                        anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                        base = ".".join([*anchor, *([node.module] if node.module else [])])
                    names = [f"{base}.{alias.name}" for alias in node.names] or [base]
                for name in names:
                    found = target(name)
                    if found and found != module and found.startswith("vinelpr"):
                        (local if in_function else top)[module].add(found)
                if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    visit(node.body, True)
                elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                    continue
                else:
                    for field in ("body", "orelse", "finalbody", "handlers"):
                        child = getattr(node, field, None)
                        if isinstance(child, list):
                            visit(child, in_function)

        visit(ast.parse(path.read_text()).body, False)
    return top, local


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for other in graph.get(node, ()):
            if other not in index:
                connect(other)
                low[node] = min(low[node], low[other])
            elif other in on_stack:
                low[node] = min(low[node], index[other])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in list(graph):
        if node not in index:
            connect(node)
    return found


def _package(module: str) -> str:
    return ".".join(module.split(".")[:2])


@pytest.fixture(scope="module")
def graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    return _imports(_modules())


def test_no_module_level_import_cycle(graph: tuple[dict, dict]) -> None:
    top, _ = graph
    # a package's __init__ importing its own submodules is how packages export names
    edges = {
        module: {t for t in targets if not (module == _package(module) and t.startswith(module))}
        for module, targets in top.items()
    }
    assert _cycles(edges) == []


def test_no_package_cycle_even_through_deferred_imports(graph: tuple[dict, dict]) -> None:
    top, local = graph
    packages: dict[str, set[str]] = defaultdict(set)
    for edges in (top, local):
        for module, targets in edges.items():
            packages[_package(module)] |= {_package(t) for t in targets} - {_package(module)}
    assert _cycles(packages) == []
    for package, forbidden in FORBIDDEN.items():
        assert not packages[package] & forbidden, (
            f"{package} imports {packages[package] & forbidden}"
        )
