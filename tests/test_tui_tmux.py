"""The TUI in a real terminal: `python -m gcs --lockstep` (the real entry point, with its own
embedded SITL) in tmux; keys sent with send-keys, the screen read with capture-pane.

Robust on a busy machine: every step waits for what it needs on the screen (generous
deadlines, no sleeps standing in for a condition); the TUI's exit status is written by the
shell that ran it (tmux itself can leave an exited pane process unreaped for a long while
under load, so its #{pane_dead_status} stays empty); each test has its own tmux server.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import pytest
from waits import wait_until

TMUX = shutil.which("tmux") or ("/usr/bin/tmux" if os.path.exists("/usr/bin/tmux") else None)
pytestmark = pytest.mark.skipif(TMUX is None, reason="tmux is not installed")


class Pane:
    """One tmux session on a tmux server of its own running `command`; its exit status goes to status_file."""

    def __init__(self, command: str, width: int, height: int, status_file: Path) -> None:
        self.socket = f"tui-test-{uuid.uuid4().hex[:8]}"
        self.name = "tui"
        self.status_file = status_file
        wrapped = f"{command}; echo $? > {shlex.quote(str(status_file))}"
        self._tmux("new-session", "-d", "-s", self.name, "-x", str(width), "-y", str(height), wrapped)
        self._tmux("set-option", "-t", self.name, "remain-on-exit", "on")
        self._tmux("resize-window", "-t", self.name, "-x", str(width), "-y", str(height))

    def _tmux(self, *args: str) -> str:
        return subprocess.run([TMUX, "-L", self.socket, *args], check=True, capture_output=True, text=True,
                              timeout=30).stdout

    def text(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", self.name)

    def keys(self, *keys: str) -> None:
        self._tmux("send-keys", "-t", self.name, *keys)

    def wait(self, needle: str, timeout_s: float = 30.0) -> str:
        """The screen once `needle` is on it (generous deadlines: a busy machine is slow, never wrong)."""
        seen: list[str] = []

        def on_screen() -> bool:
            seen[:] = [self.text()]
            return needle in seen[0]

        if not wait_until(on_screen, timeout_s, poll_s=0.1):
            raise AssertionError(f"{needle!r} not on the screen after {timeout_s:g} s:\n{seen[0]}")
        return seen[0]

    def wait_gone(self, needle: str, timeout_s: float = 30.0) -> None:
        if not wait_until(lambda: needle not in self.text(), timeout_s, poll_s=0.1):
            raise AssertionError(f"{needle!r} still on the screen after {timeout_s:g} s:\n{self.text()}")

    def exit_status(self, timeout_s: float = 60.0) -> str:
        """The TUI's exit status, as the shell that ran it wrote it (128 + N: killed by signal N)."""
        if not wait_until(lambda: self.status_file.exists() and self.status_file.read_text().strip(), timeout_s,
                          poll_s=0.1):
            raise AssertionError(f"the TUI did not exit within {timeout_s:g} s:\n{self.text()}")
        return self.status_file.read_text().strip()

    def close(self) -> None:
        subprocess.run([TMUX, "-L", self.socket, "kill-server"], capture_output=True, timeout=30)


def test_tui_in_tmux(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    # COLUMNS/LINES from the tmux server's environment would override the pane's real size
    cmd = (f"unset COLUMNS LINES; cd {shlex.quote(root)} && env PYTHONPATH=. {shlex.quote(sys.executable)} "
           f"-m gcs --lockstep --log-dir {shlex.quote(str(tmp_path / 'logs'))}")
    pane = Pane(cmd, 100, 30, tmp_path / "exit-status")
    try:
        # start-up: an embedded SITL and the engine's child process, each importing its modules
        pane.wait("LINK OK", 90.0)
        screen = pane.wait("Disturbance roll")
        assert "disarmed" in screen and "RDCDRC/paper" in screen
        assert "Attitude deg" in screen and "Disturbance roll" in screen  # 100x30: four plots
        assert "a Arm/Disarm" in screen  # the footer
        pane.keys("a")
        pane.wait("ARMED")
        pane.wait("arm: accepted")
        pane.keys("q")  # armed: asks first
        pane.wait("Quit while armed?")
        pane.keys("n")
        pane.wait_gone("Quit while armed?")
        pane.keys("Right", "Right")
        pane.wait("ref +10 +0 +0")
        pane.keys("r")
        pane.wait("hang the roll weight")
        pane.keys("F3")
        screen = pane.wait("CTRL_PRESET")
        assert "Baseline gain preset" in screen or "Range" in screen
        pane.keys("F2")
        pane.wait("Disturbance roll")  # the fly screen is back before the next key
        pane.keys("?")
        pane.wait("What it does")
        pane.keys("Escape")  # alone: ESC then a key at once would read as alt+key
        pane.wait_gone("What it does")
        pane.keys("a")
        pane.wait("disarmed")
        pane.wait_gone(" ARMED ")  # the status bar too, not only the vehicle's message
        pane.keys("q")
        status = pane.exit_status()
        assert status == "0", f"exit status {status!r}:\n{pane.text()}"
    finally:
        pane.close()
