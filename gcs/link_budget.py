"""`gcs link-budget --profile PROFILE`: what the streams need against what a profile carries."""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    raise NotImplementedError("gcs link-budget is being built")
