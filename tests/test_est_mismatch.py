"""The mismatch suite: strain made with physics the fit does not assume.

Every other FRTM-fit test feeds the estimator strain from its own assumptions (parabolic
pressure, the tire file's ring, its damping, the layout's mount angles, an ideal ADC, loads
that hold for a whole revolution). Here each assumption is broken on purpose, one at a time,
and the documented effect (``docs/estimator.md``, "mismatch table") is asserted as a bound,
with the flag where one should fire. Revolutions are built straight from the FRTM
(:func:`itire.physics.frtm.strain`, exact modal sums at the revolution's speed) with loads
the simulator cannot make, or simulated (patch law, quantisation, clipping, load steps).
Seeded; 2 ue noise, 1 kHz unless stated.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from itire.daq.bridge import BridgeParams, rails_ue
from itire.estimator.frtm_fit import FrtmFitter
from itire.estimator.metrics import match_truth
from itire.estimator.pipeline import run_record
from itire.layout import Rosette, SensorLayout
from itire.physics import frtm
from itire.physics.contact import ContactParams, bristle_stiffness
from itire.records import FLAG_POOR_FIT, FLAG_SATURATED, Revolution
from itire.simulator.generate import simulate
from itire.simulator.scenario import KMH, MeasurementParams, Scenario, Segment
from itire.tire import TireParams

TIRE = TireParams(cw=100.0, cv=100.0)
FS = 1000.0
NOISE = 2.0
CLIP_BRIDGE = BridgeParams(adc_full_scale_v=0.27)  # the rail at ~2080 ue clips the 850 N peaks


def patch_loads(tire, fz, phi_r, shape="parabolic", slip=0.02, mu_s=0.8, mu_d=0.6, points=100, kappa=0.0):
    """Line loads of a patch with a chosen normal-pressure shape and the brush model."""
    dphi = 2 * phi_r / points
    phi0 = -phi_r + (np.arange(points) + 0.5) * dphi
    x = phi0 / phi_r
    q = {"parabolic": 1 - x**2, "flat": 1 - x**4, "peaked": (1 - x**2) ** 2}[shape] * (1 + kappa * x)
    q = q * fz / (tire.R * dphi * q.sum())
    k_x = bristle_stiffness(tire, ContactParams())
    tau = (-phi_r - phi0) * k_x * slip
    sliding = np.abs(tau) > mu_s * q
    tau = np.where(sliding, -mu_d * q * np.sign(slip), tau)
    c, s = np.cos(phi0), np.sin(phi0)
    return phi0, tau * c * dphi, (q / c + tau * s) * dphi, float(-tire.R * dphi * tau.sum())


def revolutions(tire, speed_kmh, loads, n_rev=16, fs=FS, noise=NOISE, seed=0):
    """Revolutions of r1 (angle-referenced), each starting at its own sample phase."""
    rng = np.random.default_rng(seed)
    v = speed_kmh * KMH
    T = 2 * math.pi * tire.R / v
    omega = 2 * math.pi / T
    table = frtm.modal_table(tire, omega, 400)
    phi0, Qv, Qw, _ = loads
    out = []
    for k in range(n_rev):
        t = (np.arange(int(T * fs)) + rng.uniform()) / fs
        theta = 2 * math.pi * t / T - math.pi
        eps = frtm.strain(table, theta, phi0, Qv, Qw) * 1e6 + noise * rng.standard_normal(len(t))
        t_abs = t + k * T
        out.append(Revolution(k, "r1.circ", t_abs, eps, theta, k * T + T / 2, T, True))
    return out


def effect(tire_true, speed_kmh, fz, phi_r, fit_tire=TIRE, **kw):
    loads = patch_loads(tire_true, fz, phi_r, **kw)
    fitter = FrtmFitter(fit_tire)
    ests = [fitter.estimate(r) for r in revolutions(tire_true, speed_kmh, loads)]
    assert all(math.isfinite(e.fz_n) for e in ests)
    fz_err = np.mean([e.fz_n for e in ests]) / fz - 1.0
    fx_err = (np.mean([e.fx_n for e in ests]) - loads[3]) / fz  # Fx error as a fraction of Fz
    flagged = np.mean([bool(e.flags & FLAG_POOR_FIT) for e in ests])
    return fz_err, fx_err, flagged


@pytest.mark.parametrize("speed_kmh", [30, 90])
def test_reference_parabolic_patch_is_accurate(speed_kmh):
    """The fit's own assumptions (the control row of the table)."""
    fz_err, fx_err, flagged = effect(TIRE, speed_kmh, 700.0, 0.18)
    assert abs(fz_err) < 0.005 and abs(fx_err) < 0.01 and flagged <= 0.1


@pytest.mark.parametrize("shape", ["flat", "peaked"])
def test_pressure_distribution_shape(shape):
    """A flatter (1 - x^4) or more peaked ((1 - x^2)^2) pressure than Eq. 9's parabola: the
    fit reads the shape as another patch length; measured Fz -0.06 / -0.02 %, Fx +0.05 /
    +0.19 % of Fz: bounds 0.5 % and 1 %."""
    fz_err, fx_err, _ = effect(TIRE, 30, 700.0, 0.18, shape=shape)
    print(shape, fz_err, fx_err)
    assert abs(fz_err) < 0.005
    assert abs(fx_err) < 0.01


def test_shifted_pressure_centroid():
    """Pressure centroid 5 % of the half-length behind the centre (q_z (1 + x/2), a
    rolling-resistance moment): partly absorbed by the patch centre and the tangential
    stress; measured Fz -1.4 %, Fx -1.9 % of Fz, not flagged (a smooth change the tau terms
    and theta_c follow): bounds 2 % and 3 %."""
    fz_err, fx_err, flagged = effect(TIRE, 30, 700.0, 0.18, kappa=0.5)
    print(fz_err, fx_err, flagged)
    assert 0.005 < abs(fz_err) < 0.02  # a real effect, bounded
    assert abs(fx_err) < 0.03


@pytest.mark.parametrize("speed_kmh", [40, 100])
def test_damping_the_tire_file_does_not_know(speed_kmh):
    """cw = cv = 100 N s/m^2 on the road, 0 in the tire file: the modal phase lag is read as
    tangential stress: Fx off by -4.5 % of Fz at 40 km/h, -11.4 % at 100 km/h, and NOT
    flagged (the misfit test cannot see it: the lag is a rotation the tau terms follow).
    Fz stays within 0.2 %. The tire file's damping matters (calibrate it)."""
    fz_err, fx_err, flagged = effect(TIRE, speed_kmh, 700.0, 0.18, fit_tire=TireParams())
    print(speed_kmh, fz_err, fx_err, flagged)
    assert abs(fz_err) < 0.005
    assert 0.02 < abs(fx_err) < 0.15


def scenario(**kw) -> Scenario:
    segs = kw.pop("segments", None) or (
        Segment(revolutions=8, fz_n=500.0, speed_mps=40 * KMH, slip_ratio=0.015),
        Segment(revolutions=8, fz_n=850.0, speed_mps=40 * KMH, slip_ratio=-0.02),
    )
    meas = kw.pop("measurement", MeasurementParams(ideal=False, noise_ue_rms=NOISE))
    return Scenario(name="mismatch", segments=segs, sample_rate_hz=FS, tire=TIRE, measurement=meas, **kw)


@lru_cache(maxsize=16)
def _run(key: str):
    cases = {
        "self-consistent patch": dict(contact=ContactParams(patch_law="self-consistent")),
        "mount 1 deg": dict(layout=SensorLayout((Rosette("r1", math.radians(1.0)),))),
        "mount 5 deg": dict(layout=SensorLayout((Rosette("r1", math.radians(5.0)),))),
        "12-bit ADC": dict(measurement=MeasurementParams(False, 0.5, bridge=BridgeParams(adc_bits=12))),
        "clipping": dict(measurement=MeasurementParams(False, NOISE, bridge=CLIP_BRIDGE)),
    }  # fmt: skip
    kw = cases[key]
    sc = scenario(**kw)
    sim = simulate(sc, seed=5)
    rails = rails_ue(sc.measurement.bridge)
    ests = run_record(sim.record, TIRE, channels=["r1.circ"], layout=_fit_layout(), rails_ue=rails).estimates
    return sim, ests


def _fit_layout() -> SensorLayout:
    return SensorLayout((Rosette("r1", 0.0),))


def errors(sim, ests):
    fz, fx = [], []
    for e in ests:
        t = sim.truth[match_truth(e, sim.truth)]
        fz.append(e.fz_n / t.fz_n - 1)
        fx.append((e.fx_n - t.fx_n) / t.fz_n)
    return float(np.mean(np.abs(fz))), float(np.mean(np.abs(fx)))


def flag_rate(ests, flag=FLAG_POOR_FIT) -> float:
    return float(np.mean([bool(e.flags & flag) for e in ests]))


def test_patch_law_is_not_assumed():
    """The self-consistent patch law on the road (patch length from the ring, not the fixed
    law): phi_r is fitted, so no effect beyond the noise: Fz within 0.3 %, not flagged."""
    sim, ests = _run("self-consistent patch")
    fz, fx = errors(sim, ests)
    print(fz, fx)
    assert fz < 0.003 and fx < 0.01 and flag_rate(ests) <= 0.1


def test_small_mounting_error_is_absorbed_large_one_flagged():
    """1 deg off: the patch centre absorbs it (errors as without), not flagged; 5 deg off:
    poor_fit on every revolution (angle reference further than 2.5 deg from the fit)."""
    sim, ests = _run("mount 1 deg")
    fz, fx = errors(sim, ests)
    assert fz < 0.003 and fx < 0.01 and flag_rate(ests) <= 0.1
    sim, ests = _run("mount 5 deg")
    assert flag_rate(ests) >= 0.9


def test_adc_quantisation():
    """A 12-bit ADC (5.6 ue per count, ~1.6 ue rms of quantisation): white enough for the
    noise estimate; Fz within 0.3 %, poor_fit on <= 10 %."""
    sim, ests = _run("12-bit ADC")
    fz, fx = errors(sim, ests)
    print(fz, fx, flag_rate(ests), np.median([e.noise_ue for e in ests]))
    assert fz < 0.003 and fx < 0.01 and flag_rate(ests) <= 0.1


def test_clipping():
    """Peaks clipped at ~2080 ue (the 850 N level): saturated and poor_fit on every clipped
    revolution, Fz biased low (what the flags are for)."""
    sim, ests = _run("clipping")
    clipped = [e for e in ests if e.flags & FLAG_SATURATED]
    assert len(clipped) >= 7
    assert all(e.flags & FLAG_POOR_FIT for e in clipped)
    assert all(e.fz_n < sim.truth[match_truth(e, sim.truth)].fz_n for e in clipped)


def test_load_change_within_a_revolution():
    """The load steps 500 -> 900 N while r1 is at the patch centre (start angle 0: the
    truth's revolution boundary at the patch): that revolution mixes two states; it is
    flagged poor_fit and its Fz lies between the two loads."""
    segs = (
        Segment(revolutions=6, fz_n=500.0, speed_mps=30 * KMH, slip_ratio=0.01),
        Segment(revolutions=6, fz_n=900.0, speed_mps=30 * KMH, slip_ratio=0.01),
    )
    sc = scenario(segments=segs, start_angle_rad=0.0)
    sim = simulate(sc, seed=2)
    ests = run_record(sim.record, TIRE, channels=["r1.circ"]).estimates
    t_step = sim.truth[6].t_start_s
    mixed = [e for e in ests if e.t_start_s < t_step < e.t_end_s]
    assert len(mixed) == 1
    e = mixed[0]
    print(e.fz_n, e.misfit, e.flags)
    assert e.flags & FLAG_POOR_FIT
    assert 500.0 < e.fz_n < 900.0
    others = [x for x in ests if x is not e]
    assert flag_rate(others) <= 0.1


@pytest.mark.parametrize(
    ("kw", "bound"), [({"shape": "flat"}, 0.005), ({"shape": "peaked"}, 0.005), ({"kappa": 0.5}, 0.01)]
)
def test_pressure_laws_where_fz_has_seven_terms(kw, bound):
    """45 km/h, 1 kHz: 6.6 samples across the 0.18 rad patch, where a quiet channel's Fz comes
    from a 7-term fit (FrtmFitter.fz_terms_for), and the patch breaks the parabola it assumes.
    Measured (2 ue, 16 revolutions): flat +0.06 %, peaked +0.02 % (the 6-term Fz: +0.01,
    -0.00 %), bound 0.5 %; the shifted centroid -0.51 % (6 terms: -0.29 %: the 7th term follows
    the skew less well), bound 1 %. Fx comes from the 6-term fit either way."""
    loads = patch_loads(TIRE, 700.0, 0.18, **kw)
    fitter = FrtmFitter(TIRE)
    ests, polished = [], 0
    for r in revolutions(TIRE, 45, loads):
        ests.append(fitter.estimate(r))
        polished += math.isfinite(fitter.last_fit.fz_polished_n)
    assert polished >= len(ests) - 2  # the first revolutions: no pooled noise yet
    fz_err = np.mean([e.fz_n for e in ests]) / 700.0 - 1.0
    fx_err = (np.mean([e.fx_n for e in ests]) - loads[3]) / 700.0
    print(kw, fz_err, fx_err)
    assert abs(fz_err) < bound and abs(fx_err) < 0.03
