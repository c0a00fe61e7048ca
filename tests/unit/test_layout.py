"""The layout's rules, read from the source: module and class sizes, no import cycle, and which
package may import which (docs/how/architecture.md).

Imports are read with `ast` from every module of `rov_companion` and `sitl`, those inside
functions included (a lazy import is still a dependency); `if TYPE_CHECKING:` blocks are left
out, since they never run. A second check imports the daemon's entry point in a fresh
interpreter and looks at what was loaded (tests/unit/test_cli_imports.py).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PACKAGES = ("rov_companion", "sitl")
MAX_MODULE_LINES = 600
MAX_CLASS_LINES = 400


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources() -> dict[str, Path]:
    return {
        _module_name(path): path
        for package in PACKAGES
        for path in sorted((REPO / package).rglob("*.py"))
    }


SOURCES = _sources()


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _import_nodes(tree: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        yield from _import_nodes(node)


def _resolve(name: str) -> str | None:
    """The project module `name` is, or the package it is in; None outside the project."""
    while name:
        if name in SOURCES:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports(module: str) -> set[str]:
    """The project modules `module` imports (for `from p import m`, module p.m when it is one)."""
    path = SOURCES[module]
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in _import_nodes(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        else:
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            targets = [f"{base}.{alias.name}" for alias in node.names] + [base]
        for target in targets:
            resolved = _resolve(target)
            if resolved is not None and resolved != module:
                found.add(resolved)
    return found


GRAPH = {module: _imports(module) for module in SOURCES}


def _reachable(start: str) -> set[str]:
    seen: set[str] = set()
    todo = [start]
    while todo:
        for nxt in GRAPH[todo.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def _in(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def test_the_graph_sees_the_known_edges() -> None:
    # The reader itself: a plain, a from-package and a lazy (in-function) import are all found.
    assert "rov_companion.control.model" in GRAPH["rov_companion.control.mpc"]
    assert "sitl.dynamics" in GRAPH["sitl.vehicle"]
    # `from rov_companion.lab import sim` inside `_cmd_sim`: a module named by a from-import.
    assert "rov_companion.lab.sim" in GRAPH["rov_companion.cli.lab"]


@pytest.mark.parametrize("module", sorted(SOURCES))
def test_module_and_class_sizes(module: str) -> None:
    path = SOURCES[module]
    text = path.read_text()
    lines = text.count("\n")
    assert lines <= MAX_MODULE_LINES, f"{path.relative_to(REPO)}: {lines} lines"
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.ClassDef):
            size = (node.end_lineno or node.lineno) - node.lineno + 1
            assert size <= MAX_CLASS_LINES, f"{path.relative_to(REPO)}: {node.name} {size} lines"


def test_no_import_cycle() -> None:
    cycles = sorted(m for m in GRAPH if m in _reachable(m) and not m.endswith("__main__"))
    assert not cycles, f"modules that import themselves through others: {cycles}"


def test_control_imports_none_of_the_edges() -> None:
    # The controller may use the reference types of `trajectory`, which are as pure as it is.
    for module in SOURCES:
        if _in(module, "rov_companion.control"):
            bad = {
                m
                for m in _reachable(module)
                if not _in(m, "rov_companion.control", "rov_companion.trajectory")
                and m != "rov_companion"
            }
            assert not bad, f"{module} imports {sorted(bad)}"


def test_the_daemon_reaches_no_lab_tool() -> None:
    for module in SOURCES:
        if _in(module, "rov_companion.daemon"):
            bad = {m for m in _reachable(module) if _in(m, "rov_companion.lab", "sitl")}
            assert not bad, f"{module} reaches {sorted(bad)}"


def test_the_sitl_reaches_nothing_of_the_package() -> None:
    # The truth and the controller stay apart: the SITL's thrusters have their own data.
    for module in SOURCES:
        if _in(module, "sitl"):
            bad = {m for m in _reachable(module) if _in(m, "rov_companion")}
            assert not bad, f"{module} reaches {sorted(bad)}"


def _readme_tree() -> set[str]:
    """The module paths the Architecture page's tree names (two spaces a level)."""
    section = (REPO / "docs" / "how" / "architecture.md").read_text()
    block = section.split("```text\n", 1)[1].split("```", 1)[0]
    stack: list[str] = []
    paths: set[str] = set()
    for line in block.splitlines():
        if not line.strip():
            continue
        depth = (len(line) - len(line.lstrip(" "))) // 2
        name = line.split()[0]
        del stack[depth:]
        if name.endswith("/"):
            stack.append(name)
        elif name.endswith(".py"):
            paths.add("".join(stack) + name)
    return paths


def test_the_readme_tree_is_the_package() -> None:
    listed = _readme_tree()
    present = {
        str(path.relative_to(REPO))
        for path in SOURCES.values()
        if path.name not in {"__init__.py", "__main__.py"}
    }
    assert not present - listed, f"modules the README's tree leaves out: {sorted(present - listed)}"
    assert not listed - present, f"the README names what is not there: {sorted(listed - present)}"


# Of the project, what the modules of each package may import directly (docs/how/architecture.md).
ALLOWED = {
    "rov_companion.control": ("rov_companion.trajectory",),
    "rov_companion.trajectory": ("rov_companion.control.model",),
    "rov_companion.mavlink": ("rov_companion.trajectory",),
    "rov_companion.daemon": (
        "rov_companion.control",
        "rov_companion.mavlink",
        "rov_companion.trajectory",
        "rov_companion.ground.protocol",
    ),
    "rov_companion.ground": ("rov_companion.mavlink", "rov_companion.trajectory"),
    "rov_companion.web": (
        "rov_companion.ground",
        "rov_companion.mavlink",
        "rov_companion.trajectory",
        "rov_companion.daemon.config",
        "rov_companion.daemon.config_files",
        "rov_companion.daemon.strict_yaml",
    ),
    "rov_companion.lab": (
        "rov_companion.control",
        "rov_companion.daemon",
        "rov_companion.mavlink",
        "rov_companion.trajectory",
        "rov_companion.ground",
        "sitl",
    ),
    "sitl": (),
}


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_each_package_imports_only_what_the_readme_says(package: str) -> None:
    for module in SOURCES:
        if _in(module, package):
            bad = {
                m
                for m in GRAPH[module]
                if m != "rov_companion" and not _in(m, package, *ALLOWED[package])
            }
            assert not bad, f"{module} imports {sorted(bad)}"
