"""Helpers of the per-revolution estimation rewritten with fewer numpy calls (issue 12), against
the formulas they replaced, kept here: equal bit for bit, not to rounding."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.estimator import frtm_fit, lateral_fit

TWO_PI = 2.0 * math.pi


def residual_noise_before(theta, r, theta_c, phi_r):
    """``frtm_fit.residual_noise`` as it was: each far range's second differences of its own."""
    w = phi_r + frtm_fit.NOISE_MARGIN_RAD
    n = len(r)
    if n > 8 and theta[0] <= theta_c - w and theta_c + w <= theta[-1] and theta[-1] > theta[0]:
        i_a, i_b = np.searchsorted(theta, [theta_c - w, theta_c + w])
        parts = [r[: int(i_a)], r[int(i_b) :]]
    else:
        far = np.abs((theta - theta_c + math.pi) % TWO_PI - math.pi) > w
        ok = far[2:] & far[1:-1] & far[:-2]
        parts = [] if np.count_nonzero(ok) < 4 else [(r[2:] - 2.0 * r[1:-1] + r[:-2])[ok]]
        if parts:
            d2 = parts[0]
            return math.sqrt(float(d2 @ d2) / (6.0 * len(d2))), len(d2)
    ss, count = 0.0, 0
    for part in parts:
        if len(part) >= 3:
            d2 = part[2:] - 2.0 * part[1:-1] + part[:-2]
            ss += float(d2 @ d2)
            count += len(d2)
    if count < 4:
        d2 = r[2:] - 2.0 * r[1:-1] + r[:-2]
        ss, count = float(d2 @ d2), len(d2)
    if count == 0:
        return math.nan, 0
    return math.sqrt(ss / (6.0 * count)), count


def centre_sd_before(theta_c_sd, pool):
    if len(pool) >= lateral_fit.CENTRE_POOL_MIN:
        d = np.abs(np.diff(np.asarray(pool, float)))
        scatter = float(np.median(d)) / (0.6745 * math.sqrt(2.0))
    else:
        scatter = theta_c_sd
    return math.hypot(scatter, lateral_fit.CENTRE_MODEL_RAD)


@pytest.mark.parametrize("seed", range(6))
def test_residual_noise_as_before(seed):
    """Windows of 9-1100 samples, the patch anywhere (far ranges of 0, 1, 2, 3 samples on either
    side, the patch outside the window, a wrapped window), residuals of 1e-3-1e3."""
    rng = np.random.default_rng(seed)
    cases = 0
    for _ in range(300):
        n = int(rng.integers(9, 1100))
        span = rng.uniform(0.8, 1.2) * TWO_PI
        theta = np.sort(rng.uniform(-span / 2, span / 2, n)) if rng.random() < 0.3 else (
            np.linspace(-span / 2, span / 2, n)
        )  # fmt: skip
        r = rng.normal(0.0, 10.0 ** rng.uniform(-3, 3), n)
        phi_r = rng.uniform(0.02, 0.6)
        w = phi_r + frtm_fit.NOISE_MARGIN_RAD
        k = int(rng.integers(0, 4))  # far samples on the near side: 0-3 (the edge cases of a range)
        theta_c = float(theta[0] + w) if k == 0 else float(theta[min(k, n - 1)] + w - 1e-12)
        theta_c = [theta_c, -theta_c, rng.uniform(-3.0, 3.0), float(theta[-1]) - w][int(rng.integers(0, 4))]
        got = frtm_fit.residual_noise(theta, r, theta_c, phi_r)
        want = residual_noise_before(theta, r, theta_c, phi_r)
        assert got[1] == want[1]
        assert got[0] == want[0] or (math.isnan(got[0]) and math.isnan(want[0]))
        cases += got[1] > 0
    assert cases >= 250


@pytest.mark.parametrize("seed", range(4))
def test_centre_sd_as_before(seed):
    rng = np.random.default_rng(seed)
    for n in range(0, lateral_fit.CENTRE_POOL + 1):
        for _ in range(20):
            pool = [float(x) for x in rng.normal(rng.uniform(-0.05, 0.05), 10.0 ** rng.uniform(-6, -2), n)]
            if n > 3 and rng.random() < 0.2:
                pool[1] = pool[0]  # ties
            sd = float(rng.uniform(1e-5, 1e-3))
            assert lateral_fit.centre_sd(sd, pool) == centre_sd_before(sd, pool)
