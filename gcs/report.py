"""`gcs report LOG.mcap... --out DIR [--onboard sitl-*.mcap]`: the paper's tables and figures
from GCS recordings and onboard logs (DESIGN sections 3 and 4; paper section 5).

    result = build_report([Path("logs/gcs-...mcap"), ...], Path("report"), onboard=[Path("logs/sitl-...mcap")])

Inputs, told apart by their channels (so either kind may be given anywhere):
- a GCS recording (``/mavlink/...`` channels): the 66 ms telemetry (ATTITUDE,
  ATTITUDE_TARGET = eta_r1 and sigma_r, DEBUG_VECT FC/FV/GAIN/UD/DIST,
  ACTUATOR_OUTPUT_STATUS), the setpoints it sent (SET_ATTITUDE_TARGET, 5 ms), its
  ``/gcs/events`` and its "rdcdrc" metadata (scenario: the TOML flown ``scenario_toml``,
  else ``scenario_arg`` / ``scenario`` loaded by name or path; controller);
- an onboard log (``/fc/control``): the 1 kHz controller and truth fields.
An onboard log is paired with the recording of the same flight, recognised by its
measured attitude equalling the telemetry's at the recording's armed ATTITUDE times
(so file order, names and clocks do not matter; one onboard log of a SITL process may
serve several recordings): the figures and the 1 kHz columns of the tables then come
from the onboard log, on the recording's arming time. An unpaired onboard log is a run
of its own.

Time: seconds since arming. The arming time (vehicle clock) comes, best first, from an
``/gcs/events`` event of kind "arm" (``data.time_boot_ms`` as gcs.player writes it, or
``vehicle_time_ns`` / ``vehicle_time_ms``; else its log time mapped to the vehicle clock;
its ``data.lockstep`` says the flight's mode), the tx COMMAND_LONG
MAV_CMD_COMPONENT_ARM_DISARM, the HEARTBEAT armed flag, or the first sample; disarming
likewise. The wall-clock -> vehicle-clock map is interpolated from ATTITUDE's log_time
(wall, received) and publish_time (its time_boot_ms).

Tracking error (protocol.metrics, yaw wrapped): measured ATTITUDE minus the reference the
vehicle was flying at that moment: the last valid setpoint received before the sample
(level after FS_SP_TIMEOUT without one, as the vehicle's failsafe does). Setpoints are
placed on the vehicle clock by their time_boot_ms plus the median offset between the
GCS's clock and the vehicle's (in lockstep, told by the arm event, else recognised by
SYSTEM_TIME acknowledging the setpoints' times, the offset is zero). The window is arming to disarming, cut at
the scenario's duration when the scenario is known. In an onboard log the reference is
the logged ``eta_ref``, exactly what the controller used.

Outputs in DIR: ``report.md`` (per run the max |error| and RMS per axis; per scenario
flown with several controllers the paper's Table 1 / Table 2 layout with the paper's
figures in parentheses; settling times for references with steps, scenario 1) and PNG
figures (see ``FIGURES``). matplotlib is used through its Agg canvas directly, chosen
inside the functions: nothing global (pyplot, the backend) is touched.

Reading: the topics a report needs are read in one pass over the chunks through the
summary's chunk and message indexes, a chunk's messages decoded by one orjson call, with
the cyclic garbage collector paused meanwhile (gcs.logread.read_series when a file or a
field does not allow it); a 60 s onboard log reads in about 0.5 s instead of 2.6 s.
1 kHz traces are drawn as min/max envelopes of PLOT_POINTS points (peaks kept).

Errors: gcs.logerrors.LogError subclasses (a missing file, a non-MCAP file, a truncated
one), ReportError (no inputs, an MCAP file that is neither kind, an unusable output
folder). A recording with no telemetry gives a report that says so.
"""

from __future__ import annotations

import contextlib
import gc
import io
import json
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from gcs.logerrors import LogError
from gcs.logread import LogFile, channel_counts, iter_messages, open_log, read_series
from protocol.link import DEBUG_VECT_NAMES
from protocol.logschema import EVENTS_TOPIC, TOPIC_CONTROL, TOPIC_TRUTH, mavlink_topic
from protocol.mapping import QUAT_NORM_TOLERANCE
from protocol.metrics import AXIS_NAMES, ErrorStats, error_stats, format_table, settling_times_s
from protocol.params import CONTROLLER_NAMES
from protocol.params import default as param_default
from protocol.scenario import Scenario, ScenarioError, load_scenario, parse_scenario

__all__ = ["FIGURES", "ReportError", "ReportResult", "RunSummary", "UnknownLogError", "build_report"]

#: Figure files per run ("<label>-<key>.png") and per compared scenario ("compare-<scenario>-attitude.png").
FIGURES = {
    "attitude": "attitude angles vs reference and eta_r1 (paper Figs. 3, 7, 11)",
    "rates": "angular velocities vs sigma_r (Figs. 4, 8)",
    "control": "control inputs u_D (Figs. 5, 10, 13)",
    "disturbance": "f_c, fv_hat, switching gain a and the true disturbance torque (Figs. 9, 12)",
    "rotors": "rotor speeds",
}

REPORT_NAME = "report.md"
SETTLING_BAND_DEG = 1.0
_ARM_DISARM = 400  # MAV_CMD_COMPONENT_ARM_DISARM
_SAFETY_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED
_MS = 1_000_000
_S = 1_000_000_000
_SOURCE_TITLES = {"telemetry": "66 ms telemetry", "onboard": "1 kHz onboard log"}
_T_ATT = mavlink_topic("rx", "ATTITUDE")
_T_TARGET = mavlink_topic("rx", "ATTITUDE_TARGET")
_T_DEBUG = mavlink_topic("rx", "DEBUG_VECT")
_T_ACT = mavlink_topic("rx", "ACTUATOR_OUTPUT_STATUS")
_T_HB = mavlink_topic("rx", "HEARTBEAT")
_T_SYSTIME = mavlink_topic("rx", "SYSTEM_TIME")
_T_PARAM = mavlink_topic("rx", "PARAM_VALUE")
_T_SP = mavlink_topic("tx", "SET_ATTITUDE_TARGET")
_T_CMD = mavlink_topic("tx", "COMMAND_LONG")
_DEBUG_KEYS = {"FC": "f_c", "FV": "fv_hat", "GAIN": "gain", "UD": "u_D", "DIST": "dist"}
assert set(_DEBUG_KEYS) == set(DEBUG_VECT_NAMES)


class ReportError(LogError):
    """The report cannot be made (no inputs, unusable output folder...)."""


class UnknownLogError(ReportError):
    """An MCAP file that is neither a GCS recording nor an onboard log."""


# --- results ---------------------------------------------------------------------------

@dataclass(frozen=True)
class RunSummary:
    """One flight in the report. stats/settling by source: "telemetry" (66 ms), "onboard" (1 kHz)."""

    label: str
    scenario: str | None
    controller: str | None
    recording: Path | None
    onboard: Path | None
    stats: dict[str, ErrorStats]
    settling: dict[str, list[tuple[int, float, float]]]
    notes: tuple[str, ...]
    figures: tuple[Path, ...]
    armed_at_s: float | None = None  #: vehicle time of arming (s since the vehicle's boot): time 0
    armed_from: str = ""  #: how the arming time was found


@dataclass(frozen=True)
class ReportResult:
    """report: the Markdown file; figures: every PNG written; text: a console summary."""

    out_dir: Path
    report: Path
    figures: tuple[Path, ...]
    runs: tuple[RunSummary, ...]
    compared: tuple[str, ...]  #: scenarios with a side-by-side table
    text: str
    elapsed_s: float


# --- internal data -------------------------------------------------------------------------

@dataclass
class _Trace:
    t: np.ndarray  #: s since arming
    v: np.ndarray  #: (n, k)


@dataclass
class _Flight:
    """The signals of one source over the armed window, and its error figures."""

    source: str  #: "telemetry" | "onboard"
    traces: dict[str, _Trace]
    stats: ErrorStats | None = None
    settling: list[tuple[int, float, float]] = field(default_factory=list)
    err_t: np.ndarray | None = None  #: the samples of the stats (s since arming)
    err_eta: np.ndarray | None = None
    err_ref: np.ndarray | None = None


@dataclass
class _Input:
    path: Path
    kind: str  #: "gcs" | "onboard"
    metadata: dict[str, str]
    counts: dict[str, int]


@dataclass
class _Run:
    label: str = ""
    recording: _Input | None = None
    onboard_in: _Input | None = None
    scenario_name: str | None = None
    scenario: Scenario | None = None
    controller: str | None = None
    notes: list[str] = field(default_factory=list)
    telemetry: _Flight | None = None
    onboard: _Flight | None = None
    arm_ns: int | None = None
    end_ns: int | None = None
    arm_how: str = ""
    lockstep: bool | None = None  #: as the arm event says (None: not said)
    tel_v: np.ndarray | None = None  #: ATTITUDE vehicle times (ns) and angles, for pairing
    tel_eta: np.ndarray | None = None
    figures: list[Path] = field(default_factory=list)

    @property
    def best(self) -> _Flight | None:
        if self.onboard is not None and self.onboard.stats is not None:
            return self.onboard
        if self.telemetry is not None and self.telemetry.stats is not None:
            return self.telemetry
        return self.onboard or self.telemetry


# --- small helpers --------------------------------------------------------------------------

def _controller_name(value) -> str | None:
    if value is None:
        return None
    s = str(value).strip().lower()
    if s in CONTROLLER_NAMES:
        return s
    try:
        i = int(float(s))
    except ValueError:
        return None
    return CONTROLLER_NAMES[i] if 0 <= i < len(CONTROLLER_NAMES) else None


def _json_dict(text: str | None) -> dict:
    if not text:
        return {}
    try:
        v = json.loads(text)
    except (ValueError, TypeError):
        return {}
    return v if isinstance(v, dict) else {}


def _param_from_metadata(md: dict[str, str], name: str) -> float | None:
    for key in ("params", "parameters"):
        v = _json_dict(md.get(key)).get(name)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    return None


def _quat_to_euler(q: np.ndarray) -> np.ndarray:
    """(n, 4) unit quaternions (w, x, y, z) to (n, 3) ZYX Euler angles, as protocol.mapping does."""
    n = np.linalg.norm(q, axis=1, keepdims=True)
    n[n == 0] = 1.0
    w, x, y, z = (q / n).T
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.column_stack([roll, pitch, yaw])


def _vec3(series: dict[str, np.ndarray], names: tuple[str, str, str]) -> np.ndarray:
    return np.column_stack([np.asarray(series[n], dtype=float) for n in names])


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-.") or "run"


def _fmt(v: float, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if math.isinf(v):
        return "not settled"
    return f"{v:.{digits}f}"


def _scenario_from_metadata(md: dict[str, str], source: Path, notes: list[str]) -> Scenario | None:
    """The scenario flown: its TOML text as recorded (``scenario_toml``), else the argument
    the flight was started with (``scenario_arg``, a shipped name or a file), else its name."""
    text = md.get("scenario_toml")
    if text:
        try:
            return parse_scenario(text, source=f"{source.name} metadata")
        except ScenarioError:
            pass  # e.g. a csv segment naming a file beside the original: try the argument
    for key in ("scenario_arg", "scenario", "scenario_name"):
        if md.get(key):
            try:
                return load_scenario(md[key])
            except (ScenarioError, OSError):
                continue
    name = md.get("scenario") or md.get("scenario_name")
    if name:
        notes.append(f"scenario {name!r} not loadable here; no paper figures, no duration cut")
    return None


class _ClockMap:
    """Wall clock (log_time) -> vehicle clock, interpolated from received telemetry; slope 1 outside."""

    def __init__(self, wall_ns: np.ndarray, vehicle_ns: np.ndarray):
        order = np.argsort(wall_ns, kind="stable")
        self.base_w = int(wall_ns[order[0]]) if len(order) else 0
        self.base_v = int(vehicle_ns[order[0]]) if len(order) else 0
        self.w = (wall_ns[order] - self.base_w).astype(float)
        self.v = (vehicle_ns[order] - self.base_v).astype(float)

    def __bool__(self) -> bool:
        return len(self.w) > 0

    def __call__(self, wall_ns) -> np.ndarray:
        w = (np.asarray(wall_ns, dtype=np.int64) - self.base_w).astype(float)
        out = np.interp(w, self.w, self.v)
        lo, hi = w < self.w[0], w > self.w[-1]
        out[lo] = self.v[0] + (w[lo] - self.w[0])
        out[hi] = self.v[-1] + (w[hi] - self.w[-1])
        return np.rint(out).astype(np.int64) + self.base_v


# --- reading: one pass over the chunks for several JSON topics -------------------------------

def _decompress(compression: str, data: bytes, size: int) -> bytes | None:
    """A chunk's records; None for a compression this reader does not know (the library may)."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    return None


def _u64_at(buf: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Little-endian uint64 values at arbitrary (unaligned) byte offsets of a uint8 array."""
    return buf[offsets[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64)


def _columns(msgs: list, fields) -> dict[str, np.ndarray] | None:
    """Fields of decoded JSON messages as arrays (vectors (n, k), strings as objects);
    None if a field is missing, null somewhere or irregular (read_series handles those)."""
    out = {}
    try:
        for f in fields:
            a = np.array([m[f] for m in msgs])
            if a.dtype.kind == "U":
                a = a.astype(object)
            elif a.dtype.kind not in "iuf":
                return None
            out[f] = a
    except (KeyError, TypeError, ValueError):
        return None
    return out


class _Unsupported(Exception):
    """The fast reader cannot read this file; read_series will."""


def _fast_columns(log: LogFile, wanted: dict[str, tuple[str, ...]]) -> dict[str, dict[str, np.ndarray] | None]:
    """read_series-style columns of several JSON topics in one pass over the chunks, through
    the summary's chunk and message indexes: each chunk is decompressed once for all the
    topics, a chunk's messages of one topic are decoded in one orjson call and turned into
    arrays right away. A topic maps to None when it needs read_series (null values, ragged
    fields); raises _Unsupported when the file does not allow this path at all."""
    import orjson
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    summary = log.summary
    if summary is None or not summary.chunk_indexes:
        raise _Unsupported("no chunk index")
    ids = {}
    for topic in wanted:
        ch = log.channels.get(topic)
        if ch is not None:
            if ch.message_encoding != "json":
                raise _Unsupported(f"{topic} is not JSON")
            ids[ch.id] = topic
    parts: dict[str, list | None] = {t: [] for t in wanted}
    try:
        with open(log.path, "rb") as f:
            for ci in summary.chunk_indexes:
                todo = [cid for cid in ci.message_index_offsets if cid in ids and parts[ids[cid]] is not None]
                if not todo:
                    continue
                f.seek(ci.chunk_start_offset)
                rec = f.read(ci.chunk_length)
                if len(rec) != ci.chunk_length or rec[0] != 0x06:
                    raise _Unsupported("chunk index does not point at a chunk")
                chunk = Chunk.read(ReadDataStream(io.BytesIO(rec[9:])))
                raw = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
                if raw is None:
                    raise _Unsupported(f"compression {chunk.compression!r}")
                arr = np.frombuffer(raw, dtype=np.uint8)
                for cid in todo:
                    topic = ids[cid]
                    f.seek(ci.message_index_offsets[cid])
                    head = f.read(15)  # opcode, record length, channel id, entries' byte length
                    if len(head) != 15 or head[0] != 0x07:
                        raise _Unsupported("message index does not point at a message index")
                    idx = np.frombuffer(f.read(int.from_bytes(head[11:15], "little")), dtype="<u8").reshape(-1, 2)
                    off = idx[:, 1].astype(np.int64)
                    if len(off) == 0:
                        continue
                    if (off + 31 > len(raw)).any() or (arr[off] != 0x05).any():
                        raise _Unsupported("message index offsets do not point at messages")
                    ends = off + 9 + _u64_at(arr, off + 1)
                    datas = [raw[a:b] for a, b in zip((off + 31).tolist(), ends.tolist())]
                    cols = _columns(orjson.loads(b"[" + b",".join(datas) + b"]"), wanted[topic])
                    if cols is None:
                        parts[topic] = None
                        continue
                    cols["log_time_ns"] = _u64_at(arr, off + 15)
                    cols["publish_time_ns"] = _u64_at(arr, off + 23)
                    parts[topic].append(cols)
    except (OSError, orjson.JSONDecodeError, EOFError) as exc:
        raise LogError(f"{log.path}: damaged data ({exc}); try gcs recover") from exc
    out: dict[str, dict[str, np.ndarray] | None] = {}
    for topic, chunks in parts.items():
        if not chunks:  # None (needs read_series) or no messages (read_series gives the empty columns)
            out[topic] = None
            continue
        try:
            cols = {k: np.concatenate([c[k] for c in chunks]) for k in chunks[0]}
        except ValueError:  # vectors of another length in another chunk
            out[topic] = None
            continue
        order = np.argsort(cols["log_time_ns"], kind="stable")
        if (np.diff(order) != 1).any():
            cols = {k: v[order] for k, v in cols.items()}
        out[topic] = cols
    return out


@contextlib.contextmanager
def _gc_paused():
    """Decoding ~10^5 small dicts and lists trips the cyclic garbage collector again and
    again (it tripled the time of reading an onboard log); nothing cyclic is made here."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _read_topics(log: LogFile, wanted: dict[str, tuple[str, ...]]) -> dict[str, dict[str, np.ndarray]]:
    """{topic: read_series-style columns} for several JSON topics (fast path, else read_series)."""
    with _gc_paused():
        try:
            fast = _fast_columns(log, wanted)
        except _Unsupported:
            fast = {}
        return {topic: fast.get(topic) or read_series(log, topic, fields) for topic, fields in wanted.items()}


# --- opening the inputs -------------------------------------------------------------------

def _open_input(path: Path) -> _Input:
    with open_log(path) as log:
        counts = channel_counts(log)
        topics = set(log.channels) | set(counts)
        metadata = log.metadata
    if TOPIC_CONTROL in topics:
        return _Input(path, "onboard", metadata, counts)
    if any(t.startswith("/mavlink/") for t in topics) or EVENTS_TOPIC in topics:
        return _Input(path, "gcs", metadata, counts)
    raise UnknownLogError(f"{path}: an MCAP file, but neither a GCS recording (/mavlink/... channels) "
                          f"nor an onboard log ({TOPIC_CONTROL}); channels: {', '.join(sorted(topics)) or 'none'}")


# --- a GCS recording ------------------------------------------------------------------------

def _events(log: LogFile, counts: dict[str, int]) -> list[tuple[int, dict]]:
    if not counts.get(EVENTS_TOPIC):
        return []
    return [(lt, p) for _, lt, _, p in iter_messages(log, EVENTS_TOPIC) if isinstance(p, dict)]


_VEHICLE_NS_KEYS = ("vehicle_time_ns", "vehicle_ns", "vehicle_t_ns", "t_vehicle_ns")
_VEHICLE_MS_KEYS = ("vehicle_time_ms", "vehicle_ms", "vehicle_time_boot_ms", "time_boot_ms")


def _event_vehicle_ns(data) -> int | None:
    if not isinstance(data, dict):
        return None
    for keys, scale in ((_VEHICLE_NS_KEYS, 1), (_VEHICLE_MS_KEYS, _MS)):
        for k in keys:
            v = data.get(k)
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                return int(round(v * scale))
    return None


def _event_kind(ev: dict) -> str | None:
    """'arm' / 'disarm' for the ground station's own arming events (gcs.player), by kind only:
    the vehicle's STATUSTEXT "armed, RDCDRC" (kind "statustext") carries only a log time."""
    kind = str(ev.get("kind", "")).strip().lower()
    if kind in ("arm", "armed"):
        return "arm"
    if kind in ("disarm", "disarmed"):
        return "disarm"
    return None


def _arm_window(log: LogFile, inp: _Input, cols: dict, clock: _ClockMap, att_v: np.ndarray, run: _Run) -> None:
    """Set run.arm_ns, run.end_ns, run.arm_how (see the module docstring): arming from the
    first source, best first, that shows one; disarming, the first after it, likewise."""
    sources: list[tuple[list[tuple[int, str]], list[int]]] = []  # per source: (arms, disarms)
    arms: list[tuple[int, str]] = []
    disarms: list[int] = []
    for lt, ev in _events(log, inp.counts):
        kind = _event_kind(ev)
        if kind is None:
            continue
        v = _event_vehicle_ns(ev.get("data"))
        how = "arm event (vehicle time)"
        if v is None and clock:
            v, how = int(clock([lt])[0]), "arm event (log time mapped to the vehicle clock)"
        if v is not None:
            arms.append((v, how)) if kind == "arm" else disarms.append(v)
        data = ev.get("data")
        if kind == "arm" and isinstance(data, dict) and isinstance(data.get("lockstep"), bool):
            run.lockstep = data["lockstep"] if run.lockstep is None else run.lockstep
    sources.append((arms, disarms))
    if _T_CMD in cols and clock:
        cmd = cols[_T_CMD]
        sel = cmd["command"] == _ARM_DISARM
        p1 = np.asarray(cmd["param1"], dtype=float)[sel]
        v = clock(cmd["log_time_ns"][sel])
        sources.append(([(int(x), "COMMAND_LONG arm (log time mapped to the vehicle clock)") for x in v[p1 >= 0.5]],
                        [int(x) for x in v[p1 < 0.5]]))
    if _T_HB in cols and clock:
        hb = cols[_T_HB]
        armed = (np.asarray(hb["base_mode"], dtype=np.int64) & _SAFETY_ARMED) != 0
        edges = np.nonzero(np.diff(armed.astype(int)))[0] + 1
        v = clock(hb["log_time_ns"][edges]) if len(edges) else np.zeros(0, np.int64)
        hb_arms = [(int(x), "HEARTBEAT armed flag (+-1 s)") for x, e in zip(v, edges) if armed[e]]
        if len(armed) and armed[0]:
            hb_arms.insert(0, (int(att_v.min()), "armed from the start of the recording (HEARTBEAT)"))
        sources.append((hb_arms, [int(x) for x, e in zip(v, edges) if not armed[e]]))
    found = next((a for a, _ in sources if a), None)
    if found:
        found.sort()
        run.arm_ns, run.arm_how = found[0]
        if len(found) > 1:
            run.notes.append(f"armed {len(found)} times; the first flight is reported")
    else:
        run.arm_ns, run.arm_how = int(att_v.min()), "no arming found: first telemetry sample"
        run.notes.append("no arm event, command or HEARTBEAT armed flag found; time 0 is the first sample")
    run.end_ns = int(att_v.max()) + 1
    for _, dis in sources:
        later = sorted(v for v in dis if v > run.arm_ns)
        if later:
            run.end_ns = later[0]
            break


def _lockstep(inp: _Input, cols: dict, sp_tbm: np.ndarray, run: _Run) -> str | None:
    """Why the recording is a lockstep flight (None if it is not)."""
    if run.lockstep is not None:
        return "the arm event says so" if run.lockstep else None
    md = inp.metadata
    if str(md.get("lockstep", "")).strip().lower() in ("1", "true", "yes") or md.get("mode") == "lockstep":
        return "the metadata says so"
    if _T_SYSTIME not in cols or len(sp_tbm) == 0:
        return None
    st = cols[_T_SYSTIME]
    acked = np.isin(sp_tbm, np.asarray(st["time_boot_ms"], dtype=np.int64))
    return "SYSTEM_TIME acknowledges the setpoints' times" if acked.mean() >= 0.5 else None


def _setpoints(inp: _Input, cols: dict, clock: _ClockMap, run: _Run):
    """(vehicle times ns, Euler references (n, 3)) of the valid setpoints sent, sorted."""
    if _T_SP not in cols:
        return None
    sp = cols[_T_SP]
    q = np.asarray(sp["q"], dtype=float).reshape(-1, 4)
    tbm = np.asarray(sp["time_boot_ms"], dtype=np.int64) * _MS
    norm = np.linalg.norm(q, axis=1)
    ok = np.isfinite(q).all(axis=1) & (np.abs(norm - 1.0) <= QUAT_NORM_TOLERANCE)
    if (~ok).any():
        run.notes.append(f"{int((~ok).sum())} setpoint(s) with a non-unit quaternion left out "
                         "(the vehicle refuses them)")
    if not ok.any():
        return None
    q, tbm, lt = q[ok], tbm[ok], sp["log_time_ns"][ok]
    why = _lockstep(inp, cols, tbm // _MS, run)
    if why:
        v = tbm
        run.notes.append(f"lockstep ({why}): setpoints placed at their time_boot_ms (the vehicle's clock)")
    elif clock:
        offset = int(np.median(clock(lt) - tbm))
        v = tbm + offset
    else:
        v = tbm
    order = np.argsort(v, kind="stable")
    return v[order], _quat_to_euler(q[order])


def _reference_at(v_ns: np.ndarray, setpoints, timeout_ns: int):
    """The reference in force at each vehicle time: (n, 3) rad, has-reference mask, failsafe mask."""
    sp_v, sp_e = setpoints
    idx = np.searchsorted(sp_v, v_ns, side="right") - 1
    has = idx >= 0
    ref = np.zeros((len(v_ns), 3))
    ref[has] = sp_e[idx[has]]
    stale = np.zeros(len(v_ns), dtype=bool)
    stale[has] = (v_ns[has] - sp_v[idx[has]]) > timeout_ns
    ref[stale] = 0.0
    return ref, has, stale


def _window_trace(v_ns: np.ndarray, values: np.ndarray, run: _Run, window: tuple[int, int] | None = None) -> _Trace:
    """The samples in [arm, end) of vehicle time, on seconds since arming, sorted."""
    arm, end = window or (run.arm_ns, run.end_ns)
    sel = (v_ns >= arm) & (v_ns < end)
    order = np.argsort(v_ns[sel], kind="stable")
    return _Trace(((v_ns[sel] - arm) / 1e9)[order], np.asarray(values, dtype=float)[sel][order])


def _duration_cut(run: _Run, t_s: np.ndarray) -> np.ndarray:
    if run.scenario is None:
        return np.ones(len(t_s), dtype=bool)
    return t_s < run.scenario.duration_s - 1e-9


_GCS_TOPICS = {
    _T_ATT: ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    _T_TARGET: ("q", "body_roll_rate", "body_pitch_rate", "body_yaw_rate"),
    _T_DEBUG: ("name", "x", "y", "z"),
    _T_ACT: ("actuator",),
    _T_SP: ("time_boot_ms", "q"),
    _T_CMD: ("command", "param1"),
    _T_HB: ("base_mode",),
    _T_SYSTIME: ("time_boot_ms",),
}


def _load_gcs(inp: _Input, run: _Run) -> None:
    counts = inp.counts
    md = inp.metadata
    run.scenario_name = md.get("scenario") or md.get("scenario_name") or None
    run.scenario = _scenario_from_metadata(md, inp.path, run.notes)
    run.controller = _controller_name(md.get("controller") or md.get("ctrl") or md.get("CTRL_TYPE"))
    if run.controller is None:
        run.controller = _controller_name(_param_from_metadata(md, "CTRL_TYPE"))
    timeout_s = _param_from_metadata(md, "FS_SP_TIMEOUT") or param_default("FS_SP_TIMEOUT")
    with open_log(inp.path) as log:
        if run.controller is None and counts.get(_T_PARAM):
            for _, _, _, p in iter_messages(log, _T_PARAM):
                if isinstance(p, dict) and str(p.get("param_id", "")).rstrip("\0") == "CTRL_TYPE":
                    run.controller = _controller_name(p.get("param_value")) or run.controller
        if not counts.get(_T_ATT):
            have = ", ".join(f"{t} ({n})" for t, n in sorted(counts.items()) if n) or "no messages at all"
            run.notes.append(f"no telemetry: the recording has no {_T_ATT} messages ({have})")
            return
        wanted = {t: f for t, f in _GCS_TOPICS.items() if counts.get(t)}
        cols = _read_topics(log, wanted)
        att = cols[_T_ATT]
        att_v = att["publish_time_ns"]
        clock = _ClockMap(att["log_time_ns"], att_v)
        _arm_window(log, inp, cols, clock, att_v, run)
        eta = _vec3(att, ("roll", "pitch", "yaw"))
        run.tel_v, run.tel_eta = att_v, eta
        traces = {"eta": _window_trace(att_v, eta, run),
                  "sigma": _window_trace(att_v, _vec3(att, ("rollspeed", "pitchspeed", "yawspeed")), run)}
        setpoints = _setpoints(inp, cols, clock, run)
        if _T_TARGET in cols:
            tg = cols[_T_TARGET]
            traces["eta_r1"] = _window_trace(tg["publish_time_ns"], _quat_to_euler(np.asarray(tg["q"], float)), run)
            traces["sigma_r"] = _window_trace(
                tg["publish_time_ns"], _vec3(tg, ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")), run)
        if _T_DEBUG in cols:
            dv = cols[_T_DEBUG]
            names = np.array([str(n).rstrip("\0") for n in dv["name"]], dtype=object)
            xyz = _vec3(dv, ("x", "y", "z"))
            for name, key in _DEBUG_KEYS.items():
                sel = names == name
                if sel.any():
                    traces[key] = _window_trace(dv["publish_time_ns"][sel], xyz[sel], run)
        if _T_ACT in cols:
            act = cols[_T_ACT]
            a = np.asarray(act["actuator"], dtype=float)
            if a.ndim == 2 and a.shape[1] >= 4:
                traces["omega"] = _window_trace(act["publish_time_ns"], a[:, :4], run)
    flight = _Flight("telemetry", traces)
    run.telemetry = flight
    in_win = (att_v >= run.arm_ns) & (att_v < run.end_ns)
    v_win = att_v[in_win]
    order = np.argsort(v_win, kind="stable")
    v_win, eta_win = v_win[order], eta[in_win][order]
    t_win = (v_win - run.arm_ns) / 1e9
    if setpoints is not None:
        ref, has, stale = _reference_at(v_win, setpoints, int(timeout_s * _S))
        sp_sel = (setpoints[0] >= run.arm_ns) & (setpoints[0] < run.end_ns)
        r0, _, _ = _reference_at(np.array([run.arm_ns]), setpoints, int(timeout_s * _S))
        flight.traces["ref"] = _Trace(np.concatenate([[0.0], (setpoints[0][sp_sel] - run.arm_ns) / 1e9]),
                                      np.vstack([r0, setpoints[1][sp_sel]]))
        keep = has & _duration_cut(run, t_win)
        if (stale & keep).any():
            run.notes.append(f"{int((stale & keep).sum())} telemetry sample(s) more than {timeout_s:g} s after the "
                             "last setpoint: reference taken as level (the vehicle's setpoint failsafe)")
        if (~has).any():
            run.notes.append(f"{int((~has).sum())} telemetry sample(s) before the first setpoint left out")
    else:
        ref = np.zeros_like(eta_win)
        keep = _duration_cut(run, t_win)
        run.notes.append("no SET_ATTITUDE_TARGET sent: reference taken as level (zero)")
    _finish_flight(flight, t_win[keep], eta_win[keep], ref[keep], run)


def _finish_flight(flight: _Flight, t: np.ndarray, eta: np.ndarray, ref: np.ndarray, run: _Run) -> None:
    finite = np.isfinite(eta).all(axis=1) & np.isfinite(ref).all(axis=1)
    if not finite.all():
        run.notes.append(f"{_SOURCE_TITLES[flight.source]}: {int((~finite).sum())} sample(s) with NaN/null "
                         "angles left out")
        t, eta, ref = t[finite], eta[finite], ref[finite]
    if len(t) == 0:
        run.notes.append(f"{_SOURCE_TITLES[flight.source]}: no samples in the armed window")
        return
    flight.err_t, flight.err_eta, flight.err_ref = t, eta, ref
    flight.stats = error_stats(eta, ref)
    settling = settling_times_s(t, eta, ref, band_deg=SETTLING_BAND_DEG)
    ref_tr = flight.traces.get("ref")
    if flight.source == "telemetry" and ref_tr is not None and len(ref_tr.t) > 1:
        settling = [_exact_step(ref_tr, ax, t_step, settle) for ax, t_step, settle in settling]
    flight.settling = settling


def _exact_step(ref: _Trace, ax: int, t_step: float, settle: float) -> tuple[int, float, float]:
    """A step found in the 66 ms samples, moved to the setpoint that made it (5 ms): the
    settling instant stays, the settling time is counted from the real step."""
    jumps = np.nonzero(np.abs(np.diff(np.degrees(ref.v[:, ax]))) >= 1.0)[0] + 1
    at = ref.t[jumps]
    earlier = at[at <= t_step + 1e-9]
    if len(earlier) == 0 or t_step - earlier[-1] > 0.2:
        return ax, t_step, settle
    t_true = float(earlier[-1])
    return ax, t_true, settle if math.isinf(settle) else settle + (t_step - t_true)


# --- an onboard log -------------------------------------------------------------------------

#: A paired onboard log's own arming tick replaces the recording's arming time (in real
#: time an estimate of the vehicle's clock) when they are at most this far apart.
ONBOARD_ARM_MATCH_NS = 500_000_000
_CONTROL_FIELDS = ("ctrl", "eta", "sigma", "eta_ref", "eta_r1", "sigma_r", "u_I", "u_D", "f_c", "fv_hat", "gain")


def _read_onboard(inp: _Input) -> dict[str, np.ndarray]:
    wanted = {TOPIC_CONTROL: _CONTROL_FIELDS}
    if inp.counts.get(TOPIC_TRUTH):
        wanted[TOPIC_TRUTH] = ("dist_torque_Nm", "omega_rad_s")
    with open_log(inp.path) as log:
        cols = _read_topics(log, wanted)
    c = cols[TOPIC_CONTROL]
    out = {"v": c["log_time_ns"], **{k: c[k] for k in _CONTROL_FIELDS}}
    if TOPIC_TRUTH in cols:
        tr = cols[TOPIC_TRUTH]
        out["truth_v"], out["dist"], out["omega"] = tr["log_time_ns"], tr["dist_torque_Nm"], tr["omega_rad_s"]
    return out


def _load_onboard(run: _Run, data: dict[str, np.ndarray]) -> None:
    inp = run.onboard_in
    v = data["v"]
    if len(v) == 0:
        run.notes.append(f"onboard log {inp.path.name}: no {TOPIC_CONTROL} messages")
        return
    ctrl = np.asarray(data["ctrl"])
    active = np.zeros(len(v), dtype=bool)
    for k in ("u_D", "u_I", "sigma_r", "eta_r1"):
        a = np.asarray(data[k], dtype=float)
        active |= np.nan_to_num(np.abs(a)).sum(axis=1) > 0
    if run.arm_ns is None:  # not paired with a recording: the armed ticks are those with a controller output
        if not active.any():
            run.notes.append(f"onboard log {inp.path.name}: the vehicle never armed (no controller output)")
            return
        idx = np.nonzero(active)[0]
        run.arm_ns, run.end_ns = int(v[idx[0]]), int(v[idx[-1]]) + _MS
        run.arm_how = "onboard log: first tick with a controller output"
    window = (run.arm_ns, run.end_ns)
    starts = np.nonzero(active & ~np.concatenate([[False], active[:-1]]))[0]
    if len(starts):  # the vehicle's own arming tick: exact where the recording's is an estimate
        k = int(np.argmin(np.abs(v[starts] - run.arm_ns)))
        d_ns = int(v[starts[k]]) - run.arm_ns
        if d_ns != 0 and abs(d_ns) <= ONBOARD_ARM_MATCH_NS:
            window = (int(v[starts[k]]), run.end_ns)
            run.notes.append(f"1 kHz onboard log: armed at vehicle time {window[0] / 1e9:.3f} s, {d_ns / 1e6:+.0f} ms "
                             "from the recording's arming time; its samples count from there")
    if ctrl.dtype.kind in "iu":
        sel = (v >= window[0]) & (v < window[1])
        values = ctrl[sel] if sel.any() else ctrl
        if len(values):
            logged = _controller_name(int(np.bincount(values.astype(np.int64)).argmax()))
            if run.controller and logged and logged != run.controller:
                run.notes.append(f"the onboard log says {logged.upper()} (CTRL_TYPE), the metadata "
                                 f"{run.controller.upper()}; the onboard log wins")
            run.controller = logged or run.controller
    traces = {}
    for key, field_ in (("eta", "eta"), ("sigma", "sigma"), ("ref", "eta_ref"), ("eta_r1", "eta_r1"),
                        ("sigma_r", "sigma_r"), ("u_D", "u_D"), ("f_c", "f_c"), ("fv_hat", "fv_hat"),
                        ("gain", "gain")):
        traces[key] = _window_trace(v, data[field_], run, window)
    if "truth_v" in data:
        traces["dist"] = _window_trace(data["truth_v"], data["dist"], run, window)
        traces["omega"] = _window_trace(data["truth_v"], data["omega"], run, window)
    flight = _Flight("onboard", traces)
    run.onboard = flight
    t, eta, ref = traces["eta"].t, traces["eta"].v, traces["ref"].v
    keep = _duration_cut(run, t)
    _finish_flight(flight, t[keep], eta[keep], ref[keep], run)


# --- pairing, labels ------------------------------------------------------------------------

#: An onboard log belongs to a recording when its measured attitude equals the telemetry's
#: (float32 rounding, ~1e-7 rad) at the recording's armed ATTITUDE times; another flight's
#: differs by the sensor noise (5e-4 rad, 1 sigma) at least.
PAIR_TOLERANCE_RAD = 1e-5


def _mismatch(run: _Run, data: dict[str, np.ndarray]) -> float:
    """Median |ATTITUDE - onboard eta| over the recording's armed samples found in the
    onboard log (inf when fewer than half are there)."""
    if run.tel_v is None or run.arm_ns is None or len(data["v"]) == 0:
        return math.inf
    sel = (run.tel_v >= run.arm_ns) & (run.tel_v < run.end_ns)
    tv, te = run.tel_v[sel], run.tel_eta[sel]
    if len(tv) == 0:
        return math.inf
    v = data["v"]
    order = np.argsort(v, kind="stable")
    vs = v[order]
    k = np.clip(np.searchsorted(vs, tv), 0, len(vs) - 1)
    hit = vs[k] == tv
    if hit.sum() < 0.5 * len(tv):
        return math.inf
    eta = np.asarray(data["eta"], dtype=float)[order[k[hit]]]
    return float(np.nanmedian(np.abs(eta - te[hit]).max(axis=1)))


def _pair(gcs_runs: list[_Run], onboard_inputs: list[_Input], load) -> list[_Run]:
    """Give each recording the onboard log of the same flight (see PAIR_TOLERANCE_RAD; one
    onboard log may serve several recordings of one SITL process); onboard logs that serve
    none become runs of their own. load(inp) -> the onboard log's data (cached)."""
    used: set[Path] = set()
    for run in gcs_runs:
        best, best_mis = None, PAIR_TOLERANCE_RAD
        for inp in onboard_inputs:
            mis = _mismatch(run, load(inp))
            if mis <= best_mis:
                best, best_mis = inp, mis
        if best is not None:
            run.onboard_in = best
            used.add(best.path)
    alone = []
    for inp in onboard_inputs:
        if inp.path not in used:
            md = inp.metadata
            alone.append(_Run(onboard_in=inp, scenario_name=md.get("scenario") or None,
                              controller=_controller_name(md.get("controller"))))
    return alone


def _assign_labels(runs: list[_Run]) -> None:
    used: set[str] = set()
    for run in runs:
        base_path = run.recording.path if run.recording else run.onboard_in.path
        if run.scenario_name or run.controller:
            name = Path(run.scenario.name if run.scenario else (run.scenario_name or "")).stem
            base = _slug("-".join(x for x in (name, run.controller or "") if x))
        else:
            base = _slug(base_path.stem)
        label, n = base, 2
        while label in used or label.startswith("compare-"):
            label = f"{base}-{n}"
            n += 1
        used.add(label)
        run.label = label


# --- figures --------------------------------------------------------------------------------

def _new_figure(rows: int, cols: int, width: float, height: float, title: str, top_in: float = 0.45):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    # fixed margins: constrained layout measured as half the rendering time
    fig.subplots_adjust(left=0.75 / width, right=1 - 0.15 / width, bottom=0.55 / height, top=1 - top_in / height,
                        hspace=0.12 * rows / 3 + 0.05, wspace=0.32)
    fig.suptitle(title, fontsize=11)
    return fig, axes


#: Above this many samples a trace is drawn as its per-bucket min/max envelope: every peak
#: stays, and a 60 s 1 kHz trace draws in a fraction of the time.
PLOT_POINTS = 3000


def _envelope(t: np.ndarray, v: np.ndarray, points: int = PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    n = len(t)
    if n <= points:
        return t, v
    k = int(math.ceil(n / (points / 2)))
    m = n // k
    tb = t[: m * k].reshape(m, k)
    vb = v[: m * k].reshape(m, k)
    lo_i, hi_i = vb.argmin(axis=1), vb.argmax(axis=1)
    rows = np.arange(m)
    first = np.minimum(lo_i, hi_i)
    second = np.maximum(lo_i, hi_i)
    tt = np.column_stack([tb[rows, first], tb[rows, second]]).ravel()
    vv = np.column_stack([vb[rows, first], vb[rows, second]]).ravel()
    if m * k < n:
        tt, vv = np.concatenate([tt, t[m * k:]]), np.concatenate([vv, v[m * k:]])
    return tt, vv


def _line(ax, t: np.ndarray, v: np.ndarray, **kw) -> None:
    ax.plot(*_envelope(t, v), **kw)


def _steps(ax, t: np.ndarray, v: np.ndarray, **kw) -> None:
    """A piecewise-constant signal (the reference) drawn through its change points only."""
    if len(t) > 2:
        keep = np.ones(len(t), dtype=bool)
        keep[1:-1] = (np.diff(v[:-1]) != 0) | (np.diff(v[1:]) != 0)
        t, v = t[keep], v[keep]
    ax.plot(t, v, drawstyle="steps-post", **kw)


def _event_lines(ax, run: _Run) -> None:
    if run.scenario is None:
        return
    for ev in run.scenario.events:  # disturbance events: dotted at the start, dash-dotted where a load ends
        ax.axvline(ev.at_s, color="0.6", linestyle=":", linewidth=0.8)
        if ev.kind == "load" and ev.duration_s > 0:
            ax.axvline(ev.at_s + ev.duration_s, color="0.6", linestyle="-.", linewidth=0.6)


def _save(fig, path: Path, figures: list[Path] | None = None) -> None:
    try:
        fig.savefig(path, dpi=100)
    except OSError as exc:
        raise ReportError(f"{path}: cannot write the figure: {exc.strerror or exc}") from exc
    if figures is not None:
        figures.append(path)


def _axis_label(ax, text: str) -> None:
    ax.set_ylabel(text, fontsize=9)
    ax.grid(True, linewidth=0.3)
    ax.tick_params(labelsize=8)


def _run_title(run: _Run, flight: _Flight, what: str) -> str:
    scen = run.scenario.title if run.scenario else (run.scenario_name or "unknown scenario")
    return f"{what}: {scen}, {(run.controller or 'unknown controller').upper()} ({_SOURCE_TITLES[flight.source]})"


def _plot_run(run: _Run, out_dir: Path) -> list[Path]:
    flight = run.onboard if run.onboard is not None else run.telemetry
    if flight is None or "eta" not in flight.traces or len(flight.traces["eta"].t) == 0:
        return []
    tr = flight.traces
    figs: list[Path] = []
    deg = np.degrees
    units = ("Roll", "Pitch", "Yaw")

    fig, axes = _new_figure(3, 1, 9, 7, _run_title(run, flight, "Attitude angles"))
    for ax_i, ax in enumerate(axes[:, 0]):
        if "ref" in tr:
            _steps(ax, tr["ref"].t, deg(tr["ref"].v[:, ax_i]), color="k", linewidth=0.9,
                    label="reference")
        if "eta_r1" in tr:
            _line(ax, tr["eta_r1"].t, deg(tr["eta_r1"].v[:, ax_i]), color="tab:orange", linewidth=0.8,
                    linestyle="--", label=r"$\eta_{r1}$ (TD)")
        _line(ax, tr["eta"].t, deg(tr["eta"].v[:, ax_i]), color="tab:blue", linewidth=0.8, label="measured")
        _event_lines(ax, run)
        _axis_label(ax, f"{units[ax_i]} (deg)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time since arming (s)", fontsize=9)
    _save(fig, out_dir / f"{run.label}-attitude.png", figs)

    if "sigma" in tr:
        fig, axes = _new_figure(3, 1, 9, 7, _run_title(run, flight, "Angular velocities"))
        for ax_i, ax in enumerate(axes[:, 0]):
            if "sigma_r" in tr:
                _line(ax, tr["sigma_r"].t, deg(tr["sigma_r"].v[:, ax_i]), color="k", linewidth=0.8,
                        label=r"$\sigma_r$")
            _line(ax, tr["sigma"].t, deg(tr["sigma"].v[:, ax_i]), color="tab:blue", linewidth=0.7,
                    label=r"measured $\sigma$")
            _event_lines(ax, run)
            _axis_label(ax, f"{('p', 'q', 'r')[ax_i]} (deg/s)")
        axes[0, 0].legend(fontsize=8, loc="upper right")
        axes[-1, 0].set_xlabel("time since arming (s)", fontsize=9)
        _save(fig, out_dir / f"{run.label}-rates.png", figs)

    if "u_D" in tr:
        fig, axes = _new_figure(3, 1, 9, 7, _run_title(run, flight, "Control inputs u_D"))
        for ax_i, ax in enumerate(axes[:, 0]):
            _line(ax, tr["u_D"].t, tr["u_D"].v[:, ax_i], color="tab:blue", linewidth=0.7)
            _event_lines(ax, run)
            _axis_label(ax, f"$u_{{D,{units[ax_i].lower()}}}$ (rad/s$^2$)")
        axes[-1, 0].set_xlabel("time since arming (s)", fontsize=9)
        _save(fig, out_dir / f"{run.label}-control.png", figs)

    cols = [(k, title, unit) for k, title, unit in (
        ("f_c", r"disturbance compensation $f_c$", "rad/s$^2$"),
        ("fv_hat", r"virtual disturbance estimate $\hat f_v$", "rad/s$^2$"),
        ("gain", "variable switching gain $a$", "rad/s$^2$"),
        ("dist", "true disturbance torque", "N m"),
    ) if k in tr]
    if cols:
        fig, axes = _new_figure(3, len(cols), 4.0 * len(cols), 7.5,
                                _run_title(run, flight, "Disturbance compensation, estimates, gains"), top_in=0.7)
        for c, (key, title, unit) in enumerate(cols):
            axes[0, c].set_title(title, fontsize=9)
            for ax_i in range(3):
                ax = axes[ax_i, c]
                _line(ax, tr[key].t, tr[key].v[:, ax_i], color=("tab:green", "tab:red", "tab:purple", "k")[c % 4],
                        linewidth=0.7)
                _event_lines(ax, run)
                _axis_label(ax, f"{units[ax_i]} ({unit})")
            axes[-1, c].set_xlabel("time since arming (s)", fontsize=9)
        _save(fig, out_dir / f"{run.label}-disturbance.png", figs)

    if "omega" in tr:
        fig, axes = _new_figure(1, 1, 9, 3.5, _run_title(run, flight, "Rotor speeds"))
        ax = axes[0, 0]
        for k in range(tr["omega"].v.shape[1]):
            _line(ax, tr["omega"].t, tr["omega"].v[:, k], linewidth=0.7, label=f"rotor {k + 1}")
        _event_lines(ax, run)
        _axis_label(ax, "rotor speed (rad/s)")
        ax.legend(fontsize=8, loc="upper right", ncols=4)
        ax.set_xlabel("time since arming (s)", fontsize=9)
        _save(fig, out_dir / f"{run.label}-rotors.png", figs)
    return figs


def _plot_comparison(scenario_name: str, title: str, runs: list[tuple[str, _Run]], out_dir: Path) -> Path:
    fig, axes = _new_figure(3, 1, 9, 7, f"Attitude angles, controllers compared: {title}")
    colors = {"pid": "tab:red", "cdrc": "tab:green", "rdcdrc": "tab:blue"}
    ref_drawn = False
    for name, run in runs:
        fl = run.best
        if fl is None or fl.err_t is None:
            continue
        tr = fl.traces
        for ax_i, ax in enumerate(axes[:, 0]):
            if not ref_drawn and "ref" in tr:
                _steps(ax, tr["ref"].t, np.degrees(tr["ref"].v[:, ax_i]), color="k", linewidth=0.9,
                        label="reference")
            _line(ax, tr["eta"].t, np.degrees(tr["eta"].v[:, ax_i]), linewidth=0.8,
                    color=colors.get(run.controller or ""), label=f"{name} ({_SOURCE_TITLES[fl.source]})")
        ref_drawn = ref_drawn or "ref" in tr
    for ax_i, ax in enumerate(axes[:, 0]):
        _event_lines(ax, runs[0][1])
        _axis_label(ax, f"{('Roll', 'Pitch', 'Yaw')[ax_i]} (deg)")
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time since arming (s)", fontsize=9)
    path = out_dir / f"compare-{_slug(Path(scenario_name).stem)}-attitude.png"
    _save(fig, path)
    return path


# --- Markdown -----------------------------------------------------------------------------

def _md_table(header: list[str], rows: list[list[str]], left: int = 1) -> list[str]:
    """A Markdown table; the first `left` columns left-aligned, the rest (numbers) right-aligned."""
    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join([":---"] * left + ["---:"] * (len(header) - left)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _stats_table(run: _Run) -> list[str]:
    flights = [f for f in (run.telemetry, run.onboard) if f is not None and f.stats is not None]
    if not flights:
        return []
    header = ["Axis"]
    for f in flights:
        header += [f"max \\|e\\| {_SOURCE_TITLES[f.source]} (deg)", f"RMS {_SOURCE_TITLES[f.source]} (deg)"]
    paper = run.scenario.paper_max_error_deg.get(run.controller or "") if run.scenario else None
    if paper:
        header.append("paper max \\|e\\| (deg)")
    rows = []
    for ax_i, axis in enumerate(AXIS_NAMES):
        row = [axis.capitalize()]
        for f in flights:
            row += [_fmt(f.stats.max_deg[ax_i]), _fmt(f.stats.rms_deg[ax_i])]
        if paper:
            row.append(_fmt(paper[ax_i]))
        rows.append(row)
    return _md_table(header, rows)


def _step_rows(columns: list[tuple[str, _Run]]) -> tuple[list[tuple[int, float, str]], dict]:
    """Steps of the reference (axis, time, description) and per column {(axis, rounded time): settle}."""
    steps: dict[tuple[int, float], str] = {}
    cells: dict[str, dict[tuple[int, float], float]] = {}
    for name, run in columns:
        fl = run.best
        if fl is None or fl.err_t is None:
            continue
        cells[name] = {}
        for ax_i, t_step, settle in fl.settling:
            key = (ax_i, round(t_step, 1))
            i = int(np.searchsorted(fl.err_t, t_step))
            before = np.degrees(fl.err_ref[max(i - 1, 0), ax_i])
            after = np.degrees(fl.err_ref[i, ax_i]) if i < len(fl.err_t) else before
            steps.setdefault(key, f"{AXIS_NAMES[ax_i].capitalize()} {before:+.1f} → {after:+.1f} deg at {t_step:.3f} s")
            cells[name][key] = settle
    ordered = sorted(steps.items(), key=lambda kv: (kv[0][1], kv[0][0]))
    return [(k[0], k[1], d) for k, d in ordered], cells


def _settling_table(columns: list[tuple[str, _Run]]) -> list[str]:
    steps, cells = _step_rows(columns)
    if not steps:
        return []
    names = [n for n, _ in columns if n in cells]
    rows = [[desc] + [_fmt(cells[n].get((ax, t), float("nan"))) for n in names] for ax, t, desc in steps]
    sources = {n: _SOURCE_TITLES[r.best.source] for n, r in columns if n in cells}
    rows.append(["Data"] + [sources[n] for n in names])
    lines = [f"Settling times (s) into a ±{SETTLING_BAND_DEG:g} deg band, staying there until the next step "
             "on any axis (protocol.metrics.settling_times_s):", ""]
    return lines + _md_table(["Step"] + [f"{n} (s)" for n in names], rows)


def _comparison_columns(group: list[_Run]) -> list[tuple[str, _Run]]:
    order = {c: i for i, c in enumerate(CONTROLLER_NAMES)}
    runs = sorted(group, key=lambda r: order.get(r.controller or "", len(order)))
    out, seen = [], {}
    for r in runs:
        base = (r.controller or r.label).upper()
        seen[base] = seen.get(base, 0) + 1
        out.append((base if seen[base] == 1 else f"{base} ({seen[base]})", r))
    return out


def _comparison_section(scenario_name: str, group: list[_Run], out_dir: Path,
                        figures: list[Path]) -> tuple[list[str], str]:
    columns = _comparison_columns(group)
    scen = next((r.scenario for r in group if r.scenario is not None), None)
    paper = scen.paper_max_error_deg if scen else {}
    title = f"{scen.title} ({scenario_name})" if scen else scenario_name
    lines = [f"## Comparison: {title}", ""]
    table_name = scen.paper_table if scen and scen.paper_table else "Table 1 / Table 2"
    lines += [f"The paper's {table_name} layout: maximum absolute tracking errors (deg)"
              + (", ours with the paper's figure in parentheses." if paper else "."), ""]
    rows = []
    for ax_i, axis in enumerate(AXIS_NAMES):
        row = [axis.capitalize()]
        for name, r in columns:
            fl = r.best
            v = _fmt(fl.stats.max_deg[ax_i]) if fl and fl.stats else "n/a"
            p = paper.get(r.controller or "")
            row.append(f"{v} ({p[ax_i]:.2f})" if p else v)
        rows.append(row)
    rows.append(["Data"] + [_SOURCE_TITLES[r.best.source] if r.best and r.best.stats else "none" for _, r in columns])
    lines += _md_table(["Angles (deg)"] + [n for n, _ in columns], rows)
    lines += ["", "RMS tracking errors (deg):", ""]
    rms_rows = [[axis.capitalize()] + [_fmt(r.best.stats.rms_deg[ax_i]) if r.best and r.best.stats else "n/a"
                                       for _, r in columns] for ax_i, axis in enumerate(AXIS_NAMES)]
    lines += _md_table(["Angles (deg)"] + [n for n, _ in columns], rms_rows)
    st = _settling_table(columns)
    if st:
        lines += [""] + st
    path = _plot_comparison(scenario_name, title, columns, out_dir)
    figures.append(path)
    lines += ["", f"![controllers compared]({path.name})", ""]
    stats = {n: r.best.stats for n, r in columns if r.best and r.best.stats}
    text = format_table(stats, {n: paper[r.controller] for n, r in columns
                                if r.controller in paper and n in stats} or None,
                        title=f"{table_name}: max |tracking error| ({title})") if stats else ""
    return lines, text


def _run_section(run: _Run) -> list[str]:
    scen = run.scenario.title + f" ({run.scenario.name})" if run.scenario else (run.scenario_name or "unknown")
    lines = [f"## Run {run.label}", ""]
    if run.recording:
        lines.append(f"- GCS recording: `{run.recording.path}`")
    if run.onboard_in:
        lines.append(f"- Onboard log: `{run.onboard_in.path}`")
    lines.append(f"- Scenario: {scen}; controller: {(run.controller or 'unknown').upper()}")
    if run.arm_ns is not None:
        lines.append(f"- Armed at vehicle time {run.arm_ns / 1e9:.3f} s ({run.arm_how}); "
                     f"window until {(run.end_ns - run.arm_ns) / 1e9:.3f} s since arming"
                     + (f", cut at the scenario's {run.scenario.duration_s:g} s" if run.scenario else ""))
    for f in (run.telemetry, run.onboard):
        if f is not None and f.stats is not None:
            lines.append(f"- {_SOURCE_TITLES[f.source]}: {f.stats.samples} samples in the window")
    for note in run.notes:
        lines.append(f"- Note: {note}")
    lines.append("")
    table = _stats_table(run)
    if table:
        lines += ["Tracking error (measured minus reference), per axis:", ""] + table + [""]
    else:
        lines += ["**No telemetry: no tracking errors or figures for this run.**", ""]
    if run.best is not None and run.best.settling:
        lines += _settling_table([((run.controller or run.label).upper(), run)]) + [""]
    for p in run.figures:
        key = p.stem[len(run.label) + 1:]
        lines += [f"![{FIGURES.get(key, key)}]({p.name})", ""]
    return lines


# --- the entry point -----------------------------------------------------------------------

def build_report(paths: Iterable[Path], out_dir: Path, onboard: Iterable[Path] | None = None) -> ReportResult:
    """Read GCS recordings and onboard logs, write DIR/report.md and the PNG figures.

    paths: GCS recordings and/or onboard logs (told apart by their channels); onboard:
    more onboard logs (``--onboard``). Raises LogError subclasses for a missing,
    non-MCAP or truncated file, ReportError for no inputs, an MCAP file of neither
    kind, or an output folder that cannot be made. Each file is checked before
    anything is written.
    """
    t_start = time.perf_counter()
    all_paths = [Path(p) for p in paths] + [Path(p) for p in (onboard or [])]
    if not all_paths:
        raise ReportError("no logs given: pass GCS recordings (logs/gcs-*.mcap) and/or onboard logs (logs/sitl-*.mcap)")
    inputs: list[_Input] = []
    seen: set[Path] = set()
    for p in all_paths:
        key = p.resolve()
        if key in seen:
            continue
        seen.add(key)
        inputs.append(_open_input(p))
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReportError(f"{out_dir}: cannot create the output folder: {exc.strerror or exc}") from exc

    gcs_runs: list[_Run] = []
    for inp in inputs:
        if inp.kind == "gcs":
            run = _Run(recording=inp)
            _load_gcs(inp, run)
            gcs_runs.append(run)
    cache: dict[Path, dict[str, np.ndarray]] = {}

    def load(inp: _Input) -> dict[str, np.ndarray]:
        if inp.path not in cache:
            cache[inp.path] = _read_onboard(inp)
        return cache[inp.path]

    runs = gcs_runs + _pair(gcs_runs, [i for i in inputs if i.kind == "onboard"], load)
    for run in runs:
        if run.scenario is None and run.recording is None:
            run.scenario = _scenario_from_metadata(run.onboard_in.metadata, run.onboard_in.path, run.notes)
        if run.onboard_in is not None:
            _load_onboard(run, load(run.onboard_in))
    _assign_labels(runs)

    figures: list[Path] = []
    for run in runs:
        run.figures = _plot_run(run, out_dir)
        figures += run.figures

    groups: dict[str, list[_Run]] = {}
    for run in runs:
        if run.best is not None and run.best.stats is not None:
            name = run.scenario.name if run.scenario else run.scenario_name
            if name:
                groups.setdefault(name, []).append(run)
    compared: list[str] = []
    lines = ["# rdcdrc flight report", "",
             f"{len(inputs)} log(s): {len([r for r in runs if r.recording])} GCS recording(s), "
             f"{len([i for i in inputs if i.kind == 'onboard'])} onboard log(s). "
             "Angles in degrees, time in seconds since arming. Tracking error = measured attitude "
             "minus the reference the vehicle flew (yaw wrapped to ±180 deg).", ""]
    summary_rows = []
    for run in runs:
        fl = run.best
        ok = fl is not None and fl.stats is not None
        summary_rows.append([f"[{run.label}](#run-{run.label.lower()})", run.scenario.name if run.scenario else
                             (run.scenario_name or "?"), (run.controller or "?").upper(),
                             _SOURCE_TITLES[fl.source] if ok else "no telemetry",
                             *[_fmt(fl.stats.max_deg[i]) if ok else "n/a" for i in range(3)]])
    lines += _md_table(["Run", "Scenario", "Controller", "Data", "Roll max (deg)", "Pitch max (deg)",
                        "Yaw max (deg)"], summary_rows, left=4) + [""]
    texts = []
    for name, group in groups.items():
        if len({r.controller for r in group}) < 2:
            continue
        section, text = _comparison_section(name, group, out_dir, figures)
        lines += section
        compared.append(name)
        if text:
            texts.append(text)
    for run in runs:
        lines += _run_section(run)
    report = out_dir / REPORT_NAME
    try:
        report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ReportError(f"{report}: cannot write: {exc.strerror or exc}") from exc

    summaries = tuple(
        RunSummary(r.label, r.scenario.name if r.scenario else r.scenario_name, r.controller,
                   r.recording.path if r.recording else None, r.onboard_in.path if r.onboard_in else None,
                   {f.source: f.stats for f in (r.telemetry, r.onboard) if f is not None and f.stats is not None},
                   {f.source: f.settling for f in (r.telemetry, r.onboard) if f is not None and f.stats is not None},
                   tuple(r.notes), tuple(r.figures), r.arm_ns / 1e9 if r.arm_ns is not None else None, r.arm_how)
        for r in runs)
    text_lines = []
    for s in summaries:
        best = s.stats.get("onboard") or s.stats.get("telemetry")
        if best is None:
            text_lines.append(f"{s.label}: no telemetry")
        else:
            text_lines.append(f"{s.label}: max |e| roll {best.max_deg[0]:.2f}, pitch {best.max_deg[1]:.2f}, "
                              f"yaw {best.max_deg[2]:.2f} deg")
    text_lines += ["", *texts] if texts else []
    elapsed = time.perf_counter() - t_start
    text_lines.append(f"report: {report} ({len(figures)} figure(s), {elapsed:.1f} s)")
    return ReportResult(out_dir, report, tuple(figures), summaries, tuple(compared), "\n".join(text_lines), elapsed)
