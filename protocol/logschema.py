"""Topic names and JSON schemas of the MCAP logs (docs/architecture.md, "The logs"). Pure data."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

_VEC3 = {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}

TOPIC_CONTROL = "/fc/control"
TOPIC_TRUTH = "/fc/truth"
TOPIC_LOOP = "/fc/loop"

CONTROL_VECTOR_FIELDS = (
    "eta", "sigma", "eta_ref", "eta_r1", "eta_r2", "xi", "sigma_r",
    "u_I", "u_D", "f_c", "fv_hat", "sigma_hat", "gain",
)

CONTROL_SCHEMA = {
    "title": "fc.Control",
    "description": "One 1 ms control tick; angles rad, rates rad/s, controller signals rad/s^2",
    "type": "object",
    "properties": {"t_ns": {"type": "integer"}, "ctrl": {"type": "integer"},
                   **{k: _VEC3 for k in CONTROL_VECTOR_FIELDS}},
    "required": ["t_ns", "ctrl", *CONTROL_VECTOR_FIELDS],
}

TRUTH_SCHEMA = {
    "title": "fc.Truth",
    "description": "True airframe state per tick",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer"},
        "eta": _VEC3,
        "sigma": _VEC3,
        "omega_rad_s": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
        "dist_torque_Nm": _VEC3,
        "saturated": {"type": "boolean"},  # the mixer clipped a rotor command on that tick
    },
    "required": ["t_ns", "eta", "sigma", "omega_rad_s", "dist_torque_Nm", "saturated"],
}

LOOP_SCHEMA = {
    "title": "fc.Loop",
    "description": "Control loop timing statistics over the last second (microseconds)",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer"},
        "ticks": {"type": "integer"},
        "late_ticks": {"type": "integer"},
        "period_err_p50_us": {"type": "number"},
        "period_err_p99_us": {"type": "number"},
        "period_err_max_us": {"type": "number"},
        "tick_cost_p50_us": {"type": "number"},
        "tick_cost_p99_us": {"type": "number"},
        "load": {"type": "number"},
    },
    "required": ["t_ns", "ticks"],
}

EVENTS_TOPIC = "/gcs/events"
EVENT_SCHEMA = {
    "title": "gcs.Event",
    "type": "object",
    "properties": {"kind": {"type": "string"}, "text": {"type": "string"}, "data": {"type": "object"}},
    "required": ["kind", "text"],
}

RAW_RX_TOPIC = "/mavlink/raw/rx"
RAW_TX_TOPIC = "/mavlink/raw/tx"
RAW_ENCODING = "mavlink"


def mavlink_topic(direction: str, msg_name: str) -> str:
    """'/mavlink/rx/ATTITUDE' style topic; direction is 'rx' or 'tx'."""
    if direction not in ("rx", "tx"):
        raise ValueError(f"direction must be 'rx' or 'tx', got {direction!r}")
    return f"/mavlink/{direction}/{msg_name}"


# --- MCAP conventions shared by the onboard log, the GCS recording and their readers ---

SCHEMA_ENCODING = "jsonschema"  #: MCAP schema encoding of every JSON channel
MESSAGE_ENCODING = "json"  #: MCAP message encoding of every decoded channel
METADATA_NAME = "rdcdrc"  #: name of the metadata record(s); later records override earlier keys
MAX_CHUNK_SPAN_NS = 1_000_000_000  #: a chunk holds at most this much log time (docs/architecture.md, "The logs")
MAVLINK_SCHEMA_PREFIX = "mavlink.common."  #: schema name of a decoded channel: prefix + message name

# --- the onboard log's rate (`--log-rate`, docs/architecture.md, "The logs") ---
ONBOARD_TICK_HZ = 1000  #: the vehicle's tick rate: a lossless onboard log keeps every tick
#: the rates `--log-rate` takes: those dividing the tick rate (every Nth tick kept)
LOG_RATES_HZ = tuple(hz for hz in range(ONBOARD_TICK_HZ, 0, -1) if ONBOARD_TICK_HZ % hz == 0)
#: metadata key of a decimated onboard log's rate (Hz, as a string); absent: every tick (1000)
LOG_RATE_KEY = "log_rate_hz"


def log_rate_error(log_rate_hz: object) -> str | None:
    """Why log_rate_hz is not an onboard log rate (one line naming the valid ones), or None."""
    if type(log_rate_hz) is int and log_rate_hz in LOG_RATES_HZ:
        return None
    return (f"{log_rate_hz!r} Hz is not an onboard log rate: it must divide {ONBOARD_TICK_HZ} "
            f"(every Nth tick is kept); valid: {', '.join(str(hz) for hz in LOG_RATES_HZ)}")


def metadata_strings(metadata: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata wants str -> str: strings stay, anything else becomes compact JSON
    (keys sorted, so the same dict gives the same bytes; unknown types via str())."""
    import json  # local: this module stays import-light

    out: dict[str, str] = {}
    for key, value in metadata.items():
        if isinstance(value, str):
            out[str(key)] = value
        else:
            out[str(key)] = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return out
