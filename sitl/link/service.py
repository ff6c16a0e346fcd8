"""The vehicle's side of the link over any endpoint: receive -> LinkHandler -> send.

`VehicleService` is what the UDP server and the offline runner share: one pass takes the
waiting datagrams from the endpoint, lets the `LinkHandler` act on each (in lockstep a
setpoint runs the vehicle's ticks), reports refused frames, runs the heartbeat failsafe
and sends what the handler queued. The server calls it from its loops (a UDP socket);
the offline runner calls it after each frame it delivers (a `MemoryEndpoint`). So what a
scenario flight does to the vehicle, failsafes included, is decided in one place
(docs/architecture.md, "The link").

The emulated radio link (`sitl.link.emulator`, docs/link.md) sits here, between the
endpoint (framing, signature checks, peers: the socket's side) and the handler, both
ways, whenever a LINK_* parameter makes it do something; with every LINK_* at its
default it is not on the path at all. A LINK_* change is noticed by the parameter
table's revision after the messages of a pass are handled. Time: the injected monotonic clock in real time; the
vehicle clock in lockstep and offline (docs/link.md, "Time").
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from protocol.link import LOCKSTEP_MAX_STEP_NS, VEHICLE_COMPID, VEHICLE_SYSID
from protocol.vehicle_state import HEALTH_ONBOARD_LOG
from sitl.link.emulator import DirectionCounters, LinkConfig, LinkEmulator
from sitl.link.endpoint import Address, MavEndpoint, OutFrame, Received
from sitl.link.handler import SEV_WARNING, LinkHandler
from sitl.vehicle.clock import lockstep_ticks
from sitl.vehicle.tick import TICK_NS

#: Lockstep: datagrams handled per pass; parameter-list messages sent per pass.
LOCKSTEP_BATCH = 256
LOCKSTEP_BULK_PER_PASS = 64

_SETPOINT_ID = mav.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
_SYSTEM_TIME_ID = mav.MAVLINK_MSG_ID_SYSTEM_TIME
_SYS_STATUS_ID = mav.MAVLINK_MSG_ID_SYS_STATUS
#: Lockstep: what the vehicle sends that carries no vehicle time (answers the GCS waits for with
#: the vehicle clock stopped, and the wall-clock HEARTBEAT / SYS_STATUS): loss only (docs/link.md).
UNTIMED_DOWNLINK_IDS = frozenset({
    mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_COMMAND_ACK,
    mav.MAVLINK_MSG_ID_PARAM_VALUE, mav.MAVLINK_MSG_ID_STATUSTEXT, mav.MAVLINK_MSG_ID_TIMESYNC,
    mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION, mav.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
    mav.MAVLINK_MSG_ID_MESSAGE_INTERVAL,
})


def _is_clock_grant(m: mav.MAVLink_message) -> bool:
    """A lockstep setpoint addressed to us: its stamp lets the vehicle clock run (docs/link.md)."""
    return (m.get_msgId() == _SETPOINT_ID and m.target_system in (0, VEHICLE_SYSID)
            and m.target_component in (0, VEHICLE_COMPID))


class VehicleService:
    """One endpoint and one link handler, stepped by a runner (see the module docstring).

    clock_ns: the emulated link's clock in real time (lockstep uses the vehicle clock).
    """

    def __init__(self, endpoint: MavEndpoint, handler: LinkHandler, *,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.endpoint = endpoint
        self.handler = handler
        self._clock = clock_ns
        self._lockstep = handler.lockstep
        self._params = handler.vehicle.params
        self._link_rev: int | None = None
        #: the emulated link once a LINK_* value turned it on (kept after, for its counters)
        self.link: LinkEmulator[Any] | None = None
        self._link_on = False
        self._drop_mark = (0, 0)  # (offered, dropped) at the last SYS_STATUS
        #: why the onboard log stopped (None: it runs, or there is none): SYS_STATUS clears its LOGGING
        #: health bit while set (sitl.runners.server sets it from the log's on_error)
        self.onboard_log_stopped: str | None = None
        self.sync_link()

    # --- the emulated link ------------------------------------------------------------------

    @property
    def link_on(self) -> bool:
        return self._link_on

    def sync_link(self) -> None:
        """Follow the LINK_* parameters (called when the table's revision moved)."""
        params = self._params
        self._link_rev = params.revision
        cfg = LinkConfig.from_values(params.as_dict())
        link = self.link
        if link is None:
            if cfg.active:
                self.link = LinkEmulator(cfg)
                self._link_on = True
            return
        if cfg == link.cfg and self._link_on == cfg.active:
            return
        if cfg.active:
            link.reconfigure(cfg)
            self._link_on = True
            return
        # switched off: what is in flight arrives now, then the link is off the path
        for rx in link.uplink.drain():
            self._handle(rx)
        self.endpoint.send_frames(link.downlink.drain())
        link.reconfigure(cfg)
        self._link_on = False

    def _now_ns(self) -> int:
        return self.handler.vehicle.t_ns if self._lockstep else self._clock()

    def _handle(self, rx: Received) -> None:
        if not (self._lockstep and rx.msg.get_msgId() == _SETPOINT_ID):
            self.handler.handle(rx)
            return
        # the service acknowledged the clock grant when the setpoint arrived; the handler's own
        # SYSTEM_TIME for the delayed copy would be a second one
        urgent = self.handler.outbox.urgent
        n = len(urgent)
        self.handler.handle(rx)
        if len(urgent) > n and urgent[-1][0].get_msgId() == _SYSTEM_TIME_ID:
            urgent.pop()

    def _deliver_uplink(self, now_ns: int) -> None:
        link = self.link
        assert link is not None
        for rx in link.uplink.due(now_ns):
            self._handle(rx)

    def _receive_linked(self, msgs: list[Received]) -> None:
        link = self.link
        assert link is not None
        up = link.uplink
        if not self._lockstep:
            now = self._clock()
            for rx in msgs:
                up.offer(rx, len(rx.msg.get_msgbuf()), now)
            self._deliver_uplink(now)
            return
        for rx in msgs:
            m = rx.msg
            if _is_clock_grant(m):
                self._grant(rx)
            elif up.pass_untimed(len(m.get_msgbuf()), m.get_msgId()):
                self._handle(rx)

    def _grant(self, rx: Received) -> None:
        """Lockstep: run the vehicle to the setpoint's stamp (uplink frames handled at the first tick
        boundary at or after their due time; what the ticks send offered to the downlink at its
        tick), offer the setpoint itself at the stamp, and acknowledge the stamp with SYSTEM_TIME,
        which is the simulation's clock, not a radio frame."""
        link = self.link
        assert link is not None
        handler = self.handler
        v = handler.vehicle
        up = link.uplink
        urgent = handler.outbox.urgent
        n = lockstep_ticks(v.t_ns, rx.msg.time_boot_ms, TICK_NS, LOCKSTEP_MAX_STEP_NS)
        for _ in range(n):
            nd = up.next_due_ns()
            if nd is not None and nd <= v.t_ns:
                self._deliver_uplink(v.t_ns)
            handler.advance(1)
            if urgent:
                self._offer_downlink(self._take_urgent(), v.t_ns)
        up.offer(rx, len(rx.msg.get_msgbuf()), v.t_ns)
        self._deliver_uplink(v.t_ns)
        urgent.append((handler.message_providers[_SYSTEM_TIME_ID](), rx.addr))

    def _take_urgent(self) -> list[tuple[mav.MAVLink_message, Address | None]]:
        urgent = self.handler.outbox.urgent
        items = list(urgent)
        urgent.clear()
        return items

    def _offer_downlink(self, items: Iterable[tuple[mav.MAVLink_message, Address | None]], now_ns: int,
                        acks: list[OutFrame] | None = None) -> None:
        """Pack and offer what the vehicle sends; lockstep's SYSTEM_TIME (into `acks` when given, to go
        after the frames due) and untimed frames go now. Lockstep: an answer to one peer's request
        (`also` set: MAV_CMD_REQUEST_MESSAGE's, say) is untimed too, whatever its message, so what a
        ground station asks at a wall-clock moment never moves the loss draws of the telemetry."""
        link = self.link
        assert link is not None
        down = link.downlink
        pack = self.endpoint.pack
        direct: list[OutFrame] = []
        lockstep = self._lockstep
        for msg, also in items:
            frame = pack(msg, also)
            mid = msg.get_msgId()
            if lockstep and mid == _SYSTEM_TIME_ID:
                (direct if acks is None else acks).append(frame)
            elif lockstep and (mid in UNTIMED_DOWNLINK_IDS or also is not None):
                if down.pass_untimed(len(frame.buf), mid):
                    direct.append(frame)
            else:
                down.offer(frame, len(frame.buf), now_ns)
        if direct:
            self.endpoint.send_frames(direct)

    def _flush_linked(self, max_bulk: int) -> None:
        link = self.link
        assert link is not None
        if link.take_overflow():
            cfg = link.cfg
            text = f"link: byte budget exceeded, dropping frames (LINK_BAUD={cfg.baud}, queue {cfg.queue})"
            self.handler.notify("link", SEV_WARNING, text)
        now = self._now_ns()
        bulk = self.handler.outbox.bulk
        items = self._take_urgent()
        if bulk:
            # the parameter list waits for room in the radio's queue (flow control, docs/link.md);
            # lockstep sends it untimed, so it never waits there
            n = min(max_bulk, len(bulk))
            if not self._lockstep:
                n = min(n, link.downlink.room(now) - len(items))
            for _ in range(max(0, n)):
                items.append(bulk.popleft())
        acks: list[OutFrame] = []
        if items:
            self._offer_downlink(items, now, acks)
        due = link.downlink.due(now)
        if due:
            self.endpoint.send_frames(due)
        if acks:
            # lockstep: the acknowledgement last, so a ground station that has it has every frame
            # due by its stamp (docs/link.md, "Time")
            self.endpoint.send_frames(acks)

    def link_counters(self) -> tuple[DirectionCounters, DirectionCounters]:
        """(uplink, downlink) counters; zeros while the link was never on."""
        if self.link is None:
            return DirectionCounters(), DirectionCounters()
        return self.link.uplink.counters, self.link.downlink.counters

    def drop_rate_centipct(self, roll: bool = False) -> int:
        """SYS_STATUS drop_rate_comm: frames the emulated link dropped (lost or queue) over those
        offered, both directions, since the last call with roll=True, in 0.01 %."""
        up, down = self.link_counters()
        offered = up.offered + down.offered
        dropped = up.dropped + down.dropped
        o0, d0 = self._drop_mark
        if roll:
            self._drop_mark = (offered, dropped)
        n = offered - o0
        return 0 if n <= 0 else min(10_000, round(10_000 * (dropped - d0) / n))

    def link_summary(self) -> dict[str, object]:
        """The `--stats-json` view of the emulated link: its configuration and each direction's counters."""
        up, down = self.link_counters()
        cfg = self.link.cfg if self.link is not None else LinkConfig.from_values(self._params.as_dict())
        return {"emulated": self._link_on, "config": cfg.describe(), "uplink": up.as_dict(),
                "downlink": down.as_dict()}

    # --- the pass ---------------------------------------------------------------------------

    @property
    def errors_comm(self) -> int:
        """SYS_STATUS errors_comm: frames refused by the endpoint or the handler."""
        return self.endpoint.counters.rejected + self.handler.counters.rejected

    def flush(self, max_bulk: int) -> None:
        """Send the handler's urgent messages, in order, and up to max_bulk of its bulk ones
        (through the emulated link when it is on; then also what the link delivers now)."""
        if self._link_on:
            self._flush_linked(max_bulk)
            return
        ob = self.handler.outbox
        urgent = ob.urgent
        bulk = ob.bulk
        if not urgent and not bulk:
            return
        items = list(urgent)
        urgent.clear()
        for _ in range(min(max_bulk, len(bulk))):
            items.append(bulk.popleft())
        self.endpoint.send_batch(items)

    def send_now(self, msgs: Iterable[mav.MAVLink_message]) -> None:
        """Send to every peer now (the runner's once-a-second messages), through the link when on."""
        if self._link_on:
            self._offer_downlink(((m, None) for m in msgs), self._now_ns())
            return
        ep = self.endpoint
        for m in msgs:
            ep.send(m)

    def after_receive(self) -> None:
        """Report a frame the endpoint refused (signing) as a STATUSTEXT, rate-limited per kind."""
        ep = self.endpoint
        refusal = ep.last_refusal
        if refusal is not None:
            ep.last_refusal = None
            self.handler.notify(f"signing {refusal.kind}", SEV_WARNING, f"signing: {refusal.text}")

    def receive_and_handle(self, max_datagrams: int, budget_ns: int | None = None) -> int:
        """Handle the waiting datagrams' messages; returns how many messages arrived."""
        msgs = self.endpoint.receive(max_datagrams, budget_ns)
        if self._link_on:
            self._receive_linked(msgs)
            if self._params.revision != self._link_rev:
                self.sync_link()
        elif msgs:
            handle = self.handler.handle
            for rx in msgs:
                handle(rx)
            # a LINK_* value can change only through a message (PARAM_SET, a scenario's link event)
            if self._params.revision != self._link_rev:
                self.sync_link()
        if self.endpoint.last_refusal is not None:
            self.after_receive()
        return len(msgs)

    def lockstep_pass(self, batch: int = LOCKSTEP_BATCH, max_bulk: int = LOCKSTEP_BULK_PER_PASS) -> int:
        """One lockstep pass: handle what is waiting, check the heartbeat failsafe, send the answers
        (in that order), then up to max_bulk parameter-list messages."""
        n = self.receive_and_handle(batch)
        self.handler.check_heartbeat()
        self.flush(max_bulk)
        return n

    def status_messages(self, load_permille: float, roll: bool = False) -> list[mav.MAVLink_message]:
        """The once-a-second SYS_STATUS and HEARTBEAT (roll=True: the drop-rate window restarts).
        SYS_STATUS is left out once MAV_CMD_SET_MESSAGE_INTERVAL gave it another interval."""
        out: list[mav.MAVLink_message] = []
        if self.handler.stream_on(_SYS_STATUS_ID):
            out.append(self.sys_status(load_permille, roll))  # first: a GCS reads its health with the HEARTBEAT
        out.append(self.handler.heartbeat())
        return out

    def sys_status(self, load_permille: float, roll: bool = False) -> mav.MAVLink_sys_status_message:
        """SYS_STATUS now: load, rejected frames, the link's drop rate, and the health bits of the
        failsafe causes (protocol.vehicle_state.HEALTH_BITS) and of a stopped onboard log."""
        h = self.handler
        status = tm.sys_status(load_permille, self.errors_comm, h.vehicle.rejected_measurements,
                               drop_rate_comm=self.drop_rate_centipct(roll), unhealthy=h.unhealthy_causes())
        if self.onboard_log_stopped is not None:
            status.onboard_control_sensors_health &= ~HEALTH_ONBOARD_LOG
        return status
