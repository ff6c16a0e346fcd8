"""The one way to start a SITL child: `python -m sitl` as a process (not an import of `sitl`).

`EmbeddedSitl` is used by `gcs` itself (no --connect), by the TUI and by the tests. It starts

    sys.executable -m sitl --listen HOST:PORT [--lockstep] [--signing-key F]
                           [--log-dir D | --no-log] [extra args...]

with port 0 by default (the SITL binds a free port and says which), reads the
`listening on HOST:PORT` line from its stdout and gives `connection_string`
(`udpout:HOST:PORT`). `log_dir` is the folder of the SITL's onboard log (None: no onboard
log); `onboard_logs()` lists the onboard logs this child wrote.

The child never outlives its parent:
- PR_SET_PDEATHSIG (SIGTERM), set in the child between fork and exec, fires when the GCS
  dies without cleaning up (SIGKILL). It fires when the *thread* that forked the child
  exits: start the child from a thread that lives as long as the GCS (the main thread);
- it runs in its own session, so a Ctrl-C in the terminal reaches only the GCS, which then
  disarms and stops the child itself, quietly;
- `stop()` (also on leaving the context, and at interpreter exit through atexit) sends
  SIGTERM, on which the SITL closes its onboard log, then SIGKILL after `stop_timeout_s`.

The child's stdout and stderr are drained on threads into the log (the last lines are
kept for error messages; a stderr line saying its onboard log stopped is kept in
`onboard_log_errors()`). `exit_reason()` says why a child that is gone went (a signal, an
exit code): the ground station ends a flight whose vehicle process exited.
`set_parent_death_signal()` is the same PR_SET_PDEATHSIG for a process that starts itself
some other way (the TUI's engine child).
"""

from __future__ import annotations

import atexit
import ctypes
import ctypes.util
import logging
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
_LISTEN_RE = re.compile(r"listening on\s+(\S+):(\d+)")
#: the reason in the SITL's "onboard log PATH: REASON; logging stopped"
_LOG_STOPPED_RE = re.compile(r"onboard log \S+\.mcap: (.*)$")
#: the SITL's stderr line naming the onboard log it opened (sitl/runners/server.py)
_LOG_OPENED_RE = re.compile(r"onboard log (\S+\.mcap)$")
#: the onboard log's file names (sitl-<UTC time>.mcap)
ONBOARD_LOG_GLOB = "sitl-*.mcap"
#: how the SITL's stderr line ends when its onboard log stops (sitl/onboard/log.py)
ONBOARD_LOG_STOPPED_MARK = "; logging stopped"


class EmbeddedSitlError(RuntimeError):
    """The child SITL did not start (its last output lines are in the message)."""


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """Linux: have the calling process get `sig` when the thread that forked it exits.
    False where not available (then atexit and stop() still apply)."""
    if not sys.platform.startswith("linux"):
        return False
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6", use_errno=True)
        status: int = libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        return status == 0
    except (OSError, AttributeError):
        return False


def _child_setup(parent_pid: int) -> Callable[[], None]:
    """What the child runs between fork and exec: the death signal, then a check that the
    parent did not die before it was set (the signal would never come)."""

    def setup() -> None:
        set_parent_death_signal(signal.SIGTERM)
        if os.getppid() != parent_pid:
            os._exit(1)

    return setup


class EmbeddedSitl:
    """A local SITL child process (see the module docstring); a context manager.

    lockstep: the SITL's lockstep clock. signing_key_path: its --signing-key. log_dir:
    the onboard log's folder (None: --no-log). extra_args: more SITL arguments (e.g.
    ["--param", "SIM_SEED=3"]). host/port: where it listens (port 0: a free one).
    start_timeout_s: how long to wait for `listening on`. cwd: its working folder.
    """

    def __init__(self, *, lockstep: bool = False, signing_key_path: str | Path | None = None,
                 log_dir: str | Path | None = None, extra_args: Sequence[str] = (),
                 host: str = "127.0.0.1", port: int = 0, start_timeout_s: float = 20.0,
                 stop_timeout_s: float = 5.0, cwd: str | Path | None = None,
                 python: str = sys.executable) -> None:
        self.lockstep = lockstep
        self.signing_key_path = signing_key_path
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.extra_args = list(extra_args)
        self.host = host
        self.port = port
        self.start_timeout_s = start_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.cwd = cwd
        self.python = python
        self.proc: subprocess.Popen[str] | None = None
        self.address: tuple[str, int] | None = None
        self._lines: deque[str] = deque(maxlen=40)
        self._listen = threading.Event()
        self._threads: list[threading.Thread] = []
        self._logs_before: set[Path] = set()
        self._spawned_at = 0.0
        self._log_stopped: list[str] = []
        self._logs_said: list[Path] = []

    def command_line(self) -> list[str]:
        cmd = [self.python, "-m", "sitl", "--listen", f"{self.host}:{self.port}"]
        if self.lockstep:
            cmd.append("--lockstep")
        if self.signing_key_path is not None:
            cmd += ["--signing-key", str(self.signing_key_path)]
        if self.log_dir is None:
            cmd.append("--no-log")
        else:
            cmd += ["--log-dir", str(self.log_dir)]
        return cmd + self.extra_args

    @property
    def connection_string(self) -> str:
        if self.address is None:
            raise RuntimeError("the embedded SITL has not started")
        return f"udpout:{self.address[0]}:{self.address[1]}"

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    def _onboard_files(self) -> set[Path]:
        if self.log_dir is None:
            return set()
        folder = self.log_dir if self.log_dir.is_absolute() or self.cwd is None else Path(self.cwd) / self.log_dir
        folder = folder.absolute()
        try:
            return set(folder.glob(ONBOARD_LOG_GLOB))
        except OSError:
            return set()

    def onboard_logs(self) -> list[Path]:
        """The onboard logs this child said it opened (its stderr's `onboard log PATH`; several children
        may share log_dir), else those that appeared in log_dir since it started (sorted by name)."""
        said = [p for p in self._logs_said if p.exists()]
        if said:
            return sorted(said)
        return sorted(self._onboard_files() - self._logs_before)

    def start(self) -> EmbeddedSitl:
        """Start the child and wait for its address; EmbeddedSitlError if it does not come up."""
        return self.spawn().wait_ready()

    def spawn(self) -> EmbeddedSitl:
        """Start the child without waiting for it (its Python starts up while the caller does
        other work); `wait_ready()` then waits for its address. EmbeddedSitlError if it cannot
        be started at all. Idempotent."""
        if self.proc is not None:
            return self
        cmd = self.command_line()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._logs_before = self._onboard_files()
        self._spawned_at = time.monotonic()
        log.info("starting the embedded SITL: %s", " ".join(cmd))
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, bufsize=1, env=env, cwd=self.cwd,
                                         start_new_session=True,
                                         preexec_fn=_child_setup(os.getpid()))
        except OSError as exc:
            raise EmbeddedSitlError(f"cannot start the SITL ({' '.join(cmd)}): {exc}") from None
        atexit.register(self.stop)
        for name, stream in (("stdout", self.proc.stdout), ("stderr", self.proc.stderr)):
            t = threading.Thread(target=self._drain, args=(stream, name), name=f"sitl-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def wait_ready(self) -> EmbeddedSitl:
        """Wait (start_timeout_s from the spawn) for the child's `listening on` line; EmbeddedSitlError
        (the child stopped) if it exits or does not say it in time."""
        proc = self.spawn().proc
        assert proc is not None
        deadline = self._spawned_at + self.start_timeout_s
        while not self._listen.wait(0.05):
            if proc.poll() is not None or time.monotonic() > deadline:
                for t in self._threads:
                    t.join(0.5)
                why = (f"exited with code {proc.returncode}" if proc.poll() is not None
                       else f"did not say 'listening on' within {self.start_timeout_s:g} s")
                self.stop()
                tail = "\n".join(self._lines)
                raise EmbeddedSitlError(f"the embedded SITL {why}" + (f"; its last output:\n{tail}" if tail else ""))
        return self

    def _drain(self, stream: IO[str], name: str) -> None:
        for line in stream:
            line = line.rstrip("\n")
            self._lines.append(line)
            if name == "stderr" and ONBOARD_LOG_STOPPED_MARK in line:
                said = line.split(ONBOARD_LOG_STOPPED_MARK)[0]
                m = _LOG_STOPPED_RE.search(said)
                self._log_stopped.append(m.group(1) if m else said)
            elif name == "stderr" and (opened := _LOG_OPENED_RE.search(line)) is not None:
                path = Path(opened.group(1))
                self._logs_said.append((path if path.is_absolute() else Path(self.cwd or ".") / path).absolute())
            if not self._listen.is_set() and name == "stdout":
                m = _LISTEN_RE.search(line)
                if m:
                    self.address = (m.group(1), int(m.group(2)))
                    self._listen.set()
            log.debug("sitl %s: %s", name, line)

    def output_tail(self) -> list[str]:
        """The child's last output lines (stdout and stderr interleaved)."""
        return list(self._lines)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def exit_reason(self) -> str | None:
        """Why the child is gone, in words ("was killed by signal 9 (SIGKILL)", "exited with code 1");
        None while it runs (or before it started)."""
        proc = self.proc
        code = proc.poll() if proc is not None else None
        if code is None:
            return None
        if code < 0:
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = "an unknown signal"
            return f"was killed by signal {-code} ({name})"
        return f"exited with code {code}"

    def onboard_log_errors(self) -> list[str]:
        """What the child said on stderr when its onboard log stopped (empty: it did not)."""
        return list(self._log_stopped)

    def terminate(self) -> None:
        """Ask the child to stop (SIGTERM) without waiting: several children close their onboard
        logs at once; `stop()` then waits."""
        proc = self.proc
        if proc is not None and proc.poll() is None:
            proc.terminate()

    def stop(self, timeout_s: float | None = None) -> int | None:
        """Terminate the child (SIGTERM, then SIGKILL after timeout_s, default stop_timeout_s);
        returns its exit code (None if it never started). Idempotent."""
        proc = self.proc
        if proc is None:
            return None
        atexit.unregister(self.stop)
        wait_s = self.stop_timeout_s if timeout_s is None else timeout_s
        if proc.poll() is None:
            proc.terminate()  # again after terminate(): the SITL's handler only sets its stop flag
            try:
                proc.wait(wait_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for t in self._threads:
            t.join(1.0)
        return proc.returncode

    def kill(self) -> int | None:
        """SIGKILL the child at once (a vehicle that vanishes, for tests); returns its exit code."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.kill()
        proc.wait()
        return self.stop()

    def __enter__(self) -> EmbeddedSitl:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
