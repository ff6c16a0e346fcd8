"""Named radio-link profiles: LINK_* parameter values, loaded by `sitl --link PROFILE` and
`gcs fly --link PROFILE`, and read by `gcs link-budget`. Pure.

A profile sets every LINK_* parameter but LINK_SEED; a `--param LINK_...=` given with it
overrides its value (docs/link.md). The figures are those of
the radios' data sheets and common settings, rounded:

- `perfect`: the loopback as it is, nothing added.
- `wifi`: a WiFi telemetry bridge (ESP8266 class): 2 ms one way, 1 ms jitter, 0.5 %
  independent losses, no byte budget worth counting.
- `sik-57k`, `sik-115k`: a SiK 433/915 MHz radio pair at 57.6 / 115.2 kbaud air rate:
  time-division half duplex (both directions share the budget), 10 ms one way, 2 ms
  jitter, 1 % losses in bursts of about 3 frames, a 16-frame queue.
- `lossy-bursty`: a radio at the edge of its range: 20 ms, 5 ms jitter, 20 % losses in
  bursts of about 5 frames.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from protocol.params import ParamError

#: every LINK_* parameter a profile sets (LINK_SEED is left to the user)
PROFILE_PARAMS = ("LINK_LAT_MS", "LINK_JIT_MS", "LINK_REORDER", "LINK_LOSS_PCT", "LINK_BURST", "LINK_BAUD",
                  "LINK_QUEUE", "LINK_HALF_DUPLEX")


def _profile(lat_ms: float, jit_ms: float, loss_pct: float, burst: float, baud: int, queue: int,
             half_duplex: int, reorder: int = 0) -> Mapping[str, float]:
    return MappingProxyType({
        "LINK_LAT_MS": float(lat_ms), "LINK_JIT_MS": float(jit_ms), "LINK_REORDER": float(reorder),
        "LINK_LOSS_PCT": float(loss_pct), "LINK_BURST": float(burst), "LINK_BAUD": float(baud),
        "LINK_QUEUE": float(queue), "LINK_HALF_DUPLEX": float(half_duplex),
    })


#: name -> LINK_* values
PROFILES: Mapping[str, Mapping[str, float]] = MappingProxyType({
    "perfect": _profile(0, 0, 0, 1, 0, 16, 0),
    "wifi": _profile(2, 1, 0.5, 1, 0, 64, 0),
    "sik-57k": _profile(10, 2, 1, 3, 57_600, 16, 1),
    "sik-115k": _profile(10, 2, 1, 3, 115_200, 16, 1),
    "lossy-bursty": _profile(20, 5, 20, 5, 0, 16, 0),
})

PROFILE_NAMES: tuple[str, ...] = tuple(PROFILES)


def link_profile(name: str) -> Mapping[str, float]:
    """The LINK_* values of a named profile; ParamError naming the valid ones otherwise."""
    key = name.strip().lower()
    try:
        return PROFILES[key]
    except KeyError:
        raise ParamError(f"unknown link profile {name!r}; valid: {', '.join(PROFILE_NAMES)}") from None
