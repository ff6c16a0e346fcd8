"""RDCDRC: robust dual-channel disturbance rejection control (paper section 4, eqs. 12-32).

One update, in the order docs/architecture.md, "The one tick" makes a contract:
TD step if due -> outer loop (eq. 32) -> inner loop (eq. 28) with fv_hat and f_c
from the previous tick -> u_D = u_I - f_c (eq. 29) -> SMO update with this tick's
u_I and sigma (eqs. 18-19) -> DRC integral update with the new fv_hat (eq. 24).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from protocol.mapping import wrap_pi
from sitl.control.base import ControlOutput, TdLaw
from sitl.control.observer import DisturbanceRejectionCompensator, SlidingModeObserver, check_observer_exponent
from sitl.control.td import TdGains, check_gains, read_param, sign
from sitl.numerics.vectors import NO_SATURATION, Vec3

_PI = math.pi


def sat(x: float, delta: float) -> float:
    """The paper's boundary-layer saturation: sign(x) if |x| >= delta, else x / delta."""
    if abs(x) >= delta:
        return sign(x)
    return x / delta


@dataclass(frozen=True, slots=True)
class RdcdrcGains:
    """RDCDRC gains. k1 (1/s), k2 (1/s), k3 (rad/s^2), delta (rad/s), k_w (rad/s),
    zeta (rad/s), d (-), and the TD's gains."""

    k1: float
    k2: float
    k3: float
    delta: float
    k_w: float
    zeta: float
    d: float
    td: TdGains

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> RdcdrcGains:
        """Gains from parameter values (RD_*, TD_*); missing names take the table's default."""
        return cls(
            k1=read_param(values, "RD_K1"),
            k2=read_param(values, "RD_K2"),
            k3=read_param(values, "RD_K3"),
            delta=read_param(values, "RD_DELTA"),
            k_w=read_param(values, "RD_KW"),
            zeta=read_param(values, "RD_ZETA"),
            d=read_param(values, "RD_D"),
            td=TdGains.from_params(values),
        )

    def __post_init__(self) -> None:
        check_gains(self, positive=("k1", "k2", "k3", "delta", "k_w", "zeta"))
        check_observer_exponent(self.d)


class RdcdrcController(TdLaw[RdcdrcGains]):
    """The RDCDRC attitude law (implements sitl.control.base.AttitudeController).

    Stepped every dt_s seconds (1 ms); the TD steps on the ticks the caller marks
    td_due (every gains.td.h seconds). Returns u_D in rad/s^2 per axis.
    """

    Gains = RdcdrcGains
    __slots__ = ("_smo", "_drc", "_k1", "_k2", "_k3", "_delta", "_inv_delta")

    def __init__(self, gains: RdcdrcGains, dt_s: float = 0.001) -> None:
        """gains: see RdcdrcGains; dt_s: control period (s)."""
        self._smo = SlidingModeObserver(gains.zeta, gains.d, dt_s)
        self._drc = DisturbanceRejectionCompensator(gains.k_w, dt_s)
        super().__init__(gains, dt_s)

    @property
    def observer(self) -> SlidingModeObserver:
        return self._smo

    @property
    def drc(self) -> DisturbanceRejectionCompensator:
        return self._drc

    def set_gains(self, gains: RdcdrcGains) -> None:
        """Use new gains from the next update on; every state is kept."""
        super().set_gains(gains)
        self._k1 = gains.k1
        self._k2 = gains.k2
        self._k3 = gains.k3
        self._delta = gains.delta
        self._inv_delta = 1.0 / gains.delta
        self._smo.set_gains(gains.zeta, gains.d)
        self._drc.set_gains(gains.k_w)

    def reset(self) -> None:
        """Zero the TD, the observer and the DRC integral."""
        super().reset()
        self._smo.reset()
        self._drc.reset()

    def update(
        self,
        eta_ref: Vec3,
        eta: Vec3,
        sigma: Vec3,
        td_due: bool,
        saturated: tuple[bool, bool, bool] = NO_SATURATION,
    ) -> ControlOutput:
        """One control tick; see AttitudeController.update. `saturated` is not used."""
        r1, r2, xi = self._td.tick(eta_ref, td_due, self.dt_s)
        smo = self._smo
        fv = smo.f_hat  # previous tick's estimate: used by this tick's law
        sh = smo.sigma_hat
        fc = self._drc.f_c
        k1 = self._k1
        k2 = self._k2
        k3 = self._k3
        delta = self._delta
        inv_delta = self._inv_delta
        r20, r21, r22 = r2
        s0, s1, s2 = sigma

        # Outer loop (eq. 32): e_eta = eta - eta_r1 (yaw wrapped), sigma_r = u_O.
        e2 = eta[2] - r1[2]
        if not -_PI < e2 <= _PI:
            e2 = wrap_pi(e2)
        sr0 = r20 - k1 * (eta[0] - r1[0])
        sr1 = r21 - k1 * (eta[1] - r1[1])
        sr2 = r22 - k1 * e2

        # Inner loop (eq. 28) with a = |fv_hat| and sat(e_sigma, delta).
        es = s0 - sr0
        sg = 1.0 if es > 0.0 else (-1.0 if es < 0.0 else 0.0)
        a0 = abs(fv[0])
        u0 = xi[0] - k1 * (s0 - r20) - k2 * es - k3 * sg - a0 * (sg if abs(es) >= delta else es * inv_delta)
        es = s1 - sr1
        sg = 1.0 if es > 0.0 else (-1.0 if es < 0.0 else 0.0)
        a1 = abs(fv[1])
        u1 = xi[1] - k1 * (s1 - r21) - k2 * es - k3 * sg - a1 * (sg if abs(es) >= delta else es * inv_delta)
        es = s2 - sr2
        sg = 1.0 if es > 0.0 else (-1.0 if es < 0.0 else 0.0)
        a2 = abs(fv[2])
        u2 = xi[2] - k1 * (s2 - r22) - k2 * es - k3 * sg - a2 * (sg if abs(es) >= delta else es * inv_delta)
        u_i = (u0, u1, u2)

        # Output (eq. 29), then the observer and the DRC for the next tick.
        u_d = (u0 - fc[0], u1 - fc[1], u2 - fc[2])
        smo.update(u_i, sigma)
        self._drc.update(smo.f_hat)
        return ControlOutput(r1, r2, xi, (sr0, sr1, sr2), u_i, u_d, fc, fv, sh, (a0, a1, a2))
