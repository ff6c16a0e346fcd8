"""Helpers of the recorder and tlog tests (no tests here): a fake wall clock, a pair of MAVLink
links (GCS 255/190, vehicle 1/1) and a realistic traffic mix fed to a gcs.recorder.Recorder."""

from __future__ import annotations

from typing import TypeVar

from pymavlink.dialects.v20 import common

from gcs.recorder import Recorder

T0 = 1_700_000_000_000_000_000  # fake wall clock start (ns since the epoch)

M = TypeVar("M", bound=common.MAVLink_message)


class FakeClock:
    """A wall clock in ns that moves only when a test sets `t`."""

    def __init__(self, t: int = T0) -> None:
        self.t = t

    def __call__(self) -> int:
        return self.t


def links() -> tuple[common.MAVLink, common.MAVLink]:
    """(GCS link, vehicle link), writing nowhere: messages are only packed."""
    return common.MAVLink(None, srcSystem=255, srcComponent=190), common.MAVLink(None, srcSystem=1, srcComponent=1)


def packed(mav: common.MAVLink, msg: M) -> M:
    """`msg` packed by `mav` (so it carries a header, sequence and wire bytes)."""
    msg.pack(mav)
    return msg


def traffic(rec: Recorder, clock: FakeClock, seconds: float, gcs: common.MAVLink, fc: common.MAVLink) -> int:
    """The real mix at 5 ms steps: setpoints tx, the telemetry bundle every 66 ms, 1 Hz
    heartbeats and SYS_STATUS. Returns the number of frames recorded."""
    n = 0
    for step in range(int(seconds * 200)):
        clock.t += 5_000_000
        ms = step * 5
        rec.record("tx", packed(gcs, gcs.set_attitude_target_encode(ms, 1, 1, 7, [1.0, 0.01, 0.0, 0.0],
                                                                    0, 0, 0, 0.291)))
        n += 1
        if step == 0 or ms // 66 != (ms - 5) // 66:  # a 66 ms boundary crossed in this 5 ms step
            bundle = [fc.attitude_encode(ms, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03),
                      fc.attitude_target_encode(ms, 7, [1, 0, 0, 0], 0, 0, 0, 0.291)]
            bundle += [fc.debug_vect_encode(name, ms * 1000, 1.5, -2.0, 0.25)
                       for name in (b"FC", b"FV", b"GAIN", b"UD", b"DIST")]
            bundle.append(fc.actuator_output_status_encode(ms * 1000, 15, [1025.0] * 4 + [0.0] * 28))
            for m in bundle:
                rec.record("rx", packed(fc, m))
            n += len(bundle)
        if ms % 1000 == 0:
            rec.record("tx", packed(gcs, gcs.heartbeat_encode(6, 8, 0, 0, 4, 3)))
            rec.record("rx", packed(fc, fc.heartbeat_encode(2, 8, 128, 0, 4, 3)))
            rec.record("rx", packed(fc, fc.sys_status_encode(0, 0, 0, 250, 0, -1, -1, 0, 3, 0, 0, 0, 0)))
            n += 3
    return n
