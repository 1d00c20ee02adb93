"""The alert engine's per-revolution helpers on plain Python floats give numpy's values exactly
(the engine evaluates them once a wheel revolution: numpy's fixed cost was most of the work)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.health import friction_utilisation, median, relative_spread, split_group, wheel_value
from itire.records import Estimate


def test_median_is_numpys_median():
    rng = np.random.default_rng(11)
    for n in range(1, 10):
        for _ in range(300):
            vals = [float(v) for v in rng.normal(500.0, 300.0, n)]
            if rng.random() < 0.3:  # ties
                vals[-1] = vals[0]
            assert median(vals) == float(np.median(vals))


def test_friction_utilisation_of_floats_is_the_array_formula():
    rng = np.random.default_rng(12)
    fx, fy = rng.normal(0.0, 800.0, 2000), rng.normal(0.0, 800.0, 2000)
    fz = rng.normal(800.0, 600.0, 2000)  # some <= 0: NaN
    fz[::7] = 0.0
    fx[::11], fy[::13], fz[::17] = math.nan, math.nan, math.nan
    fy[::19] = math.inf
    want = friction_utilisation(fx, fy, fz)  # the array path
    assert isinstance(want, np.ndarray)
    got = [friction_utilisation(float(a), float(b), float(c)) for a, b, c in zip(fx, fy, fz, strict=True)]
    assert all(isinstance(g, float) for g in got)
    assert np.array_equal(np.array(got), want, equal_nan=True)
    assert np.isnan(want).sum() > 100 and np.isfinite(want).sum() > 1000


def _est(channel: str, fz: float, speed: float = 10.0) -> Estimate:
    return Estimate(7, channel, 0.0, 0.1, fz, 10.0, speed, "frtm-fit", wheel="w1")


def test_split_group_and_the_sensor_medians():
    g = [_est("r1.circ", 900.0), _est("fused", math.nan), _est("r2.circ", 1100.0), _est("fused", 5.0)]
    fused, sensors = split_group(g)
    assert fused is g[1] and sensors == [g[0], g[2]]
    assert wheel_value(g, "fz_n") == 1000.0  # the fused Fz is NaN: the sensors' median
    assert split_group([g[0]]) == (None, [g[0]])
    spread = relative_spread([900.0, 1100.0, math.nan, 1000.0])
    assert spread == pytest.approx(0.2, rel=1e-15)
    assert relative_spread([1.0]) is None and relative_spread([-1.0, 1.0]) is None
