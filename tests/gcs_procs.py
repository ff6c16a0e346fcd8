"""Helpers of the GCS end-to-end tests (no tests here): `python -m gcs` / `python -m sitl` as real processes."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

from waits import wait_until as wait_until  # the suite's one polling helper, as these tests import it

from gcs.embedded import EmbeddedSitl

REPO = Path(__file__).resolve().parents[1]

SHORT_PAPER_1 = """
# paper-1 compressed: +-10 deg steps on each axis, 8 s
name = "short-1"
title = "Scenario 1, shortened"
duration_s = 8.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 1.0
end_s = 3.0
value_deg = 10.0
[[setpoint]]
axis = "roll"
kind = "step"
start_s = 3.0
end_s = 5.0
value_deg = -10.0
[[setpoint]]
axis = "pitch"
kind = "step"
start_s = 2.0
end_s = 4.0
value_deg = 10.0
[[setpoint]]
axis = "pitch"
kind = "step"
start_s = 4.0
end_s = 6.0
value_deg = -10.0
[[setpoint]]
axis = "yaw"
kind = "step"
start_s = 3.0
end_s = 5.0
value_deg = 10.0
[[setpoint]]
axis = "yaw"
kind = "step"
start_s = 5.0
end_s = 7.0
value_deg = -10.0
"""

SHORT_PAPER_3 = """
# paper-3 compressed: the gust at 1 s, 6 s
name = "short-3"
title = "Scenario 3, shortened"
duration_s = 6.0
paper_table = "Table 2"
[paper_max_error_deg]
pid = [7.26, 13.35, 0.41]
cdrc = [4.62, 8.79, 0.20]
rdcdrc = [2.63, 3.94, 0.12]
[[event]]
at_s = 1.0
kind = "gust"
peak1_N = 0.60
peak2_N = 0.40
decay_s = 2.0
"""


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(REPO) + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
    e["PYTHONUNBUFFERED"] = "1"
    return e


def run_gcs(*args: str, cwd: Path, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gcs", *args], cwd=cwd, env=env(), capture_output=True, text=True,
                          timeout=timeout_s)


def popen_gcs(*args: str, cwd: Path, tmpdir: Path | None = None) -> subprocess.Popen[str]:
    """`python -m gcs ARGS` as a child; tmpdir: its TMPDIR (a test that kills it with SIGKILL gives
    its tmp_path, so that what the child kept in a temporary folder, --no-record's, goes with it)."""
    e = env()
    if tmpdir is not None:
        e["TMPDIR"] = str(tmpdir)
    return subprocess.Popen([sys.executable, "-m", "gcs", *args], cwd=cwd, env=e, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def start_sitl(port: int = 0, *args: str, cwd: Path | None = None, lockstep: bool = False,
               log_dir: Path | None = None) -> EmbeddedSitl:
    """`python -m sitl --listen 127.0.0.1:PORT` as a child, through the one launcher (gcs.embedded);
    it has said `listening on` when this returns. Use as a context manager or call .stop()/.kill()."""
    return EmbeddedSitl(port=port, lockstep=lockstep, log_dir=log_dir, extra_args=args, cwd=cwd).start()


def child_pids(pid: int) -> list[int]:
    """Direct children of a process (Linux /proc)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            out += [int(x) for x in (task / "children").read_text().split()]
        except OSError:
            continue
    return out


def pid_alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            state = f.read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"
