"""PID baseline: a PX4-style attitude cascade (docs/controllers.md, "The built-in laws").

Angle loop: sigma_r = eta_r2 + P_angle (eta_r1 - eta), yaw error wrapped, with the
TD's rate as feed-forward. Rate loop, per axis, in rad/s^2:
u_D = P e + I_state - D d(sigma_f)/dt, e = sigma_r - sigma, where sigma_f is the
measured rate through a first-order low-pass at MC_DTERM_CUTOFF Hz (derivative on
the measurement, as PX4's rate_control). The integrator is updated after the
output, clamped to +-MC_RATE_INT_LIM, and frozen on an axis the mixer reported
saturated on the previous tick whenever integrating would grow its magnitude. The arithmetic
of one tick is sitl.numerics.law_fns.pid_law (shared with the batch kernel, which compiles it).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from sitl.control.base import ControlOutput, TdLaw
from sitl.control.td import TdGains, check_gains, read_param
from sitl.numerics.law_fns import pid_law
from sitl.numerics.vectors import NO_SATURATION, ZERO3, Vec3


def _axes(values: Mapping[str, float], pattern: str) -> Vec3:
    return (
        read_param(values, pattern.format("ROLL")),
        read_param(values, pattern.format("PITCH")),
        read_param(values, pattern.format("YAW")),
    )


@dataclass(frozen=True, slots=True)
class PidGains:
    """PID gains per axis (roll, pitch, yaw).

    angle_p (1/s), rate_p (1/s), rate_i (1/s^2), rate_d (-), int_lim (rad/s^2),
    dterm_cutoff_hz (Hz), and the TD's gains.
    """

    angle_p: Vec3
    rate_p: Vec3
    rate_i: Vec3
    rate_d: Vec3
    int_lim: float
    dterm_cutoff_hz: float
    td: TdGains

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> PidGains:
        """Gains from parameter values (MC_*, TD_*); missing names take the table's default."""
        return cls(
            angle_p=_axes(values, "MC_{}_P"),
            rate_p=_axes(values, "MC_{}RATE_P"),
            rate_i=_axes(values, "MC_{}RATE_I"),
            rate_d=_axes(values, "MC_{}RATE_D"),
            int_lim=read_param(values, "MC_RATE_INT_LIM"),
            dterm_cutoff_hz=read_param(values, "MC_DTERM_CUTOFF"),
            td=TdGains.from_params(values),
        )

    def __post_init__(self) -> None:
        check_gains(self, positive=("dterm_cutoff_hz",))
        for name in ("angle_p", "rate_p", "rate_i", "rate_d"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"PidGains.{name} needs three values (roll, pitch, yaw)")


def lowpass_alpha(cutoff_hz: float, dt_s: float) -> float:
    """Smoothing factor of a first-order low-pass y += alpha (x - y), discretised exactly:
    alpha = 1 - exp(-2 pi f_c dt)."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt_s)


class PidController(TdLaw[PidGains]):
    """The PID cascade (implements sitl.control.base.AttitudeController).

    Output: u_I = u_D (rad/s^2), xi = the TD's xi, f_c = fv_hat = sigma_hat = gain = 0.
    The first update after construction or reset() starts the derivative filter
    at the measured rate, so it gives no derivative kick.
    """

    Gains = PidGains
    __slots__ = ("_integral", "_sigma_f", "_primed", "_ap", "_rp", "_ri_dt", "_rd_over_dt", "_lim", "_alpha")

    def __init__(self, gains: PidGains, dt_s: float = 0.001) -> None:
        """gains: see PidGains; dt_s: control period (s)."""
        self._integral: Vec3 = ZERO3
        self._sigma_f: Vec3 = ZERO3
        self._primed = False
        super().__init__(gains, dt_s)

    @property
    def integral(self) -> Vec3:
        """The rate integrators (rad/s^2)."""
        return self._integral

    @property
    def sigma_filtered(self) -> Vec3:
        """The low-passed measured rates of the derivative path (rad/s)."""
        return self._sigma_f

    @property
    def primed(self) -> bool:
        """True once an update has started the derivative filter."""
        return self._primed

    def set_state(self, integral: Vec3, sigma_filtered: Vec3, primed: bool) -> None:
        """Set the integrators, the filtered rates and the primed flag (the compiled tick's hand-over)."""
        self._integral = (float(integral[0]), float(integral[1]), float(integral[2]))
        self._sigma_f = (float(sigma_filtered[0]), float(sigma_filtered[1]), float(sigma_filtered[2]))
        self._primed = bool(primed)

    def set_gains(self, gains: PidGains) -> None:
        """Use new gains from the next update on; integrators and filter state are kept."""
        super().set_gains(gains)
        dt = self.dt_s
        self._ap = gains.angle_p
        self._rp = gains.rate_p
        self._ri_dt = (gains.rate_i[0] * dt, gains.rate_i[1] * dt, gains.rate_i[2] * dt)
        self._rd_over_dt = (gains.rate_d[0] / dt, gains.rate_d[1] / dt, gains.rate_d[2] / dt)
        self._lim = gains.int_lim
        self._alpha = lowpass_alpha(gains.dterm_cutoff_hz, dt)

    def reset(self) -> None:
        """Zero the TD, the integrators and the derivative filter."""
        super().reset()
        self._integral = ZERO3
        self._sigma_f = ZERO3
        self._primed = False

    def update(
        self,
        eta_ref: Vec3,
        eta: Vec3,
        sigma: Vec3,
        td_due: bool,
        saturated: tuple[bool, bool, bool] = NO_SATURATION,
    ) -> ControlOutput:
        """One control tick; see AttitudeController.update."""
        r1, r2, xi = self._td.tick(eta_ref, td_due, self.dt_s)
        ap = self._ap
        rp = self._rp
        ri = self._ri_dt
        rd = self._rd_over_dt
        i = self._integral
        f = self._sigma_f
        sr, u_d, self._integral, self._sigma_f = pid_law(
            r1[0], r1[1], r1[2], r2[0], r2[1], r2[2], eta[0], eta[1], eta[2], sigma[0], sigma[1], sigma[2],
            i[0], i[1], i[2], f[0], f[1], f[2], self._primed, saturated[0], saturated[1], saturated[2],
            ap[0], ap[1], ap[2], rp[0], rp[1], rp[2], ri[0], ri[1], ri[2], rd[0], rd[1], rd[2],
            self._lim, self._alpha)
        self._primed = True
        return ControlOutput(r1, r2, xi, sr, u_d, u_d, ZERO3, ZERO3, ZERO3, ZERO3)
