"""`sitl campaign SPEC.toml --out DIR [--workers N] [--scheduler tcp://HOST:PORT]`.

Reads and checks the campaign file (sitl.studies.campaign.spec), loads its scenario and preset
files, checks every run's parameter table, then flies the runs on local processes or a
Dask cluster (sitl.studies.campaign.execute) and writes DIR/runs.csv, DIR/summary.md and the box
plots (sitl.studies.campaign.summary). docs/campaigns.md.

The options every sitl command takes mean, for a campaign:
  --param NAME=VALUE   a fixed value under every run (after the file's [params]);
  --preset-file FILE   its values under every run (after the file's base_preset_file);
  --link PROFILE       its LINK_* values under every run;
  --no-log             accepted: campaigns write no onboard log anyway;
  --seed, --baselines, --log-dir   refused: the campaign file holds seeds and presets, and
                       a campaign writes no onboard log (re-run a row with `sitl sim`).
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from protocol.params import ParamError
from protocol.presets import load_preset_file, option_values
from protocol.scenario import Scenario, ScenarioError, load_scenario
from sitl.studies.campaign.spec import (
    RESERVED_PARAMS,
    CampaignSpec,
    CampaignSpecError,
    RunSpec,
    expand_runs,
    line_of,
    parse_spec,
)

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("sitl campaign")
    return [
        g.add_argument("spec", metavar="SPEC.toml", help="the campaign file"),
        g.add_argument("--out", metavar="DIR", required=True, help="folder of runs.csv, summary.md and figures"),
        g.add_argument("--workers", type=int, default=None, metavar="N",
                       help="processes to fly the runs in (default: every core)"),
        g.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                       help="fly the runs on this Dask distributed cluster instead of local processes"),
    ]


@dataclass(frozen=True, slots=True)
class Campaign:
    """A campaign ready to fly: the checked file, its scenario, every run, and the fixed
    values under every run (base preset file, --preset-file, --link, [params], --param)."""

    spec: CampaignSpec
    scenario: Scenario
    runs: tuple[RunSpec, ...]
    base_params: Mapping[str, float]


def _where(spec_text: str, source: str, key: str) -> str:
    return f"{source}:{line_of(spec_text, key)}"


def load_campaign(path: str, *, param: Sequence[str] = (), preset_file: str | None = None,
                  link: str | None = None) -> Campaign:
    """Read, check and expand a campaign; CampaignSpecError (one line, file and line) on any fault."""
    from sitl.options import parse_param_assignments
    from sitl.studies.campaign.runner import run_params

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CampaignSpecError(f"{p}: no such campaign file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignSpecError(f"{p}: cannot read the campaign file: {exc}") from None
    spec = parse_spec(text, str(p))
    try:
        scenario = load_scenario(spec.scenario)
    except ScenarioError as exc:
        raise CampaignSpecError(f"{_where(text, spec.source, 'scenario')}: scenario: {exc}") from None
    preset_values: dict[str, dict[str, float]] = {}
    for entry, resolved in spec.preset_paths:
        try:
            preset_values[entry] = dict(load_preset_file(resolved).values)
        except ParamError as exc:
            raise CampaignSpecError(f"{_where(text, spec.source, 'presets')}: presets: {exc}") from None
    base: dict[str, float] = {}
    if spec.base_preset_file:
        try:
            base.update(load_preset_file(spec.base_preset_file).values)
        except ParamError as exc:
            raise CampaignSpecError(
                f"{_where(text, spec.source, 'base_preset_file')}: base_preset_file: {exc}") from None
    base.update(option_values(preset_file, link))
    base.update(dict(spec.params))
    for name, value in parse_param_assignments(param).items():
        if name in RESERVED_PARAMS:
            raise CampaignSpecError(f"--param {name}: set by the campaign itself (controllers, presets, seeds)")
        if name in spec.varied_names:
            raise CampaignSpecError(f"--param {name}: varied in {spec.source} [vary]; remove one of them")
        base[name] = value
    for name in RESERVED_PARAMS:
        if name in base:
            raise CampaignSpecError(f"{name}: a preset file under every run may not set it (the campaign does)")
    runs = expand_runs(spec, preset_values)
    checked: set[tuple[object, ...]] = set()
    for run in runs:
        key = (run.preset, run.varied)
        if key in checked:
            continue
        checked.add(key)
        try:
            run_params(run, base)
        except ParamError as exc:
            raise CampaignSpecError(f"{spec.source}: run {run.run} (preset {run.preset}, "
                                    f"{_varied_text(run)}): {exc}") from None
    return Campaign(spec, scenario, tuple(runs), base)


def _varied_text(run: RunSpec) -> str:
    return ", ".join(f"{n}={v!r}" for n, v in run.varied) or "no varied values"


def sim_command(campaign: Campaign, run: RunSpec) -> list[str]:
    """The `sitl sim` command line that flies one row alone, with the same parameter table
    (it prints the same metrics with --json)."""
    spec = campaign.spec
    path = spec.preset_path(run.preset)
    cmd = ["sitl", "sim", "--scenario", spec.scenario, "--controller", run.controller,
           "--baselines", "paper" if path else run.preset]
    if path:
        cmd += ["--preset-file", path]
    cmd += ["--seed", str(run.seed)]
    for name, value in (*campaign.base_params.items(), *run.varied):
        cmd += ["--param", f"{name}={value!r}"]
    return [*cmd, "--no-log", "--json"]


def _refuse_common(args: argparse.Namespace) -> None:
    if args.seed is not None:
        raise CampaignSpecError("--seed does not apply to a campaign: its file holds the seeds "
                                "(seeds = [1, 2] or {first = 1, count = 50})")
    if args.baselines != "paper":
        raise CampaignSpecError("--baselines does not apply to a campaign: its file holds the presets "
                                "(presets = [\"paper\", \"tuned\"])")
    if args.log_dir != "logs":
        raise CampaignSpecError("--log-dir does not apply to a campaign: it writes no onboard log "
                                "(re-run one row with sitl sim to get its log)")
    if args.scheduler is not None and args.workers is not None:
        raise CampaignSpecError("--workers does not apply with --scheduler: the cluster's workers fly the runs")
    if args.workers is not None and args.workers < 1:
        raise CampaignSpecError(f"--workers {args.workers}: give at least 1")
    if args.scheduler is not None and "://" not in args.scheduler:
        raise CampaignSpecError(f"--scheduler {args.scheduler!r}: give the scheduler's address as tcp://HOST:PORT")


def run(args: argparse.Namespace) -> int:
    from sitl.studies.campaign.execute import ClusterError, Progress, RowSink, run_dask, run_local
    from sitl.studies.campaign.runner import RunRow
    from sitl.studies.campaign.summary import box_plots, summary_markdown

    _refuse_common(args)
    campaign = load_campaign(args.spec, param=args.param, preset_file=args.preset_file, link=args.link)
    spec, runs = campaign.spec, campaign.runs
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignSpecError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None
    workers = args.workers or os.cpu_count() or 1
    where = f"the Dask cluster at {args.scheduler}" if args.scheduler else f"{workers} local process(es)"
    sys.stderr.write(f"campaign {spec.source}: {len(runs)} runs ({len(spec.controllers)} controllers x "
                     f"{len(spec.presets)} presets x {len(spec.seeds)} seeds x {spec.n_points} points) "
                     f"of {campaign.scenario.name} on {where}\n")
    t0 = time.monotonic()
    csv_path = out / "runs.csv"
    finished: dict[int, RunRow] = {}
    with open(csv_path, "w", encoding="utf-8", newline="") as f, Progress(len(runs)) as progress:
        sink = RowSink(f, spec.varied_names, runs)

        def on_rows(rows: list[RunRow]) -> None:
            sink.add(rows)
            progress.add(rows)

        outcome = None
        try:
            if args.scheduler:
                outcome = run_dask(runs, campaign.scenario, campaign.base_params, args.scheduler, on_rows)
            else:
                outcome = run_local(runs, campaign.scenario, campaign.base_params, workers, on_rows)
        except ClusterError as exc:
            sink.close()
            failed = str(exc)
        else:
            failed = ""
            sink.close()
        finished = sink.rows
    if failed:
        if not finished:
            csv_path.unlink(missing_ok=True)  # a header alone would look like an empty campaign
        sys.stderr.write(f"sitl campaign: error: {failed}"
                         + (f" ({len(finished)} finished rows kept in {csv_path})" if finished else "") + "\n")
        return EXIT_FAILED
    assert outcome is not None  # no ClusterError: a run_* returned
    wall = time.monotonic() - t0
    rows = [finished[k] for k in sorted(finished)]
    figures = box_plots(rows, out)
    facts = {"campaign file": spec.source, "scenario": campaign.scenario.name,
             "controllers": ", ".join(spec.controllers), "presets": ", ".join(spec.presets),
             "seeds": f"{len(spec.seeds)} ({spec.seeds[0]}..{spec.seeds[-1]})",
             "varied": ", ".join(spec.varied_names) or "nothing",
             "sampling": (f"{spec.sample.method}, n = {spec.sample.n}, seed = {spec.sample.seed}"
                          if spec.ranges else "none"),
             "fixed under every run": ", ".join(f"{k} = {v!r}" for k, v in campaign.base_params.items()) or "none",
             "re-run row 0 alone": "`" + shlex.join(sim_command(campaign, runs[0])) + "`" if runs else "-"}
    text = summary_markdown(rows, title=f"{spec.source} ({campaign.scenario.name})", total_runs=len(runs),
                            interrupted=outcome.interrupted, controllers=spec.controllers, facts=facts,
                            figures=figures)
    (out / "summary.md").write_text(text + "\n", encoding="utf-8")
    diverged = sum(r.diverged for r in rows)
    rate = len(rows) / wall * 60 if wall > 0 else 0.0
    state = "INTERRUPTED, kept " if outcome.interrupted else ""
    sys.stderr.write(f"campaign: {state}{len(rows)}/{len(runs)} runs ({diverged} diverged) in {wall:.1f} s "
                     f"({rate:.1f} runs/min): {csv_path}, {out / 'summary.md'}"
                     + "".join(f", {out / n}" for n in figures) + "\n")
    return EXIT_INTERRUPTED if outcome.interrupted else EXIT_OK
