"""The lateral forward model's numerical checks (docs/lateral.md): balance, mode sums, the
coupled patch converging, the brush's closed form at small slip angle, friction saturation,
ISO 8855 signs, the strain at an offset gauge, and the lateral keys of the tire and layout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.errors import ConfigError, ModelError
from itire.layout import DEFAULT_LAYOUT, Rosette, RosetteSpec, lateral_offset_y_m
from itire.physics import frtm
from itire.physics import lateral as L
from itire.physics.contact import ContactParams
from itire.tire import TireParams

TIRE = TireParams()
STATES = [  # (Fz N, Fx N, alpha deg)
    (500.0, 0.0, 0.5),
    (500.0, 0.0, 4.0),
    (800.0, 120.0, 3.0),
    (1200.0, -300.0, -6.0),
    (300.0, 50.0, 8.0),
]


@pytest.mark.parametrize("fz, fx, a_deg", STATES)
def test_sidewall_reaction_balances_the_applied_force(fz, fx, a_deg):
    """Fy = R int q_y dtheta = 2 pi R ky u_0: the mean deflection on a fine grid carries Fy."""
    p = L.lateral_patch(TIRE, fz, fx, math.radians(a_deg))
    assert p.fy_n == pytest.approx(TIRE.R * np.sum(p.qy_n_per_m * p.dphi_rad), rel=1e-12)
    theta = np.linspace(0.0, 2.0 * np.pi, 4096, endpoint=False)
    u = L.deflection(TIRE, theta, p.phi0_rad, p.qy_n_per_m * p.dphi_rad)
    reaction = 2.0 * np.pi * TIRE.R * TIRE.ky * np.mean(u)
    assert reaction == pytest.approx(p.fy_n, rel=1e-9)
    assert abs(p.fy_n) > 1.0


def test_mode_sums_converge():
    """The strain -z u''/R^2 converges in the mode count (error falls, 200 modes < 1e-5)."""
    p = L.lateral_patch(TIRE, 800.0, 0.0, math.radians(3.0))
    phi = np.linspace(-0.6, 0.6, 25)
    ref = L.lateral_strain_ue(TIRE, p, phi, 0.03, n_modes=1600)
    errs = [
        np.max(np.abs(L.lateral_strain_ue(TIRE, p, phi, 0.03, n_modes=n) - ref)) / np.max(np.abs(ref))
        for n in (25, 50, 100, 200, 400)
    ]
    assert all(b < a for a, b in zip(errs, errs[1:], strict=False))
    assert errs[3] < 1e-5
    assert np.max(np.abs(ref)) > 100.0  # a real signal, not zero against zero


def test_patch_point_count_converges():
    fys = [
        L.lateral_patch(TIRE, 800.0, 0.0, math.radians(3.0), contact=ContactParams(patch_points=P)).fy_n
        for P in (50, 100, 200)
    ]
    assert fys[1] == pytest.approx(fys[2], rel=1e-3)
    assert fys[0] == pytest.approx(fys[2], rel=2e-3)


@pytest.mark.parametrize("fz, fx, a_deg", STATES)
def test_coupled_patch_converges(fz, fx, a_deg):
    p = L.lateral_patch(TIRE, fz, fx, math.radians(a_deg))
    assert p.converged
    assert 1 <= p.iterations < 100
    assert p.residual_m <= 1e-10
    assert p.fx_n == pytest.approx(fx, abs=1e-6)
    # the band's deflection the patch was solved with is the one its loads produce
    u = L.deflection(TIRE, p.phi0_rad, p.phi0_rad, p.qy_n_per_m * p.dphi_rad)
    assert np.allclose(u, p.u_m, rtol=0, atol=1e-12)
    # adhesion points obey the brush law with that deflection
    a = TIRE.R * p.phi_r_rad
    u_lead = L.deflection(TIRE, [-p.phi_r_rad], p.phi0_rad, p.qy_n_per_m * p.dphi_rad)[0]
    adh = ~p.sliding
    brush = -TIRE.kby * ((a - p.x_m) * math.tan(math.radians(a_deg)) + p.u_m - u_lead)
    assert np.allclose(p.qy_n_per_m[adh], brush[adh], rtol=1e-9, atol=1e-6)


def test_small_slip_angle_matches_the_brush_closed_form():
    """Rigid carcass (ky, EIy at their upper bounds): Fy = -2 kby a^2 alpha within 0.3 %.
    The flexible band of the default tire lowers the slope (bristle base follows u)."""
    alpha = math.radians(0.01)
    rigid = TIRE.with_(ky=1e9, EIy=1e5)
    p = L.lateral_patch(rigid, 500.0, 0.0, alpha)
    closed = -L.cornering_stiffness_rigid(rigid, p.phi_r_rad) * math.tan(alpha)
    assert p.fy_n == pytest.approx(closed, rel=3e-3)
    assert p.mz_nm == pytest.approx(-closed * TIRE.R * p.phi_r_rad / 3.0, rel=1e-2)  # trail a/3
    flex = L.lateral_patch(TIRE, 500.0, 0.0, alpha)
    assert 0.7 * abs(closed) < abs(flex.fy_n) < abs(p.fy_n)


@pytest.mark.parametrize("fx", [0.0, 150.0, -200.0])
def test_friction_saturates_at_large_slip_angle(fx):
    mu_d = 0.55
    fz = 600.0
    p = L.lateral_patch(TIRE, fz, fx, math.radians(30.0), mu_d=mu_d)
    assert p.sliding.all()
    dx = TIRE.R * p.dphi_rad
    assert np.sum(np.hypot(p.qx_n_per_m, p.qy_n_per_m)) * dx == pytest.approx(mu_d * fz, rel=1e-9)
    # the resultant: at most the budget (directions differ a little along the patch)
    assert 0.999 * mu_d * fz < math.hypot(p.fx_n, p.fy_n) <= mu_d * fz * (1 + 1e-12)
    for a_deg in (1.0, 3.0, 6.0, 10.0):  # never above the static budget
        q = L.lateral_patch(TIRE, fz, fx, math.radians(a_deg), mu_d=mu_d)
        total = np.hypot(q.qx_n_per_m, q.qy_n_per_m)
        assert np.all(total <= 0.8 * q.qz_n_per_m + 1e-9)


def test_iso_signs_and_mirror_symmetry():
    for a_deg in (0.5, 2.0, 5.0):
        pos = L.lateral_patch(TIRE, 700.0, 0.0, math.radians(a_deg))
        neg = L.lateral_patch(TIRE, 700.0, 0.0, -math.radians(a_deg))
        assert pos.fy_n < 0 < neg.fy_n  # alpha > 0: velocity to the left, road pushes right
        assert neg.fy_n == pytest.approx(-pos.fy_n, rel=1e-12)
        assert neg.mz_nm == pytest.approx(-pos.mz_nm, rel=1e-9, abs=1e-12)
    small = L.lateral_patch(TIRE, 700.0, 0.0, math.radians(1.0))
    assert small.mz_nm > 0  # aligning: counter-clockwise turns the wheel toward its velocity


def test_speed_cancels_without_lateral_damping():
    slow = L.lateral_patch(TIRE, 800.0, 0.0, math.radians(3.0), speed_mps=0.0)
    fast = L.lateral_patch(TIRE, 800.0, 0.0, math.radians(3.0), speed_mps=33.0)
    assert fast.fy_n == pytest.approx(slow.fy_n, rel=1e-12)
    phi = np.linspace(-1, 1, 7)
    assert np.allclose(
        L.lateral_strain_ue(TIRE, slow, phi, 0.03),
        L.lateral_strain_ue(TIRE, fast, phi, 0.03, speed_mps=33.0),
        rtol=1e-10,
    )
    S0 = L.band_stiffness(TIRE, 10)
    S1 = L.band_stiffness(TIRE, 10, speed_mps=33.0)
    assert np.allclose(S0, S1, rtol=1e-12)


def test_offset_gauge_strain_sign_linearity_and_grid():
    p = L.lateral_patch(TIRE, 800.0, 0.0, math.radians(3.0))  # Fy < 0: band pushed right
    e_out = L.lateral_strain_ue(TIRE, p, np.array([0.0]), 0.03)[0]
    assert e_out < -100.0  # u has its minimum at the patch: u'' > 0, compression at +y
    phi = np.linspace(-np.pi, np.pi, 64, endpoint=False)
    e1 = L.lateral_strain_ue(TIRE, p, phi, 0.02)
    assert np.allclose(L.lateral_strain_ue(TIRE, p, phi, -0.02), -e1)
    assert np.allclose(L.lateral_strain_ue(TIRE, p, phi, 0.04), 2.0 * e1)
    assert np.allclose(L.lateral_strain_ue(TIRE, p, phi, 0.0), 0.0)
    # against a finite-difference second derivative of u itself
    h = 1e-3
    u = [L.deflection(TIRE, phi + d, p.phi0_rad, p.qy_n_per_m * p.dphi_rad) for d in (-h, 0.0, h)]
    upp = (u[0] - 2 * u[1] + u[2]) / h**2
    assert np.allclose(e1, -0.02 * upp / TIRE.R**2 * 1e6, rtol=1e-3, atol=0.05)
    grid = L.lateral_strain_grid_ue(TIRE, p, 4096, 0.02)
    j = np.arange(0, 4096, 97)
    assert np.allclose(grid[j], L.lateral_strain_ue(TIRE, p, 2 * np.pi * j / 4096, 0.02), atol=1e-8)


def test_combined_slip_contact_loads_feed_the_frtm():
    p = L.lateral_patch(TIRE, 800.0, 150.0, math.radians(4.0))
    loads = p.contact_loads()
    assert TIRE.R * np.sum(loads.q_z * loads.dphi) == pytest.approx(800.0, rel=1e-12)
    assert -TIRE.R * np.sum(loads.tau * loads.dphi) == pytest.approx(150.0, rel=1e-9)
    table = frtm.modal_table(TIRE, 0.0, 400)
    theta = np.linspace(0, 2 * np.pi, 4096, endpoint=False)
    v, w = frtm.displacements(table, theta, loads.phi0, loads.Qv, loads.Qw)
    fx, fz = frtm.rim_forces(TIRE, theta, v, w)
    assert fz == pytest.approx(800.0, rel=1e-6)
    assert fx == pytest.approx(150.0, rel=1e-4)


def test_bad_states_are_model_errors():
    with pytest.raises(ModelError, match="mu_d Fz"):
        L.lateral_patch(TIRE, 500.0, 300.0, 0.01)
    with pytest.raises(ModelError, match="80 deg"):
        L.lateral_patch(TIRE, 500.0, 0.0, math.radians(85.0))
    with pytest.raises(ModelError, match="normal load"):
        L.lateral_patch(TIRE, 0.0, 0.0, 0.01)


def test_tire_file_lateral_keys_and_layout_offsets():
    assert (TIRE.EIy, TIRE.ky, TIRE.kby) == (230.0, 200_000.0, 4.0e6)
    with pytest.raises(ConfigError, match="ky"):
        TIRE.with_(ky=-1.0)
    r = Rosette("r9", 0.0, lateral_offset_m=0.025)
    assert lateral_offset_y_m(r, "left") == 0.025
    assert lateral_offset_y_m(r, "right") == -0.025
    assert RosetteSpec(name="r9", lateral_offset_mm=25).rosette().lateral_offset_m == pytest.approx(0.025)
    offs = {x.name: x.lateral_offset_m for x in DEFAULT_LAYOUT.rosettes}
    assert offs == {"r1": 0.030, "r2": -0.030, "r3": 0.0}
