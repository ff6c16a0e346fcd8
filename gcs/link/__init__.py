"""The link client: one pymavlink connection to the vehicle, its threads and its health.

Threads (docs/architecture.md, "Timing and threads"):
- the receive thread reads one datagram at a time and parses it on its own
  (protocol.framing: what one datagram holds never changes how the next is read), checks
  signatures, records every frame of the followed system, and feeds the parameter cache,
  the command manager, the lockstep acknowledgement, the health figures and the listeners;
- the housekeeping thread (every 20 ms) sends the 1 Hz HEARTBEAT and TIMESYNC, declares
  the link lost after `link_timeout_s` without a frame from the vehicle, and drives the
  command and parameter retries. It keeps sending HEARTBEATs while no vehicle answers, so
  a vehicle started later is found; `health().state_text` says what the link waits for.
Sends from any thread are serialised by one lock (a pymavlink connection is not safe
for concurrent sends: sequence numbers, signing timestamps).

A vehicle that lies (docs/architecture.md, "The link"): everything that is not simply the
vehicle's good frames is counted in `LinkCounters` and never stops the receive thread:
- garbage, bad CRCs, bad lengths, datagrams cut inside a frame (`bad_frames`,
  `truncated`); a good frame after a bad one in the same datagram is kept;
- frames from another system than `target_system` (sysid 1 by default) are counted in
  `foreign_frames`, neither recorded nor delivered; the systems that sent a HEARTBEAT are
  listed in `LinkHealth.other_systems`;
- the vehicle's frames with a NaN or infinite field are kept and recorded (the recorder
  writes the strings "NaN"/"Infinity"/"-Infinity") and counted in `nonfinite_frames`; their
  time_boot_ms does not move the link's vehicle clock;
- with a key, unsigned, badly signed and replayed frames are refused (`signing_rejected`;
  the stream's timestamp moves only on a good signature); without one, signed frames from
  the vehicle are counted (`signed_unverified`) and every "no answer" says
  `the vehicle signs its frames: give --signing-key FILE` (`no_answer_hint`);
- text from the vehicle is made safe (protocol.text_safety.safe_text) before it becomes
  an event, a log entry or a `statustexts()` entry;
- the vehicle's first HEARTBEAT says what it is (`VehicleIdentity`): a PX4 or ArduPilot
  autopilot is named as such (`identity.refusal()` says why a scenario cannot be flown).

Every frame sent, and every frame received from the followed system, goes to the
recorder (`set_recorder`), whose `record` never blocks. A received frame's log time is its
datagram's receive time (wall clock) plus its place in the datagram in ns (0, 1, 2...).
Events go to the listeners as the typed events of gcs.events: `VehicleFound`, `LinkLost`,
`LinkRegained`, `LinkFault` (a send or receive failure), `StatusText` (reassembled by
protocol.statustext) and `FailsafeChanged`. Listeners run on the thread that raised the event and must be short
(the session's dispatcher queues them for slower consumers).

The link as it is (docs/link-gcs.md): `LinkHealth.view` (`LinkView`) holds the setpoints as the
vehicle received them (its own counters, DEBUG_VECT SPRX in every bundle), the telemetry rate and
the bundles missing from the vehicle's 66 ms cadence, and the latency (TIMESYNC round trip / 2);
the housekeeping thread emits them as a `LinkStats` event once a second (`stats_period_s`).

Vehicle state comes from MAVLink fields, never from STATUSTEXT words: armed from HEARTBEAT
base_mode, the flight mode from HEARTBEAT custom_mode (PX4's layout, protocol.vehicle_state.mode_name:
`LinkHealth.flight_mode`), the failsafe from HEARTBEAT system_status (MAV_STATE_CRITICAL) and its
causes from SYS_STATUS's health bits (protocol.vehicle_state.health_causes; a disarmed CRITICAL
vehicle without one: the GCS heartbeat's disarm), kept in `LinkHealth.failsafe_causes`; a change
raises `FailsafeChanged`.

One job per module: `connection` (connection strings, opening: `validate_connection_string`,
`open_connection`, `LinkConfigError`), `identity` (`VehicleIdentity`, autopilot names),
`health` (`LinkCounters`, `LinkView`, `LinkViewTracker`, `LinkHealth`), `signing`
(`SignatureCheck`, `SIGNED_VEHICLE_HINT`), `client` (`LinkClient`) and `threads` (its receive
and housekeeping threads). The names importers use are re-exported here.
"""

from __future__ import annotations

from gcs.link.client import LinkClient
from gcs.link.connection import DEFAULT_CONNECTION, LinkConfigError, open_connection, validate_connection_string
from gcs.link.health import LinkCounters, LinkHealth, LinkView, LinkViewTracker
from gcs.link.identity import VehicleIdentity, autopilot_name
from gcs.link.signing import SIGNED_VEHICLE_HINT, SignatureCheck
from protocol.text_safety import safe_text
from runtime.signing_key import SigningKeyFileError, load_signing_key

__all__ = ["DEFAULT_CONNECTION", "SIGNED_VEHICLE_HINT", "LinkClient", "LinkConfigError", "LinkCounters", "LinkHealth",
           "LinkView", "LinkViewTracker", "SignatureCheck", "SigningKeyFileError", "VehicleIdentity", "autopilot_name",
           "load_signing_key", "open_connection", "safe_text", "validate_connection_string"]
