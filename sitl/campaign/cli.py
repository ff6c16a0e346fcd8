"""`sitl campaign SPEC.toml --out DIR [--workers N] [--scheduler tcp://HOST:PORT]`."""

from __future__ import annotations

import argparse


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


def run(args: argparse.Namespace) -> int:
    raise NotImplementedError("sitl campaign is being built")
