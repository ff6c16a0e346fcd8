"""`sitl campaign SPEC.toml --out DIR [--workers N] [--scheduler tcp://HOST:PORT] [--resume | --force]`.

Reads and checks the campaign file (sitl.studies.campaign.spec), loads its scenario and preset
files, checks every run's parameter table, then flies the runs on local processes or a
Dask cluster (sitl.studies.campaign.execute) and writes DIR/runs.csv, DIR/summary.md and the box
plots (sitl.studies.campaign.summary). docs/campaigns.md.

A DIR that holds a campaign is refused unless --resume (fly only the runs not in its runs.csv)
or --force (start again). Ctrl-C once stops after the runs in the air, twice or SIGTERM at once;
either way the finished rows are kept and summary.md says the campaign is partial (exit 130,
143). A DIR that cannot be written is one line, exit 1, the rows written so far kept.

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
import csv
import dataclasses
import hashlib
import os
import shlex
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from protocol.params import ParamError
from protocol.presets import load_preset_file, option_values
from protocol.scenario import Scenario, ScenarioError, load_scenario
from runtime.stop_flag import TwoStageStop
from sitl.studies.campaign.spec import (
    RESERVED_PARAMS,
    CampaignSpec,
    CampaignSpecError,
    RunSpec,
    expand_runs,
    line_of,
    parse_spec,
)

if TYPE_CHECKING:
    from sitl.studies.campaign.runner import RunRow

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143
#: the file of --out that says which campaign its rows belong to (--resume checks it)
KEY_FILE = "campaign.key"
#: CPU seconds a run costs per second of its scenario on the scalar path (paper-2 on the default
#: plant: about 1.6 s a run; docs/campaigns.md, "Throughput"), for the estimate said at the start
CPU_S_PER_SCENARIO_S = 1.6 / 60.0
#: and what a run costs whatever its length (the vehicle built, the flight plan), s
RUN_SETUP_CPU_S = 0.3
#: a campaign estimated longer than this is told how to stop and continue it, s
LONG_CAMPAIGN_S = 600.0


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("sitl campaign")
    return [
        g.add_argument("spec", metavar="SPEC.toml", help="the campaign file"),
        g.add_argument("--out", metavar="DIR", required=True, help="folder of runs.csv, summary.md and figures"),
        g.add_argument("--workers", type=int, default=None, metavar="N",
                       help="processes to fly the runs in (default: every core)"),
        g.add_argument("--scheduler", metavar="tcp://HOST:PORT", default=None,
                       help="fly the runs on this Dask distributed cluster instead of local processes"),
        g.add_argument("--resume", action="store_true",
                       help="continue the campaign in --out: fly only the runs not yet in its runs.csv"),
        g.add_argument("--force", action="store_true",
                       help="fly the campaign from the start even if --out holds one (its files are replaced)"),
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


def campaign_key(campaign: Campaign) -> str:
    """What --resume checks: a digest of everything a row depends on (the runs with their values,
    the scenario, the values under every run), not of where the files are."""
    scen = dataclasses.replace(campaign.scenario, source="")
    text = repr((scen, campaign.runs, sorted(campaign.base_params.items()), campaign.spec.varied_names))
    return hashlib.sha256(text.encode()).hexdigest()


def _output_names() -> tuple[str, ...]:
    from sitl.studies.campaign.summary import FIGURES

    return ("runs.csv", "summary.md", KEY_FILE, *(f for f, _, _ in FIGURES))


def _derived_outputs() -> tuple[str, ...]:
    """Files a campaign writes from its rows beside those: --force removes them with the others."""
    from sitl.studies.campaign.summary import PARAM_FIGURE, SUMMARY_JSON

    return (SUMMARY_JSON, PARAM_FIGURE)


def read_runs_csv(path: Path, campaign: Campaign) -> list[RunRow]:
    """The rows of an earlier runs.csv of this campaign (--resume), each read back bit for bit.
    A last line cut short (the campaign was killed while writing it) is left out; any other
    line that is not a row of this campaign is refused (CampaignSpecError)."""
    from sitl.studies.campaign.runner import csv_header, row_from_cells

    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise CampaignSpecError(f"--resume: cannot read {path}: {exc}") from None
    lines = text.split("\n")[:-1]  # what follows the last newline is nothing, or a row cut short
    table = list(csv.reader(lines))
    header = csv_header(campaign.spec.varied_names)
    if not table or table[0] != header:
        raise CampaignSpecError(f"--resume: {path} has other columns than this campaign's runs.csv; "
                                "--force to fly it from the start")
    rows: dict[int, RunRow] = {}
    for n, cells in enumerate(table[1:], 2):
        try:
            k = int(cells[0])
            if not 0 <= k < len(campaign.runs):
                raise ValueError(f"run {k} is not a run of this campaign")
            row = row_from_cells(campaign.runs[k], cells)
        except (ValueError, IndexError) as exc:
            raise CampaignSpecError(f"--resume: {path}:{n}: not a row of this campaign ({exc}); "
                                    "--force to fly it from the start") from None
        rows.setdefault(k, row)
    return [rows[k] for k in sorted(rows)]


def prior_rows(out: Path, campaign: Campaign, *, resume: bool, force: bool) -> list[RunRow]:
    """What an --out folder already holds: nothing (a new folder), the rows to keep (--resume),
    or gone (--force). A folder with a campaign in it is refused without either (CampaignSpecError)."""
    names = _output_names()
    present = [n for n in names if (out / n).exists()]
    if not present:
        return []
    if force:
        for n in (*present, *(d for d in _derived_outputs() if (out / d).exists())):
            try:
                (out / n).unlink()
            except OSError as exc:
                raise CampaignSpecError(f"--force: cannot remove {out / n}: {exc.strerror or exc}") from None
        return []
    if not resume:
        what = "a finished campaign" if (out / "summary.md").exists() else "a campaign's rows"
        raise CampaignSpecError(f"--out {out}: holds {what} already ({', '.join(present)}); --resume to "
                                "continue it, --force to fly it again from the start")
    try:
        key = (out / KEY_FILE).read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        key = ""
    if key != campaign_key(campaign):
        raise CampaignSpecError(f"--resume: {out} was flown from another campaign (its file, scenario or values "
                                "under every run differ, or it has no " + KEY_FILE + "); --force to fly this one "
                                "from the start")
    if not (out / "runs.csv").exists():
        return []
    return read_runs_csv(out / "runs.csv", campaign)


def write_whole(path: Path, text: str) -> None:
    """Write a file whole or not at all (a temporary file renamed over it; OSError if it fails)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def estimate_s(campaign: Campaign, n_runs: int, workers: int) -> float:
    """About how long n_runs take on `workers` processes, s: CPU_S_PER_SCENARIO_S per second of
    the scenario per run (the scalar path's cost; the batch stepper's runs cost less)."""
    return n_runs * run_cpu_s(campaign) / max(1, workers)


def run_cpu_s(campaign: Campaign) -> float:
    """About the CPU time of one run, s (RUN_SETUP_CPU_S + CPU_S_PER_SCENARIO_S a scenario second)."""
    return RUN_SETUP_CPU_S + campaign.scenario.duration_s * CPU_S_PER_SCENARIO_S


def _install_signals(stop: TwoStageStop, raise_on_int: bool) -> Callable[[], None]:
    """SIGINT and SIGTERM as stop requests for the flying (docs/campaigns.md, "Running"), each
    said in one line at once; returns what puts the old handlers back. raise_on_int (Dask):
    Ctrl-C is a KeyboardInterrupt, which run_dask handles."""

    def on_int(signum: int, frame: object) -> None:
        n = stop.request("interrupted")
        if n == 1:
            os.write(2, b"\ncampaign: Ctrl-C: stopping once the runs in the air have landed "
                        b"(Ctrl-C again: stop now)\n")
        else:
            os.write(2, b"\ncampaign: Ctrl-C again: stopping now\n")
        if raise_on_int:
            raise KeyboardInterrupt

    def on_term(signum: int, frame: object) -> None:
        stop.request("SIGTERM", now=True)
        os.write(2, b"\ncampaign: SIGTERM: stopping now, keeping the finished rows\n")
        if raise_on_int:
            raise KeyboardInterrupt

    old = {sig: signal.signal(sig, h) for sig, h in ((signal.SIGINT, on_int), (signal.SIGTERM, on_term))}

    def restore() -> None:
        for sig, h in old.items():
            signal.signal(sig, h)

    return restore


def _hold_signals_while_writing(stop: TwoStageStop) -> Callable[[], None]:
    """SIGINT and SIGTERM while runs.csv is finished and summary.md written (seconds): each is a
    stop request, said in one line, that lets the writing end; returns what puts the old handlers
    back."""

    def on_signal(signum: int, frame: object) -> None:
        stop.request("SIGTERM" if signum == signal.SIGTERM else "interrupted", now=True)
        os.write(2, b"\ncampaign: writing the summary of the rows kept, then stopping\n")

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for sig, h in old.items():
            signal.signal(sig, h)

    return restore


def run(args: argparse.Namespace) -> int:
    from sitl.studies.campaign.execute import (
        ClusterError,
        OutputError,
        Progress,
        RunsFile,
        run_dask,
        run_local,
    )
    from sitl.studies.campaign.execute import _hms as hms
    from sitl.studies.campaign.runner import csv_header
    from sitl.studies.campaign.stats import campaign_stats
    from sitl.studies.campaign.summary import SUMMARY_JSON, box_plots, param_plots, summary_json, summary_markdown

    _refuse_common(args)
    if args.resume and args.force:
        raise CampaignSpecError("--resume and --force: give one (continue the campaign in --out, or start it again)")
    campaign = load_campaign(args.spec, param=args.param, preset_file=args.preset_file, link=args.link)
    spec, runs = campaign.spec, campaign.runs
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignSpecError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from None
    kept = prior_rows(out, campaign, resume=args.resume, force=args.force)
    csv_path = out / "runs.csv"
    runs_file = RunsFile(csv_path, csv_header(spec.varied_names))
    try:
        write_whole(out / KEY_FILE, campaign_key(campaign) + "\n")
        runs_file.start(kept)
    except (OSError, OutputError) as exc:
        msg = str(exc) if isinstance(exc, OutputError) else f"cannot write {out / KEY_FILE}: {exc.strerror or exc}"
        sys.stderr.write(f"sitl campaign: error: {msg}; nothing flown\n")
        return EXIT_FAILED
    done_before = {r.run.run for r in kept}
    remaining = [r for r in runs if r.run not in done_before]
    workers = args.workers or os.cpu_count() or 1
    where = f"the Dask cluster at {args.scheduler}" if args.scheduler else f"{workers} local process(es)"
    resumed = f"; {len(kept)} already in {csv_path}, {len(remaining)} to fly" if kept else ""
    eta = estimate_s(campaign, len(remaining), workers)
    sys.stderr.write(f"campaign {spec.source}: {len(runs)} runs ({len(spec.controllers)} controllers x "
                     f"{len(spec.presets)} presets x {len(spec.seeds)} seeds x {spec.n_points} points) "
                     f"of {campaign.scenario.name} ({campaign.scenario.duration_s:g} s) on {where}{resumed}; "
                     f"about {hms(eta)} (~{run_cpu_s(campaign):.1f} CPU s a run)\n")
    if eta > LONG_CAMPAIGN_S:
        sys.stderr.write("campaign: Ctrl-C stops it keeping the finished rows; --resume continues it\n")
    t0 = time.monotonic()
    rows: dict[int, RunRow] = {r.run.run: r for r in kept}
    write_error = ""
    cluster_error = ""
    stop = TwoStageStop()
    restore = _install_signals(stop, raise_on_int=bool(args.scheduler))
    try:
        with Progress(len(runs), already=len(kept)) as progress:
            def on_rows(new: list[RunRow]) -> None:
                nonlocal write_error
                for r in new:
                    rows[r.run.run] = r
                progress.add(new)
                if write_error:
                    return
                try:
                    runs_file.add(new)
                except OutputError as exc:
                    write_error = str(exc)
                    stop.request("a write error", now=True)

            try:
                if args.scheduler:
                    run_dask(remaining, campaign.scenario, campaign.base_params, args.scheduler, on_rows)
                else:
                    run_local(remaining, campaign.scenario, campaign.base_params, workers, on_rows, stop=stop,
                              say=progress.say, idle=progress.refresh)
            except ClusterError as exc:
                cluster_error = str(exc)
            except KeyboardInterrupt:  # a signal between run_dask's own handlers
                stop.request("interrupted", now=True)
    finally:
        restore()
    # a Ctrl-C or SIGTERM once the flying is over (the second of a Ctrl-C twice, say) waits for the
    # rows' summary: it is said in one line, and summary.md is written all the same
    restore = _hold_signals_while_writing(stop)
    try:
        final = [rows[k] for k in sorted(rows)]
        if not write_error:
            try:
                runs_file.finish(final)
            except OutputError as exc:
                write_error = str(exc)
        runs_file.close()
        if write_error or cluster_error:
            kept_n = runs_file.written
            if cluster_error and not kept_n:  # nothing flown: no campaign in --out (a header alone would look like one)
                csv_path.unlink(missing_ok=True)
                (out / KEY_FILE).unlink(missing_ok=True)
            kept_note = f" ({kept_n} finished rows kept in {csv_path}; --resume continues it)" if kept_n else ""
            sys.stderr.write(f"sitl campaign: error: {write_error or cluster_error}{kept_note}\n")
            return EXIT_FAILED
        interrupted = stop.soft or len(final) < len(runs)
        wall = time.monotonic() - t0
        figures: list[str] = []
        figures_missing = ""
        report = campaign_stats(final)
        try:
            figures = box_plots(final, out)
            figures += param_plots(report, out)
        except OSError as exc:
            what = "the box plots" if not figures else "by_param.png"
            figures_missing = f"cannot write {what} in {out}: {exc.strerror or exc}"
        facts = {"campaign file": spec.source, "scenario": campaign.scenario.name,
                 "controllers": ", ".join(spec.controllers), "presets": ", ".join(spec.presets),
                 "seeds": f"{len(spec.seeds)} ({spec.seeds[0]}..{spec.seeds[-1]})",
                 "varied": ", ".join(spec.varied_names) or "nothing",
                 "sampling": (f"{spec.sample.method}, n = {spec.sample.n}, seed = {spec.sample.seed}"
                              if spec.ranges else "none"),
                 "fixed under every run": ", ".join(f"{k} = {v!r}" for k, v in campaign.base_params.items()) or "none",
                 "re-run row 0 alone": "`" + shlex.join(sim_command(campaign, runs[0])) + "`" if runs else "-"}
        text = summary_markdown(final, title=f"{spec.source} ({campaign.scenario.name})", total_runs=len(runs),
                                interrupted=interrupted, controllers=spec.controllers, facts=facts,
                                figures=figures, stopped_by=stop.reason or "interrupted",
                                figures_missing=figures_missing, report=report)
        target = out / SUMMARY_JSON
        try:
            write_whole(target, summary_json(report) + "\n")
            target = out / "summary.md"
            write_whole(target, text + "\n")
        except OSError as exc:
            sys.stderr.write(f"sitl campaign: error: cannot write {target}: {exc.strerror or exc} "
                             f"({len(final)} finished rows kept in {csv_path})\n")
            return EXIT_FAILED
        if figures_missing:
            sys.stderr.write(f"sitl campaign: error: {figures_missing} (summary.md says so; {len(final)} rows in "
                             f"{csv_path})\n")
            return EXIT_FAILED
        diverged = sum(r.diverged for r in final)
        failed = sum(1 for r in final if r.failed)
        flown = len(final) - len(kept)
        rate = flown / wall * 60 if wall > 0 else 0.0
        interrupted = interrupted or stop.soft  # a Ctrl-C while the summary was written counts too
        state = (f"STOPPED ({stop.reason}), kept " if stop.reason == "SIGTERM"
                 else "INTERRUPTED, kept " if interrupted else "")
        fails = f", {failed} FAILED (the failed column says why)" if failed else ""
        sys.stderr.write(f"campaign: {state}{len(final)}/{len(runs)} runs ({diverged} diverged{fails}) in {wall:.1f} s "
                         f"({rate:.1f} runs/min): {csv_path}, {out / 'summary.md'}"
                         + "".join(f", {out / n}" for n in figures) + "\n")
        if stop.reason == "SIGTERM":
            return EXIT_TERMINATED
        return EXIT_INTERRUPTED if interrupted else EXIT_OK
    finally:
        restore()
