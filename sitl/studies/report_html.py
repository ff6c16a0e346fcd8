"""The study's one page, report.html: pure (typed sections in, HTML text out). docs/study.md, "sitl study".

Every text is escaped (html.escape), every figure is a PNG embedded as a `data:` URI, and the
page names no external URL (no script, no style sheet, no font from elsewhere): it opens the
same on a machine with no network, sent as one file. Every table row ends with the command
that reproduces it.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

#: the page's own style (inline: no external sheet)
STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 75em; color: #222; line-height: 1.35; }
h1 { font-size: 1.5em; } h2 { font-size: 1.25em; border-bottom: 1px solid #ccc; margin-top: 2em; }
h3 { font-size: 1.05em; margin-top: 1.4em; }
table { border-collapse: collapse; margin: 0.5em 0 1em 0; font-size: 0.9em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
th { background: #f2f2f2; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
td.cmd code { font-size: 0.85em; white-space: pre-wrap; word-break: break-all; }
img { max-width: 100%; border: 1px solid #eee; margin: 0.3em 0; }
p.note { color: #8a4b00; } dl.facts dt { font-weight: bold; float: left; clear: left; margin-right: 0.5em; }
"""


@dataclass(frozen=True, slots=True)
class Table:
    """One table: a title, its column names, its rows (cells as text), and per row the command
    that reproduces it (one command for every row when `commands` has one entry)."""

    title: str
    columns: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    commands: tuple[str, ...]

    def command(self, i: int) -> str:
        return self.commands[i] if len(self.commands) > 1 else (self.commands[0] if self.commands else "")


@dataclass(frozen=True, slots=True)
class Figure:
    """A PNG embedded in the page: its caption and bytes."""

    caption: str
    png: bytes


@dataclass(frozen=True, slots=True)
class Section:
    """One part of the study (a campaign, a margins entry, an edge entry): heading, the command
    that runs it whole, facts said as `name: value`, notes, tables and figures."""

    heading: str
    command: str
    facts: tuple[tuple[str, str], ...] = ()
    notes: tuple[str, ...] = ()
    tables: tuple[Table, ...] = ()
    figures: tuple[Figure, ...] = ()


@dataclass(frozen=True, slots=True)
class Report:
    """The page: its title, what was run (the study command), when (UTC text), the version, the sections."""

    title: str
    command: str
    generated_utc: str
    version: str
    sections: tuple[Section, ...] = field(default_factory=tuple)


def _e(text: object) -> str:
    """Escaped text; a `://` in it is written `&#58;//` (shown the same), so that the page's source
    holds no URL even where a title or a note quotes one."""
    return html.escape(str(text), quote=True).replace("://", "&#58;//")


def _is_num(cell: str) -> bool:
    s = cell.strip().rstrip("%").strip()
    try:
        float(s)
    except ValueError:
        return s in ("-", "inf", "nan")
    return True


def table_html(t: Table) -> str:
    """A table with a last column "command", every cell escaped."""
    out = [f"<h3>{_e(t.title)}</h3>" if t.title else "", "<table>", "<tr>"]
    out += [f"<th>{_e(c)}</th>" for c in t.columns] + ["<th>command</th></tr>"]
    for i, row in enumerate(t.rows):
        cells = "".join(f"<td class=\"num\">{_e(c)}</td>" if _is_num(c) else f"<td>{_e(c)}</td>" for c in row)
        out.append(f"<tr>{cells}<td class=\"cmd\"><code>{_e(t.command(i))}</code></td></tr>")
    out.append("</table>")
    return "\n".join(x for x in out if x)


def figure_html(f: Figure) -> str:
    data = base64.b64encode(f.png).decode("ascii")
    return (f"<figure><img alt=\"{_e(f.caption)}\" src=\"data:image/png;base64,{data}\">"
            f"<figcaption>{_e(f.caption)}</figcaption></figure>")


def section_html(s: Section) -> str:
    out = [f"<h2>{_e(s.heading)}</h2>", f"<p>Runs with: <code>{_e(s.command)}</code></p>"]
    if s.facts:
        out.append("<ul>" + "".join(f"<li><b>{_e(k)}</b>: {_e(v)}</li>" for k, v in s.facts) + "</ul>")
    out += [f"<p class=\"note\">{_e(n)}</p>" for n in s.notes]
    out += [table_html(t) for t in s.tables]
    out += [figure_html(f) for f in s.figures]
    return "\n".join(out)


def report_html(r: Report) -> str:
    """The whole page."""
    contents = Table("What was run", ("part",), tuple((s.heading,) for s in r.sections),
                     tuple(s.command for s in r.sections)) if r.sections else None
    head = [
        "<!DOCTYPE html>", "<html lang=\"en\">", "<head>", "<meta charset=\"utf-8\">",
        f"<title>{_e(r.title)}</title>", f"<style>{STYLE}</style>", "</head>", "<body>",
        f"<h1>{_e(r.title)}</h1>",
        f"<p>Made by <code>{_e(r.command)}</code> on {_e(r.generated_utc)} (rdcdrc {_e(r.version)}). "
        "Every row's last cell is the command that reproduces it; each part's own files are beside this page.</p>",
    ]
    body = [table_html(contents)] if contents is not None else ["<p>The study names nothing to run.</p>"]
    body += [section_html(s) for s in r.sections]
    return "\n".join([*head, *body, "</body>", "</html>"]) + "\n"


# --- tables from what the parts wrote ------------------------------------------------------------------


def _split_row(line: str) -> list[str]:
    """The cells of a markdown table line `| a | b \\| c |` (an escaped bar is a bar in the cell)."""
    s = line.strip()
    if s.startswith("|"):
        s = s[1:]
    if s.endswith("|") and not s.endswith("\\|"):
        s = s[:-1]
    cells, cur, i = [], [], 0
    while i < len(s):
        if s[i] == "\\" and i + 1 < len(s) and s[i + 1] == "|":
            cur.append("|")
            i += 2
            continue
        if s[i] == "|":
            cells.append("".join(cur).strip())
            cur = []
        else:
            cur.append(s[i])
        i += 1
    cells.append("".join(cur).strip())
    return cells


def _is_rule(cells: Sequence[str]) -> bool:
    return bool(cells) and all(c and set(c) <= set(":-") for c in cells)


@dataclass(frozen=True, slots=True)
class MarkdownSummary:
    """What a summary.md says: its `- name: value` facts, its bold notes, its tables (title, columns, rows)."""

    facts: tuple[tuple[str, str], ...]
    notes: tuple[str, ...]
    tables: tuple[tuple[str, tuple[str, ...], tuple[tuple[str, ...], ...]], ...]


def parse_summary_markdown(text: str) -> MarkdownSummary:
    """The facts, notes and pipe tables of a campaign's summary.md (the `## ` heading above each table is its title)."""
    facts: list[tuple[str, str]] = []
    notes: list[str] = []
    tables: list[tuple[str, tuple[str, ...], tuple[tuple[str, ...], ...]]] = []
    heading = ""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        if line.startswith("## "):
            heading = line[3:].strip()
        elif line.startswith("- ") and ": " in line and not heading:
            k, v = line[2:].split(": ", 1)
            facts.append((k.strip(), v.strip().strip("`")))
        elif line.startswith("**"):
            notes.append(line.replace("**", ""))
        elif line.startswith("|"):
            block = []
            while i < len(lines) and lines[i].strip().startswith("|"):
                block.append(_split_row(lines[i]))
                i += 1
            if len(block) >= 2 and _is_rule(block[1]):
                width = len(block[0])
                rows = tuple(tuple((r + [""] * width)[:width]) for r in block[2:])
                tables.append((heading, tuple(block[0]), rows))
            continue
        i += 1
    return MarkdownSummary(tuple(facts), tuple(notes), tuple(tables))


def fmt_value(v: Any) -> str:
    """A JSON value as a cell: numbers to 4 significant digits, [lo, hi] as an interval, None as '-'."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return "inf" if math.isinf(v) else f"{v:.4g}"
    if isinstance(v, list | tuple):
        if len(v) == 2 and all(isinstance(x, int | float) for x in v):
            return f"[{fmt_value(v[0])}, {fmt_value(v[1])}]"
        return ", ".join(fmt_value(x) for x in v)
    if isinstance(v, Mapping):
        return ", ".join(f"{k} {fmt_value(x)}" for k, x in v.items())
    return str(v)


def records_table(title: str, records: Sequence[Mapping[str, Any]], command: str) -> Table:
    """A list of JSON objects (summary.json's pairs, divergence, ...) as a table: its columns the
    objects' keys in the order first met."""
    columns: list[str] = []
    for rec in records:
        for k in rec:
            if k not in columns:
                columns.append(k)
    rows = tuple(tuple(fmt_value(rec.get(c)) for c in columns) for rec in records)
    return Table(title, tuple(columns), rows, (command,))
