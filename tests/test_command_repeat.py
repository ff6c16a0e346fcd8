"""A retransmitted command is answered again, never run again (docs/link.md, "Commands over a
lossy link"): a ground station whose COMMAND_ACK was lost sends the command again with
`confirmation` incremented, and the vehicle must not hang the load twice. Real UDP, a lockstep
SITL; the applied torque is read back from the vehicle's own DEBUG_VECT DIST."""

from __future__ import annotations

from mavclient import MavClient, SitlProcess
from pymavlink.dialects.v20 import common as mav

LOAD = 31010
TORQUE_NM = 0.05


def _dist_x(c: MavClient, t_ms: int) -> tuple[float, int]:
    """Fly level 100 ms more from t_ms; the last DIST.x (N m) and the new time."""
    since = c.mark()
    for k in range(1, 21):
        c.setpoint(t_ms + 5 * k)
    t_ms += 100
    c.wait_ack_ms(t_ms)
    c.barrier()
    dist = [m for m in c.collect(since, mtype="DEBUG_VECT") if m.name.rstrip("\x00") == "DIST"]
    assert dist, "no DEBUG_VECT DIST in 100 ms of telemetry"
    return dist[-1].x, t_ms


def _load(c: MavClient, confirmation: int) -> int:
    since = c.mark()
    c.send(mav.MAVLink_command_long_message(1, 1, LOAD, confirmation, 0, 0, 0, 0, TORQUE_NM, 0, 0))
    return c.wait_for("COMMAND_ACK", lambda m: m.command == LOAD, 5.0, since).result


def test_a_repeated_command_is_acknowledged_but_not_run_twice(tmp_path):
    with SitlProcess("--listen", "127.0.0.1:0", "--lockstep", "--no-log", stderr_path=tmp_path / "err") as s, \
            MavClient(s.addr) as c:
        c.heartbeat()
        c.wait_for("HEARTBEAT", timeout=15.0)
        c.setpoint(0)
        c.wait_ack_ms(0)
        assert c.command_ack(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mav.MAV_RESULT_ACCEPTED
        base, t = _dist_x(c, 0)
        assert _load(c, 0) == mav.MAV_RESULT_ACCEPTED
        once, t = _dist_x(c, t)
        assert abs((once - base) - TORQUE_NM) < 0.01, (base, once)
        # the ACK was "lost": the same command again, confirmation 1 -> ACCEPTED, not applied again
        assert _load(c, 1) == mav.MAV_RESULT_ACCEPTED
        again, t = _dist_x(c, t)
        assert abs(again - once) < 0.01, (once, again)
        # a new command (confirmation 0) with the same values is a second load: loads add up
        assert _load(c, 0) == mav.MAV_RESULT_ACCEPTED
        twice, t = _dist_x(c, t)
        assert abs((twice - once) - TORQUE_NM) < 0.01, (once, twice)
