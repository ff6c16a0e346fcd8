"""`python -m gcs.tui [--demo] [--replay LOG.mcap] [--connect S] [--lockstep] ...`

--demo shows the screens on fixed data (a recorded flight, gcs/tui/data), with no vehicle; otherwise
the same as `gcs` with no sub-command.
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.tui")
    p.add_argument("--demo", action="store_true", help="fixed demo data, no vehicle")
    p.add_argument("--replay", metavar="LOG.mcap", default=None)
    p.add_argument("--connect", default=None)
    p.add_argument("--lockstep", action="store_true")
    p.add_argument("--signing-key", default=None)
    p.add_argument("--log-dir", default="logs")
    p.add_argument("--record", action="store_true", help="record from the start")
    p.add_argument("--vehicle-timeout", type=float, default=15.0)
    args = p.parse_args(argv)
    if args.demo:
        from gcs.tui.app import GroundStationApp
        from gcs.tui.demo import StaticEngine

        app = GroundStationApp(StaticEngine(), log_dir=args.log_dir, auto_compare=False)
        app.run()
        return 0
    from gcs.tui.app import run_replay, run_tui
    from logio.errors import LogError

    if args.replay:
        try:
            return run_replay(args.replay, args)
        except LogError as exc:
            sys.stderr.write(f"gcs.tui: {exc}\n")
            return 1
    return run_tui(args)


if __name__ == "__main__":
    sys.exit(main())
