"""RDCDRC: robust dual-channel disturbance rejection control (paper section 4, eqs. 12-32).

One update, in the order docs/architecture.md, "The one tick" makes a contract:
TD step if due -> outer loop (eq. 32) -> inner loop (eq. 28) with fv_hat and f_c
from the previous tick -> u_D = u_I - f_c (eq. 29) -> SMO update with this tick's
u_I and sigma (eqs. 18-19) -> DRC integral update with the new fv_hat (eq. 24).
The arithmetic of one tick is sitl.numerics.law_fns.rdcdrc_law (shared with the
batch kernel); the class holds the gains and the states.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from sitl.control.base import ControlOutput, TdLaw
from sitl.control.observer import DisturbanceRejectionCompensator, SlidingModeObserver, check_observer_exponent
from sitl.control.td import TdGains, check_gains, read_param, sign
from sitl.numerics.law_fns import rdcdrc_law
from sitl.numerics.vectors import NO_SATURATION, Vec3


def sat(x: float, delta: float) -> float:
    """The paper's boundary-layer saturation: sign(x) if |x| >= delta, else x / delta."""
    if abs(x) >= delta:
        return sign(x)
    return x / delta


@dataclass(frozen=True, slots=True)
class RdcdrcGains:
    """RDCDRC gains. k1 (1/s), k2 (1/s), k3 (rad/s^2), delta (rad/s), k_w (rad/s),
    zeta (rad/s), d (-), the TD's gains, and ka (-): the variable gain is a = ka |fv_hat|
    (1 the paper's law, 0 the term off: docs/controllers.md)."""

    k1: float
    k2: float
    k3: float
    delta: float
    k_w: float
    zeta: float
    d: float
    td: TdGains
    ka: float = 1.0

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
            ka=read_param(values, "RD_KA"),
            td=TdGains.from_params(values),
        )

    def __post_init__(self) -> None:
        check_gains(self, positive=("k1", "k2", "delta", "k_w", "zeta"))
        check_observer_exponent(self.d)


class RdcdrcController(TdLaw[RdcdrcGains]):
    """The RDCDRC attitude law (implements sitl.control.base.AttitudeController).

    Stepped every dt_s seconds (1 ms); the TD steps on the ticks the caller marks
    td_due (every gains.td.h seconds). Returns u_D in rad/s^2 per axis.
    """

    Gains = RdcdrcGains
    __slots__ = ("_smo", "_drc", "_k1", "_k2", "_k3", "_delta", "_inv_delta", "_ka")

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
        self._ka = gains.ka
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
        dt = self.dt_s
        a1_dt, a2_dt = smo.alpha1 * dt, smo.alpha2 * dt
        g1, g2 = smo.exponents
        sr, u_i, u_d, smo.sigma_hat, smo.f_hat, self._drc.f_c = rdcdrc_law(
            r1[0], r1[1], r1[2], r2[0], r2[1], r2[2], xi[0], xi[1], xi[2], eta[0], eta[1], eta[2],
            sigma[0], sigma[1], sigma[2], sh[0], sh[1], sh[2], fv[0], fv[1], fv[2], fc[0], fc[1], fc[2],
            self._k1, self._k2, self._k3, self._delta, self._inv_delta, dt, a1_dt, a2_dt, g1, g2,
            self._drc.k_w * dt, self._ka)
        ka = self._ka
        return ControlOutput(r1, r2, xi, sr, u_i, u_d, fc, fv, sh, (ka * abs(fv[0]), ka * abs(fv[1]), ka * abs(fv[2])))
