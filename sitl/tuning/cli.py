"""`sitl tune --controller C --scenario S --trials N --out FILE.toml`."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> list[argparse.Action]:
    g = p.add_argument_group("sitl tune")
    return [
        g.add_argument("--controller", required=True, help="the controller whose gains are tuned"),
        g.add_argument("--scenario", required=True, help="paper-1, paper-2, paper-3 or a scenario .toml file"),
        g.add_argument("--trials", type=int, default=60, metavar="N", help="optimiser trials (default 60)"),
        g.add_argument("--out", metavar="FILE.toml", required=True, help="the preset file to write"),
    ]


def run(args: argparse.Namespace) -> int:
    raise NotImplementedError("sitl tune is being built")
