"""Sliding mode observer (paper eqs. 18-19) and disturbance rejection compensator (eq. 24).

Both are integrated with forward Euler at the control period (1 ms by default).
Units: rates rad/s, inputs, disturbances and compensations rad/s^2.
"""

from __future__ import annotations

import math

from sitl.numerics.vectors import Vec3

_copysign = math.copysign


def theta(x: float, gamma: float) -> float:
    """Theta(x, gamma) = |x|^gamma sign(x), with Theta(0, gamma) = 0 for every gamma >= 0."""
    if x == 0.0:
        return 0.0
    return _copysign(abs(x) ** gamma, x)


def check_observer_exponent(d: float) -> None:
    """Raise ValueError unless -1 <= d <= 0 (the paper's range for the SMO's d)."""
    if not -1.0 <= d <= 0.0:
        raise ValueError(f"observer exponent parameter d = {d!r} must be in [-1, 0]")


class SlidingModeObserver:
    """Three-axis SMO for sigma_dot = u + f (eqs. 18-19).

    d(sigma_hat)/dt = u + f_hat + alpha1 Theta(sigma - sigma_hat, 1/(1-d))
    d(f_hat)/dt     = alpha2 Theta(sigma - sigma_hat, (1+d)/(1-d))
    with alpha1 = 2 zeta, alpha2 = zeta^2 (zeta in rad/s, -1 <= d <= 0).

    u is the observer's input (rad/s^2): RDCDRC feeds u_I, so f_hat estimates the
    virtual disturbance; CDRC feeds u_D, so f_hat estimates the whole lumped one.
    """

    __slots__ = ("dt_s", "zeta", "d", "_alpha1", "_alpha2", "_g1", "_g2", "sigma_hat", "f_hat")

    def __init__(self, zeta: float, d: float, dt_s: float = 0.001) -> None:
        """zeta: bandwidth (rad/s, > 0); d: exponent parameter in [-1, 0]; dt_s: Euler step (s)."""
        self.dt_s = dt_s
        self.set_gains(zeta, d)
        self.sigma_hat: Vec3 = (0.0, 0.0, 0.0)
        self.f_hat: Vec3 = (0.0, 0.0, 0.0)

    def set_gains(self, zeta: float, d: float) -> None:
        """Change zeta and d without touching the estimates."""
        self.zeta = zeta
        self.d = d
        self._alpha1 = 2.0 * zeta
        self._alpha2 = zeta * zeta
        self._g1 = 1.0 / (1.0 - d)
        self._g2 = (1.0 + d) / (1.0 - d)

    @property
    def alpha1(self) -> float:
        """2 zeta (rad/s)."""
        return self._alpha1

    @property
    def alpha2(self) -> float:
        """zeta^2 (rad^2/s^2)."""
        return self._alpha2

    @property
    def exponents(self) -> tuple[float, float]:
        """(1/(1-d), (1+d)/(1-d)), the Theta exponents of eqs. 18 and 19."""
        return self._g1, self._g2

    def reset(self) -> None:
        """Zero sigma_hat and f_hat."""
        self.sigma_hat = (0.0, 0.0, 0.0)
        self.f_hat = (0.0, 0.0, 0.0)

    def update(self, u: Vec3, sigma: Vec3) -> None:
        """One forward-Euler step with input u (rad/s^2) and measured rates sigma (rad/s)."""
        dt = self.dt_s
        a1 = self._alpha1 * dt
        a2 = self._alpha2 * dt
        g1 = self._g1
        g2 = self._g2
        sh0, sh1, sh2 = self.sigma_hat
        f0, f1, f2 = self.f_hat
        e0 = sigma[0] - sh0
        e1 = sigma[1] - sh1
        e2 = sigma[2] - sh2
        # Theta(e, g) = |e|^g sign(e); zero at e == 0 (also when g2 == 0, d == -1).
        if e0 != 0.0:
            m = abs(e0)
            s_hat0 = sh0 + dt * (u[0] + f0) + a1 * _copysign(m**g1, e0)
            f0 += a2 * _copysign(m**g2, e0)
        else:
            s_hat0 = sh0 + dt * (u[0] + f0)
        if e1 != 0.0:
            m = abs(e1)
            s_hat1 = sh1 + dt * (u[1] + f1) + a1 * _copysign(m**g1, e1)
            f1 += a2 * _copysign(m**g2, e1)
        else:
            s_hat1 = sh1 + dt * (u[1] + f1)
        if e2 != 0.0:
            m = abs(e2)
            s_hat2 = sh2 + dt * (u[2] + f2) + a1 * _copysign(m**g1, e2)
            f2 += a2 * _copysign(m**g2, e2)
        else:
            s_hat2 = sh2 + dt * (u[2] + f2)
        self.sigma_hat = (s_hat0, s_hat1, s_hat2)
        self.f_hat = (f0, f1, f2)


class DisturbanceRejectionCompensator:
    """DRC (eq. 24): f_c = k_w * integral of fv_hat dt, forward Euler.

    The state kept is f_c itself, integrated as f_c += dt * k_w * fv_hat: for a
    constant k_w this is exactly k_w times the Euler integral, and a live change of
    k_w changes the rate of f_c, not f_c itself (no jump in the output).
    Closed around the SMO it is the low-pass filter of eq. 26 with cut-off k_w.
    """

    __slots__ = ("dt_s", "k_w", "f_c")

    def __init__(self, k_w: float, dt_s: float = 0.001) -> None:
        """k_w: gain (rad/s, the LPF cut-off); dt_s: Euler step (s)."""
        self.dt_s = dt_s
        self.k_w = k_w
        self.f_c: Vec3 = (0.0, 0.0, 0.0)

    def set_gains(self, k_w: float) -> None:
        """Change k_w without touching f_c."""
        self.k_w = k_w

    def reset(self) -> None:
        """Zero f_c (and so the integral)."""
        self.f_c = (0.0, 0.0, 0.0)

    def update(self, fv_hat: Vec3) -> None:
        """One Euler step with the virtual-disturbance estimate fv_hat (rad/s^2)."""
        g = self.k_w * self.dt_s
        c0, c1, c2 = self.f_c
        self.f_c = (c0 + g * fv_hat[0], c1 + g * fv_hat[1], c2 + g * fv_hat[2])
