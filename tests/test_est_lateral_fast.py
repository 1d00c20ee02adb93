"""The lateral fit's lean arithmetic (estimator/lateral_fit.py) against the direct formulas it
replaced: the grid interpolated at every sample-minus-patch-point angle with its own modulo, the
Legendre basis and the deflection weights rebuilt from the patch points, and one least-squares
solve per nested fit. The two must agree to rounding: Fy and Mz within 1e-9 of their sds (the
differences measured on bench_stage's drive are below 1e-12 of the values), the sds, the
coefficients and the gauges' lateral strain within a relative 1e-9."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import legendre as npleg

from itire.estimator import lateral_fit
from itire.estimator.frtm_fit import residual_noise
from itire.physics import frtm
from itire.tire import TireParams

TIRE = TireParams()
MODEL = lateral_fit.lateral_model(TIRE)


def ref_patch(phi_r, pp=lateral_fit.PATCH_POINTS):
    dphi = 2.0 * phi_r / pp
    return -phi_r + (np.arange(pp) + 0.5) * dphi, dphi


def ref_design(phi, phi_r, dz_m, K):
    """The design as it was built before: (n, K + 1), w_fy, w_mz, w_u and the (n, K) columns."""
    R = TIRE.R
    phi0, dphi = ref_patch(phi_r)
    xi = -phi0 / phi_r
    P = npleg.legvander(xi, K - 1)
    g = frtm.sample_periodic(MODEL.curvature_grid, np.subtract.outer(phi, phi0))
    cols = g @ (P * dphi)
    A = np.column_stack([(-dz_m / R**2 * 1e6) * cols, np.ones(len(phi))])
    dx = R * dphi
    gu = frtm.sample_periodic(MODEL.deflection_grid, np.subtract.outer(phi0, phi0))
    return A, dx * P.sum(axis=0), dx * ((R * phi_r * xi) @ P), np.mean(gu @ (P * dphi), axis=0), cols


def ref_lstsq(A, d):
    s = 1.0 / np.sqrt(np.einsum("ij,ij->j", A, A) + 1e-300)
    As = A * s
    Minv = np.linalg.inv(As.T @ As)
    x = (Minv @ (As.T @ d)) * s
    return x, d - A @ x, Minv * s[:, None] * s[None, :]


def ref_fit(phi, d, dz_m, phi_r, fx_n, K=lateral_fit.N_TERMS):
    """Fy, its sd, Mz, its sd (without the centre term), the coefficients and the columns."""
    A1, w_fy1, w_mz1, w_u1, G1 = ref_design(phi, phi_r, dz_m, K + 2)
    w_mz1 = w_mz1 - fx_n * w_u1
    x, r, cov1 = ref_lstsq(A1[:, [*range(K), K + 2]], d)
    nz, _ = residual_noise(phi, r, 0.0, phi_r)
    s2 = nz**2
    wf, wm = np.append(w_fy1[:K], 0.0), np.append(w_mz1[:K], 0.0)
    fy, mz = float(wf @ x), float(wm @ x)
    var = [float(wf @ (s2 * cov1) @ wf), float(wm @ (s2 * cov1) @ wm)]
    for j, (w1, w0, q) in enumerate(((w_fy1, wf, fy), (w_mz1, wm, mz))):
        m = K + 1 if (K + j) % 2 == 0 else K + 2
        x1, _, c1 = ref_lstsq(A1[:, [*range(m), K + 2]], d)
        wj = np.append(w1[:m], 0.0)
        dq = float(wj @ x1) - q
        var[j] += max(dq**2 - s2 * (float(wj @ c1 @ wj) - float(w0 @ cov1 @ w0)), 0.0)
    return fy, math.sqrt(var[0]), mz, math.sqrt(var[1]), x[:K], G1[:, :K]


def case(seed, phi_r, n, start):
    """A revolution's angles from ``start`` (rad, not reduced) and a difference of the model's
    own shape plus 1 ue of seeded noise."""
    rng = np.random.default_rng(seed)
    phi = start + 2 * math.pi * (np.arange(n) + rng.uniform()) / n
    A = ref_design(phi, phi_r, 0.06, lateral_fit.N_TERMS)[0]
    coef = np.array([-2500.0, 400.0, -150.0, 60.0]) * rng.uniform(0.2, 2.0)
    d = A @ np.append(coef, 3.0) + rng.normal(0.0, 1.0, n)
    return phi, d


@pytest.mark.parametrize(
    ("seed", "phi_r", "n", "start"),
    [(0, 0.12, 260, -math.pi), (1, 0.05, 130, -math.pi), (2, 0.3, 520, -math.pi),
     (3, 0.15, 260, 0.0), (4, 0.2, 260, 5 * math.pi), (5, 1.2, 400, -7 * math.pi)],
)  # fmt: skip
def test_fit_matches_the_direct_formulas(seed, phi_r, n, start):
    phi, d = case(seed, phi_r, n, start)
    fx = 120.0
    fy, fy_sd, mz, mz_sd, coef, cols = ref_fit(phi, d, 0.06, phi_r, fx)
    fit = lateral_fit.fit_lateral(MODEL, phi, d, 0.06, phi_r, fx_n=fx)
    assert fit.fy_sd_n > 0 and fit.mz_sd_nm > 0
    assert abs(fit.fy_n - fy) <= 1e-9 * fy_sd
    assert abs(fit.mz_nm - mz) <= 1e-9 * mz_sd
    assert fit.fy_sd_n == pytest.approx(fy_sd, rel=1e-9)
    assert fit.mz_sd_nm == pytest.approx(mz_sd, rel=1e-9)
    np.testing.assert_allclose(fit.coef, coef, rtol=1e-9, atol=1e-9 * np.max(np.abs(coef)))
    for z in (0.03, -0.03):
        want = ((-z / TIRE.R**2 * 1e6) * cols) @ coef
        got = lateral_fit.gauge_strain(MODEL, fit, z)
        assert np.max(np.abs(got - want)) <= 1e-9 * np.max(np.abs(want))
        # and the gauge strain at other angles (a rosette at another mount) as the direct design
        other = lateral_fit.predicted_curvature_strain(MODEL, fit, phi + 0.7, phi_r, z)
        A = ref_design(phi + 0.7, phi_r, z, lateral_fit.N_TERMS)[0]
        assert np.max(np.abs(other - A[:, :-1] @ fit.coef)) <= 1e-9 * np.max(np.abs(other))


@pytest.mark.parametrize("phi_r", [0.01, 0.1, 0.4, 1.5])
def test_unit_curvature_and_weights_match_the_direct_formulas(phi_r):
    rng = np.random.default_rng(7)
    phi = rng.uniform(-20.0, 20.0, 300)  # any angles, reduced or not
    phi0, _ = ref_patch(phi_r)
    want = frtm.sample_periodic(MODEL.curvature_grid, np.subtract.outer(phi, phi0))
    got = MODEL.unit_curvature(phi, phi_r)
    scale = np.max(np.abs(MODEL.curvature_grid))
    assert np.max(np.abs(got - want)) <= 1e-12 * scale
    _, w_fy, w_mz, w_u, _ = ref_design(phi, phi_r, 0.06, 6)
    for a, b in zip(MODEL.weights(phi_r, 6), (w_fy, w_mz, w_u), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.max(np.abs(b)))
