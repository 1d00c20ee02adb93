"""Contact patch, brush model and the FRTM's rim forces (Eqs. 3-4, 9-11)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.errors import ConfigError, ModelError
from itire.physics import frtm
from itire.physics.contact import (
    ContactParams,
    bristle_stiffness,
    line_loads,
    patch_half_angle,
    self_consistent_residual,
)
from itire.tire import TireParams

TIRE = TireParams()
FIXED = ContactParams()
SC = ContactParams(patch_law="self-consistent")


@pytest.mark.parametrize(
    ("fz", "slip", "mu_d", "params"),
    [
        (250.0, 0.02, 0.55, FIXED),
        (500.0, 0.02, 0.55, FIXED),
        (1000.0, 0.02, 0.55, FIXED),
        (500.0, 0.2, 0.25, FIXED),
        (500.0, -0.05, 0.55, FIXED),  # braking, partly sliding
        (750.0, 0.02, 0.55, SC),
    ],
)
def test_eqs_3_4_return_applied_loads(fz, slip, mu_d, params):
    loads = line_loads(fz, slip, 0.8, mu_d, None, TIRE, params)
    table = frtm.modal_table(TIRE, (10 / 3.6) / TIRE.R, 400)
    theta = np.arange(4096) * 2 * np.pi / 4096
    v, w = frtm.displacements(table, theta, loads.phi0, loads.Qv, loads.Qw)
    fx, fz_est = frtm.rim_forces(TIRE, theta, v, w)
    assert fz_est == pytest.approx(fz, rel=1e-4)
    assert fx == pytest.approx(loads.fx_n, rel=1e-4)
    assert abs(loads.fx_n) > 10  # a real tangential load, not a trivial zero


def test_normal_pressure_normalised_and_vertical_resultant():
    loads = line_loads(500.0, 0.02, 0.8, 0.55, None, TIRE, FIXED)
    assert TIRE.R * np.sum(loads.q_z) * loads.dphi == pytest.approx(500.0, rel=1e-13)
    # Eq. 9: the vertical resultant of q_w, q_v is exactly q_z
    vert = loads.Qw * np.cos(loads.phi0) - loads.Qv * np.sin(loads.phi0)
    np.testing.assert_allclose(vert, loads.q_z * loads.dphi, rtol=1e-12)
    assert len(loads.phi0) == FIXED.patch_points
    assert loads.phi0[0] > -loads.phi_r and loads.phi0[-1] < loads.phi_r


def test_brush_test1_partly_sliding():
    loads = line_loads(500.0, 0.02, 0.8, 0.55, None, TIRE, FIXED)
    assert 0.0 < loads.sliding_fraction < 0.5
    # sliding only at the trailing end (the bristles deflect as they travel through the patch)
    assert not loads.sliding[: len(loads.sliding) // 2].any()
    assert loads.sliding[-1]
    # the hand calculation: adhesion up to phi = 0.1125 rad then sliding: ~126.6 N
    assert loads.fx_n == pytest.approx(126.3, abs=1.0)
    assert np.all(loads.tau <= 0)  # traction: the road pushes against the rotation


def test_brush_small_slip_is_linear_in_slip_stiffness():
    # the trailing edge always slides (q_z -> 0 there); a high mu_s keeps the whole patch adhering
    assert line_loads(500.0, 0.001, 0.8, 0.55, None, TIRE, FIXED).sliding[-1]
    loads = line_loads(500.0, 0.001, 5.0, 0.55, None, TIRE, FIXED)
    assert not loads.sliding.any()
    # full adhesion: Fx = C eps with C = slip_stiffness_n at fz_ref (midpoint rule exact for a line)
    assert loads.fx_n == pytest.approx(7500.0 * 0.001, rel=1e-12)


@pytest.mark.parametrize("mu_d", [0.55, 0.25, 0.45, 0.75])
def test_brush_test2_fully_sliding(mu_d):
    loads = line_loads(500.0, 0.2, 0.8, mu_d, None, TIRE, FIXED)
    assert loads.sliding.all()
    assert loads.fx_n == pytest.approx(mu_d * 500.0, rel=5e-3)


def test_braking_sign():
    loads = line_loads(500.0, -0.2, 0.8, 0.55, None, TIRE, FIXED)
    assert loads.fx_n == pytest.approx(-0.55 * 500.0, rel=1e-9)


def test_fixed_patch_law_exact():
    for fz in (250.0, 500.0, 1000.0):
        assert patch_half_angle(fz, TIRE, FIXED) == pytest.approx(0.15 * math.sqrt(fz / 500.0), rel=1e-15)
    p = ContactParams(phi_r_ref=0.1, fz_ref=400.0, exponent=0.7)
    assert patch_half_angle(800.0, TIRE, p) == pytest.approx(0.1 * 2**0.7, rel=1e-15)


def test_bristle_stiffness_from_slip_stiffness():
    assert bristle_stiffness(TIRE, FIXED) == pytest.approx(7500.0 / (2 * TIRE.R * 0.15**2))
    assert bristle_stiffness(TIRE, ContactParams(k_x=1.0e6)) == 1.0e6


def test_self_consistent_law_monotone_and_satisfies_condition():
    loads = [250.0, 500.0, 750.0, 1000.0, 1500.0]
    phis = [patch_half_angle(fz, TIRE, SC) for fz in loads]
    assert all(b > a for a, b in zip(phis, phis[1:], strict=False))
    for fz, phi in zip(loads, phis, strict=True):
        assert abs(self_consistent_residual(phi, fz, TIRE, SC.patch_points, SC.sc_modes)) < 1e-9
        # a real root: the residual changes sign across it
        assert (
            self_consistent_residual(0.9 * phi, fz, TIRE) > 0 > self_consistent_residual(1.1 * phi, fz, TIRE)
        )
    assert 0.03 < phis[1] < 0.15


def test_self_consistent_out_of_range_is_model_error():
    with pytest.raises(ModelError, match="no root"):
        patch_half_angle(50.0, TIRE, SC)


def test_contact_params_validation():
    with pytest.raises(ConfigError, match="patch_law"):
        ContactParams(patch_law="round")
    with pytest.raises(ConfigError, match="patch_points"):
        ContactParams(patch_points=1)
    with pytest.raises(ConfigError, match="k_x"):
        ContactParams(k_x=-1.0)


def test_line_loads_reject_bad_inputs():
    with pytest.raises(ModelError):
        line_loads(-1.0, 0.02, 0.8, 0.55, None, TIRE, FIXED)
    with pytest.raises(ModelError, match="mu_d"):
        line_loads(500.0, 0.02, 0.5, 0.55, None, TIRE, FIXED)
