"""summary.md and the box plots of a campaign, from its rows.

Every figure is over the runs of one controller and one preset. Each metric is taken on
its worst axis (the largest of roll, pitch, yaw of that run), so one number per run; a
diverged run counts with the values it has. Pairs: two controllers' runs of the same
case (preset, seed, varied values), compared on max_abs_error_true_deg, worst axis; a run
without that value (not flown) loses, two such runs tie. docs/campaigns.md, "Outputs".
The statistics (paired differences with intervals and p-values, divergence intervals, each
metric against each varied parameter) come from sitl.studies.campaign.stats: summary.md
tabulates them, summary_json gives summary.json, param_plots draws by_param.png
(docs/campaigns.md, "Statistics").
"""

from __future__ import annotations

import itertools
import json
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
    RMS_ERROR_TRUE_DEG,
)
from sitl.studies.campaign.runner import RunRow
from sitl.studies.campaign.stats import HEADLINE, WORST, CampaignStats, Interval, Rate, campaign_stats, to_json

#: the paper's ordering of max error (best first), where all three ran
PAPER_ORDER = ("rdcdrc", "cdrc", "pid")
#: the box plots: file name, metric, axis label
FIGURES = (("max_error_true.png", MAX_ABS_ERROR_TRUE_DEG, "max |true error|, worst axis (deg)"),
           ("chatter.png", CHATTER_RMS, "chatter RMS of u_D[k] - u_D[k-1], worst axis (rad/s^2)"),
           ("effort.png", EFFORT_RMS, "effort RMS of u_D, worst axis (rad/s^2)"))
#: the figure of each headline metric and the divergence rate against each varied parameter
PARAM_FIGURE = "by_param.png"
#: the statistics, beside summary.md
SUMMARY_JSON = "summary.json"
#: the metrics drawn against each varied parameter
PARAM_FIGURE_METRICS = (MAX_ABS_ERROR_TRUE_DEG, CHATTER_RMS)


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
                     stopped_by: str = "interrupted", figures_missing: str = "",
                     report: CampaignStats | None = None) -> str:
    """The text of summary.md. facts: lines "name: value" said at the top (scenario, spec, ...);
    stopped_by: what ended a partial campaign ("interrupted", "SIGTERM", ...); figures_missing:
    why the figures are not there ("" = they are); report: the rows' statistics (computed here
    when None)."""
    rows = sorted(rows, key=lambda r: r.run.run)
    if report is None:
        report = campaign_stats(rows)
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
    out += statistics_markdown(report)
    if figures:
        out += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    if figures_missing:
        out += ["## Figures", "", f"Not written: {figures_missing}.", ""]
    return "\n".join(out)


def box_plots(rows: Sequence[RunRow], folder: Path) -> list[str]:
    """The box plots (PNG, matplotlib Agg) of max true error, chatter and effort per controller
    and preset; returns the file names written."""
    from protocol.controllers import controllers
    from runtime.figures import agg_figure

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
        fig = agg_figure((max(4.0, 1.1 * len(data) + 1.5), 4.0), dpi=100)
        ax = fig.subplots()
        box = ax.boxplot(data, tick_labels=labels, whis=1.5, showfliers=True, patch_artist=True)
        for patch, (c, _) in zip(box["boxes"], g):
            patch.set_facecolor(colours.get(c, "#cccccc"))
            patch.set_alpha(0.6)
        ax.set_ylabel(label, fontsize=8)
        ax.set_title(f"{metric} ({len(rows)} runs; whiskers 1.5 IQR)", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
        fig.tight_layout()
        fig.savefig(folder / fname)
        names.append(fname)
    return names


def _ci(i: Interval | None) -> str:
    return "-" if i is None else f"[{_f(i.lo)}, {_f(i.hi)}]"


def _rate_cell(r: Rate) -> str:
    return f"{r.k}/{r.n} = {_pct(r.k, r.n)} [{_pct3(r.ci95.lo)}, {_pct3(r.ci95.hi)}]" if r.n else "-"


def _pct3(x: float) -> str:
    return "-" if math.isnan(x) else f"{100.0 * x:.1f} %"


def _p(x: float) -> str:
    if math.isnan(x):
        return "-"
    return "< 1e-4" if x < 1e-4 else f"{x:.3g}"


def statistics_markdown(report: CampaignStats) -> list[str]:
    """The lines of summary.md's statistics: paired differences of the headline metrics (worst
    axis), divergence per unit with its Clopper–Pearson interval, and per varied parameter."""
    out = [f"## Statistics (unit: {report.unit})", "",
           "Paired differences a - b over the cases both laws flew normally (a diverged, failed or "
           "valueless run on either side leaves its case out: `excluded`), averaged over the seeds of each "
           "plant sample; median, percentile-bootstrap 95 % interval of the median "
           f"({report.resamples} resamples, seed {report.seed}), two-sided Wilcoxon signed-rank p. "
           "Every metric and axis is in summary.json.", ""]
    pairs = [p for p in report.pairs if p.metric in HEADLINE and p.axis == WORST]
    if pairs:
        out += ["| a | b | metric (worst axis) | n | median a - b [95 % CI] | p | excluded |",
                "|---|---|---|---:|---:|---:|---:|"]
        for p in pairs:
            out.append(f"| {p.a} | {p.b} | {p.metric} | {p.n} | {_f(p.median_diff)} {_ci(p.ci95)} | "
                       f"{_p(p.p_value)} | {p.excluded} |")
        out.append("")
    out += [f"## Divergence per {report.unit.split(' (')[0]} (diverged if any of its runs did), "
            "Clopper-Pearson 95 %", "",
            "| controller | preset | diverged / units [95 % CI] | runs | diverged runs | failed |",
            "|---|---|---:|---:|---:|---:|"]
    for d in report.divergence:
        out.append(f"| {d.controller} | {d.preset} | {_rate_cell(d.rate)} | {d.runs} | {d.diverged_runs} | "
                   f"{d.failed} |")
    out.append("")
    for name, cells in report.by_param.items():
        out += [f"## Against {name}", "",
                "Medians (worst axis) over the normal runs at each value"
                + (" (quantile bins [lo, hi))" if any(c.bin is not None for c in cells) else "")
                + "; divergence over its plant samples.", "",
                f"| {name} | law | runs | median {MAX_ABS_ERROR_TRUE_DEG} | median {RMS_ERROR_TRUE_DEG} | "
                f"median {CHATTER_RMS} | diverged [95 % CI] |",
                "|---:|---|---:|---:|---:|---:|---:|"]
        for c in sorted(cells, key=lambda c: (c.value, c.controller, c.preset)):
            where = _f(c.value) if c.bin is None else _ci(c.bin)
            out.append(f"| {where} | {c.controller}/{c.preset} | {c.runs} | "
                       f"{_f(c.medians.get(MAX_ABS_ERROR_TRUE_DEG, math.nan))} | "
                       f"{_f(c.medians.get(RMS_ERROR_TRUE_DEG, math.nan))} | "
                       f"{_f(c.medians.get(CHATTER_RMS, math.nan))} | {_rate_cell(c.divergence)} |")
        out.append("")
    return out


def summary_json(report: CampaignStats) -> str:
    """The text of summary.json (no NaN or inf in it: null)."""
    return json.dumps(to_json(report), indent=1, allow_nan=False)


def param_plots(report: CampaignStats, folder: Path) -> list[str]:
    """by_param.png (matplotlib Agg): a row per varied parameter, a column per metric of
    PARAM_FIGURE_METRICS (median, worst axis) and one of the divergence rate with its
    Clopper-Pearson interval, a line per law (colour: controller; dashes: preset). Returns the
    file names written (none when nothing is varied)."""
    if not report.by_param:
        return []
    from protocol.controllers import controllers
    from runtime.figures import agg_figure

    colours = {c.name: c.color for c in controllers()}
    names = list(report.by_param)
    presets = list(dict.fromkeys(c.preset for cells in report.by_param.values() for c in cells))
    dashes = ("-", "--", ":", "-.")
    ncol = len(PARAM_FIGURE_METRICS) + 1
    fig = agg_figure((4.0 * ncol, 3.0 * len(names)), dpi=100)
    axes = fig.subplots(len(names), ncol, squeeze=False)
    for i, name in enumerate(names):
        cells = report.by_param[name]
        laws = list(dict.fromkeys((c.controller, c.preset) for c in cells))
        for ctrl, preset in laws:
            mine = sorted((c for c in cells if (c.controller, c.preset) == (ctrl, preset)), key=lambda c: c.value)
            x = [c.value for c in mine]
            style = {"color": colours.get(ctrl, "#444444"), "linestyle": dashes[presets.index(preset) % len(dashes)],
                     "marker": "o", "markersize": 3, "label": f"{ctrl}/{preset}"}
            for j, metric in enumerate(PARAM_FIGURE_METRICS):
                axes[i][j].plot(x, [c.medians.get(metric, math.nan) for c in mine], **style)
            rate = [c.divergence.rate for c in mine]
            axes[i][-1].plot(x, rate, **style)
            axes[i][-1].fill_between(x, [c.divergence.ci95.lo for c in mine], [c.divergence.ci95.hi for c in mine],
                                     color=style["color"], alpha=0.12)
        for j, metric in enumerate(PARAM_FIGURE_METRICS):
            axes[i][j].set_ylabel(f"median {metric}", fontsize=7)
        axes[i][-1].set_ylabel("diverged share (95 % CI)", fontsize=7)
        axes[i][-1].set_ylim(-0.02, 1.02)
        for ax in axes[i]:
            ax.set_xlabel(name, fontsize=8)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(f"each metric against each varied parameter (unit: {report.unit})", fontsize=9)
    fig.tight_layout()
    fig.savefig(folder / PARAM_FIGURE)
    return [PARAM_FIGURE]
