"""RK4 rigid body on a spherical joint: conservation laws and a constant torque."""

from __future__ import annotations

import math

import pytest

from protocol.mapping import euler_to_quat
from sitl.plant.config import AirframeConfig
from sitl.plant.rigid_body import RigidBody

J_TRUE = AirframeConfig().true_inertia  # (4.213e-3, 4.037e-3, 8.052e-3) kg m^2


def no_torque(q, omega):
    return (0.0, 0.0, 0.0)


@pytest.mark.parametrize("omega0", [(1.0, 2.0, 3.0), (3.0, 0.1, 0.1), (0.1, 3.0, 0.2)])
def test_torque_free_asymmetric_body_conserves_energy_and_momentum(omega0) -> None:
    # Jx is the intermediate axis: (3, 0.1, 0.1) tumbles, a hard case for an integrator.
    body = RigidBody(J_TRUE)
    body.reset(euler_to_quat(0.3, -0.2, 1.0), omega0)
    e0 = body.kinetic_energy_J()
    h0 = body.angular_momentum_world()
    for _ in range(10_000):  # 10 s at 1 ms
        body.step(0.001, no_torque)
    # E = 1/2 (Jx p^2 + Jy q^2 + Jz r^2) and R J omega are invariants of the exact flow.
    assert abs(body.kinetic_energy_J() - e0) <= 1e-9 * e0
    h = body.angular_momentum_world()
    assert math.dist(h, h0) <= 1e-9 * math.hypot(*h0)
    assert math.hypot(*body.q) == pytest.approx(1.0, abs=1e-15)
    # The body really moved: the rates changed direction.
    assert math.dist(body.omega, omega0) > 0.1


def test_constant_roll_torque_from_rest() -> None:
    body = RigidBody(J_TRUE)
    tau = 0.01  # N m about x

    def torque(q, omega):
        return (tau, 0.0, 0.0)

    for _ in range(1000):
        body.step(0.001, torque)
    # omega_x = tau / Jx_true t = 0.01 / 4.213e-3 * 1 s = 2.373605 rad/s (gyroscopic terms 0)
    assert body.omega[0] == pytest.approx(0.01 / 4.213e-3, rel=1e-12)
    assert body.omega[0] == pytest.approx(2.373605, abs=1e-6)
    assert body.omega[1] == 0.0 and body.omega[2] == 0.0
    # roll = 1/2 (tau / J) t^2 = 1.186803 rad
    roll, pitch, yaw = body.euler()
    assert roll == pytest.approx(0.5 * 0.01 / 4.213e-3, rel=1e-9)
    assert pitch == 0.0 and yaw == 0.0


def test_torque_fn_is_evaluated_at_each_stage() -> None:
    """A torque depending on omega (linear damping) matches the exact exponential decay."""
    body = RigidBody(J_TRUE)
    body.reset((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 2.0))
    b = 0.01  # N m s: r' = -b r / Jz, time constant Jz / b = 0.8052 s
    calls = []

    def damping(q, omega):
        calls.append(1)
        return (0.0, 0.0, -b * omega[2])

    for _ in range(1000):
        body.step(0.001, damping)
    assert len(calls) == 4000
    # r(1 s) = 2 exp(-1 / 0.8052) = 0.577712...; RK4 error ~ (dt/T)^4 per unit time
    assert body.omega[2] == pytest.approx(2.0 * math.exp(-b / 8.052e-3), rel=1e-12)


def test_quaternion_kinematics_sign() -> None:
    """Positive body rates give positive Euler rates at level (body-to-world quaternion)."""
    for axis in range(3):
        body = RigidBody(J_TRUE)
        omega = [0.0, 0.0, 0.0]
        omega[axis] = 0.1
        body.reset((1.0, 0.0, 0.0, 0.0), tuple(omega))
        body.step(0.001, no_torque)
        angles = body.euler()
        assert angles[axis] == pytest.approx(1e-4, rel=1e-6)
