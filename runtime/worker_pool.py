"""The campaign's worker processes (docs/campaigns.md, "Running"): the parent knows which task
each worker holds, a worker that dies is seen at once (its task and the items it had sent are
the parent's to act on) and replaced, a task's items arrive one by one as the worker yields
them, and a worker asked to stop does so between two items.

Like runtime.workers.flight_pool's, the workers are started as `runtime.workers.start_method()`
says (forked from a process without other threads, so they inherit what it loaded and
compiled), are deaf to Ctrl-C (only the parent acts on it), end on SIGTERM, and die with their
parent (PR_SET_PDEATHSIG: SIGKILL when the parent goes, however it goes), so no worker is left
behind as an orphan.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import multiprocessing.connection as mpc
import os
import signal
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from runtime.workers import start_method

__all__ = ["DIED", "DONE", "ERROR", "ITEM", "WorkerEvent", "WorkerPool", "die_with_parent"]

#: prctl(2) option: the signal a process gets when its parent dies
PR_SET_PDEATHSIG = 1

#: events: an item of a task, the task's end, an exception that ended it, the worker died
ITEM, DONE, ERROR, DIED = "item", "done", "error", "died"
#: messages to a worker: a task, "stop after the item you are on", "exit"
_TASK, _STOP, _EXIT = "task", "stop", "exit"


def die_with_parent() -> None:
    """In a child: SIGKILL when the parent process dies (Linux; elsewhere nothing). If the parent
    is already gone (it died between the start and this call), exit now."""
    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # no prctl: the parent's own cleanup still ends the workers
        return
    if os.getppid() != parent or parent == 1:
        os._exit(1)


def _worker_signals() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    die_with_parent()


def _serve(conn: mpc.Connection, fn: Callable[[Any], Iterable[Any]]) -> None:
    """A worker's loop: run each task it is sent, sending each item fn yields; between two
    items, a stop request ends the task early (then said DONE)."""
    _worker_signals()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == _EXIT:
            return
        if msg[0] == _STOP:
            continue  # a stop that came after its task ended
        key, payload = msg[1], msg[2]
        told = ""
        try:
            for item in fn(payload):
                conn.send((ITEM, key, item))
                if conn.poll():
                    told = conn.recv()[0]
                    if told in (_STOP, _EXIT):
                        break
        except Exception as exc:  # a fault in the task: the parent names it in its rows
            conn.send((ERROR, key, f"{type(exc).__name__}: {exc}"))
        else:
            conn.send((DONE, key, None))
        if told == _EXIT:
            return


@dataclass(frozen=True, slots=True)
class WorkerEvent:
    """What happened in a worker: an item of a task (ITEM), its end (DONE), the exception that
    ended it (ERROR, its text), or the worker died holding it (DIED, the exit code: -9 = SIGKILL)."""

    kind: str
    key: Any
    value: Any = None


class _Worker:
    __slots__ = ("process", "conn", "key")

    def __init__(self, process: Any, conn: mpc.Connection) -> None:
        self.process = process
        self.conn = conn
        self.key: Any = None  # the task it holds, None when idle


class WorkerPool:
    """`workers` processes running fn(payload) -> items for each task given (see the top).

    submit() gives a task to an idle worker; events() waits up to timeout_s and says what
    happened. A worker that died is replaced at once."""

    def __init__(self, workers: int, fn: Callable[[Any], Iterable[Any]]) -> None:
        method = start_method()
        self._ctx: Any = mp.get_context(method) if method is not None else mp.get_context()
        self._fn = fn
        self._workers = [self._start() for _ in range(max(1, workers))]

    def _start(self) -> _Worker:
        parent_end, child_end = self._ctx.Pipe(duplex=True)
        p = self._ctx.Process(target=_serve, args=(child_end, self._fn), daemon=True)
        p.start()
        child_end.close()
        return _Worker(p, parent_end)

    @property
    def pids(self) -> list[int]:
        return [int(w.process.pid) for w in self._workers if w.process.pid is not None]

    def idle(self) -> int:
        return sum(1 for w in self._workers if w.key is None)

    def submit(self, key: Any, payload: Any) -> None:
        """Give a task to an idle worker (ValueError if none is idle)."""
        w = next((w for w in self._workers if w.key is None), None)
        if w is None:
            raise ValueError("no idle worker")
        w.key = key
        w.conn.send((_TASK, key, payload))

    def stop_tasks(self) -> None:
        """Ask every busy worker to end its task after the item it is on."""
        for w in self._workers:
            if w.key is not None:
                try:
                    w.conn.send((_STOP,))
                except OSError:
                    pass  # it died: events() says so

    def events(self, timeout_s: float) -> list[WorkerEvent]:
        """What happened within timeout_s (nothing: an empty list)."""
        by_conn = {w.conn: w for w in self._workers}
        by_sentinel = {w.process.sentinel: w for w in self._workers}
        ready = mpc.wait([*by_conn, *by_sentinel], timeout_s)
        out: list[WorkerEvent] = []
        dead: list[_Worker] = []
        for r in ready:
            w = by_conn.get(r) if isinstance(r, mpc.Connection) else by_sentinel.get(r)
            if w is None:
                continue
            if isinstance(r, mpc.Connection):
                try:
                    while w.conn.poll():
                        out.append(self._message(w, w.conn.recv()))
                except (EOFError, OSError):
                    pass
            if not w.process.is_alive() and w not in dead:
                dead.append(w)
        for w in dead:
            try:  # what it sent before it died
                while w.conn.poll():
                    out.append(self._message(w, w.conn.recv()))
            except (EOFError, OSError):
                pass
            w.process.join(5.0)
            if w.key is not None:
                out.append(WorkerEvent(DIED, w.key, w.process.exitcode))
            w.conn.close()
            self._workers[self._workers.index(w)] = self._start()
        return out

    def _message(self, w: _Worker, msg: tuple[str, Any, Any]) -> WorkerEvent:
        kind, key, value = msg
        if kind in (DONE, ERROR):
            w.key = None
        return WorkerEvent(kind, key, value)

    def close(self, kill: bool = False, timeout_s: float = 10.0) -> None:
        """End every worker: asked to exit (kill: SIGKILL now), killed if it has not exited
        after timeout_s, and reaped."""
        for w in self._workers:
            if kill:
                w.process.kill()
            else:
                try:
                    w.conn.send((_EXIT,))
                except OSError:
                    pass
        for w in self._workers:
            w.process.join(timeout_s if not kill else 5.0)
            if w.process.exitcode is None:
                w.process.kill()
                w.process.join(5.0)
            w.conn.close()
        self._workers = []
