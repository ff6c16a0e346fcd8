"""Rules of the suite itself, read from the tests' own source: no waiting by sleeping, no fixed ports.

A test waits on a condition (tests/waits.py) or on the vehicle's clock, not for a fixed time: the
`time.sleep` calls left are the behaviour under test (a silence, a stream's pace, a stall), each
saying so in a `# sleep-ok: <why>` comment, and there are at most MAX_SLEEPS of them. A test binds
port 0 (the OS gives a free one), never a literal port: the README's commands, which bind the
ports the README names, run in network namespaces of their own (tests/netns.py).
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest
from netns import Isolation, namespaces_available
from waits import wait_until

TESTS = Path(__file__).resolve().parent
MAX_SLEEPS = 16  #: the time.sleep calls left in tests/ (40 before the waits were made conditions)
SLEEP_OK = re.compile(r"#\s*sleep-ok:\s*\S")
#: runs the README's fixed-port commands, each in a network namespace of its own (or under a file lock)
NAMESPACED = {"test_readme_commands.py"}
#: calls that start something which binds what their string arguments say
STARTERS = {"Popen", "run", "run_gcs", "SitlProcess", "start_sitl", "popen_replay", "LinkClient",
            "mavlink_connection", "EmbeddedSitl", "check_output"}
BINDING = re.compile(r"^(?:udpin|udp):[^:]+:(\d+)$|^[\w.\[\]:]*:(\d+)$|^(\d+)$")


def _sources() -> dict[str, str]:
    return {p.name: p.read_text(encoding="utf-8") for p in sorted(TESTS.glob("*.py")) if p.name != Path(__file__).name}


def sleeps(text: str) -> list[tuple[int, str]]:
    """(line number, line) of every `time.sleep(` in `text` (code or a child program's string)."""
    return [(i, line) for i, line in enumerate(text.splitlines(), 1) if "time.sleep(" in line]


def _port_of(arg: str) -> int | None:
    m = BINDING.match(arg)
    return int(next(g for g in m.groups() if g is not None)) if m else None


def _call_name(node: ast.Call) -> str:
    f = node.func
    return f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""


def _strings(node: ast.AST) -> list[str]:
    """The string constants of an argument: itself, or the items of a list or tuple."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, (ast.List, ast.Tuple)):
        return [s for item in node.elts for s in _strings(item)]
    if isinstance(node, ast.Starred):
        return _strings(node.value)
    return []


def fixed_ports(source: str) -> list[tuple[int, str]]:
    """(line, what) for every literal port other than 0 that `source` binds: `x.bind((host, N))`,
    `socket.create_server((host, N))`, and `--listen H:N`, `--foxglove N`, `udpin:H:N`, `udp:H:N`
    handed to a call that starts something (STARTERS)."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Call):
            continue
        name = _call_name(node)
        if name in ("bind", "create_server") and node.args and isinstance(node.args[0], ast.Tuple):
            port = node.args[0].elts[-1] if node.args[0].elts else None
            if isinstance(port, ast.Constant) and isinstance(port.value, int) and port.value != 0:
                found.append((node.lineno, f"{name}(..., {port.value})"))
        elif name in STARTERS:
            args = [s for a in node.args for s in _strings(a)]
            for i, arg in enumerate(args):
                after_flag = i > 0 and args[i - 1] in ("--listen", "--foxglove")
                if after_flag or arg.startswith(("udpin:", "udp:")):
                    port = _port_of(arg)
                    if port:
                        found.append((node.lineno, f"{args[i - 1] + ' ' if after_flag else ''}{arg}"))
    return found


# --- sleeps -----------------------------------------------------------------------------------------


def test_every_sleep_left_says_why_and_there_are_few():
    found = {name: sleeps(text) for name, text in _sources().items()}
    unexplained = [f"{name}:{i}: {line.strip()}" for name, hits in found.items() for i, line in hits
                   if not SLEEP_OK.search(line)]
    assert not unexplained, ("a time.sleep that waits for something: wait on the condition (tests/waits.py) or "
                             f"the vehicle's clock; one that is the behaviour says `# sleep-ok: why`: {unexplained}")
    total = sum(len(hits) for hits in found.values())
    assert total <= MAX_SLEEPS, f"{total} time.sleep calls in tests/ (at most {MAX_SLEEPS}): {found}"


def test_the_sleep_rule_sees_code_and_child_programs():
    text = 'time.sleep(0.1)\nx = 1\nCHILD = """\ntime.sleep(2)  # sleep-ok: killed\n"""\n'
    hits = sleeps(text)
    assert [i for i, _ in hits] == [1, 4]
    assert [bool(SLEEP_OK.search(line)) for _, line in hits] == [False, True]


def test_wait_until_returns_at_the_condition():
    calls = [0]

    def third_time() -> bool:
        calls[0] += 1
        return calls[0] >= 3

    assert wait_until(third_time, 600.0, poll_s=0.001)
    assert calls[0] == 3  # asked until it held, not once more
    assert not wait_until(lambda: False, 0.05, poll_s=0.01)


# --- ports --------------------------------------------------------------------------------------------


def test_no_test_binds_a_literal_port():
    bound = {name: fixed_ports(text) for name, text in _sources().items() if name not in NAMESPACED}
    bound = {name: hits for name, hits in bound.items() if hits}
    assert not bound, f"bind port 0 (the OS gives a free one) or take the port the OS gave: {bound}"


def test_the_port_rule_finds_literal_ports():
    assert fixed_ports("s.bind(('127.0.0.1', 14560))") == [(1, "bind(..., 14560)")]
    assert fixed_ports("socket.create_server(('127.0.0.1', 8765))") == [(1, "create_server(..., 8765)")]
    assert fixed_ports("subprocess.Popen(['sitl', '--listen', '127.0.0.1:14560'])") == [
        (1, "--listen 127.0.0.1:14560")]
    assert fixed_ports("run_gcs('fly', '--foxglove', '8765')") == [(1, "--foxglove 8765")]
    assert fixed_ports("LinkClient('udpin:0.0.0.0:14550')") == [(1, "udpin:0.0.0.0:14550")]
    for fine in ("s.bind(('127.0.0.1', 0))", "s.bind(('127.0.0.1', port))",
                 "Popen(['sitl', '--listen', '127.0.0.1:0', '--foxglove', '0'])",
                 "validate('udpin:0.0.0.0:14550')",  # parsed, not bound
                 "run_gcs('fly', '--connect', 'udpout:127.0.0.1:14560')"):  # nothing bound (a test of words)
        assert fixed_ports(fine) == [], fine


def test_the_readme_runner_isolates_its_fixed_port_commands():
    """Its fixtures for the fixed ports go through netns.isolation; every test that starts a server
    or a Foxglove command asks for one of them."""
    tree = ast.parse((TESTS / "test_readme_commands.py").read_text(encoding="utf-8"))
    functions = {f.name: f for f in ast.walk(tree) if isinstance(f, ast.FunctionDef)}
    for fixture in ("readme_port", "foxglove_ports"):
        calls = {_call_name(c) for c in ast.walk(functions[fixture]) if isinstance(c, ast.Call)}
        assert "isolation" in calls, fixture
    for name, f in functions.items():
        if not name.startswith("test_"):
            continue
        source = ast.unparse(f)
        starts_fixed = "Server(" in source or "foxglove" in name
        params = {a.arg for a in f.args.args}
        if starts_fixed:
            assert params & {"readme_port", "foxglove_ports"}, f"{name} runs a fixed-port command outside a namespace"


@pytest.mark.skipif(not namespaces_available(), reason="no network namespaces here (not root, or no unshare)")
def test_a_namespaced_command_binds_its_port_in_its_own_network_only():
    """A command bound to 127.0.0.1:14560 in its namespace: its socket is listed there and not in the
    host's /proc/net/udp, and a socket made there by Isolation.make reaches it (an echo)."""
    net = Isolation(True)
    echo = ("import socket, sys; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); "
            "s.bind(('127.0.0.1', 14560)); print('bound', flush=True); d, a = s.recvfrom(100); s.sendto(d, a)")
    proc = subprocess.Popen(net.argv(f"{sys.executable} -c \"{echo}\""), stdout=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "bound"
        net.check(proc.pid)
        port_hex = f"0100007F:{14560:04X}"
        inside = Path(f"/proc/{proc.pid}/net/udp").read_text()
        inode = next(line.split()[9] for line in inside.splitlines()[1:] if line.split()[1] == port_hex)
        host = Path("/proc/self/net/udp").read_text()
        assert all(line.split()[9] != inode for line in host.splitlines()[1:])
        import socket

        def probe() -> socket.socket:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.settimeout(30.0)
            return s

        with net.make(proc.pid, probe) as s:
            s.sendto(b"ping", ("127.0.0.1", 14560))
            assert s.recvfrom(100)[0] == b"ping"
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
