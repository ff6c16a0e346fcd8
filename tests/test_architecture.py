"""The import rules of docs/architecture.md, "Parts and imports", checked on the source.

Every import statement of every module is read with `ast` (lazy imports inside functions
included), so a rule broken anywhere fails here, with the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("protocol", "runtime", "logio", "sitl", "gcs")


def _modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _imports(module: str, path: Path) -> list[tuple[str, int, bool]]:
    """(imported module, line, at top level) for every import in the file."""
    tree = ast.parse(path.read_text(), str(path))
    top = {id(n) for n in tree.body}
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: list[tuple[str, int, bool]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((a.name, node.lineno, id(node) in top) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            out.append((name, node.lineno, id(node) in top))
            # `from pkg import mod` imports the module pkg.mod when there is one
            out.extend((f"{name}.{a.name}", node.lineno, id(node) in top) for a in node.names)
    return out


MODULES = _modules()


def _violations(prefix: str, forbidden: tuple[str, ...]) -> list[str]:
    bad = []
    for mod, path in MODULES.items():
        if mod != prefix and not mod.startswith(prefix + "."):
            continue
        for name, line, _ in _imports(mod, path):
            if any(name == f or name.startswith(f + ".") for f in forbidden):
                bad.append(f"{path.relative_to(ROOT)}:{line}: imports {name}")
    return bad


def test_the_modules_are_found():
    # the scan must see the packages, or every rule below passes vacuously
    assert {"gcs.cli", "sitl.vehicle", "protocol.params", "logio.writer", "runtime.realtime"} <= set(MODULES)


def test_nothing_under_gcs_imports_sitl():
    assert _violations("gcs", ("sitl",)) == []


@pytest.mark.parametrize("pkg", ["protocol", "runtime", "logio"])
def test_shared_packages_import_neither_side(pkg):
    assert _violations(pkg, ("gcs", "sitl")) == []


def test_protocol_does_no_io():
    assert _violations("protocol", ("socket", "threading", "subprocess", "selectors", "asyncio",
                                    "multiprocessing", "mcap", "logio", "runtime")) == []


def test_the_plant_does_not_import_the_laws():
    assert _violations("sitl.plant", ("sitl.control",)) == []


def test_the_laws_do_not_import_the_runners():
    runners = ("sitl.server", "sitl.link_handler", "sitl.endpoint", "sitl.offline", "sitl.onboard_log",
               "sitl.clock", "sitl.service", "sitl.cli", "socket", "threading", "logging", "time")
    assert _violations("sitl.control", runners) == []
    assert _violations("sitl.plant", runners) == []


def test_no_import_circles_between_modules():
    # the graph of module-level imports (a lazy import inside a function cannot make a
    # circle at import time, but a top-level one can)
    graph: dict[str, set[str]] = {}
    for mod, path in MODULES.items():
        deps = set()
        for name, _, at_top in _imports(mod, path):
            if at_top and name in MODULES and name != mod:
                deps.add(name)
        graph[mod] = deps
    # a package's __init__ importing its own submodules is not a circle of two modules
    for mod in graph:
        graph[mod] = {d for d in graph[mod] if not d.startswith(mod + ".")}
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                cycles.append(stack[stack.index(dep):] + [dep])
            elif dep not in state:
                visit(dep)
        stack.pop()
        state[node] = 2

    for mod in sorted(graph):
        if mod not in state:
            visit(mod)
    assert cycles == []


def test_the_code_cites_the_projects_docs_not_an_outside_file():
    bad = []
    for path in MODULES.values():
        text = path.read_text()
        for i, line in enumerate(text.splitlines(), 1):
            if "DESIGN" in line and ("section" in line or "DESIGN.md" in line or "DESIGN §" in line):
                bad.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert bad == []
