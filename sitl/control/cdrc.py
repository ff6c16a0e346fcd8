"""CDRC baseline: composite disturbance rejection control (docs/controllers.md, "The built-in laws").

The same TD and outer loop as RDCDRC; a linear inner loop; the SMO, fed the full
u_D, estimates the whole lumped disturbance, which is subtracted directly:
u_D = u_lin - f_hat. No DRC integral, no switching terms. The arithmetic of one tick is
sitl.numerics.law_fns.cdrc_law (shared with the batch kernel, which compiles it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from sitl.control.base import ControlOutput, TdLaw
from sitl.control.observer import SlidingModeObserver, check_observer_exponent
from sitl.control.td import TdGains, check_gains, read_param
from sitl.numerics.law_fns import cdrc_law
from sitl.numerics.vectors import NO_SATURATION, ZERO3, Vec3


@dataclass(frozen=True, slots=True)
class CdrcGains:
    """CDRC gains: k1 (1/s), k2 (1/s), zeta (rad/s), d (-), and the TD's gains."""

    k1: float
    k2: float
    zeta: float
    d: float
    td: TdGains

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> CdrcGains:
        """Gains from parameter values (CDRC_*, TD_*); missing names take the table's default."""
        return cls(
            k1=read_param(values, "CDRC_K1"),
            k2=read_param(values, "CDRC_K2"),
            zeta=read_param(values, "CDRC_ZETA"),
            d=read_param(values, "CDRC_D"),
            td=TdGains.from_params(values),
        )

    def __post_init__(self) -> None:
        check_gains(self, positive=("k1", "k2", "zeta"))
        check_observer_exponent(self.d)


class CdrcController(TdLaw[CdrcGains]):
    """The CDRC attitude law (implements sitl.control.base.AttitudeController).

    Output: u_I = u_lin (the linear law before compensation), fv_hat = the
    observer's estimate of the whole disturbance used this tick, f_c = gain = 0.
    """

    Gains = CdrcGains
    __slots__ = ("_smo", "_k1", "_k2")

    def __init__(self, gains: CdrcGains, dt_s: float = 0.001) -> None:
        """gains: see CdrcGains; dt_s: control period (s)."""
        self._smo = SlidingModeObserver(gains.zeta, gains.d, dt_s)
        super().__init__(gains, dt_s)

    @property
    def observer(self) -> SlidingModeObserver:
        return self._smo

    def set_gains(self, gains: CdrcGains) -> None:
        """Use new gains from the next update on; every state is kept."""
        super().set_gains(gains)
        self._k1 = gains.k1
        self._k2 = gains.k2
        self._smo.set_gains(gains.zeta, gains.d)

    def reset(self) -> None:
        """Zero the TD and the observer."""
        super().reset()
        self._smo.reset()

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
        fh = smo.f_hat  # previous tick's estimate
        sh = smo.sigma_hat
        dt = self.dt_s
        g1, g2 = smo.exponents
        sr, u_lin, u_d, smo.sigma_hat, smo.f_hat = cdrc_law(
            r1[0], r1[1], r1[2], r2[0], r2[1], r2[2], xi[0], xi[1], xi[2], eta[0], eta[1], eta[2],
            sigma[0], sigma[1], sigma[2], sh[0], sh[1], sh[2], fh[0], fh[1], fh[2], self._k1, self._k2, dt,
            smo.alpha1 * dt, smo.alpha2 * dt, g1, g2)
        return ControlOutput(r1, r2, xi, sr, u_lin, u_d, ZERO3, fh, sh, ZERO3)
