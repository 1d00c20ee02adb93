"""SBFE (Eqs. 16-22): the fixed variant reproduces the paper's numerical tests on the printed
strain model with the angle reference; the literal recipe rotates the force vector; on
bending strain the SBFE is blind (documented limitation)."""

from __future__ import annotations

import logging
import math
from functools import lru_cache

import numpy as np
import pytest

from itire.estimator.metrics import level_errors, max_level_errors
from itire.estimator.pipeline import estimate_record
from itire.estimator.sbfe import n1_fraction, sbfe_forces
from itire.records import FLAG_NO_N1
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, load_scenario
from itire.tire import TireParams


@lru_cache(maxsize=8)
def run(test: str, model: str, noisy: bool = False):
    kw = {"measurement": MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0)} if noisy else {}
    sc = load_scenario(test, strain_model=model, **kw)
    return sc, simulate(sc, seed=0)


def errors(test: str, method: str, model: str = "paper", channel: str = "r1.circ"):
    sc, sim = run(test, model)
    ests = estimate_record(sim.record, sc.tire, method=method, channels=[channel])
    return max_level_errors(level_errors(ests, sim.truth, channel)), ests


PAPER_FIGURES = [("paper-test-1", 0.1, 0.62), ("paper-test-2", 0.1, 1.1)]


@pytest.mark.parametrize(("test", "fz_max", "fx_max"), PAPER_FIGURES)
def test_sbfe_with_angle_reference_meets_the_papers_figures(test, fz_max, fx_max):
    err, ests = errors(test, "sbfe")
    assert len(ests) == 40
    assert err["fz_pct"] <= fz_max
    assert err["fx_pct"] <= fx_max
    assert err["speed_pct"] <= 0.01  # a quadrature over exactly one revolution of angle
    # and in fact far below: the residual is the model's own interpolation
    assert err["fz_pct"] < 0.01 and err["fx_pct"] < 0.01


@pytest.mark.parametrize("test", ["paper-test-1", "paper-test-2"])
def test_literal_recipe_rotates_the_force_vector(test):
    """theta = 0 at the strain peak: the peak sits at about -atan(Fx/Fz), so Fx is lost."""
    err, ests = errors(test, "sbfe-paper")
    assert len(ests) >= 38
    assert 70.0 < err["fx_pct"] < 95.0  # measured 83-87 %
    assert err["fz_pct"] > 2.0  # Fz biased high by the rotation (3 % test 1, 24 % test 2)
    assert err["speed_pct"] < 0.5  # integer windows quantise the speed


def test_sbfe_on_bending_strain_is_blind_documented_limitation(caplog):
    """Bending strain has no n = 1 content: the SBFE returns |F| << applied and says so."""
    sc, sim = run("paper-test-1", "bending")
    with caplog.at_level(logging.WARNING, logger="itire.estimator.pipeline"):
        ests = estimate_record(sim.record, sc.tire, method="sbfe", channels=["r1.circ"])
    assert all(abs(e.fz_n) < 0.01 * 250 and abs(e.fx_n) < 0.01 * 63 for e in ests)
    assert all(e.flags & FLAG_NO_N1 for e in ests)
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "n = 1" in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()


def test_sbfe_reduces_to_the_n1_fourier_coefficient():
    """Fz = pi R^3 (kw+kv)/y a_1 and Fx = -pi R^3 (kw+kv)/y b_1 (docs/physics.md section 1).

    Exact up to the trapezoid rule's O(dtheta^2) error in the strain integral (~2e-6 here)."""
    tire = TireParams()
    theta = np.linspace(-math.pi, math.pi, 500, endpoint=False)
    G = math.pi * tire.R**3 * tire.sbfe_gain * 1e-6
    fx, fz = sbfe_forces(theta, 20.0 * np.cos(theta) + 3.0 * np.cos(2 * theta), tire)
    assert fz == pytest.approx(20.0 * G, rel=1e-5) and abs(fx) < 1e-9 * G
    fx, fz = sbfe_forces(theta, 5.0 * np.sin(theta), tire)
    assert fx == pytest.approx(-5.0 * G, rel=1e-5) and abs(fz) < 1e-9 * G
    assert n1_fraction(theta, 3.0 * np.cos(2 * theta)) < 1e-12


def test_window_mean_removal_and_trapezoid_fix_the_offset_ramp_and_euler_lag():
    """A DC offset integrates into a ramp in the literal recipe (docs/physics.md 4.2); the fix is immune."""
    tire = TireParams()
    theta = np.linspace(-math.pi, math.pi, 520, endpoint=False)
    eps = 22.0 * np.cos(theta)
    fx0, fz0 = sbfe_forces(theta, eps, tire)
    fx1, fz1 = sbfe_forces(theta, eps + 10.0, tire)
    assert (fx1, fz1) == pytest.approx((fx0, fz0), abs=1e-9)
    fxl0, fzl0 = sbfe_forces(theta, eps, tire, literal=True)
    fxl1, fzl1 = sbfe_forces(theta, eps + 10.0, tire, literal=True)
    ramp = 2 * math.pi * tire.kv * tire.R**3 * 10e-6 / tire.y  # ~76 N per 10 ue
    assert abs(fzl1 - fzl0) == pytest.approx(ramp, rel=0.05)
    # forward Euler lags half a sample: a spurious Fx of about kv/(kw+kv) * dtheta/2 * Fz
    lag = tire.kv / (tire.kw + tire.kv) * (math.pi / 520) * fzl0
    assert abs(fxl0) == pytest.approx(lag, rel=0.05)
    assert abs(fx0) < 1e-9 * fz0
