"""Text from the vehicle made safe for a terminal, a widget or a report. Pure, no I/O.

Anything a vehicle sends as text (STATUSTEXT, parameter names, DEBUG_VECT names) may hold
arbitrary bytes: an escape sequence that would move a terminal's cursor or change its
title, a carriage return that overwrites a line, a right-to-left override that reverses
what follows, or bytes that are not UTF-8. `safe_text` is the one function that turns such
text into something shown literally everywhere it is shown (docs/architecture.md,
"The link"):

- bytes are decoded as UTF-8; a byte that is not valid UTF-8 becomes `\\xNN`;
- a control character (C0, DEL, C1), a format character (bidirectional overrides,
  zero-width joiners...), a line or paragraph separator, a surrogate or an unassigned
  code point becomes its escape: `\\x1b`, `\\x7f`, `\\u202e`, and the common ones
  `\\n`, `\\r`, `\\t`; a NUL ends the text, as in a MAVLink char array;
- everything else (letters of any script, symbols, spaces) is kept as it is;
- a text longer than `max_chars` is cut and ends with "..." so one message cannot
  flood a pane.

The result holds no markup either: Rich and Textual widgets must still be given it as
plain text (`rich.text.Text(...)`, `markup=False`), never as a markup string, since `[`
is an ordinary character here.
"""

from __future__ import annotations

import unicodedata

__all__ = ["DEFAULT_MAX_CHARS", "is_safe", "safe_text"]

#: longest text shown (characters, after escaping); a STATUSTEXT is at most 50 bytes a chunk
DEFAULT_MAX_CHARS = 500

_NAMED = {"\n": "\\n", "\r": "\\r", "\t": "\\t"}
#: Unicode categories shown escaped: control, format, surrogate, private use, unassigned,
#: line and paragraph separators
_ESCAPED_CATEGORIES = frozenset({"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"})


def _escape(ch: str) -> str:
    named = _NAMED.get(ch)
    if named is not None:
        return named
    code = ord(ch)
    if code < 0x100:
        return f"\\x{code:02x}"
    if code < 0x10000:
        return f"\\u{code:04x}"
    return f"\\U{code:08x}"


def _unsafe(ch: str) -> bool:
    return unicodedata.category(ch) in _ESCAPED_CATEGORIES


def safe_text(text: str | bytes | bytearray, max_chars: int = DEFAULT_MAX_CHARS) -> str:
    """`text` as it may be shown anywhere: control and format characters escaped (see the
    module docstring), cut at the first NUL and at `max_chars`."""
    if isinstance(text, (bytes, bytearray)):
        raw = bytes(text).split(b"\0", 1)[0]
        s = raw.decode("utf-8", errors="backslashreplace")
    else:
        s = str(text).split("\0", 1)[0]
    out: list[str] = []
    n = 0
    for ch in s:
        piece = _escape(ch) if _unsafe(ch) else ch
        if n + len(piece) > max_chars:
            out.append("...")
            break
        out.append(piece)
        n += len(piece)
    return "".join(out)


def is_safe(text: str) -> bool:
    """Whether `text` holds no character `safe_text` would escape (a check for tests and callers)."""
    return not any(_unsafe(ch) for ch in text)
