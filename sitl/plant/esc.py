"""The ESC between the mixer and the rotors: command delay, command quantisation, and a
rotor lag with a slew-rate limit and separate spin-up and spin-down time constants
(docs/plant.md, "A rig's imperfections"). Pure arithmetic on plain floats, SI units, no clock.

At their defaults (no delay, continuous commands, no slew limit, spin-down as spin-up) the
airframe builds none of these and the rotors follow the plain lag of `sitl.plant.motors`.
"""

from __future__ import annotations

import math
from collections import deque

from sitl.numerics.rig_fns import esc_level, rig_lag
from sitl.plant.config import AirframeConfig, Rotor4

__all__ = ["CommandDelay", "RotorLag", "quantise_command"]


class CommandDelay:
    """A delay of whole ticks on the four rotor speed commands (ESC protocol plus compute).

    push(c[k]) returns c[k - ticks]; before `ticks` commands have been pushed it returns
    `initial` (idle: the rotors sit at SIM_OMEGA_MIN when the airframe is rebuilt).
    """

    __slots__ = ("ticks", "initial", "_buf")

    def __init__(self, ticks: int, initial_rad_s: float) -> None:
        if ticks < 1:
            raise ValueError(f"a command delay of {ticks} ticks is not >= 1")
        self.ticks = int(ticks)
        self.initial: Rotor4 = (initial_rad_s,) * 4
        self._buf: deque[Rotor4] = deque()
        self.reset()

    def reset(self) -> None:
        """Fill the line with idle commands."""
        self._buf.clear()
        self._buf.extend([self.initial] * self.ticks)

    def push(self, omega_cmd_rad_s: Rotor4) -> Rotor4:
        """Append this tick's commands; return those of `ticks` ticks ago."""
        buf = self._buf
        buf.append(omega_cmd_rad_s)
        return buf.popleft()

    def contents(self) -> list[Rotor4]:
        """The commands in the line, the oldest (the next one out) first."""
        return list(self._buf)

    def load(self, commands: list[Rotor4]) -> None:
        """Replace the line's commands (oldest first; exactly `ticks` of them)."""
        if len(commands) != self.ticks:
            raise ValueError(f"a delay of {self.ticks} ticks holds {self.ticks} commands, not {len(commands)}")
        self._buf.clear()
        self._buf.extend(commands)


def quantise_command(omega_cmd_rad_s: Rotor4, lo_rad_s: float, hi_rad_s: float, steps: int) -> Rotor4:
    """Each command clipped to [lo, hi] and rounded to one of `steps` + 1 levels (rad/s).

    w_q = lo + round((w - lo) / q) q with q = (hi - lo) / steps (a DShot ESC has 2000 steps).
    """
    q = (hi_rad_s - lo_rad_s) / steps
    c1, c2, c3, c4 = omega_cmd_rad_s
    return (esc_level(c1, lo_rad_s, hi_rad_s, q), esc_level(c2, lo_rad_s, hi_rad_s, q),
            esc_level(c3, lo_rad_s, hi_rad_s, q), esc_level(c4, lo_rad_s, hi_rad_s, q))


def lag_alpha(tau_s: float, dt_s: float) -> float:
    """The exact first-order step factor 1 - exp(-dt/tau) (1 with no lag)."""
    return 1.0 - math.exp(-dt_s / tau_s) if tau_s > 0.0 else 1.0


class RotorLag:
    """The rotor speed's response to its command, replacing the plain lag when the rig needs it.

    Per rotor, with d = w_cmd - w:  w += clip(d (1 - exp(-dt / tau)), -S dt, S dt), where
    tau = tau_up when d > 0 (spin-up) and tau_dn otherwise (spin-down), and S the slew-rate
    limit in rad/s^2 (0: none).
    """

    __slots__ = ("tau_up_s", "tau_dn_s", "slew_rad_s2", "_dt", "_a_up", "_a_dn", "_max_step")

    def __init__(self, tau_up_s: float, tau_dn_s: float, slew_rad_s2: float) -> None:
        if tau_up_s < 0.0 or tau_dn_s < 0.0 or slew_rad_s2 < 0.0:
            raise ValueError("rotor time constants and the slew limit must be >= 0")
        self.tau_up_s = tau_up_s
        self.tau_dn_s = tau_dn_s
        self.slew_rad_s2 = slew_rad_s2
        self._dt = -1.0
        self._a_up = self._a_dn = 1.0
        self._max_step = math.inf

    @classmethod
    def from_config(cls, config: AirframeConfig) -> RotorLag | None:
        """The lag this configuration needs, or None when the plain lag is the same model."""
        tau_dn = config.motor_tau_dn_s if config.motor_tau_dn_s > 0.0 else config.motor_tau_s
        if tau_dn == config.motor_tau_s and config.motor_slew_rad_s2 == 0.0:
            return None
        return cls(config.motor_tau_s, tau_dn, config.motor_slew_rad_s2)

    def step(self, omega_rad_s: Rotor4, target_rad_s: Rotor4, dt_s: float) -> Rotor4:
        """The rotor speeds after dt_s (s) towards target_rad_s from omega_rad_s (rad/s)."""
        if dt_s != self._dt:
            self._dt = dt_s
            self._a_up = lag_alpha(self.tau_up_s, dt_s)
            self._a_dn = lag_alpha(self.tau_dn_s, dt_s)
            self._max_step = self.slew_rad_s2 * dt_s if self.slew_rad_s2 > 0.0 else math.inf
        up = self._a_up
        dn = self._a_dn
        m = self._max_step
        w1, w2, w3, w4 = omega_rad_s
        c1, c2, c3, c4 = target_rad_s
        return (rig_lag(w1, c1, up, dn, m), rig_lag(w2, c2, up, dn, m), rig_lag(w3, c3, up, dn, m),
                rig_lag(w4, c4, up, dn, m))
