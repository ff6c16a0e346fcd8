"""Optional parts of the install (pyproject.toml's extras) and the one line that names a missing one.

The core install runs the TUI, `gcs fly`, `gcs compare`, `gcs report`, `gcs replay`, `sitl`
and `sitl sim`. Studies (`sitl campaign`, `sitl tune`, `sitl margins`, `sitl edge`, `sitl study`,
`sitl batch`) need the `studies` extra; `--foxglove` needs the `foxglove` extra. A command that
reaches for a module of a missing extra ends in one line naming the extra to install (exit 2),
never a traceback: the command lines catch ModuleNotFoundError and ask `missing_extra_line`.
"""

from __future__ import annotations

import importlib.util

__all__ = ["COMMAND_EXTRAS", "EXTRA_MODULES", "extra_of_module", "missing_extra", "missing_extra_line"]

#: the top-level modules each extra brings (pyproject.toml's [project.optional-dependencies])
EXTRA_MODULES: dict[str, tuple[str, ...]] = {
    "studies": ("dask", "distributed", "optuna", "scipy", "numba", "llvmlite"),
    "foxglove": ("foxglove",),
}

#: the commands that need an extra whole, checked before they start (so none stops half-way)
COMMAND_EXTRAS: dict[str, str] = {
    "sitl campaign": "studies", "sitl tune": "studies", "sitl margins": "studies", "sitl edge": "studies",
    "sitl study": "studies", "sitl rejection": "studies",
}


def _line(command: str, extra: str, module: str) -> str:
    return f"{command}: needs the {extra} extra (no module {module!r}): pip install -e '.[{extra}]'"


def missing_extra(command: str) -> str | None:
    """The one line to print when `command` ("sitl campaign") needs an extra of which a module is
    not installed; None when it needs none or all are there. Looks the modules up without importing them."""
    extra = COMMAND_EXTRAS.get(command)
    if extra is None:
        return None
    for module in EXTRA_MODULES[extra]:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):  # a broken or blocked entry in sys.modules
            found = False
        if not found:
            return _line(command, extra, module)
    return None


def extra_of_module(module: str | None) -> str | None:
    """The extra that brings `module` (a dotted name: its top level counts), None if none does."""
    if not module:
        return None
    top = module.split(".", 1)[0]
    return next((extra for extra, mods in EXTRA_MODULES.items() if top in mods), None)


def missing_extra_line(command: str, exc: ImportError) -> str | None:
    """`"sitl campaign: needs the studies extra: pip install -e '.[studies]'"` when `exc` is the
    import of a module of an extra failing; None for any other import error (a real fault)."""
    if not isinstance(exc, ModuleNotFoundError):
        return None
    extra = extra_of_module(exc.name)
    if extra is None:
        return None
    return _line(command, extra, str(exc.name))
