"""Sensor white noise: its size and its reproducibility."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.plant.config import AirframeConfig
from sitl.plant.sensors import Sensors

CFG = AirframeConfig()


def sample(seed: int, n: int) -> np.ndarray:
    s = Sensors(CFG, np.random.default_rng(seed))
    out = np.empty((n, 6))
    for i in range(n):
        eta, sigma = s.measure((0.1, -0.2, 0.3), (1.0, 2.0, -3.0))
        out[i, :3] = eta
        out[i, 3:] = sigma
    return out


def test_noise_std_and_mean() -> None:
    x = sample(1, 100_000)
    err = x - np.array([0.1, -0.2, 0.3, 1.0, 2.0, -3.0])
    std = err.std(axis=0)
    # 1 sigma: attitude 0.0005 rad, gyro 0.005 rad/s; 100k samples: std error ~0.2 %
    assert std[:3] == pytest.approx([0.0005] * 3, rel=0.05)
    assert std[3:] == pytest.approx([0.005] * 3, rel=0.05)
    # Mean within 4 standard errors (sigma / sqrt(1e5) = sigma / 316)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * np.array([0.0005] * 3 + [0.005] * 3) / math.sqrt(1e5))
    # The axes are independent.
    c = np.corrcoef(err.T)
    assert np.all(np.abs(c - np.eye(6)) < 0.02)


def test_same_seed_same_sequence() -> None:
    a = sample(42, 3000)  # crosses two block boundaries (1024 ticks a block)
    b = sample(42, 3000)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, sample(43, 3000))


def test_reseed_restarts_the_sequence() -> None:
    s = Sensors(CFG, np.random.default_rng(5))
    first = [s.measure((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for _ in range(10)]
    s.reseed(np.random.default_rng(5))
    again = [s.measure((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for _ in range(10)]
    assert first == again


def test_yaw_wrapped_and_noise_free_option() -> None:
    s = Sensors(dataclasses.replace(CFG, att_noise_rad=0.0, gyro_noise_rad_s=0.0), np.random.default_rng(1))
    assert s.measure((0.1, 0.2, 0.3), (1.0, 2.0, 3.0)) == ((0.1, 0.2, 0.3), (1.0, 2.0, 3.0))
    noisy = Sensors(CFG, np.random.default_rng(2))
    for _ in range(1000):
        eta, _sigma = noisy.measure((0.0, 0.0, math.pi), (0.0, 0.0, 0.0))
        assert -math.pi < eta[2] <= math.pi
