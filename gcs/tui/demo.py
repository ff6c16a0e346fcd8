"""Fixed, realistic data for snapshots, tests and the README: a flight of the offline
simulator (sitl.offline) turned into the link's telemetry bundles (protocol.telemetry),
so demo data take the same decode path as live telemetry and replay.

`StaticEngine` posts those data through the same messages the live adapter posts,
once, with no threads and no clock: a screen fed by it is the same every time.
"""

from __future__ import annotations

import functools
from pathlib import Path

from pymavlink.dialects.v20 import common as mav

from gcs.tui.engine_adapter import UiEngine
from gcs.tui.messages import LinkNotice, ParamValue, StatusSnapshot, StatusUpdate, TelemetryBatch, VehicleText
from gcs.tui.telemetry import Sample, decode_message

TELEMETRY_EVERY_TICKS = 66
DEMO_WALL0_NS = 1_780_000_000_000_000_000  # a fixed wall clock for demo recordings


@functools.lru_cache(maxsize=8)
def demo_bundles(scenario: str = "paper-2", seconds: float = 30.0, controller: str = "rdcdrc",
                 every: int = TELEMETRY_EVERY_TICKS) -> tuple[tuple[int, tuple], ...]:
    """((vehicle t_ns, bundle messages), ...) of an offline flight, one bundle every `every` ticks."""
    from dataclasses import replace as dc_replace

    from protocol.mapping import max_total_thrust_n
    from protocol.params import ParamStore
    from protocol.scenario import load_scenario
    from protocol.telemetry import telemetry_bundle
    from sitl.offline import run_offline

    scen = load_scenario(scenario)
    scen = dc_replace(scen, duration_s=min(seconds, scen.duration_s),
                      events=tuple(e for e in scen.events if e.at_s <= seconds))
    params = ParamStore()
    thrust = params["SIM_MASS"] * params["SIM_THRUST_ACC"] / max_total_thrust_n(params["SIM_KF"],
                                                                                 params["SIM_OMEGA_MAX"])
    out: list[tuple[int, tuple]] = []

    def on_tick(rec) -> None:
        if rec.t_ns % (every * 1_000_000) == 0:
            out.append((rec.t_ns, tuple(telemetry_bundle(rec, thrust))))

    run_offline(scen, controller, params, on_tick=on_tick)
    return tuple(out)


def demo_samples(scenario: str = "paper-2", seconds: float = 30.0, controller: str = "rdcdrc") -> list[Sample]:
    out = []
    for _t, msgs in demo_bundles(scenario, seconds, controller):
        for m in msgs:
            s = decode_message(m.get_type(), m)
            if s is not None:
                out.append(s)
    return out


def demo_status(**over) -> StatusSnapshot:
    base = dict(link="ok", connection="udpout:127.0.0.1:14560", mode="lockstep", armed=True, controller="rdcdrc",
                preset="paper", failsafe="", setpoint_rate_hz=200.0, telemetry_rate_hz=15.2, rtt_ms=0.4,
                loss_pct=0.0, last_rx_age_s=0.02, recording="gcs-20260101T120000Z.mcap",
                recording_bytes=1_234_567, recording_s=42.0, scenario="paper-2", scenario_time_s=30.0,
                scenario_duration_s=60.0, scenario_state="playing", reference_deg=(0.0, 0.0, 0.0),
                vehicle_time_s=30.0)
    base.update(over)
    return StatusSnapshot(**base)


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
        self.post(LinkNotice("demo data: an offline flight of paper-2, 30 s", "info"))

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


def write_demo_recording(path: str | Path, scenario: str = "paper-2", seconds: float = 30.0,
                         controller: str = "rdcdrc", wall0_ns: int = DEMO_WALL0_NS, truncate: bool = False) -> Path:
    """A GCS recording (gcs.recorder's format) of an offline flight: every bundle as rx frames at
    wall0 + vehicle time, a HEARTBEAT a second, STATUSTEXTs and scenario events. truncate: cut
    the file before its footer, as a killed writer leaves it."""
    from gcs.recorder import MavlinkLogWriter

    path = Path(path)
    enc = mav.MAVLink(None, 1, 1)
    enc.robust_parsing = True

    def packed(m):
        m.pack(enc)
        enc.seq = (enc.seq + 1) % 256
        return m

    bundles = demo_bundles(scenario, seconds, controller)
    with open(path, "wb") as f:
        w = MavlinkLogWriter(f, {"scenario": scenario, "controller": controller, "baselines": "paper",
                                 "tool": "gcs.tui.demo"})
        w.write_event("scenario_start", f"scenario {scenario} started", {"scenario": scenario, "arm_time_boot_ms": 0,
                                                                          "n_ticks": int(seconds * 1000)}, wall0_ns)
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
                    w.write_event("scenario_event", text, {"at_s": at / 1e9}, wall)
                    del texts[at]
            for m in msgs:
                w.write_frame("rx", packed(m).get_msgbuf(), m, wall)
        w.write_event("scenario_end", f"scenario {scenario} ended", {"ok": True}, wall0_ns + bundles[-1][0] + 1_000_000)
        if truncate:
            w.end_chunk()
            f.flush()
            cut = f.tell()
        else:
            w.finish()
    if truncate:
        with open(path, "r+b") as f:
            f.truncate(cut - 7)  # mid-record, as a killed writer leaves it
    return path
