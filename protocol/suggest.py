"""Did-you-mean for names people type (options, parameters): the closest known names, and the scan of a
command line for an unknown option that `gcs` and `sitl` share. Pure."""

from __future__ import annotations

import difflib
from collections.abc import Collection, Iterable, Mapping, Sequence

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


def unknown_option(words: Sequence[str], takes_value: Mapping[str, bool],
                   suggest_from: Sequence[Iterable[str]], skip: Collection[str] = ()) -> tuple[str, str] | None:
    """The first `--flag` of a command line that is no known option, with its did-you-mean hint ('' when
    nothing is close): (flag, hint), or None when every one is known. Options anywhere
    (docs/architecture.md, CLI): read before argparse, which would say something else first.

    `takes_value` maps every known flag to whether it takes a value (the next word, unless given as
    `--flag=VALUE`: skipped, whatever it looks like); words after `--` are not read; flags in `skip`
    are passed over. The hint is the first close name found in `suggest_from`, list by list."""
    i = 0
    while i < len(words):
        word = words[i]
        i += 1
        if word == "--":
            return None
        if not word.startswith("--"):
            continue
        flag, eq, _ = word.partition("=")
        if flag in skip:
            continue
        if flag not in takes_value:
            hint = next((h for names in suggest_from if (h := did_you_mean(flag, names, n=1))), "")
            return flag, hint
        if takes_value[flag] and not eq:
            i += 1
    return None
