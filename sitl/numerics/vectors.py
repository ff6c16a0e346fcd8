"""The small shared types of the 1 kHz path, imported by both the plant and the control laws.

Vectors are tuples of three floats (roll, pitch, yaw axes, or body x, y, z): the 1 kHz
path stays in plain Python floats, which is several times faster than NumPy for
3-vectors. Units are given by the names of the values that carry them.
"""

from __future__ import annotations

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)

#: Per axis, whether the mixer clipped a rotor command on that axis's torque (anti-windup input).
Saturation = tuple[bool, bool, bool]
NO_SATURATION: Saturation = (False, False, False)
