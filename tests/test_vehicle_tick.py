"""The tick contract at the vehicle level (docs/architecture.md, "The one tick").

Inside one 1 ms tick: read the sensors -> TD step if due (every 5 ticks counted from
arming) -> outer loop -> inner loop with f_v_hat and f_c from the previous tick -> u_D ->
mixer with torque = J_nominal * u_D -> plant; then the SMO update with this tick's input
and sigma, then the DRC integral. The saturation flag the law receives is the mixer's
clipping of the previous tick.

The vehicle's real controller and mixer run; two thin wrappers record what passes
through them (the law's arguments, the mixer's torque and clipping), which no record
holds.
"""

from __future__ import annotations

import math

import pytest

from protocol.params import ParamStore
from sitl.control.observer import DisturbanceRejectionCompensator, SlidingModeObserver
from sitl.vehicle.tick import Vehicle

NO_SATURATION = (False, False, False)
NOISE_FREE = {"SIM_GYRO_NOISE": 0.0, "SIM_ATT_NOISE": 0.0}


class RecordingController:
    """The vehicle's controller, unchanged, with every update's arguments kept."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.calls: list[dict] = []

    def update(self, eta_ref, eta, sigma, td_due, saturated=NO_SATURATION):
        self.calls.append({"eta_ref": eta_ref, "eta": eta, "sigma": sigma, "td_due": td_due,
                           "saturated": tuple(saturated)})
        return self.inner.update(eta_ref, eta, sigma, td_due, saturated)

    def reset(self) -> None:
        self.inner.reset()

    def set_gains(self, gains) -> None:
        self.inner.set_gains(gains)

    def __getattr__(self, name):
        return getattr(self.inner, name)


class RecordingMixer:
    """The vehicle's mixer, unchanged, with every torque asked and clipping returned kept."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.torques: list[tuple[float, float, float]] = []
        self.clipped: list[tuple[bool, bool, bool]] = []

    def mix(self, torque_Nm, total_thrust_N):
        omega, sat = self.inner.mix(torque_Nm, total_thrust_N)
        self.torques.append(tuple(torque_Nm))
        self.clipped.append(tuple(sat))
        return omega, sat


def armed_vehicle(ctrl_type: int, disarmed_ticks: int, params: dict | None = None):
    """A vehicle ticked disarmed `disarmed_ticks` times, then armed, with both recorders in place."""
    v = Vehicle(ParamStore({"CTRL_TYPE": ctrl_type, **(params or {})}))
    for _ in range(disarmed_ticks):
        v.tick()
    v.arm()
    # arm() rebuilds the plant (and the mixer): wrap after it
    v.controller = RecordingController(v.controller)  # type: ignore[assignment]
    v.mixer = RecordingMixer(v.mixer)  # type: ignore[assignment]
    return v


# --------------------------------------------------------------------------- TD schedule


@pytest.mark.parametrize("ctrl_type", [0, 1, 2])
def test_td_steps_every_5_ticks_counted_from_arming(ctrl_type):
    arm_tick = 7  # not a multiple of 5, so a schedule on vehicle time (t_ns) would differ
    v = armed_vehicle(ctrl_type, arm_tick)
    v.set_reference((math.radians(10.0), math.radians(-5.0), 0.0))
    recs = [v.tick() for _ in range(200)]
    ticks = [r.t_ns // 1_000_000 for r in recs]
    assert ticks[0] == arm_tick
    due = [c["td_due"] for c in v.controller.calls]
    assert due == [(t - arm_tick) % 5 == 0 for t in ticks]
    # the effect: eta_r2 (the TD's rate) changes on the TD's ticks only, and is held between them
    prev = (0.0, 0.0, 0.0)
    changed = []
    for r in recs:
        changed.append(r.control.eta_r2 != prev)
        prev = r.control.eta_r2
    assert changed == due
    # between steps eta_r1 is the last step's advanced linearly by the held eta_r2
    for k in range(1, 5):
        want = recs[0].control.eta_r1[0] + recs[0].control.eta_r2[0] * k * 1e-3
        assert recs[k].control.eta_r1[0] == pytest.approx(want, rel=1e-12, abs=1e-15)

    # re-arming restarts the count at the new arming tick
    v.disarm()
    for _ in range(4):
        v.tick()
    rearm_tick = v.t_ns // 1_000_000
    v.arm()
    v.controller = RecordingController(v.controller)  # type: ignore[assignment]
    recs = [v.tick() for _ in range(20)]
    assert [c["td_due"] for c in v.controller.calls] == [(r.t_ns // 1_000_000 - rearm_tick) % 5 == 0 for r in recs]
    assert rearm_tick % 5 != 0


# --------------------------------------------------------------------------- torque and saturation


@pytest.mark.parametrize("ctrl_type", [0, 1, 2])
def test_torque_is_the_nominal_inertia_times_u_d(ctrl_type):
    # a true inertia 1.3 x the nominal one: the torque must still use the nominal
    v = armed_vehicle(ctrl_type, 3, {"SIM_J_SCALE": 1.3})
    v.set_reference((math.radians(5.0), math.radians(-3.0), math.radians(2.0)))
    recs = [v.tick() for _ in range(300)]
    j = v.config.nominal_inertia
    assert v.config.true_inertia != j
    assert len(v.mixer.torques) == len(recs)
    for rec, torque in zip(recs, v.mixer.torques):
        u = rec.control.u_D
        assert torque == (j[0] * u[0], j[1] * u[1], j[2] * u[2])
    assert any(abs(t[0]) > 1e-4 for t in v.mixer.torques)  # a real torque was asked for


@pytest.mark.parametrize("ctrl_type", [0, 1, 2])
def test_the_law_gets_the_previous_ticks_saturation(ctrl_type):
    v = armed_vehicle(ctrl_type, 2)
    v.set_thrust(0.98 * v.max_thrust_N)  # near full thrust: a torque demand pushes rotors to their limit
    v.set_reference((math.radians(10.0), math.radians(-10.0), 0.0))
    for _ in range(400):
        v.tick()
    got = [c["saturated"] for c in v.controller.calls]
    clipped = v.mixer.clipped
    assert got[0] == NO_SATURATION  # the first tick after arming: nothing clipped yet
    assert got[1:] == clipped[:-1]  # one tick late
    # the check can tell one tick late from the same tick: the clipping changes from tick to tick
    assert any(a != b for a, b in zip(clipped, clipped[1:]))
    assert any(any(c) for c in clipped) and any(not any(c) for c in clipped)

    # after re-arming the flag starts clear again, even when the last tick before disarming clipped
    for _ in range(400):
        if any(clipped[-1]):
            break
        v.tick()
    assert any(clipped[-1])
    v.disarm()
    v.tick()
    v.arm()
    v.controller = RecordingController(v.controller)  # type: ignore[assignment]
    v.tick()
    assert v.controller.calls[0]["saturated"] == NO_SATURATION


# --------------------------------------------------------------------------- order inside the tick


@pytest.mark.parametrize("ctrl_type", [0, 1, 2])
def test_sensors_are_read_at_the_start_of_the_tick_before_the_law(ctrl_type):
    v = armed_vehicle(ctrl_type, 4, NOISE_FREE)
    v.set_reference((math.radians(6.0), 0.0, math.radians(-4.0)))
    after_prev = v.airframe.omega_body(), v.airframe.euler()
    moved = 0
    for _ in range(200):
        rec = v.tick()
        call = v.controller.calls[-1]
        # the law saw what the record says it saw, and (noise-free) that is the true state
        assert call["eta"] == rec.eta and call["sigma"] == rec.sigma
        assert rec.sigma == rec.truth_sigma and rec.eta == rec.truth_eta
        # ... as it stood after the previous tick's plant step, not after this tick's
        assert rec.truth_sigma == after_prev[0] and rec.truth_eta == after_prev[1]
        after_prev = v.airframe.omega_body(), v.airframe.euler()
        moved += after_prev[0] != rec.truth_sigma
    assert moved > 190  # the body moved on nearly every tick, so the check above has teeth


def test_sensor_noise_is_what_the_law_sees():
    v = armed_vehicle(2, 1)
    recs = [v.tick() for _ in range(50)]
    for rec, call in zip(recs, v.controller.calls):
        assert call["eta"] == rec.eta and call["sigma"] == rec.sigma
    assert any(r.sigma != r.truth_sigma for r in recs)  # the default sensors are noisy


@pytest.mark.parametrize("ctrl_type", [1, 2])
def test_observer_and_drc_update_after_u_d_from_this_ticks_input(ctrl_type):
    """Each record's f_v_hat, sigma_hat and f_c are the states the previous tick left; u_D uses
    them; the observer then steps on this tick's input (RDCDRC u_I, CDRC u_D) and sigma, and
    the DRC integrates the observer's new estimate."""
    v = armed_vehicle(ctrl_type, 6)
    v.add_load(0.0, 0.0, 0.0, 0.0, (0.03, -0.02, 0.005))  # something for the observer to find
    v.set_reference((math.radians(4.0), 0.0, 0.0))
    law = v.controller.inner
    g = law.gains
    recs, states = [], []
    for _ in range(400):
        recs.append(v.tick())
        obs = law.observer
        states.append((obs.sigma_hat, obs.f_hat, law.drc.f_c if ctrl_type == 2 else None))
    assert recs[0].control.fv_hat == (0.0, 0.0, 0.0) and recs[0].control.sigma_hat == (0.0, 0.0, 0.0)
    for k in range(1, len(recs)):
        c = recs[k].control
        sigma_hat, f_hat, f_c = states[k - 1]
        assert c.sigma_hat == sigma_hat and c.fv_hat == f_hat
        if ctrl_type == 2:
            assert c.f_c == f_c
            assert c.u_D == (c.u_I[0] - c.f_c[0], c.u_I[1] - c.f_c[1], c.u_I[2] - c.f_c[2])  # eq. 29
        else:
            assert c.u_D == (c.u_I[0] - c.fv_hat[0], c.u_I[1] - c.fv_hat[1], c.u_I[2] - c.fv_hat[2])
    # replay the observer and the DRC from the records alone
    smo = SlidingModeObserver(g.zeta, g.d, 1e-3)
    drc = DisturbanceRejectionCompensator(g.k_w, 1e-3) if ctrl_type == 2 else None
    for a, b in zip(recs, recs[1:]):
        smo.sigma_hat, smo.f_hat = a.control.sigma_hat, a.control.fv_hat
        smo.update(a.control.u_I if ctrl_type == 2 else a.control.u_D, a.sigma)
        assert smo.sigma_hat == b.control.sigma_hat and smo.f_hat == b.control.fv_hat
        if drc is not None:
            drc.f_c = a.control.f_c
            drc.update(b.control.fv_hat)  # the estimate the SMO made this tick
            assert drc.f_c == b.control.f_c
    assert max(abs(r.control.fv_hat[0]) for r in recs) > 0.1  # the observer did find something
