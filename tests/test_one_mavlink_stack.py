"""One MAVLink stack (docs/architecture.md, "Lockstep through the GCS", "Less Python per
frame"): every frame is packed by pymavlink's own `pack`/`send` or by protocol.mavfast, the
only module that writes pymavlink's private message state or moves a sender's sequence number
and totals; the signing constants live in protocol.signing alone. Checked on the source with
`ast`, like tests/test_architecture.py.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from protocol import signing

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("protocol", "runtime", "logio", "sitl", "gcs", "benchmarks")
#: the one module allowed to write pymavlink's internals (its docstring lists what it relies on)
MAVFAST = Path("protocol/mavfast.py")
#: the one module where MAVLink 2 signing constants are defined
SIGNING = Path("protocol/signing.py")


def _private_message_attrs() -> frozenset[str]:
    """The private attributes pymavlink's pack and decode give a message (`_header`, `_msgbuf`...)."""
    sender = mav.MAVLink(None, 1, 1)
    msg = mav.MAVLink_statustext_message(4, b"hi", 0, 0)
    msg.pack(sender)
    decoded = mav.MAVLink(None, 0, 0).decode(bytearray(msg.get_msgbuf()))
    names = {k for k in (*vars(msg), *vars(decoded)) if k.startswith("_") and not k.endswith("_raw")}
    assert {"_header", "_payload", "_msgbuf", "_crc", "_signed"} <= names  # else the rule is vacuous
    return frozenset(names)


PRIVATE = _private_message_attrs()
#: what pymavlink's MAVLink.send moves on a sender (a hand-packed sequence number)
SENDER_STATE = frozenset({"seq", "total_packets_sent", "total_bytes_sent"})
_RAW = re.compile(r"^_\w+_raw$")


def _targets(node: ast.AST) -> list[ast.expr]:
    if isinstance(node, ast.Assign):
        return list(node.targets)
    if isinstance(node, (ast.AugAssign, ast.AnnAssign)):
        return [node.target]
    return []


def _flat(t: ast.expr) -> list[ast.expr]:
    return [x for e in t.elts for x in _flat(e)] if isinstance(t, (ast.Tuple, ast.List)) else [t]


def stack_violations(source: str, where: str) -> list[str]:
    """Writes of pymavlink's private message state or of a sender's sequence number and totals
    on anything but `self` (a class's own attributes are its own), as 'where:line: text'."""
    bad = []
    for node in ast.walk(ast.parse(source)):
        for target in _targets(node):
            for t in _flat(target):
                if not isinstance(t, ast.Attribute):
                    continue
                if isinstance(t.value, ast.Name) and t.value.id in ("self", "cls"):
                    continue
                if t.attr in PRIVATE or _RAW.match(t.attr) or t.attr in SENDER_STATE:
                    bad.append(f"{where}:{node.lineno}: writes .{t.attr} of {ast.unparse(t.value)}")
    return bad


def signing_constant_violations(source: str, where: str) -> list[str]:
    """Module-level numbers named for signing (a signature's size, its flag...) or the signing
    epoch, defined again."""
    epoch = signing.SIGNING_EPOCH_UNIX_S
    bad = []
    tree = ast.parse(source)
    for node in tree.body:
        for target in _targets(node):
            for t in _flat(target):
                value = getattr(node, "value", None)
                number = isinstance(value, ast.BinOp) or (isinstance(value, ast.Constant)
                                                          and type(value.value) is int)
                if isinstance(t, ast.Name) and "SIGN" in t.id and number:
                    bad.append(f"{where}:{node.lineno}: defines {t.id} (protocol.signing has it)")
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and node.value == epoch and type(node.value) is int:
            bad.append(f"{where}:{node.lineno}: the signing epoch {epoch} (protocol.signing.SIGNING_EPOCH_UNIX_S)")
    return bad


def _sources() -> list[tuple[Path, str]]:
    out = []
    for pkg in SCANNED:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            out.append((path.relative_to(ROOT), path.read_text()))
    return out


SOURCES = _sources()


def test_the_sources_are_found():
    names = {p for p, _ in SOURCES}
    assert {MAVFAST, SIGNING, Path("sitl/link/endpoint.py"), Path("gcs/link/client.py")} <= names


def test_the_rules_catch_what_they_are_for():
    # the shapes this project once had: a hand-moved sequence number, a message's buffer set by
    # hand, a signature length copied
    assert stack_violations("tx.seq = (tx.seq + 1) % 256\n", "x.py") == ["x.py:1: writes .seq of tx"]
    assert stack_violations("sender.total_bytes_sent += 17\n", "x.py")
    assert stack_violations("m._msgbuf, m._crc = b'', 0\n", "x.py") == ["x.py:1: writes ._msgbuf of m",
                                                                        "x.py:1: writes ._crc of m"]
    assert stack_violations("conn.mav._header = None\nmsg._text_raw = b''\n", "x.py") == [
        "x.py:1: writes ._header of conn.mav", "x.py:2: writes ._text_raw of msg"]
    assert stack_violations("self._header = []\nself.seq = 1\nn = m._msgbuf\n", "x.py") == []
    assert signing_constant_violations("_SIGNATURE_LEN = 13\n", "x.py")
    assert signing_constant_violations("IFLAG_SIGNED = 0x01\n", "x.py")
    assert signing_constant_violations("t = (time.time() - 1420070400) * 1e5\n", "x.py")
    assert signing_constant_violations("from protocol.signing import SIGNATURE_BYTES\nn = SIGNATURE_BYTES\n",
                                       "x.py") == []


def test_only_mavfast_writes_pymavlink_state():
    bad = [v for path, text in SOURCES if path != MAVFAST for v in stack_violations(text, str(path))]
    assert bad == [], "pack with protocol.mavfast.pack_next / send, or pymavlink's own send"


def test_mavfast_names_every_private_attribute_it_writes():
    text = (ROOT / MAVFAST).read_text()
    doc = ast.get_docstring(ast.parse(text)) or ""
    written = {v.split(" writes .")[1].split(" of ")[0] for v in stack_violations(text, str(MAVFAST))}
    assert written, "the scan must see mavfast's writes"
    assert {a for a in written if a.startswith("_")} <= {a for a in PRIVATE if f"`{a}`" in doc}
    assert {a for a in written if not a.startswith("_")} <= {a for a in SENDER_STATE if f"`{a}`" in doc}


def test_signing_constants_live_in_protocol_signing():
    bad = [v for path, text in SOURCES if path != SIGNING for v in signing_constant_violations(text, str(path))]
    assert bad == []
    assert (signing.SIGNATURE_BYTES, signing.IFLAG_SIGNED) == (13, mav.MAVLINK_IFLAG_SIGNED)
    assert signing.SIGNATURE_BYTES == mav.MAVLINK_SIGNATURE_BLOCK_LEN
