"""Attitude and gyro measurements with white noise from an injected generator.

Noise is drawn in blocks of BLOCK samples (six per tick: three attitude, three gyro),
so one tick costs a list index, and the sequence depends only on the generator's seed.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.plant.config import AirframeConfig
from sitl.vectors import Vec3

#: Ticks of noise drawn per call to the generator.
BLOCK = 1024
_PI = math.pi
_TWO_PI = 2.0 * math.pi


class Sensors:
    """eta (rad) + N(0, att_noise^2) and sigma (rad/s) + N(0, gyro_noise^2), per axis.

    The measured yaw is wrapped back to (-pi, pi].
    """

    __slots__ = ("_rng", "_scale", "_rows", "_i")

    def __init__(self, config: AirframeConfig, rng: np.random.Generator) -> None:
        a = config.att_noise_rad
        g = config.gyro_noise_rad_s
        self._scale = np.array([a, a, a, g, g, g])
        self._rng = rng
        self._rows: list[list[float]] = []
        self._i = 0

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw from rng from now on (the current block is discarded)."""
        self._rng = rng
        self._rows = []
        self._i = 0

    def _refill(self) -> list[list[float]]:
        self._rows = (self._rng.standard_normal((BLOCK, 6)) * self._scale).tolist()
        self._i = 0
        return self._rows

    def measure(self, eta_true: Vec3, sigma_true: Vec3) -> tuple[Vec3, Vec3]:
        """One tick's (eta_meas rad, sigma_meas rad/s) from the true Euler angles and body rates."""
        i = self._i
        rows = self._rows
        if i >= len(rows):
            rows = self._refill()
            i = 0
        n = rows[i]
        self._i = i + 1
        yaw = eta_true[2] + n[2]
        if yaw > _PI:
            yaw -= _TWO_PI
        elif yaw <= -_PI:
            yaw += _TWO_PI
        return (
            (eta_true[0] + n[0], eta_true[1] + n[1], yaw),
            (sigma_true[0] + n[3], sigma_true[1] + n[4], sigma_true[2] + n[5]),
        )
