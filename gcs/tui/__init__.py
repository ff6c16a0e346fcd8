"""The terminal ground station (Textual): fly, parameter, replay and comparison screens.

Only messages reach the UI: the engine's threads (link, streamer, recorder) and the
replay's Textual workers post `gcs.tui.messages` messages; plot data lives in numpy
ring buffers (`gcs.engine.telemetry.PlotStore`) redrawn on a timer. Entry points:
`gcs.tui.app.run_tui(args)` and `gcs.tui.app.run_replay(path)`.
"""


def run(args, front_ends=()) -> int:
    """`gcs` with no sub-command (gcs.cli calls gcs.tui.run, with the front ends to serve beside
    the engine, e.g. Foxglove's): see gcs.tui.app.run_tui."""
    from gcs.tui.app import run_tui

    return run_tui(args, tuple(front_ends))


def run_replay(path, args=None) -> int:
    """`gcs replay LOG.mcap`: see gcs.tui.app.run_replay."""
    from gcs.tui.app import run_replay as _run

    return _run(path, args)
