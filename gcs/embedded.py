"""The embedded SITL: with no --connect, the GCS runs `python -m sitl` as a child process.

`EmbeddedSitl` starts ``sys.executable -m sitl --listen 127.0.0.1:0 [--lockstep]
[--signing-key F] [--no-log | --log-dir D]``, reads the ``listening on HOST:PORT`` line
from its stdout, and gives the connection string ``udpout:HOST:PORT``. The child is
stopped on `stop()` / leaving the context, at interpreter exit (atexit), and, through
PR_SET_PDEATHSIG set in the child before exec, when the GCS dies without cleaning up
(SIGKILL). The child's stdout and stderr are drained on threads into the log (the last
lines are kept for error messages).

PR_SET_PDEATHSIG fires when the *thread* that forked the child exits: start the child
from a thread that lives as long as the GCS (the main thread).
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
from pathlib import Path
from typing import IO, Sequence

log = logging.getLogger(__name__)

PR_SET_PDEATHSIG = 1
_LISTEN_RE = re.compile(r"listening on\s+(\S+):(\d+)")


class EmbeddedSitlError(RuntimeError):
    """The child SITL did not start (its last output lines are in the message)."""


def _set_pdeathsig() -> None:  # runs in the child between fork and exec
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except OSError:
        pass  # not Linux: atexit and stop() still apply


class EmbeddedSitl:
    """A local SITL child process (see the module docstring).

    lockstep, signing_key_path: passed through. log_dir: the onboard log's folder (None:
    --no-log). extra_args: more SITL arguments. start_timeout_s: how long to wait for
    the `listening on` line.
    """

    def __init__(self, *, lockstep: bool = False, signing_key_path: str | Path | None = None,
                 log_dir: str | Path | None = None, extra_args: Sequence[str] = (),
                 host: str = "127.0.0.1", port: int = 0, start_timeout_s: float = 20.0,
                 python: str = sys.executable) -> None:
        self.lockstep = lockstep
        self.signing_key_path = signing_key_path
        self.log_dir = log_dir
        self.extra_args = list(extra_args)
        self.host = host
        self.port = port
        self.start_timeout_s = start_timeout_s
        self.python = python
        self.proc: subprocess.Popen | None = None
        self.address: tuple[str, int] | None = None
        self._lines: deque[str] = deque(maxlen=40)
        self._listen = threading.Event()
        self._threads: list[threading.Thread] = []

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

    def start(self) -> "EmbeddedSitl":
        cmd = self.command_line()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        log.info("starting the embedded SITL: %s", " ".join(cmd))
        try:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, bufsize=1, env=env,
                                         preexec_fn=_set_pdeathsig if sys.platform.startswith("linux") else None)
        except OSError as exc:
            raise EmbeddedSitlError(f"cannot start the SITL ({' '.join(cmd)}): {exc}") from None
        atexit.register(self.stop)
        for name, stream in (("stdout", self.proc.stdout), ("stderr", self.proc.stderr)):
            t = threading.Thread(target=self._drain, args=(stream, name), name=f"sitl-{name}", daemon=True)
            t.start()
            self._threads.append(t)
        deadline = time.monotonic() + self.start_timeout_s
        while not self._listen.wait(0.05):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                for t in self._threads:
                    t.join(0.5)
                why = (f"exited with code {self.proc.returncode}" if self.proc.poll() is not None
                       else f"did not say 'listening on' within {self.start_timeout_s:g} s")
                self.stop()
                tail = "\n".join(self._lines)
                raise EmbeddedSitlError(f"the embedded SITL {why}" + (f"; its last output:\n{tail}" if tail else ""))
        return self

    def _drain(self, stream: IO[str], name: str) -> None:
        for line in stream:
            line = line.rstrip("\n")
            self._lines.append(line)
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

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """Terminate the child (SIGTERM, then SIGKILL after timeout_s); returns its exit code."""
        proc = self.proc
        if proc is None:
            return None
        atexit.unregister(self.stop)
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for t in self._threads:
            t.join(1.0)
        return proc.returncode

    def __enter__(self) -> "EmbeddedSitl":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
