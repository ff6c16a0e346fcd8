"""summary.md and the box plots of a campaign, from its rows.

Every figure is over the runs of one controller and one preset. Each metric is taken on
its worst axis (the largest of roll, pitch, yaw of that run), so one number per run; a
diverged run counts with the values it has. Pairs: two controllers' runs of the same
case (preset, seed, varied values), compared on max_abs_error_true_deg, worst axis; a run
without that value (not flown) loses, two such runs tie. docs/campaigns.md, "Outputs".
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol.results import (
    AXIS_NAMES,
    CHATTER_RMS,
    EFFORT_RMS,
    MAX_ABS_ERROR_TRUE_DEG,
    METRIC_NAMES,
)
from sitl.studies.campaign.runner import RunRow

#: the paper's ordering of max error (best first), where all three ran
PAPER_ORDER = ("rdcdrc", "cdrc", "pid")
#: the box plots: file name, metric, axis label
FIGURES = (("max_error_true.png", MAX_ABS_ERROR_TRUE_DEG, "max |true error|, worst axis (deg)"),
           ("chatter.png", CHATTER_RMS, "chatter RMS of u_D[k] - u_D[k-1], worst axis (rad/s^2)"),
           ("effort.png", EFFORT_RMS, "effort RMS of u_D, worst axis (rad/s^2)"))


@dataclass(frozen=True, slots=True)
class Stats:
    """median, p90 and worst (max) of the finite values; n of them."""

    n: int
    median: float
    p90: float
    worst: float


def stats(values: Sequence[float]) -> Stats:
    x = np.array([v for v in values if math.isfinite(v)], dtype=float)
    if x.size == 0:
        return Stats(0, math.nan, math.nan, math.nan)
    return Stats(int(x.size), float(np.median(x)), float(np.percentile(x, 90)), float(np.max(x)))


def groups(rows: Sequence[RunRow]) -> dict[tuple[str, str], list[RunRow]]:
    """Rows by (controller, preset), in the order they first appear."""
    out: dict[tuple[str, str], list[RunRow]] = {}
    for r in rows:
        out.setdefault((r.run.controller, r.run.preset), []).append(r)
    return out


@dataclass(frozen=True, slots=True)
class PairShare:
    """Controller a vs b over the paired cases of one preset: a better, b better, ties."""

    preset: str
    a: str
    b: str
    pairs: int
    a_better: int
    b_better: int

    @property
    def ties(self) -> int:
        return self.pairs - self.a_better - self.b_better


def _err(row: RunRow, axis: str | None = None) -> float:
    v = row.worst(MAX_ABS_ERROR_TRUE_DEG) if axis is None else row.value(MAX_ABS_ERROR_TRUE_DEG, axis)
    return math.inf if math.isnan(v) else v


def _cases(rows: Sequence[RunRow]) -> dict[tuple[object, ...], dict[str, RunRow]]:
    cases: dict[tuple[object, ...], dict[str, RunRow]] = {}
    for r in rows:
        cases.setdefault(r.run.pairing_key, {})[r.run.controller] = r
    return cases


def pair_shares(rows: Sequence[RunRow], controllers: Sequence[str]) -> list[PairShare]:
    """For each preset and each pair of controllers, who has the lower max true error (worst axis)."""
    cases = _cases(rows)
    presets = list(dict.fromkeys(r.run.preset for r in rows))
    out = []
    for preset in presets:
        for a, b in itertools.combinations(controllers, 2):
            pairs = a_b = b_b = 0
            for key, by in cases.items():
                if key[0] != preset or a not in by or b not in by:
                    continue
                ea, eb = _err(by[a]), _err(by[b])
                pairs += 1
                a_b += ea < eb
                b_b += eb < ea
            out.append(PairShare(preset, a, b, pairs, a_b, b_b))
    return out


def ordering_share(rows: Sequence[RunRow], axis: str | None) -> dict[str, tuple[int, int]]:
    """Per preset: (cases where rdcdrc < cdrc < pid on max true error, cases with all three)."""
    out: dict[str, tuple[int, int]] = {}
    for key, by in _cases(rows).items():
        if not all(c in by for c in PAPER_ORDER):
            continue
        e = [_err(by[c], axis) for c in PAPER_ORDER]
        held, n = out.get(str(key[0]), (0, 0))
        out[str(key[0])] = (held + int(e[0] < e[1] < e[2]), n + 1)
    return out


def _f(x: float) -> str:
    if math.isnan(x):
        return "-"
    if math.isinf(x):
        return "inf"
    return f"{x:.4g}"


def _pct(k: int, n: int) -> str:
    return f"{100.0 * k / n:.1f} %" if n else "-"


#: failed runs listed one by one in summary.md (the others are in runs.csv)
MAX_FAILED_LISTED = 20


def summary_markdown(rows: Sequence[RunRow], *, title: str, total_runs: int, interrupted: bool,
                     controllers: Sequence[str], facts: Mapping[str, str], figures: Sequence[str],
                     stopped_by: str = "interrupted", figures_missing: str = "") -> str:
    """The text of summary.md. facts: lines "name: value" said at the top (scenario, spec, ...);
    stopped_by: what ended a partial campaign ("interrupted", "SIGTERM", ...); figures_missing:
    why the figures are not there ("" = they are)."""
    rows = sorted(rows, key=lambda r: r.run.run)
    g = groups(rows)
    failed = [r for r in rows if r.failed]
    out = [f"# Campaign: {title}", ""]
    if interrupted or len(rows) < total_runs:
        out += [f"**Partial: {len(rows)} of {total_runs} runs finished ({stopped_by}).** "
                "Every figure below is over the finished runs only; `sitl campaign ... --resume` flies "
                "the others.", ""]
    if failed:
        out += [f"**{len(failed)} of {len(rows)} runs failed**: their rows are not normal flights "
                "(the `failed` column of runs.csv says why; \"Failed runs\" below). Their figures are "
                "counted as they are (empty when not flown).", ""]
    for k, v in facts.items():
        out.append(f"- {k}: {v}")
    out += [f"- runs: {len(rows)} of {total_runs}; diverged: {sum(r.diverged for r in rows)}; "
            f"failed: {len(failed)}", ""]
    if failed:
        out += ["## Failed runs", "", "| run | controller | preset | seed | why |", "|---:|---|---|---:|---|"]
        for r in failed[:MAX_FAILED_LISTED]:
            why = r.failed.replace("|", "\\|")
            out.append(f"| {r.run.run} | {r.run.controller} | {r.run.preset} | {r.run.seed} | {why} |")
        if len(failed) > MAX_FAILED_LISTED:
            out.append(f"| ... | | | | {len(failed) - MAX_FAILED_LISTED} more in runs.csv |")
        out.append("")
    out += ["Each metric is taken on its worst axis (the largest of roll, pitch and yaw in that run); "
            "median, p90 and worst are over the runs of one controller and preset, diverged runs included "
            "with the values they have. A diverged run: |true angle| > 60 deg or a non-finite state.", ""]
    out += ["## Divergence", "", "| controller | preset | runs | diverged | rate |", "|---|---|---:|---:|---:|"]
    for (c, p), rs in g.items():
        d = sum(r.diverged for r in rs)
        out.append(f"| {c} | {p} | {len(rs)} | {d} | {_pct(d, len(rs))} |")
    out.append("")
    for m in METRIC_NAMES:
        per = {k: stats([r.worst(m) for r in rs]) for k, rs in g.items()}
        if all(s.n == 0 for s in per.values()):
            continue
        out += [f"## {m} (worst axis)", "", "| controller | preset | n | median | p90 | worst |",
                "|---|---|---:|---:|---:|---:|"]
        for (c, p), s in per.items():
            out.append(f"| {c} | {p} | {s.n} | {_f(s.median)} | {_f(s.p90)} | {_f(s.worst)} |")
        out.append("")
    per_axis = {k: [stats([r.value(MAX_ABS_ERROR_TRUE_DEG, a) for r in rs]) for a in AXIS_NAMES]
                for k, rs in g.items()}
    if any(s.n for ss in per_axis.values() for s in ss):
        out += [f"## {MAX_ABS_ERROR_TRUE_DEG} per axis: median (p90)", "",
                "| controller | preset | roll | pitch | yaw |", "|---|---|---:|---:|---:|"]
        for (c, p), ss in per_axis.items():
            out.append(f"| {c} | {p} | " + " | ".join(f"{_f(s.median)} ({_f(s.p90)})" for s in ss) + " |")
        out.append("")
    shares = pair_shares(rows, controllers)
    if shares:
        out += ["## Pairs: lower max true error (worst axis), same preset, seed and varied values", "",
                "| preset | A | B | pairs | A better | B better | ties |", "|---|---|---|---:|---:|---:|---:|"]
        for sh in shares:
            out.append(f"| {sh.preset} | {sh.a} | {sh.b} | {sh.pairs} | {_pct(sh.a_better, sh.pairs)} | "
                       f"{_pct(sh.b_better, sh.pairs)} | {_pct(sh.ties, sh.pairs)} |")
        out.append("")
    if all(c in controllers for c in PAPER_ORDER):
        out += ["## The paper's ordering (max true error rdcdrc < cdrc < pid)", "",
                "| preset | worst axis | roll | pitch | yaw |", "|---|---:|---:|---:|---:|"]
        orders = {a: ordering_share(rows, a) for a in (None, *AXIS_NAMES)}
        for preset in dict.fromkeys(r.run.preset for r in rows):
            cells = [_pct(*orders[a].get(preset, (0, 0))) for a in (None, *AXIS_NAMES)]
            n = orders[None].get(preset, (0, 0))[1]
            out.append(f"| {preset} ({n} cases) | " + " | ".join(cells) + " |")
        out.append("")
    if figures:
        out += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    if figures_missing:
        out += ["## Figures", "", f"Not written: {figures_missing}.", ""]
    return "\n".join(out)


def box_plots(rows: Sequence[RunRow], folder: Path) -> list[str]:
    """The box plots (PNG, matplotlib Agg) of max true error, chatter and effort per controller
    and preset; returns the file names written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from protocol.controllers import controllers

    g = groups(sorted(rows, key=lambda r: r.run.run))
    if not g:
        return []
    colours = {c.name: c.color for c in controllers()}
    names = []
    for fname, metric, label in FIGURES:
        data, labels = [], []
        for (c, p), rs in g.items():
            vals = [v for v in (r.worst(metric) for r in rs) if math.isfinite(v)]
            data.append(vals if vals else [math.nan])
            labels.append(f"{c}\n{p}")
        fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(data) + 1.5), 4.0), dpi=100)
        box = ax.boxplot(data, tick_labels=labels, whis=1.5, showfliers=True, patch_artist=True)
        for patch, (c, _) in zip(box["boxes"], g):
            patch.set_facecolor(colours.get(c, "#cccccc"))
            patch.set_alpha(0.6)
        ax.set_ylabel(label, fontsize=8)
        ax.set_title(f"{metric} ({len(rows)} runs; whiskers 1.5 IQR)", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
        fig.tight_layout()
        fig.savefig(folder / fname)
        plt.close(fig)
        names.append(fname)
    return names
