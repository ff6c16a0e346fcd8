"""The composed airframe: order of a step, frozen state, and agreement with its parts."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.plant.airframe import Airframe
from sitl.plant.config import AirframeConfig
from sitl.plant.disturbances import DisturbanceSet
from sitl.plant.motors import Mixer, Motors
from sitl.plant.rig import Rig
from sitl.plant.rigid_body import RigidBody

CFG = AirframeConfig()
IDLE = (150.0, 150.0, 150.0, 150.0)
#: No rig torques at all: isolates the rotors and the disturbance models.
BARE = dataclasses.replace(CFG, com_offset_m=(0.0, 0.0, 0.0), viscous_Nms=(0.0, 0.0, 0.0), coulomb_Nm=(0.0, 0.0, 0.0))


def make(config: AirframeConfig = CFG, seed: int = 1) -> Airframe:
    return Airframe(config, np.random.default_rng(seed))


def test_reset_state() -> None:
    af = make()
    assert af.quaternion == (1.0, 0.0, 0.0, 0.0)
    assert af.euler() == (0.0, 0.0, 0.0)
    assert af.omega_body() == (0.0, 0.0, 0.0)
    assert af.omega_rotor() == IDLE
    assert af.dist_torque_Nm() == (0.0, 0.0, 0.0)
    assert not af.frozen
    for k in range(100):
        af.step((1900.0, 150.0, 150.0, 150.0), k * 0.001, 0.001)
    assert af.euler()[1] > 0.0  # front rotor fast: nose up
    af.reset_level()
    assert af.quaternion == (1.0, 0.0, 0.0, 0.0) and af.omega_body() == (0.0, 0.0, 0.0)
    assert af.omega_rotor() == IDLE


def test_frozen_airframe_stays_level() -> None:
    af = make()
    af.disturbances.add_load(0.1, 0.0, 0.1, 0.0)
    for k in range(100):
        af.step((1900.0, 150.0, 150.0, 150.0), k * 0.001, 0.001)
    af.frozen = True
    assert af.frozen and af.quaternion == (1.0, 0.0, 0.0, 0.0) and af.omega_rotor() == IDLE
    for k in range(1000):
        af.step((1900.0, 150.0, 1900.0, 150.0), 0.1 + k * 0.001, 0.001)
    assert af.quaternion == (1.0, 0.0, 0.0, 0.0)
    assert af.omega_body() == (0.0, 0.0, 0.0)
    assert af.omega_rotor() == IDLE
    # The load still hangs on it: its torque at level is reported (0.1 N m roll).
    assert af.dist_torque_Nm() == pytest.approx((0.1, 0.0, 0.0))
    af.frozen = False
    af.step(IDLE, 2.0, 0.001)
    assert af.omega_body()[0] > 0.0  # released, the load rolls it right


def test_rig_gravity_from_rest() -> None:
    cfg = dataclasses.replace(CFG, viscous_Nms=(0.0, 0.0, 0.0), coulomb_Nm=(0.0, 0.0, 0.0))
    af = make(cfg)
    af.step(IDLE, 0.0, 0.001)
    # Equal rotor speeds: no roll/pitch/yaw rotor torque. Gravity on the CoM offset at level
    # (-0.0238383, -0.0158922, 0) N m over 1 ms: omega = tau / J_true dt
    # = (-0.0238383 / 4.213e-3, -0.0158922 / 4.037e-3, 0) * 1e-3 = (-5.65827e-3, -3.93664e-3, 0) rad/s
    assert af.omega_body() == pytest.approx((-5.65827e-3, -3.93664e-3, 0.0), abs=1e-8)
    assert af.dist_torque_Nm() == (0.0, 0.0, 0.0)  # the rig is not a disturbance model


def test_load_step_and_dist_torque() -> None:
    af = make(BARE)
    af.disturbances.add_load(0.1, 0.0, 0.1, 10.0, 10.0)
    af.step(IDLE, 9.999, 0.001)
    assert af.omega_body() == (0.0, 0.0, 0.0) and af.dist_torque_Nm() == (0.0, 0.0, 0.0)
    af.step(IDLE, 10.0, 0.001)
    # 0.1 N m / 4.213e-3 kg m^2 * 1 ms = 0.02373606 rad/s (the roll reached, 1.2e-5 rad, is negligible)
    assert af.omega_body()[0] == pytest.approx(0.02373606, rel=1e-6)
    assert af.dist_torque_Nm() == pytest.approx((0.1, 0.0, 0.0), abs=1e-15)


def test_motor_lag_comes_first_in_the_step() -> None:
    af = make(BARE)
    cmd = (1150.0, 150.0, 150.0, 150.0)
    af.step(cmd, 0.0, 0.001)
    a = 1.0 - math.exp(-0.001 / 0.030)  # 0.0327839
    w1 = 150.0 + 1000.0 * a  # 182.784 rad/s
    assert af.omega_rotor() == pytest.approx((w1, 150.0, 150.0, 150.0), rel=1e-12)
    # Pitch torque from the lagged speed, held over the step:
    # tau_y = l k_F (w1^2 - w3^2) = 3.816e-7 (182.784^2 - 150^2) = 4.1631e-3 N m
    tau_y = 0.18 * 2.12e-6 * (w1 * w1 - 150.0 * 150.0)
    assert tau_y == pytest.approx(4.1631e-3, rel=1e-4)
    assert af.omega_body()[1] == pytest.approx(tau_y / 4.037e-3 * 0.001, rel=1e-6)
    assert af.thrust_N() == pytest.approx(2.12e-6 * (w1 * w1 + 3 * 150.0**2), rel=1e-12)


def test_agrees_with_its_parts() -> None:
    """The airframe's fused torque path equals rigid body + motors + rig + disturbance set."""
    cfg = CFG
    af = make(cfg, seed=9)
    ref_body = RigidBody(cfg.true_inertia)
    ref_motors = Motors(cfg)
    rig = Rig(cfg)
    ref_dist = DisturbanceSet(cfg, np.random.default_rng(9))
    for ds in (af.disturbances, ref_dist):
        ds.add_load(0.1, 0.0, 0.1, 0.1, 0.3)
        ds.add_load(0.2, 0.1, 0.0, 0.2, 0.0, (0.001, 0.0, -0.002))
        ds.add_gust(0.6, 0.4, 2.0, 0.15)
    mixer = Mixer(cfg)
    for k in range(600):
        t = k * 0.001
        cmd, _ = mixer.mix((0.05 * math.sin(20 * t), 0.04 * math.cos(15 * t), 0.005), cfg.hover_thrust_n())
        af.step(cmd, t, 0.001)
        ref_motors.step(cmd, 0.001)
        rotor = ref_motors.torque_Nm()

        def torque(q, omega, t=t, rotor=rotor):
            r = rig.torque_Nm(q, omega)
            d = ref_dist.torque_Nm(t, q)
            return (rotor[0] + r[0] + d[0], rotor[1] + r[1] + d[1], rotor[2] + r[2] + d[2])

        q_before = ref_body.q
        ref_body.step(0.001, torque)
        assert af.dist_torque_Nm() == pytest.approx(ref_dist.torque_Nm(t, q_before), abs=1e-15)
        assert af.quaternion == pytest.approx(ref_body.q, abs=1e-14)
        assert af.omega_body() == pytest.approx(ref_body.omega, abs=1e-12)
    assert len(af.disturbances) == 2  # the first load expired at 0.4 s
    assert max(abs(v) for v in af.euler()) > 0.01


def test_pd_loop_holds_level_against_scenario_2_loads() -> None:
    """End-to-end signs: mixer + airframe under a plain PD hold a small error."""
    af = make()
    mixer = Mixer(CFG)
    jn = CFG.nominal_inertia
    af.disturbances.add_load(0.1, 0.0, 0.1, 0.5, 0.0)
    af.disturbances.add_load(0.2, 0.1, 0.0, 0.5, 0.0)
    for k in range(3000):
        t = k * 0.001
        eta, sigma = af.measure()
        u = tuple(jn[i] * (-100.0 * eta[i] - 20.0 * sigma[i]) for i in range(3))
        cmd, _ = mixer.mix(u, CFG.hover_thrust_n())
        af.step(cmd, t, 0.001)
    # Static error: load / (J k_p): 0.1 / (3.83e-3 * 100) = 0.26 rad roll, 0.2 / 0.367 = 0.54 rad pitch,
    # so the loop leans against the load in the right direction (positive roll, negative pitch).
    roll, pitch, _ = af.euler()
    assert 0.1 < roll < 0.5
    assert -0.8 < pitch < -0.2


def test_euler_follows_each_step() -> None:
    af = make(BARE)
    af.disturbances.add_load(0.0, 0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.01))
    before = af.euler()
    for k in range(100):
        af.step(IDLE, k * 0.001, 0.001)
    after = af.euler()
    assert before == (0.0, 0.0, 0.0)
    # yaw = 1/2 (0.01 / 8.052e-3) (0.1 s)^2 = 6.2097e-3 rad
    assert after[2] == pytest.approx(0.5 * 0.01 / 8.052e-3 * 0.01, rel=1e-9)
