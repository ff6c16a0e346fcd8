"""The tick compiled ahead of time: `vehicle_tick`, and the batch's `step_chunk`, as an extension
module that loads without numba (docs/batch.md, "The compiled tick").

A process that flies one vehicle on the compiled tick needs one function, and numba's JIT charges
it about 0.5 s of CPU to start (numba's import and its registries) before it loads the cached
machine code. Here the same function, compiled by numba's `pycc` from the same source with the
same options as `sitl.numerics.jit.compiled` (no fastmath, IEEE division), is an ordinary
extension module in a cache folder; importing it takes well under a millisecond and imports no
numba. tests/test_compiled_tick.py holds its records equal to the bit to the JIT's and the Python
tick's. It exports a run of ticks in one call too (sitl.numerics.run_fns.tick_run: the offline
runner's and lockstep's ticks between two setpoints), and the batch kernel (sitl.numerics.chunk_fns.step_chunk), so that
a campaign, a study or a margin process that steps one slice of vehicles loads it in the same
way instead of importing numba and loading the kernel from numba's cache (about 1 s of CPU a
process, docs/benchmarks.md; tests/test_batch.py holds the two kernels equal to the bit). `load()` answers the
tick, `load_entry(name)` any export (EXPORTS).

The module is built once per version of the numerics (its name carries
`sitl.numerics.jit.numerics_digest`, numba's installed copy and the machine, its file name the
interpreter's ABI), by `python -m sitl.numerics.aot` in a child process under a lock, so that
several processes starting at once build it once and the caller's process gets no numba, warning
filter or compiler state from the build; the build needs numba and a C compiler (about 14 s of
CPU). By default the first process that misses it starts that child detached at the lowest
priority and flies numba's JIT itself (a SITL's start does not wait ten seconds, nor a ground
station's start-up timeout); the test suite's first process waits for it instead. `load()`
answers None when it cannot have the module (no numba, no compiler, a folder it cannot write, a
build that failed or not finished yet: said at INFO level): the caller then uses numba's JIT as
before. A failed build leaves `<module>.failed` beside it with the reason, so that later processes
do not try again; the next version of the numerics, or deleting the file, tries again. numba marks
`pycc` as pending deprecation; when it goes, `load()` answers None and nothing else changes.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from sitl.numerics.jit import numerics_digest

logger = logging.getLogger(__name__)

ENTRY = "vehicle_tick"
#: vehicle_tick's arguments (sitl.numerics.tick_fns): state row, constants row, law code, TD due,
#: noise block, its row, reference (3), disturbance moment (3) and torque (3), dt, out row
SIGNATURE = "void(f8[:], f8[:], i8, b1, f8[:, :], i8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8[:])"
CHUNK_ENTRY = "step_chunk"
#: step_chunk's arguments (sitl.numerics.chunk_fns): S, P, ctrl, td_every, noise, ref, t_s, k0,
#: loads, n_loads, rec, rec_row, rec_k0, dt (the dtypes sitl.studies.batch.stepper passes)
CHUNK_SIGNATURE = ("void(f8[:, :], f8[:, :], i8[:], i8[:], f8[:, :, :], f8[:, :], f8[:], i8, f8[:, :, :], i8[:], "
                   "f8[:, :, :], i8[:], i8, f8)")
RUN_ENTRY = "tick_run"
#: tick_run's arguments (sitl.numerics.run_fns): state row, constants row, law code, ticks since
#: arming, TD period, noise block, its first row, reference (3), affine rows, dt, the run's rows
RUN_SIGNATURE = "void(f8[:], f8[:], i8, i8, i8, f8[:, :], i8, f8, f8, f8, f8[:, :], f8, f8[:, :])"
#: what the module exports: name -> (the function in sitl.numerics, its signature)
EXPORTS = {ENTRY: ("tick_fns", SIGNATURE), CHUNK_ENTRY: ("chunk_fns", CHUNK_SIGNATURE),
           RUN_ENTRY: ("run_fns", RUN_SIGNATURE)}
BUILD_TIMEOUT_S = 600.0  #: a build on a loaded machine (about 14 s of CPU when idle)
LOCK_TIMEOUT_S = 660.0  #: waiting for another process's build
_PACKAGE = Path(__file__).resolve().parent
_SUFFIX = importlib.machinery.EXTENSION_SUFFIXES[0]


def _numba_install() -> str:
    """numba's installed copy, found without importing it: its __init__'s path, size and time (an
    upgrade or a reinstall writes a new one); "" without numba."""
    spec = importlib.util.find_spec("numba")
    if spec is None or spec.origin is None:
        return ""
    st = os.stat(spec.origin)
    return f"{spec.origin}:{st.st_size}:{st.st_mtime_ns}"


@functools.cache
def module_name() -> str:
    """The extension module's name: one per numerics source, numba install and machine."""
    machine = os.uname().machine if hasattr(os, "uname") else ""
    key = "\n".join((numerics_digest(), _numba_install(), sys.platform, machine,
                     *(f"{name}:{sig}" for name, (_, sig) in EXPORTS.items())))
    return f"_rdcdrc_tick_{hashlib.sha256(key.encode()).hexdigest()[:16]}"


def cache_folder() -> Path:
    """Where the module is kept: beside the sources, as numba's cache and .pyc files are."""
    return _PACKAGE / "__pycache__"


def module_path() -> Path:
    return cache_folder() / f"{module_name()}{_SUFFIX}"


_loaded: dict[str, Any] = {}  # module name -> the imported module


def _import(path: Path) -> Any:
    name = module_name()
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"{path}: not an extension module")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    missing = [entry for entry in EXPORTS if not hasattr(module, entry)]
    if missing:
        raise ImportError(f"{path}: exports no {', '.join(missing)}")
    return module


#: load()'s build modes: "wait" builds a missing module before answering; "background" starts its
#: build in a detached child and answers None at once (this process flies the JIT, later ones the
#: module); "no" never builds
BUILD_MODES = ("wait", "background", "no")


def load(*, build: str = "background") -> Callable[..., None] | None:
    """The ahead-of-time tick; None if this process cannot have it (why is logged at INFO). A
    missing module is built as `build` says (BUILD_MODES)."""
    return load_entry(ENTRY, build=build)


def load_entry(entry: str, *, build: str = "background") -> Callable[..., None] | None:
    """The module's export `entry` (EXPORTS), as load() answers the tick."""
    if entry not in EXPORTS:
        raise ValueError(f"entry={entry!r}: one of {', '.join(EXPORTS)}")
    if build not in BUILD_MODES:
        raise ValueError(f"build={build!r}: one of {', '.join(BUILD_MODES)}")
    name = module_name()
    if name in _loaded:
        return getattr(_loaded[name], entry)  # type: ignore[no-any-return]
    path = module_path()
    try:
        if not path.exists():
            if build == "no":
                return None
            why = _failed_before(path) or _cannot_build(path)
            if why is None:
                why = _run_builder(path) if build == "wait" else _start_builder(path)
            if why is not None:
                logger.info("compiled tick: no ahead-of-time module (%s); numba's JIT flies it", why)
                return None
            if not path.exists():
                return None  # being built in the background (said by _start_builder)
        module = _import(path)
    except (ImportError, OSError) as e:
        logger.info("compiled tick: the ahead-of-time module %s does not load (%s); numba's JIT flies it", path, e)
        return None
    _loaded[name] = module
    return getattr(module, entry)  # type: ignore[no-any-return]


@contextlib.contextmanager
def _locked(folder: Path, name: str) -> Iterator[None]:
    import fcntl  # POSIX; ImportError elsewhere (load() then answers None)

    with open(folder / f"{name}.lock", "a+b") as f:
        deadline = time.monotonic() + LOCK_TIMEOUT_S
        while not _try_lock(f.fileno()):
            if time.monotonic() > deadline:
                raise OSError(f"another process held the build lock for {LOCK_TIMEOUT_S:g} s")
            time.sleep(0.05)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)


def _try_lock(fd: int) -> bool:
    """Take the build lock on fd if no other process holds it; whether it was taken."""
    import fcntl

    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def _lock_held(folder: Path, name: str) -> bool:
    """True while another process holds the build lock (a build under way)."""
    import fcntl

    try:
        f = open(folder / f"{name}.lock", "a+b")
    except OSError:
        return False
    with f:
        if not _try_lock(f.fileno()):
            return True
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    return False


def _failure_path(path: Path) -> Path:
    return path.with_name(f"{module_name()}.failed")


def _failed_before(path: Path) -> str | None:
    """Why the last build of this very module failed, if it did (so that every process that starts
    does not spend seconds failing again: a changed law or numba is a new module, tried anew)."""
    try:
        text = _failure_path(path).read_text(errors="replace").strip()
    except OSError:
        return None
    return f"its build failed before: {text} (delete {_failure_path(path)} to try again)"


def _compiler() -> str | None:
    """The C compiler the build would use ($CC, else the interpreter's), if it is on the PATH."""
    import shlex
    import shutil
    import sysconfig

    words = shlex.split(os.environ.get("CC") or str(sysconfig.get_config_var("CC") or "cc"))
    return shutil.which(words[0]) if words else None


def _cannot_build(path: Path) -> str | None:
    """Why no build can start here (no numba, no compiler, a folder it cannot write), or None."""
    if importlib.util.find_spec("numba") is None:
        return "numba is not installed"
    if _compiler() is None:
        return "no C compiler ($CC, or the one Python was built with) on the PATH"
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"{folder}: {e.strerror or e}"
    if not os.access(folder, os.W_OK):
        return f"{folder} is not writable"
    return None


def _builder_command(path: Path, *, background: bool) -> tuple[list[str], dict[str, str]]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(_PACKAGE.parents[1]), env.get("PYTHONPATH"))))
    return [sys.executable, "-m", "sitl.numerics.aot", "--build", str(path), *(["--nice"] if background else [])], env


def _run_builder(path: Path) -> str | None:
    """Build in a child and wait for it; why it failed, or None."""
    import subprocess

    cmd, env = _builder_command(path, background=False)
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=BUILD_TIMEOUT_S + LOCK_TIMEOUT_S,
                              env=env, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        return f"the build took longer than {BUILD_TIMEOUT_S + LOCK_TIMEOUT_S:g} s"
    if done.returncode != 0 or not path.exists():
        tail = (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1][:300]
        return f"the build failed: {tail}"
    return None


def _start_builder(path: Path) -> str | None:
    """Start the build in a detached child at the lowest priority (it outlives this process if it
    must), and do not wait: this process flies the JIT; why it could not start, or None."""
    import subprocess

    if _lock_held(path.parent, module_name()):
        return "being built by another process"
    cmd, env = _builder_command(path, background=True)
    try:
        subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    except OSError as e:
        return f"the build could not start: {e.strerror or e}"
    logger.info("compiled tick: building the ahead-of-time module %s in the background (once, about 14 s of "
                "CPU); numba's JIT flies this process", path.name)
    return None


def build_once(path: Path) -> int:
    """The builder child's work: under the lock, build the module at path unless it is there or
    its build failed before; on a failure, leave the marker with the reason. 0 if the module is
    there at the end, else 1."""
    folder = path.parent
    with _locked(folder, module_name()):
        if path.exists():
            return 0  # built by another process while this one waited
        if _failed_before(path) is not None:
            return 1  # failed in another process while this one waited
        try:
            build(path)
        except Exception as exc:  # noqa: BLE001 - whatever numba, llvmlite or the compiler raise is the reason kept
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[-1][:300]
            with contextlib.suppress(OSError):
                _failure_path(path).write_text(f"{type(exc).__name__}: {reason}\n")
            sys.stderr.write(f"ahead-of-time build failed: {type(exc).__name__}: {reason}\n")
            return 1
        for old in folder.glob(f"_rdcdrc_tick_*{_SUFFIX}"):  # the modules of earlier numerics
            if old != path:
                with contextlib.suppress(OSError):
                    old.unlink()
                for leftover in (".lock", ".failed"):
                    with contextlib.suppress(OSError):
                        old.with_name(old.name[:-len(_SUFFIX)] + leftover).unlink()
    return 0


def build(path: Path) -> None:
    """Compile the EXPORTS (vehicle_tick, step_chunk, tick_run) into the extension module at path (written
    whole: built in a temporary folder beside it, then renamed). Needs numba and a C compiler."""
    import tempfile
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pycc's pending-deprecation notice (see the module docstring)
        import importlib

        from numba.pycc import CC

        from sitl.numerics.jit import compiled

        with tempfile.TemporaryDirectory(dir=path.parent, prefix=".build-") as tmp:
            cc = CC(module_name())
            cc.output_dir = tmp
            for entry, (source, signature) in EXPORTS.items():
                fn = getattr(importlib.import_module(f"sitl.numerics.{source}"), entry)
                jitted: Any = compiled(fn)  # the callees resolved to their compiled forms, as the JIT flies
                cc.export(entry, signature)(jitted.py_func)
            cc.compile()
            built = Path(tmp) / f"{module_name()}{_SUFFIX}"
            if not built.exists():
                found = sorted(p.name for p in Path(tmp).iterdir())
                raise OSError(f"pycc wrote {found}, not {built.name}")
            os.replace(built, path)


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m sitl.numerics.aot",
                                     description="build the ahead-of-time compiled tick")
    parser.add_argument("--build", metavar="PATH", type=Path, help="the extension module to write")
    parser.add_argument("--nice", action="store_true", help="at the lowest CPU priority (a background build)")
    args = parser.parse_args(argv)
    if args.nice and hasattr(os, "nice"):
        os.nice(19)  # lowest priority: a real-time loop or a ground station may be running beside it
    path: Path = args.build or module_path()
    if path.name != f"{module_name()}{_SUFFIX}":
        parser.error(f"the module's file must be named {module_name()}{_SUFFIX}")
    return build_once(path)


if __name__ == "__main__":
    raise SystemExit(main())
