"""Sliding mode observer (paper eqs. 18-19) and disturbance rejection compensator (eq. 24).

Both are integrated with forward Euler at the control period (1 ms by default). The classes
hold the states; the arithmetic is sitl.numerics.observer_fns (shared with the batch
kernel).
Units: rates rad/s, inputs, disturbances and compensations rad/s^2.
"""

from __future__ import annotations

from sitl.numerics.observer_fns import drc_step, smo_step, theta
from sitl.numerics.vectors import Vec3

__all__ = ["DisturbanceRejectionCompensator", "SlidingModeObserver", "check_observer_exponent", "theta"]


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
        sh = self.sigma_hat
        f = self.f_hat
        self.sigma_hat, self.f_hat = smo_step(sh[0], sh[1], sh[2], f[0], f[1], f[2], u[0], u[1], u[2],
                                              sigma[0], sigma[1], sigma[2], dt, self._alpha1 * dt,
                                              self._alpha2 * dt, self._g1, self._g2)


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
        c = self.f_c
        self.f_c = drc_step(c[0], c[1], c[2], fv_hat[0], fv_hat[1], fv_hat[2], self.k_w * self.dt_s)
