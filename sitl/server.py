"""The real-time SITL: placeholder until the MAVLink endpoint lands."""

from __future__ import annotations

import argparse


def add_server_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--listen", default="127.0.0.1:14560", help="HOST:PORT to bind (default 127.0.0.1:14560)")
    parser.add_argument("--lockstep", action="store_true", help="advance the vehicle clock only on setpoints")


def run_server(args: argparse.Namespace) -> int:
    raise NotImplementedError("the real-time SITL is not built yet")
