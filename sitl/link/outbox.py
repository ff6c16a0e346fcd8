"""What the link handler sends and counts (docs/architecture.md, "The link").

`Outbox` holds the messages waiting for the endpoint (`urgent` in order, `bulk` for the parameter
list, which the runner spreads over ticks); `HandlerCounters` what the handler accepted and
refused (`rejected` goes into SYS_STATUS errors_comm); `RateLimiter` the STATUSTEXT token buckets;
`for_us` the target check every handler of an addressed message makes first. No socket, no clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, fields

from pymavlink.dialects.v20 import common as mav

from protocol.link import VEHICLE_COMPID, VEHICLE_SYSID
from sitl.link.endpoint import Address

__all__ = ["HandlerCounters", "Outbox", "RateLimiter", "all_finite", "for_us"]


@dataclass(slots=True)
class HandlerCounters:
    """What the handler accepted and refused. `rejected` goes into SYS_STATUS errors_comm."""

    setpoints: int = 0
    setpoints_refused: int = 0
    setpoints_stale: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    commands_bad_params: int = 0  # non-finite or out-of-range parameters
    commands_denied: int = 0
    commands_repeated: int = 0  # a retransmission of the last command, answered again, not run again
    handler_faults: int = 0
    param_sets: int = 0
    params_refused: int = 0
    params_unknown: int = 0
    param_lists: int = 0
    heartbeats: int = 0
    timesyncs: int = 0
    not_for_us: int = 0
    ignored: int = 0
    statustexts: int = 0
    statustexts_suppressed: int = 0
    lockstep_ticks: int = 0

    @property
    def rejected(self) -> int:
        return (self.setpoints_refused + self.commands_unsupported + self.commands_bad_params
                + self.params_refused + self.params_unknown + self.handler_faults)

    def as_dict(self) -> dict[str, int]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["rejected"] = self.rejected
        return d


class Outbox:
    """Messages waiting for the endpoint: (message, extra address or None)."""

    def __init__(self) -> None:
        self.urgent: deque[tuple[mav.MAVLink_message, Address | None]] = deque()
        self.bulk: deque[tuple[mav.MAVLink_message, Address | None]] = deque()

    def send(self, msg: mav.MAVLink_message, also: Address | None = None) -> None:
        self.urgent.append((msg, also))

    def send_bulk(self, msg: mav.MAVLink_message, also: Address | None = None) -> None:
        self.bulk.append((msg, also))

    def __len__(self) -> int:
        return len(self.urgent) + len(self.bulk)


class RateLimiter:
    """Token buckets per key (STATUSTEXT spam control): `allow(key, now_s)`."""

    def __init__(self, burst: float = 5.0, per_s: float = 1.0, global_burst: float = 20.0,
                 global_per_s: float = 10.0) -> None:
        self.burst, self.per_s = burst, per_s
        self.global_burst, self.global_per_s = global_burst, global_per_s
        self._buckets: dict[str, tuple[float, float]] = {}
        self._global = (global_burst, 0.0)

    def _take(self, tokens: float, last_s: float, now_s: float, burst: float, rate: float) -> tuple[bool, float]:
        tokens = min(burst, tokens + (now_s - last_s) * rate)
        if tokens >= 1.0:
            return True, tokens - 1.0
        return False, tokens

    def allow(self, key: str, now_s: float) -> bool:
        tokens, last = self._buckets.get(key, (self.burst, now_s))
        ok, tokens = self._take(tokens, last, now_s, self.burst, self.per_s)
        self._buckets[key] = (tokens, now_s)
        if not ok:
            return False
        g_tokens, g_last = self._global
        ok, g_tokens = self._take(g_tokens, g_last if g_last else now_s, now_s, self.global_burst, self.global_per_s)
        self._global = (g_tokens, now_s)
        if len(self._buckets) > 1024:
            self._buckets.clear()
        return ok


def all_finite(values: Iterable[float]) -> bool:
    """True when every value is a finite float."""
    return all(math.isfinite(v) for v in values)


def for_us(target_system: int, target_component: int | None = None) -> bool:
    """A message addressed to this vehicle (its system and component ids, or 0 for all)."""
    if target_system not in (0, VEHICLE_SYSID):
        return False
    return target_component is None or target_component in (0, VEHICLE_COMPID)
