"""FRTM-fit on a damped tire: the model follows the revolution's speed.

The simulator builds its strain from the modal table at the segment's own Omega (phase lag
and amplitude of every mode, centrifugal terms); the fit interpolates tables built on speed
nodes. These tests check that the two agree at every speed, that the interpolation stays
within its stated bound, and that the old Omega = 0 model would fail them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.estimator.frtm_fit import (
    P0_QUANTUM_PA,
    FrtmFitter,
    _fourier_many,
    _patch,
    fit_model,
    fit_revolution,
    quantise_tire,
)
from itire.estimator.segmentation import segment_record
from itire.physics import frtm
from itire.simulator.generate import simulate
from itire.simulator.scenario import KMH, Scenario, Segment
from itire.tire import TireParams

DAMPED = TireParams(cw=100.0, cv=100.0)


def test_speed_interpolation_within_its_bound():
    """Between two speed nodes (mid-way, the worst place) the interpolated unit response
    differs from the exact damped one by no more than the stated bound h^2 * bound_per_h2;
    the Omega = 0 response differs by far more (so the comparison can fail)."""
    tire = TireParams(cw=1000.0, cv=1000.0)
    model = fit_model(tire)
    h = model.omega_step
    assert math.isfinite(h) and h > 0
    omega = 7.5 * h  # mid-way between nodes 7 and 8
    gi = 32
    phi_r = float(model.phi_r_grid[gi])  # on the phi_r grid: Catmull-Rom is exact there
    theta = 2.0 * np.pi * np.arange(0, model.m, 7) / model.m  # on the angle grid: exact too
    got = model.basis(phi_r, theta, omega=omega)[:, 0]
    phi0, Qv, Qw, _ = _patch(phi_r, model.patch_points, tire.R, 0)
    alpha, beta = _fourier_many(frtm.modal_table(tire, omega, model.n_modes), phi0, Qv, Qw, "bending")
    exact = frtm.eval_fourier(alpha[:, 0], beta[:, 0], theta) * 1e6
    err = float(np.max(np.abs(got - exact)))
    bound = model.interp_bound_per_h2 * h * h
    undamped = float(np.max(np.abs(model.basis(phi_r, theta, omega=0.0)[:, 0] - exact)))
    print(f"interpolation error {err:.3g} ue/N, bound {bound:.3g}, Omega=0 model off by {undamped:.3g}")
    assert err <= bound
    assert undamped > 100 * bound


def _scenario(speed_kmh: float, fs: float, tire: TireParams = DAMPED, slip: float = 0.3) -> Scenario:
    """Fully sliding (tau = -mu_d q_z, inside the fit's Legendre span), noise-free."""
    seg = Segment(revolutions=4, fz_n=700.0, speed_mps=speed_kmh * KMH, slip_ratio=slip, mu_s=0.8, mu_d=0.6)
    return Scenario(name="damped", segments=(seg,), sample_rate_hz=fs, tire=tire)


@pytest.mark.parametrize("speed_kmh", [10, 40, 80, 130])
def test_fit_agrees_with_the_damped_simulator_at_every_speed(speed_kmh):
    sc = _scenario(speed_kmh, 2000.0)
    sim = simulate(sc, seed=0)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(sc.tire)
    ests = [fitter.estimate(r) for r in revs]
    assert len(ests) >= 3 and all(math.isfinite(e.fz_n) and math.isfinite(e.fx_n) for e in ests)
    fx_true = sim.truth[0].fx_n
    peak = float(np.ptp(revs[0].strain_ue))
    for e in ests:
        assert e.residual_ue < 2e-4 * peak  # the same strain, to the tables' resolution
        assert e.fz_n == pytest.approx(700.0, rel=2e-3)
        assert e.fx_n == pytest.approx(fx_true, rel=5e-3)
        assert e.flags == 0
        assert e.pressure_pa == sc.tire.p0  # the pressure the fit used
        assert 0 < e.fz_sd_n < 1.0 and 0 < e.fx_sd_n < 2.0 and math.isfinite(e.misfit)
    # the undamped (Omega = 0) model reads the damping lag as tangential stress
    r = revs[1]
    still = fit_revolution(fitter.model, r.theta_rad, r.strain_ue, None, omega_rad_s=0.0)
    omega = 2 * math.pi / r.dt_turn_s
    moving = fit_revolution(fitter.model, r.theta_rad, r.strain_ue, None, omega_rad_s=omega)
    assert abs(moving.fx_n - fx_true) < 0.2 * abs(still.fx_n - fx_true)


def test_models_per_pressure_band():
    """fit_model is cached per tire with p0 rounded to 0.005 bar: 1.002 bar shares the 1 bar
    model, 1.2 bar gets its own (different strain), and the estimate records the p0 used."""
    a = fit_model(TireParams(p0=1.0e5))
    assert fit_model(TireParams(p0=1.002e5)) is a
    b = fit_model(TireParams(p0=1.2e5))
    assert b is not a and b.tire.p0 == 1.2e5
    assert quantise_tire(TireParams(p0=1.0061e5)).p0 == 1.005e5
    assert P0_QUANTUM_PA == 500.0
    theta = np.linspace(-0.5, 0.5, 11)
    assert not np.allclose(a.basis(0.15, theta), b.basis(0.15, theta), rtol=1e-3)
