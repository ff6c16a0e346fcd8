"""Attitude and gyro measurements with white noise from an injected generator.

Noise is drawn in blocks of BLOCK samples (six per tick: three attitude, three gyro),
so one tick costs a list index, and the sequence depends only on the generator's seed.

The hard plant (docs/plant.md) adds, per measurement, a latency in whole ticks (a
delay line of the true values; the noise is the current tick's draw), a constant gyro
bias, and the gyro faults of failure injection (`GyroFault`); a rig's imperfections
(docs/plant.md) add vibration at the rotor frequency, quantisation and a low-pass filter to
the gyro (`sitl.plant.imu`) and a complementary-filter attitude estimate
(`sitl.plant.estimator`). With none of them the fast path is taken, the same arithmetic as
without them.
"""

from __future__ import annotations

import math
from collections import deque
from enum import Enum

import numpy as np

from sitl.numerics.vectors import ZERO3, Vec3
from sitl.plant.config import AirframeConfig
from sitl.plant.estimator import ComplementaryFilter
from sitl.plant.imu import GyroLowPass, RotorVibration, quantise3

#: Ticks of noise drawn per call to the generator.
BLOCK = 1024
#: Extra gyro delay of GyroFault.DELAYED, ticks (20 ms at 1 kHz).
GYRO_DELAYED_TICKS = 20
#: Gyro noise multiplier of GyroFault.GARBAGE.
GYRO_GARBAGE_GAIN = 10.0
#: One measurement per control tick, s (the gyro filter's and the estimator's sample period).
SAMPLE_S = 1e-3
_PI = math.pi
_TWO_PI = 2.0 * math.pi


class GyroFault(Enum):
    """An injected gyro failure (MAV_CMD_INJECT_FAILURE, SENSOR_GYRO)."""

    #: No fault.
    OK = "ok"
    #: The gyro output holds its last value.
    STUCK = "stuck"
    #: Ten times the gyro noise (10 x SIM_GYRO_NOISE, from the same generator).
    GARBAGE = "garbage"
    #: GYRO_DELAYED_TICKS (20) ticks later than the SIM_GYRO_LAT latency.
    DELAYED = "delayed"


class DelayLine:
    """A fixed delay of whole ticks: push one value per tick, get the one pushed `ticks` ago.

    Until `ticks` values have been pushed the first value pushed is returned (the line
    starts full of it), so a delay switched on mid-flight holds the current value.
    """

    __slots__ = ("ticks", "_buf")

    def __init__(self, ticks: int) -> None:
        if ticks < 0:
            raise ValueError(f"a delay of {ticks} ticks is negative")
        self.ticks = ticks
        self._buf: deque[Vec3] = deque()

    def clear(self) -> None:
        self._buf.clear()

    def push(self, value: Vec3) -> Vec3:
        """Append this tick's value; return the value of `ticks` ticks ago."""
        buf = self._buf
        if not buf:
            buf.extend([value] * self.ticks)
        buf.append(value)
        return buf.popleft()

    def contents(self) -> list[Vec3]:
        """The values in the line, the oldest (the next one out) first; [] before the first push."""
        return list(self._buf)

    def load(self, values: list[Vec3]) -> None:
        """Replace the line's values (oldest first: exactly `ticks` of them, or [] for a line not started)."""
        if values and len(values) != self.ticks:
            raise ValueError(f"a delay of {self.ticks} ticks holds {self.ticks} values, not {len(values)}")
        self._buf.clear()
        self._buf.extend(values)


class Sensors:
    """eta (rad) + N(0, att_noise^2) and sigma (rad/s) + N(0, gyro_noise^2), per axis.

    The measured yaw is wrapped back to (-pi, pi]. With the hard plant's settings:
    eta_meas[k] = eta_true[k - SIM_ATT_LAT] + noise[k], sigma_meas[k] =
    sigma_true[k - SIM_GYRO_LAT] + bias + noise[k] (docs/plant.md).
    """

    __slots__ = (
        "_rng", "_scale", "_rows", "_block", "_i", "_plain", "_att_line", "_gyro_line", "_fault_line",
        "_bias", "_gyro_fault", "_last_sigma", "_stuck", "_att_lat", "_gyro_lat",
        "vibration", "_lpf", "_gyro_quant", "_cf",
    )

    def __init__(self, config: AirframeConfig, rng: np.random.Generator) -> None:
        a = config.att_noise_rad
        g = config.gyro_noise_rad_s
        self._scale = np.array([a, a, a, g, g, g])
        self._rng = rng
        self._rows: list[list[float]] = []
        self._block = np.empty((0, 6))
        self._i = 0
        self._att_lat = int(config.att_lat_ticks)
        self._gyro_lat = int(config.gyro_lat_ticks)
        self._att_line = DelayLine(self._att_lat) if self._att_lat > 0 else None
        self._gyro_line = DelayLine(self._gyro_lat) if self._gyro_lat > 0 else None
        self._fault_line: DelayLine | None = None
        self._bias: Vec3 = (
            float(config.gyro_bias_rad_s[0]), float(config.gyro_bias_rad_s[1]), float(config.gyro_bias_rad_s[2]),
        )
        self._gyro_fault = GyroFault.OK
        self._last_sigma: Vec3 = ZERO3
        self._stuck: Vec3 = ZERO3
        #: The rotors' vibration on the gyro (the airframe turns it with the rotor speeds), or None.
        self.vibration = RotorVibration(config.vib_gyro_rad_s) if config.vib_gyro_rad_s > 0.0 else None
        self._lpf = GyroLowPass(config.gyro_lpf_hz, 1.0 / SAMPLE_S) if config.gyro_lpf_hz > 0.0 else None
        self._gyro_quant = float(config.gyro_quant_rad_s)
        self._cf = ComplementaryFilter(config.cf_gain_per_s, SAMPLE_S) if config.cf_gain_per_s > 0.0 else None
        self._plain = True
        self._update_plain()

    def _update_plain(self) -> None:
        self._plain = (
            self._att_line is None and self._gyro_line is None and self._bias == ZERO3
            and self._gyro_fault is GyroFault.OK and self.vibration is None and self._lpf is None
            and self._gyro_quant == 0.0 and self._cf is None
        )

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw from rng from now on (the current block is discarded)."""
        self._rng = rng
        self._rows = []
        self._i = 0

    @property
    def attitude_line(self) -> DelayLine | None:
        """The attitude's latency line (SIM_ATT_LAT), or None."""
        return self._att_line

    @property
    def gyro_line(self) -> DelayLine | None:
        """The gyro's latency line (SIM_GYRO_LAT), or None."""
        return self._gyro_line

    @property
    def fault_line(self) -> DelayLine | None:
        """The delay line of an injected DELAYED gyro, or None."""
        return self._fault_line

    @property
    def stuck_sigma(self) -> Vec3:
        """The value a STUCK gyro holds (rad/s; set when STUCK is injected)."""
        return self._stuck

    @property
    def lowpass(self) -> GyroLowPass | None:
        """The gyro's low-pass filter (a rig's imperfection), or None."""
        return self._lpf

    @property
    def estimator(self) -> ComplementaryFilter | None:
        """The complementary-filter attitude estimate (a rig's imperfection), or None."""
        return self._cf

    @property
    def gyro_fault(self) -> GyroFault:
        return self._gyro_fault

    def set_gyro_fault(self, fault: GyroFault) -> None:
        """Inject (or clear, GyroFault.OK) a gyro failure from the next measurement on.

        STUCK holds the last gyro value measured; DELAYED adds GYRO_DELAYED_TICKS of
        delay, holding the current value until the delayed stream catches up.
        """
        if not isinstance(fault, GyroFault):
            raise TypeError(f"a gyro fault must be a GyroFault, got {fault!r}")
        if fault is GyroFault.STUCK and self._gyro_fault is not GyroFault.STUCK:
            self._stuck = self._last_sigma
        self._fault_line = DelayLine(GYRO_DELAYED_TICKS) if fault is GyroFault.DELAYED else None
        self._gyro_fault = fault
        self._update_plain()

    def _refill(self) -> None:
        self._block = self._rng.standard_normal((BLOCK, 6)) * self._scale
        self._rows = self._block.tolist()
        self._i = 0

    def next_draws(self) -> tuple[np.ndarray, int]:
        """This tick's six scaled noise draws, as (block, row) of an array: the draws measure()
        would add, the position advanced the same way (the compiled tick adds them itself)."""
        row = self._next_row()  # first: it may draw the next block
        return self._block, row

    def next_draws_run(self, n_ticks: int) -> tuple[np.ndarray, int, int]:
        """The draws of up to n_ticks consecutive ticks from one block, as (block, first row,
        count): count >= 1 ticks' rows, the position advanced by count (next_draws, count times)."""
        row = self._next_row()  # first: it may draw the next block
        count = min(n_ticks, len(self._rows) - row)
        self._i = row + count
        return self._block, row, count

    @property
    def last_sigma(self) -> Vec3:
        """The last gyro value measured (rad/s; what a STUCK fault holds)."""
        return self._last_sigma

    @last_sigma.setter
    def last_sigma(self, sigma: Vec3) -> None:
        self._last_sigma = (float(sigma[0]), float(sigma[1]), float(sigma[2]))

    def _next_row(self) -> int:
        """This tick's row of the noise block (a new block drawn when the last is used up)."""
        i = self._i
        if i >= len(self._rows):
            self._refill()
            i = 0
        self._i = i + 1
        return i

    def measure(self, eta_true: Vec3, sigma_true: Vec3) -> tuple[Vec3, Vec3]:
        """One tick's (eta_meas rad, sigma_meas rad/s) from the true Euler angles and body rates."""
        i = self._next_row()  # first: it may draw the next block
        n = self._rows[i]
        if not self._plain:
            return self._measure_hard(eta_true, sigma_true, n)
        yaw = eta_true[2] + n[2]
        if yaw > _PI:
            yaw -= _TWO_PI
        elif yaw <= -_PI:
            yaw += _TWO_PI
        sigma = (sigma_true[0] + n[3], sigma_true[1] + n[4], sigma_true[2] + n[5])
        self._last_sigma = sigma
        return (eta_true[0] + n[0], eta_true[1] + n[1], yaw), sigma

    def _measure_hard(self, eta_true: Vec3, sigma_true: Vec3, n: list[float]) -> tuple[Vec3, Vec3]:
        """measure() with latency, bias or a gyro fault; n is this tick's six noise draws."""
        if self._att_line is not None:
            eta_true = self._att_line.push(eta_true)
        if self._gyro_line is not None:
            sigma_true = self._gyro_line.push(sigma_true)
        if self._fault_line is not None:
            sigma_true = self._fault_line.push(sigma_true)
        yaw = eta_true[2] + n[2]
        if yaw > _PI:
            yaw -= _TWO_PI
        elif yaw <= -_PI:
            yaw += _TWO_PI
        eta = (eta_true[0] + n[0], eta_true[1] + n[1], yaw)
        fault = self._gyro_fault
        if fault is GyroFault.STUCK:
            sigma = self._stuck
        else:
            k = GYRO_GARBAGE_GAIN if fault is GyroFault.GARBAGE else 1.0
            b = self._bias
            sigma = (sigma_true[0] + b[0] + k * n[3], sigma_true[1] + b[1] + k * n[4],
                     sigma_true[2] + b[2] + k * n[5])
            vib = self.vibration
            if vib is not None:
                v = vib.gyro_rad_s()
                sigma = (sigma[0] + v[0], sigma[1] + v[1], sigma[2] + v[2])
            if self._gyro_quant > 0.0:
                sigma = quantise3(sigma, self._gyro_quant)
            self._last_sigma = sigma
        # the raw gyro (sigma) feeds the estimator; the controller reads it through the low-pass
        if self._cf is not None:
            eta = self._cf.update(eta, sigma)
        if self._lpf is not None:
            sigma = self._lpf.apply(sigma)
        return eta, sigma
