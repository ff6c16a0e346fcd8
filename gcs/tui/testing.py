"""Helpers for the TUI's tests and benchmark: a SITL child process and waiting in Pilot."""

from __future__ import annotations

import asyncio
import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass

_LISTEN = re.compile(r"listening on\s+(\S+):(\d+)")


@dataclass
class SitlProcess:
    proc: subprocess.Popen
    host: str
    port: int

    @property
    def connection(self) -> str:
        return f"udpout:{self.host}:{self.port}"

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        for s in (self.proc.stdout, self.proc.stderr):
            if s is not None:
                s.close()


def start_sitl(lockstep: bool = True, extra: tuple[str, ...] = (), timeout_s: float = 20.0) -> SitlProcess:
    """`python -m sitl --listen 127.0.0.1:0 [--lockstep] --no-log`, after its `listening on` line."""
    cmd = [sys.executable, "-m", "sitl", "--listen", "127.0.0.1:0", "--no-log", *extra]
    if lockstep:
        cmd.append("--lockstep")
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True, bufsize=1, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        m = _LISTEN.search(line)
        if m:
            return SitlProcess(proc, m.group(1), int(m.group(2)))
    proc.kill()
    raise RuntimeError(f"the SITL did not start: {' '.join(cmd)}")


async def wait_for(pilot, predicate, timeout_s: float = 10.0, step_s: float = 0.05, what: str = "condition") -> float:
    """Let the app run until predicate() is true; returns the seconds it took (AssertionError on timeout)."""
    t0 = time.monotonic()
    while not predicate():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await pilot.pause(step_s)
    if os.environ.get("TUI_TEST_TIMING"):
        print(f"[wait_for] {what}: {time.monotonic() - t0:.2f} s", flush=True)
    return time.monotonic() - t0


async def settle(pilot, seconds: float) -> None:
    await asyncio.sleep(seconds)
    await pilot.pause()


def async_test(fn):
    """Run an async test function with asyncio.run (no pytest plugin needed); fixtures still apply."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        return asyncio.run(fn(*args, **kwargs))

    return wrapper
