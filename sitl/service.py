"""The vehicle's side of the link over any endpoint: receive -> LinkHandler -> send.

`VehicleService` is what the UDP server and the offline runner share: one pass takes the
waiting datagrams from the endpoint, lets the `LinkHandler` act on each (in lockstep a
setpoint runs the vehicle's ticks), reports refused frames, runs the heartbeat failsafe
and sends what the handler queued. The server calls it from its loops (a UDP socket);
the offline runner calls it after each frame it delivers (a `MemoryEndpoint`). So what a
scenario flight does to the vehicle, failsafes included, is decided in one place
(docs/architecture.md, "The link").
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mav

from protocol import telemetry as tm
from sitl.endpoint import MavEndpoint
from sitl.link_handler import SEV_WARNING, LinkHandler

#: Lockstep: datagrams handled per pass; parameter-list messages sent per pass.
LOCKSTEP_BATCH = 256
LOCKSTEP_BULK_PER_PASS = 64


class VehicleService:
    """One endpoint and one link handler, stepped by a runner (see the module docstring)."""

    def __init__(self, endpoint: MavEndpoint, handler: LinkHandler) -> None:
        self.endpoint = endpoint
        self.handler = handler

    @property
    def errors_comm(self) -> int:
        """SYS_STATUS errors_comm: frames refused by the endpoint or the handler."""
        return self.endpoint.counters.rejected + self.handler.counters.rejected

    def flush(self, max_bulk: int) -> None:
        """Send the handler's urgent messages, in order, and up to max_bulk of its bulk ones."""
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

    def after_receive(self) -> None:
        """Report a frame the endpoint refused (signing) as a STATUSTEXT."""
        ep = self.endpoint
        refusal = ep.last_refusal
        if refusal is not None:
            ep.last_refusal = None
            self.handler.notify("signing", SEV_WARNING, f"signing: {refusal}")

    def receive_and_handle(self, max_datagrams: int, budget_ns: int | None = None) -> int:
        """Handle the waiting datagrams' messages; returns how many messages."""
        handle = self.handler.handle
        msgs = self.endpoint.receive(max_datagrams, budget_ns)
        for rx in msgs:
            handle(rx)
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

    def status_messages(self, load_permille: float) -> list[mav.MAVLink_message]:
        """The once-a-second HEARTBEAT and SYS_STATUS."""
        return [self.handler.heartbeat(),
                tm.sys_status(load_permille, self.errors_comm, self.handler.vehicle.guard.rejected_count)]
