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
    assert {"gcs.cli", "sitl.vehicle.tick", "protocol.params", "logio.writer", "runtime.realtime"} <= set(MODULES)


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


RUNNERS = ("sitl.runners", "sitl.link", "sitl.onboard", "sitl.studies", "sitl.cli", "socket", "threading", "logging",
           "time")


def test_the_laws_do_not_import_the_runners():
    assert _violations("sitl.control", RUNNERS) == []
    assert _violations("sitl.plant", RUNNERS) == []


def test_sitl_is_in_sub_packages_by_job():
    # docs/architecture.md, "Parts and imports": the vehicle and its tick, the link, the runners, the
    # onboard log, the studies, the laws and the plant; only the entry points at the root
    root = sorted(p.name for p in (ROOT / "sitl").glob("*.py"))
    assert root == ["__init__.py", "__main__.py", "cli.py", "options.py"]
    assert {p.name for p in (ROOT / "sitl").iterdir() if p.is_dir() and (p / "__init__.py").exists()} == {
        "vehicle", "link", "runners", "onboard", "studies", "control", "plant", "numerics"}


def test_the_vehicle_does_not_import_its_runners():
    assert _violations("sitl.vehicle", ("sitl.runners", "sitl.link", "sitl.onboard", "sitl.studies", "sitl.cli",
                                        "socket", "threading")) == []


def test_the_engine_is_headless():
    # every import, lazy ones too: the engine knows no UI toolkit and no front end
    assert _violations("gcs.engine", ("textual", "rich", "gcs.tui", "gcs.foxglove", "gcs.cli", "gcs.script",
                                      "foxglove")) == []


@pytest.mark.parametrize(("front", "others"), [
    ("gcs.tui", ("gcs.foxglove", "gcs.cli", "gcs.script", "foxglove")),
    ("gcs.foxglove", ("gcs.tui", "gcs.cli", "gcs.script", "textual")),
    ("gcs.script", ("gcs.tui", "gcs.foxglove", "gcs.cli", "textual")),
    ("gcs.pytest_plugin", ("gcs.tui", "gcs.foxglove", "gcs.cli", "textual")),
])
def test_front_ends_do_not_import_each_other(front, others):
    # gcs.cli is the composition root: it may import every front end, and no module imports it
    assert _violations(front, others) == []


def test_only_the_entry_point_imports_the_cli():
    bad = [v for v in _violations("gcs", ("gcs.cli",)) if not v.startswith(("gcs/cli/", "gcs/__main__.py"))]
    assert bad == []


def test_no_circles_between_packages_counting_lazy_imports():
    # sub-packages as nodes (gcs.engine, gcs.tui, gcs.foxglove, sitl.link...), every import an edge:
    # a lazy import inside a function is a dependency all the same
    def node(mod: str) -> str:
        parts = mod.split(".")
        return ".".join(parts[:2]) if len(parts) > 1 and (ROOT / parts[0] / parts[1]).is_dir() else parts[0] + \
            (("." + parts[1]) if len(parts) > 1 else "")

    graph: dict[str, set[str]] = {}
    for mod, path in MODULES.items():
        src = node(mod)
        for name, _, _ in _imports(mod, path):
            if name in MODULES:
                dst = node(name)
                if dst != src:
                    graph.setdefault(src, set()).add(dst)
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> None:
        state[n] = 1
        stack.append(n)
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n)
    # the cycles through a sub-package (root modules of one package, e.g. protocol's registry and its
    # table, may name each other inside functions: test_no_import_circles_between_modules holds them)
    subpackages = {n for n in graph if (ROOT / n.replace(".", "/")).is_dir()}
    cycles = [c for c in cycles if subpackages & set(c)]
    assert cycles == [], '\n'.join(' -> '.join(c) for c in cycles)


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
