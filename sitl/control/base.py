"""What an attitude law is: its interface, its output record, and the shared skeleton of
the laws built on the tracking differentiator (docs/controllers.md).

Vectors are tuples of three floats (roll, pitch, yaw axes): the 1 kHz path stays in
plain Python floats, which is several times faster than NumPy for 3-vectors.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from sitl.control.td import TdGains, TrackingDifferentiator
from sitl.numerics.vectors import NO_SATURATION, ZERO3, Vec3

__all__ = ["NO_SATURATION", "ZERO3", "AttitudeController", "ControlOutput", "TdLaw", "TdLawGains", "Vec3"]


@dataclass(slots=True)
class ControlOutput:
    """One tick's controller output and internal signals, as logged on /fc/control.

    Units: eta_r1 rad, eta_r2 rad/s, xi rad/s^2, sigma_r rad/s, u_I, u_D, f_c, fv_hat
    and gain rad/s^2 (angular accelerations), sigma_hat rad/s. Values a law does not
    have are zeros. fv_hat, f_c and gain are those USED by this tick's law (the
    observer/DRC states from the previous tick), so every record is self-consistent.
    """

    eta_r1: Vec3
    eta_r2: Vec3
    xi: Vec3
    sigma_r: Vec3
    u_I: Vec3
    u_D: Vec3
    f_c: Vec3
    fv_hat: Vec3
    sigma_hat: Vec3
    gain: Vec3


class AttitudeController(Protocol):
    """A control law stepped once per control period by its runner.

    Built by sitl.control.factory from the parameter values (from_params), given new
    values live (set_params: gains change, states are kept), zeroed at every arm and
    reset (reset), and stepped once per tick (update).
    """

    @classmethod
    def from_params(cls, values: Mapping[str, float], dt_s: float = 0.001) -> AttitudeController:
        """A new, zeroed controller with gains from parameter values (a name missing
        from values takes the table's default), stepped every dt_s seconds."""
        ...

    def set_params(self, values: Mapping[str, float]) -> None:
        """Take new gains from parameter values from the next update on; keep every state."""
        ...

    def reset(self) -> None:
        """Zero every internal state (TD, observer, integrators, filters)."""
        ...

    def update(
        self,
        eta_ref: Vec3,
        eta: Vec3,
        sigma: Vec3,
        td_due: bool,
        saturated: tuple[bool, bool, bool] = NO_SATURATION,
    ) -> ControlOutput:
        """One control tick.

        eta_ref: the latest received reference (rad, sample-and-hold); eta: measured
        Euler angles (rad); sigma: measured body rates (rad/s); td_due: True on the
        ticks where the tracking differentiator steps (every h = 5 ms); saturated:
        per axis, whether the mixer clipped on the previous tick (for anti-windup).
        Returns u_D (rad/s^2); the caller turns it into torque with the nominal inertia.
        """
        ...


class TdLawGains(Protocol):
    """What TdLaw needs of a gains class: the TD's gains, and a constructor from parameters."""

    @property
    def td(self) -> TdGains: ...

    @classmethod
    def from_params(cls, values: Mapping[str, float]) -> Any: ...


G = TypeVar("G", bound=TdLawGains)


class TdLaw(Generic[G]):
    """The skeleton every law built on the TD shares: the period, the gains, the TD, and
    the AttitudeController construction and live-gain methods, all from one `Gains`
    class (a frozen dataclass with a `td: TdGains` field and `from_params(values)`).

    A subclass sets `Gains`, creates its own states before calling
    `super().__init__`, extends `set_gains` and `reset` (calling super), and
    implements `update`, starting with `self._td.tick(eta_ref, td_due, self.dt_s)`.
    """

    Gains: ClassVar[Any]  # the gains class: a frozen dataclass with td: TdGains and from_params(values)
    __slots__ = ("dt_s", "_gains", "_td")

    def __init__(self, gains: G, dt_s: float = 0.001) -> None:
        """gains: an instance of `Gains`; dt_s: control period (s)."""
        self.dt_s = dt_s
        self._td = gains.td.make()
        self.set_gains(gains)

    @classmethod
    def from_params(cls, values: Mapping[str, float], dt_s: float = 0.001) -> TdLaw[G]:
        """A new, zeroed controller with gains from parameter values (see AttitudeController)."""
        return cls(cls.Gains.from_params(values), dt_s)

    @property
    def gains(self) -> G:
        return self._gains

    @property
    def td(self) -> TrackingDifferentiator:
        return self._td

    def set_params(self, values: Mapping[str, float]) -> None:
        """New gains from parameter values from the next update on; every state is kept."""
        self.set_gains(self.Gains.from_params(values))

    def set_gains(self, gains: G) -> None:
        """Use new gains from the next update on; every state is kept."""
        self._gains = gains
        gains.td.apply(self._td)

    def reset(self) -> None:
        """Zero the TD (a subclass zeroes its own states too)."""
        self._td.reset()
