"""Did-you-mean for names people type (options, parameters): the closest known names. Pure."""

from __future__ import annotations

import difflib
from collections.abc import Iterable

_CUTOFF = 0.6  #: difflib.get_close_matches' own


def close_names(word: str, known: Iterable[str], n: int = 3) -> list[str]:
    """Up to `n` known names closest to `word` (difflib's ratio, case-blind, at least 0.6), best first (ties in
    the order of `known`); [] if none is close."""
    names = list(dict.fromkeys(known))
    by_upper: dict[str, str] = {}
    for name in names:
        by_upper.setdefault(name.upper(), name)
    key = word.upper()
    scored = []
    for i, upper in enumerate(by_upper):
        m = difflib.SequenceMatcher(None, key, upper)
        if m.real_quick_ratio() >= _CUTOFF and m.quick_ratio() >= _CUTOFF and (r := m.ratio()) >= _CUTOFF:
            scored.append((-r, i, upper))
    return [by_upper[u] for _, _, u in sorted(scored)[:n]]  # ties: in the order known


def did_you_mean(word: str, known: Iterable[str], n: int = 3) -> str:
    """'did you mean X?' / 'did you mean X, Y or Z?', or '' when nothing is close."""
    close = close_names(word, known, n)
    if not close:
        return ""
    shown = close[0] if len(close) == 1 else f"{', '.join(close[:-1])} or {close[-1]}"
    return f"did you mean {shown}?"
