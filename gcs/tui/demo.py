"""Fixed, realistic data for snapshots, tests and the README: a recorded flight (30 s of
paper-2 with RDCDRC, flown by the offline simulator once and shipped as a gzipped tlog,
`gcs/tui/data/demo-paper-2-rdcdrc.tlog.gz`: the link's telemetry bundles as their MAVLink
frames), so demo data take the same decode path as live telemetry and replay, and nothing
here imports the simulator. tests/test_tui_units.py checks the file and rewrites it
(RDCDRC_WRITE_DEMO=1).

`StaticEngine` posts those data through the same messages the live engine posts, once,
with no threads and no clock: a screen fed by it is the same every time.
"""

from __future__ import annotations

import dataclasses
import functools
import gzip
from importlib import resources
from pathlib import Path
from typing import Any, BinaryIO, cast

from pymavlink.dialects.v20 import common as mav

from gcs.engine.interface import UiEngine
from gcs.engine.messages import LinkNotice, ParamValue, StatusSnapshot, StatusUpdate, TelemetryBatch, VehicleText
from gcs.engine.telemetry import Sample, decode_message
from gcs.events import ScenarioEnded, ScenarioEventSent, ScenarioStarted
from gcs.tlog import iter_tlog
from protocol.mavfast import pack_next

TELEMETRY_EVERY_TICKS = 66
DEMO_WALL0_NS = 1_780_000_000_000_000_000  # a fixed wall clock for demo recordings
#: the shipped flight: scenario, controller, seconds, file name (in gcs/tui/data)
DEMO_SCENARIO = "paper-2"
DEMO_CONTROLLER = "rdcdrc"
DEMO_SECONDS = 30.0
DEMO_FILE = "demo-paper-2-rdcdrc.tlog.gz"


def demo_file() -> Path:
    """The shipped demo flight's path."""
    return Path(str(resources.files("gcs.tui").joinpath("data", DEMO_FILE)))


def _bundle_time_ns(msg) -> int:
    """The vehicle time (ns) a telemetry message carries."""
    if hasattr(msg, "time_boot_ms"):
        return int(msg.time_boot_ms) * 1_000_000
    return int(msg.time_usec) * 1000


@functools.lru_cache(maxsize=4)
def demo_bundles(seconds: float = DEMO_SECONDS) -> tuple[tuple[int, tuple], ...]:
    """((vehicle t_ns, bundle messages), ...) of the shipped flight, the first `seconds` of it."""
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    out: list[tuple[int, list]] = []
    with gzip.open(demo_file(), "rb") as f:
        for _us, frame in iter_tlog(cast(BinaryIO, f)):
            msg = parser.decode(bytearray(frame))
            t_ns = _bundle_time_ns(msg)
            if t_ns > seconds * 1e9:
                break
            if out and out[-1][0] == t_ns:
                out[-1][1].append(msg)
            else:
                out.append((t_ns, [msg]))
    return tuple((t, tuple(msgs)) for t, msgs in out)


def demo_samples(seconds: float = DEMO_SECONDS) -> list[Sample]:
    """The shipped flight's telemetry samples (the first `seconds`)."""
    out = []
    for _t, msgs in demo_bundles(seconds):
        for m in msgs:
            s = decode_message(m.get_type(), m)
            if s is not None:
                out.append(s)
    return out


def demo_status(**over: Any) -> StatusSnapshot:
    """A fixed status bar (fields of StatusSnapshot in `over` replace the demo's)."""
    base = StatusSnapshot(link="ok", connection="udpout:127.0.0.1:14560", mode="lockstep", armed=True,
                          controller="rdcdrc", preset="paper", failsafe_causes=(), setpoint_rate_hz=200.0,
                          telemetry_rate_hz=15.2, rtt_ms=0.4, loss_pct=0.0, last_rx_age_s=0.02,
                          recording="gcs-20260101T120000Z.mcap", recording_bytes=1_234_567, recording_s=42.0,
                          scenario="paper-2", scenario_time_s=30.0, scenario_duration_s=60.0,
                          scenario_state="playing", reference_deg=(0.0, 0.0, 0.0), vehicle_time_s=30.0)
    return dataclasses.replace(base, **over)


DEMO_TEXTS = [
    (6, "armed: RDCDRC, preset paper"),
    (6, "load 0.1 kg at (0, 0.1) m for 10 s"),
    (6, "load 0.2 kg at (0.1, 0) m for 10 s"),
    (4, "PARAM_SET refused: CTRL_TYPE cannot change while armed"),
]


class StaticEngine(UiEngine):
    """Posts fixed demo data once at start (snapshots, the README capture); commands do nothing."""

    def __init__(self, samples: list[Sample] | None = None, status: StatusSnapshot | None = None,
                 params: dict[str, float] | None = None, texts=DEMO_TEXTS) -> None:
        super().__init__()
        self.samples = samples if samples is not None else demo_samples()
        self.fixed_status = status or demo_status()
        self.params = params
        self.texts = texts
        self.calls: list[tuple] = []

    def start(self) -> None:
        from protocol.params import PARAM_SPECS

        self.post(TelemetryBatch(list(self.samples), "live"))
        self.post(StatusUpdate(self.fixed_status))
        values = self.params if self.params is not None else {s.name: s.default for s in PARAM_SPECS}
        for n, v in values.items():
            self.post(ParamValue(n, v))
        for sev, text in self.texts:
            self.post(VehicleText(sev, text, 0))
        self.post(LinkNotice(f"demo data: a recorded flight of {DEMO_SCENARIO}, {DEMO_SECONDS:g} s", "info"))

    def status(self) -> StatusSnapshot:
        return self.fixed_status

    # record what the UI asked (tests), nothing else
    def arm(self, on): self.calls.append(("arm", on))
    def run_scenario(self, name): self.calls.append(("scenario", name))
    def stop_scenario(self): self.calls.append(("stop",))
    def set_reference_deg(self, r, p, y): self.calls.append(("ref", r, p, y))
    def disturbance(self, key): self.calls.append(("disturbance", key))
    def set_param(self, name, value): self.calls.append(("param", name, value))
    def set_controller(self, name): self.calls.append(("controller", name))
    def set_preset(self, name): self.calls.append(("preset", name))
    def toggle_recording(self): self.calls.append(("record",))
    def fetch_params(self): self.calls.append(("fetch",))


def write_demo_recording(path: str | Path, seconds: float = DEMO_SECONDS, wall0_ns: int = DEMO_WALL0_NS,
                         truncate: bool = False) -> Path:
    """A GCS recording (gcs.recorder's format) of the shipped flight: every bundle as rx frames at
    wall0 + vehicle time, a HEARTBEAT a second, STATUSTEXTs and scenario events. truncate: cut
    the file before its footer, as a killed writer leaves it."""
    from gcs.recorder import MavlinkLogWriter

    path = Path(path)
    enc = mav.MAVLink(None, 1, 1)
    enc.robust_parsing = True

    def packed(m):
        pack_next(m, enc)
        return m

    scenario = DEMO_SCENARIO
    bundles = demo_bundles(seconds)
    with open(path, "wb") as f:
        w = MavlinkLogWriter(f, {"scenario": scenario, "controller": DEMO_CONTROLLER, "baselines": "paper",
                                 "tool": "gcs.tui.demo"})
        w.write_gcs_event(ScenarioStarted(f"scenario {scenario} started", scenario=scenario, duration_s=seconds,
                                        n_ticks=int(seconds * 1000), arm_time_boot_ms=0, lockstep=True,
                                        controller=DEMO_CONTROLLER, preset="paper"), wall0_ns)
        next_hb = 0
        texts = {10_000_000_000: (6, "load 0.1 kg at (0, 0.1) m for 10 s"),
                 15_000_000_000: (6, "load 0.2 kg at (0.1, 0) m for 10 s")}
        for t_ns, msgs in bundles:
            wall = wall0_ns + t_ns + 300_000
            if t_ns >= next_hb:
                hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_GENERIC,
                                                   mav.MAV_MODE_FLAG_SAFETY_ARMED, 0, mav.MAV_STATE_ACTIVE, 3)
                w.write_frame("rx", packed(hb).get_msgbuf(), hb, wall)
                next_hb += 1_000_000_000
            for at, (sev, text) in list(texts.items()):
                if t_ns >= at:
                    st = mav.MAVLink_statustext_message(sev, text.encode(), 0, 0)
                    w.write_frame("rx", packed(st).get_msgbuf(), st, wall)
                    sent = ScenarioEventSent(text, event="load", at_s=at / 1e9, time_boot_ms=at // 1_000_000)
                    w.write_gcs_event(sent, wall)
                    del texts[at]
            for m in msgs:
                w.write_frame("rx", packed(m).get_msgbuf(), m, wall)
        end_ms = bundles[-1][0] // 1_000_000
        w.write_gcs_event(ScenarioEnded(f"scenario {scenario} ended", scenario=scenario, ok=True, time_boot_ms=end_ms,
                                      scenario_time_s=end_ms / 1e3), wall0_ns + bundles[-1][0] + 1_000_000)
        if truncate:
            w.end_chunk()
            f.flush()
            cut = f.tell()
        else:
            w.finish()
    if truncate:
        with open(path, "r+b") as cut_file:
            cut_file.truncate(cut - 7)  # mid-record, as a killed writer leaves it
    return path
