"""Measurement guard: keeps non-finite sensor values out of the control laws."""

from __future__ import annotations

import math

from sitl.numerics.vectors import Vec3

_isfinite = math.isfinite


class MeasurementGuard:
    """Holds each non-finite component of eta (rad) and sigma (rad/s) at its last good value.

    A component that has never been finite reads 0.0. rejected_count counts the
    measurements (filter() calls) in which at least one component was replaced;
    rejected_components counts the replaced components.
    """

    __slots__ = ("_eta", "_sigma", "rejected_count", "rejected_components")

    def __init__(self) -> None:
        self._eta: Vec3 = (0.0, 0.0, 0.0)
        self._sigma: Vec3 = (0.0, 0.0, 0.0)
        self.rejected_count = 0
        self.rejected_components = 0

    @property
    def last_good(self) -> tuple[Vec3, Vec3]:
        """The last good (eta, sigma): what a non-finite component is held at."""
        return self._eta, self._sigma

    def restore(self, eta: Vec3, sigma: Vec3, rejected_count: int) -> None:
        """Set the last good values and the count of rejected measurements (the compiled tick's hand-over)."""
        self._eta = (float(eta[0]), float(eta[1]), float(eta[2]))
        self._sigma = (float(sigma[0]), float(sigma[1]), float(sigma[2]))
        self.rejected_count = int(rejected_count)

    def reset(self) -> None:
        """Forget the last good values (back to zeros); the counters are kept."""
        self._eta = (0.0, 0.0, 0.0)
        self._sigma = (0.0, 0.0, 0.0)

    def filter(self, eta: Vec3, sigma: Vec3) -> tuple[Vec3, Vec3]:
        """(eta, sigma) with every non-finite component held at its last good value."""
        total = eta[0] + eta[1] + eta[2] + sigma[0] + sigma[1] + sigma[2]
        if total - total == 0.0:  # every component finite (fast path; inf - inf is nan)
            self._eta = eta
            self._sigma = sigma
            return eta, sigma
        held = 0
        last = self._eta
        clean = []
        for i in range(3):
            v = eta[i]
            if _isfinite(v):
                clean.append(v)
            else:
                clean.append(last[i])
                held += 1
        good_eta: Vec3 = (clean[0], clean[1], clean[2])
        last = self._sigma
        clean = []
        for i in range(3):
            v = sigma[i]
            if _isfinite(v):
                clean.append(v)
            else:
                clean.append(last[i])
                held += 1
        good_sigma: Vec3 = (clean[0], clean[1], clean[2])
        self._eta = good_eta
        self._sigma = good_sigma
        if held:
            self.rejected_count += 1
            self.rejected_components += held
        return good_eta, good_sigma
