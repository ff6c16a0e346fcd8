"""protocol.quantiles against np.percentile itself, float for float."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from protocol.quantiles import median, percentiles

QS = (0.0, 1.0, 12.5, 37.5, 50.0, 90.0, 99.0, 99.9, 100.0)


@pytest.mark.parametrize("method", ["linear", "higher"])
@pytest.mark.parametrize("n", [1, 2, 3, 7, 60, 61, 1000])
def test_the_same_floats_as_numpy(method: str, n: int) -> None:
    rng = np.random.default_rng(n)
    for sample in (rng.standard_normal(n) * 1e3, rng.exponential(5.0, n), rng.integers(0, 4, n).astype(float),
                   np.full(n, 66.0)):
        mine = percentiles(list(sample), QS, method=method)
        theirs = [float(x) for x in np.percentile(sample, QS, method=method)]
        assert [x.hex() for x in mine] == [x.hex() for x in theirs]


@pytest.mark.parametrize("n", [1, 2, 3, 8, 61, 1000])
def test_the_median_is_numpys(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    for sample in (rng.standard_normal(n) * 1e3, rng.exponential(5.0, n), np.full(n, 0.1), rng.integers(0, 9, n)):
        assert median(list(sample)).hex() == float(np.median(sample)).hex()


def test_a_nan_gives_nan_as_numpy_does() -> None:
    sample = [1.0, math.nan, 3.0]
    assert all(math.isnan(x) for x in percentiles(sample, (0.0, 50.0, 100.0)))
    assert all(math.isnan(float(x)) for x in np.percentile(sample, (0.0, 50.0, 100.0)))
    assert math.isnan(median(sample)) and math.isnan(float(np.median(sample)))


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="empty"):
        percentiles([], (50.0,))
    with pytest.raises(ValueError, match="empty"):
        median([])
    with pytest.raises(ValueError, match="outside"):
        percentiles([1.0], (101.0,))
    with pytest.raises(ValueError, match="method"):
        percentiles([1.0], (50.0,), method="nearest")


def test_it_does_not_import_numpy_ma() -> None:
    code = ("import sys; from protocol.quantiles import median, percentiles; "
            "percentiles([3.0, 1.0, 2.0], (50.0, 99.0)); median([2.0, 1.0]); print('numpy.ma' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
