"""`gcs link-budget --profile PROFILE`: what the streams need against what a profile carries.

The calculation is `protocol.link_budget` (pure, real frame lengths); this module turns its
`LinkBudget` into a table and the verdict lines (docs/link-gcs.md). An unknown or missing
profile is one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

from protocol.link_budget import LinkBudget, line_share, profile_budget
from protocol.link_profiles import PROFILE_NAMES, link_profile
from protocol.params import ParamError

EXIT_USAGE = 2

_HEAD = ("stream", "bytes", "rate/s", "bit/s", "share", "through/s")


def _rate(hz: float) -> str:
    return f"{hz:.0f}" if hz >= 100 or hz == int(hz) else f"{hz:.2f}"



def _share(pct: float | None) -> str:
    return "-" if pct is None else f"{pct:.1f} %"


def budget_table(b: LinkBudget) -> list[str]:
    """The lines `gcs link-budget` prints: the profile, one table per direction, the verdict."""
    if b.baud:
        how = "half duplex: one budget both ways" if b.half_duplex else "full duplex: this budget each way"
        carries = f"LINK_BAUD {b.baud} bit/s at 10 bits a byte ({b.baud / 10:.0f} bytes/s), {how}"
    else:
        carries = "LINK_BAUD 0: no byte budget"
    lines = [f"link profile {b.profile}: {carries}; LINK_LAT_MS {b.latency_ms:g}, LINK_LOSS_PCT {b.loss_pct:g}"
             f"{'' if b.burst <= 1 else f' in bursts of {b.burst:g}'}",
             "frames as sent: MAVLink 2, trailing zeros truncated, unsigned (signed: +13 bytes a frame); "
             + (f"through/s: what gets through the budget and a queue of {b.queue} frames (10 s simulated)"
                if b.baud else "through/s: no budget, all of them"), ""]
    rows: list[tuple[str, ...]] = []
    for d in (b.uplink, b.downlink):
        arrow = "GCS -> vehicle" if d.direction == "uplink" else "vehicle -> GCS"
        rows.append((f"{d.direction} ({arrow})", "", "", "", "", ""))
        for r in d.rows:
            rows.append((f"  {r.stream.name}", str(r.stream.frame_bytes), _rate(r.stream.rate_hz),
                         f"{r.bits_per_s:,.0f}", _share(r.share_pct), _rate(r.through_hz)))
        total_share = None if not d.budget_bits_per_s else 100.0 * d.bits_per_s / d.budget_bits_per_s
        rows.append((f"  {d.direction} total", "", _rate(d.offered_hz), f"{d.bits_per_s:,.0f}", _share(total_share),
                     _rate(d.through_hz)))
    if b.baud and b.half_duplex:
        rows.append(("both directions", "", "", f"{b.total_bits_per_s:,.0f}",
                     _share(100.0 * b.total_bits_per_s / b.baud), ""))
    widths = [max(len(r[i]) for r in (_HEAD, *rows)) for i in range(len(_HEAD))]

    def fmt(r: tuple[str, ...]) -> str:
        return "  ".join(c.ljust(widths[0]) if i == 0 else c.rjust(widths[i]) for i, c in enumerate(r)).rstrip()

    lines.append(fmt(_HEAD))
    lines += [fmt(r) for r in rows]
    lines.append("")
    lines += b.verdicts()
    return lines


def control_plane_line(profile: str) -> str:
    """What the ground station does for commands and parameters on this profile's line ('' when the
    stream leaves room; docs/link-gcs.md, "Commands and parameters over a slow or lossy radio")."""
    share = line_share(link_profile(profile))
    if not share.narrow:
        return ""
    return (f"commands and parameters: the setpoint stream fills this line, so the GCS yields its slots "
            f"(one setpoint every 100 ms) while one is pending or the vehicle is disarmed, and sends it once "
            f"the queue has drained ({share.drain_s * 1e3:.0f} ms)")


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """`gcs link-budget`: print the table; exit 2 with one line for a missing or unknown profile."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    name = getattr(args, "profile", None)
    if not name:
        err.write(f"gcs: error: link-budget needs --profile PROFILE (one of {', '.join(PROFILE_NAMES)})\n")
        return EXIT_USAGE
    try:
        b = profile_budget(str(name))
    except ParamError as exc:
        err.write(f"gcs: error: --profile: {exc}\n")
        return EXIT_USAGE
    lines = budget_table(b)
    signed = profile_budget(str(name), signed=True)
    text = (f"signed (--signing-key): uplink {signed.uplink.bits_per_s / 1000:.1f}, downlink "
            f"{signed.downlink.bits_per_s / 1000:.1f} kbit/s")
    if signed.baud:
        text += f"; about {signed.setpoints.through_hz:.0f} setpoints/s get through"
    lines.append(text)
    control = control_plane_line(str(name))
    if control:
        lines.append(control)
    out.write("\n".join(lines) + "\n")
    return 0
