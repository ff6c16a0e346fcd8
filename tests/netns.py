"""A network namespace of its own for a command that binds a fixed port (no tests here).

The README's commands bind the ports they name (`sitl` binds 127.0.0.1:14560, `--foxglove 8765`);
run in the host's network they would clash with a user's own `sitl` and with each other. Here each
runs in a network namespace of its own (`unshare -n`, loopback brought up), so the port is bound
there and nowhere else. The test's own probes must live in that namespace too: `Isolation.make`
builds them (a MavClient, a Foxglove client) on a short-lived thread that first joins the
command's namespace with setns(2) (a socket stays in the namespace it was made in; a thread's
network namespace is its own), and `Isolation.enter` prefixes a second command (MAVProxy, the TUI
in tmux) with `nsenter` so it runs there.

Joining needs CAP_SYS_ADMIN (root): a user namespace (`unshare -rn`) can be made without it, but
setns(2) into its network namespace cannot, so without root (or without `unshare`, `nsenter` and
`ip`) the fallback is the host's network, one such command at a time per port under a file lock.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import functools
import os
import shlex
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

CLONE_NEWNET = 0x40000000
T = TypeVar("T")


@functools.cache
def namespaces_available() -> bool:
    """Root, and `unshare -n` with loopback up works on this machine."""
    if os.geteuid() != 0 or not all(shutil.which(t) for t in ("unshare", "nsenter", "ip")):
        return False
    try:
        done = subprocess.run(["unshare", "-n", "sh", "-c", "ip link set lo up"], capture_output=True,
                              timeout=30, stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def _ns_path(pid: int) -> str:
    return f"/proc/{pid}/ns/net"


class Isolation:
    """Where fixed-port commands run: each in its own network namespace, or (fallback) the host's."""

    def __init__(self, isolated: bool) -> None:
        self.isolated = isolated

    def argv(self, command: str) -> list[str]:
        """The argv that runs `command` (by bash, as written): in a fresh network namespace if isolated."""
        if not self.isolated:
            return ["bash", "-c", f"exec {command}"]
        return ["unshare", "-n", "sh", "-c", 'ip link set lo up && exec bash -c "exec $0"', command]

    def check(self, pid: int) -> None:
        """`pid` is in a namespace other than ours (it may be asked before unshare(2) ran: never, as used)."""
        if self.isolated and os.stat(_ns_path(pid)).st_ino == os.stat(_ns_path(os.getpid())).st_ino:
            raise AssertionError(f"process {pid} is still in the host's network namespace")

    def enter(self, pid: int, command: str) -> str:
        """A shell command that runs `command` in the network namespace of process `pid`."""
        if not self.isolated:
            return command
        self.check(pid)
        return f"nsenter --net={_ns_path(pid)} bash -c {shlex.quote(command)}"

    def make(self, pid: int, factory: Callable[[], T]) -> T:
        """`factory()`, its sockets made in the network namespace of process `pid`."""
        if not self.isolated:
            return factory()
        self.check(pid)
        got: list[T] = []
        failed: list[BaseException] = []

        def joined() -> None:
            try:
                libc = ctypes.CDLL(None, use_errno=True)
                fd = os.open(_ns_path(pid), os.O_RDONLY)
                try:
                    if libc.setns(fd, CLONE_NEWNET) != 0:
                        err = ctypes.get_errno()
                        raise OSError(err, f"setns into {_ns_path(pid)}: {os.strerror(err)}")
                finally:
                    os.close(fd)
                got.append(factory())
            except BaseException as e:  # handed to the caller's thread
                failed.append(e)

        thread = threading.Thread(target=joined, name="netns-probe")
        thread.start()
        thread.join()
        if failed:
            raise failed[0]
        return got[0]


@contextlib.contextmanager
def port_lock(port: int) -> Iterator[None]:
    """One command at a time on a fixed port of the host's network (the fallback)."""
    with open(Path(tempfile.gettempdir()) / f"rdcdrc-readme-{port}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


@contextlib.contextmanager
def isolation(ports: list[int]) -> Iterator[Isolation]:
    """A namespace per command when available; else the host's network with `ports` locked."""
    if namespaces_available():
        yield Isolation(True)
        return
    with contextlib.ExitStack() as stack:
        for port in sorted(set(ports)):
            stack.enter_context(port_lock(port))
        yield Isolation(False)
