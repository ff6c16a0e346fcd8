"""The TUI in a real terminal: `python -m gcs --lockstep` (the real entry point, with its own
embedded SITL) in tmux; keys sent with send-keys, the screen read with capture-pane."""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import time
import uuid

import pytest

TMUX = shutil.which("tmux") or ("/usr/bin/tmux" if os.path.exists("/usr/bin/tmux") else None)
pytestmark = pytest.mark.skipif(TMUX is None, reason="tmux is not installed")


def _tmux(*args: str) -> str:
    return subprocess.run([TMUX, *args], check=True, capture_output=True, text=True, timeout=10).stdout


class Pane:
    def __init__(self, command: str, width: int, height: int) -> None:
        self.name = f"tui-test-{uuid.uuid4().hex[:8]}"
        _tmux("new-session", "-d", "-s", self.name, "-x", str(width), "-y", str(height), command)
        _tmux("set-option", "-t", self.name, "remain-on-exit", "on")
        _tmux("resize-window", "-t", self.name, "-x", str(width), "-y", str(height))

    def text(self) -> str:
        return _tmux("capture-pane", "-p", "-t", self.name)

    def keys(self, *keys: str) -> None:
        _tmux("send-keys", "-t", self.name, *keys)

    def wait(self, needle: str, timeout_s: float = 20.0) -> str:
        t0 = time.monotonic()
        while True:
            screen = self.text()
            if needle in screen:
                return screen
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"{needle!r} not on the screen after {timeout_s:g} s:\n{screen}")
            time.sleep(0.1)

    def dead(self) -> bool:
        return _tmux("display-message", "-p", "-t", self.name, "#{pane_dead}").strip() == "1"

    def close(self) -> None:
        subprocess.run([TMUX, "kill-session", "-t", self.name], capture_output=True, timeout=10)


def test_tui_in_tmux(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    # COLUMNS/LINES from the tmux server's environment would override the pane's real size
    cmd = (f"unset COLUMNS LINES; cd {shlex.quote(root)} && exec env PYTHONPATH=. {shlex.quote(sys.executable)} "
           f"-m gcs --lockstep --log-dir {shlex.quote(str(tmp_path))}")
    pane = Pane(cmd, 100, 30)
    try:
        pane.wait("LINK OK", 25.0)
        screen = pane.wait("Disturbance roll", 5.0)
        assert "disarmed" in screen and "RDCDRC/paper" in screen
        assert "Attitude deg" in screen and "Disturbance roll" in screen  # 100x30: four plots
        assert "a Arm/Disarm" in screen  # the footer
        pane.keys("a")
        screen = pane.wait("ARMED")
        pane.wait("arm: accepted")
        pane.keys("Right", "Right")
        pane.wait("ref +10 +0 +0")
        pane.keys("r")
        pane.wait("hang the roll weight")
        pane.keys("F3")
        screen = pane.wait("CTRL_PRESET")
        assert "Baseline gain preset" in screen or "Range" in screen
        pane.keys("F2", "?")
        pane.wait("What it does")
        pane.keys("Escape")  # alone: ESC then a key at once would read as alt+key
        t0 = time.monotonic()
        while "What it does" in pane.text():
            assert time.monotonic() - t0 < 5.0, "the help screen did not close"
            time.sleep(0.1)
        pane.keys("a")
        pane.wait("disarmed")
        pane.keys("q")
        t0 = time.monotonic()
        while not pane.dead():
            assert time.monotonic() - t0 < 15.0, "the TUI did not quit"
            time.sleep(0.1)
        t0 = time.monotonic()
        status = ""
        while not status and time.monotonic() - t0 < 5.0:  # tmux can report the pane dead before its status
            status = _tmux("display-message", "-p", "-t", pane.name, "#{pane_dead_status}").strip()
            if not status:
                time.sleep(0.1)
        assert status == "0", f"exit status {status!r}:\n{pane.text()}"
    finally:
        pane.close()
