"""Which scenarios a front end may start by name, and how their files are read (docs/scenarios.md,
"Where scenarios are read from").

A scenario started by name from the TUI, from a Foxglove client (`scenario_start`) or from
the engine is a shipped one (protocol/scenarios: paper-1, paper-2, paper-3) or a `.toml`
file under one of the scenario folders the user named at start (`gcs --scenario-dir DIR`,
repeatable; default `scenarios/` of the current directory). Anything else is refused
before it is opened, with one line that is the same whether the file is missing, is
/etc/shadow, a FIFO or a device: a client learns nothing of what lies outside the folders.

Files are read bounded: regular files only (opened with O_NONBLOCK, so a FIFO cannot hang the
caller, then checked with fstat), at most `MAX_SCENARIO_BYTES`. A csv segment's `file`
is read the same way, under the same folders. `gcs fly --scenario PATH` and scripts
(gcs.script) read the path their user gave: `folders=None` allows any folder, still bounded.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from protocol.scenario import Scenario, ScenarioError, builtin_scenario_names, load_scenario, parse_scenario

#: the folders scenarios are read from when the user names none (relative to the current directory)
DEFAULT_SCENARIO_DIRS: tuple[str, ...] = ("scenarios",)
#: the largest scenario (or csv) file read, bytes
MAX_SCENARIO_BYTES = 1 << 20
#: how much of a refused name is echoed back
_SHOWN_CHARS = 80


class ScenarioRefused(ScenarioError):
    """A scenario name or path a front end may not start (one line, nothing of the file in it)."""


@dataclass(frozen=True, slots=True)
class ScenarioFolders:
    """The folders scenario files may be read from: absolute, symbolic links resolved; `shown`:
    as the user named them (for the refusal's words)."""

    dirs: tuple[Path, ...]
    shown: tuple[str, ...]

    @classmethod
    def of(cls, dirs: Iterable[str | Path] | None = None) -> ScenarioFolders:
        """The folders `dirs` (None or empty: DEFAULT_SCENARIO_DIRS), resolved now (so a later
        change of directory changes nothing)."""
        named = tuple(str(d) for d in (dirs or ())) or DEFAULT_SCENARIO_DIRS
        return cls(tuple(Path(os.path.realpath(d)) for d in named), named)

    def holds(self, path: Path) -> bool:
        """Whether `path` (absolute, resolved) is under one of the folders."""
        return any(path != d and path.is_relative_to(d) for d in self.dirs)


def refusal_text(name_or_path: str, folders: ScenarioFolders | None) -> str:
    """The one refusal of a scenario that is not shipped and not a readable file under the folders."""
    shown = name_or_path if len(name_or_path) <= _SHOWN_CHARS else name_or_path[:_SHOWN_CHARS] + "..."
    where = ", ".join(f"{d}/" for d in folders.shown) if folders is not None else "a .toml path"
    return (f"scenario {shown!r}: not a shipped scenario ({', '.join(builtin_scenario_names())}) nor a "
            f".toml file under the scenario folders ({where}); `gcs --scenario-dir DIR` names another")


def resolve_scenario_path(name_or_path: str, folders: ScenarioFolders | None) -> Path | None:
    """None for a shipped name; else the file's resolved path, if it may be read (nothing is opened:
    the path's symbolic links are resolved, then its place is checked); ScenarioRefused if not."""
    if name_or_path in builtin_scenario_names():
        return None
    if not name_or_path.endswith(".toml") or "\x00" in name_or_path:
        raise ScenarioRefused(refusal_text(name_or_path, folders))
    path = Path(os.path.realpath(name_or_path))
    if folders is not None and not folders.holds(path):
        raise ScenarioRefused(refusal_text(name_or_path, folders))
    return path


def read_bounded(path: Path, limit_bytes: int = MAX_SCENARIO_BYTES) -> str:
    """The text of a regular file of at most `limit_bytes`; OSError (its strerror for people) otherwise.
    Opened non-blocking (a FIFO opens at once and is refused), never following a last symbolic link."""
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
    fd = os.open(path, flags)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise OSError(0, "not a regular file")
        if st.st_size > limit_bytes:
            raise OSError(0, f"larger than {limit_bytes // 1024} KiB")
        data = os.read(fd, limit_bytes + 1)
        if len(data) > limit_bytes:
            raise OSError(0, f"larger than {limit_bytes // 1024} KiB")
    finally:
        os.close(fd)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise OSError(0, "not UTF-8 text") from None


def _folder_reader(folders: ScenarioFolders | None) -> Callable[[Path], str]:
    """The reader of a scenario's csv files: under the folders only, bounded."""

    def read(path: Path) -> str:
        real = Path(os.path.realpath(path))
        if folders is not None and not folders.holds(real):
            raise OSError(0, "outside the scenario folders")
        return read_bounded(real)

    return read


@dataclass(frozen=True, slots=True)
class ScenarioFile:
    """A scenario a front end may start: the parsed scenario and its TOML text (for the recording)."""

    scenario: Scenario
    toml_text: str
    #: the file read (None: a shipped scenario)
    path: Path | None


def open_scenario(name_or_path: str, folders: ScenarioFolders | None) -> ScenarioFile:
    """A shipped scenario, or a .toml file under `folders` (None: any folder), read bounded and
    parsed. ScenarioRefused (before anything is opened, or when it is not a readable regular file)
    in one line that says nothing of the file; ScenarioError for a readable file that is not a
    valid scenario (the user's own file: its line and field)."""
    from importlib import resources

    path = resolve_scenario_path(name_or_path, folders)
    if path is None:
        text = (resources.files("protocol") / "scenarios" / f"{name_or_path}.toml").read_text()
        return ScenarioFile(load_scenario(name_or_path), text, None)
    try:
        text = read_bounded(path)
    except OSError as exc:
        if folders is None:
            raise ScenarioRefused(f"{name_or_path}: cannot read: {exc.strerror}") from None
        raise ScenarioRefused(refusal_text(name_or_path, folders)) from None
    scenario = parse_scenario(text, source=name_or_path, base_dir=path.parent, read_file=_folder_reader(folders))
    return ScenarioFile(scenario, text, path)
