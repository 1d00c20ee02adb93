"""Estimates a team can trust: calibrated uncertainties and a misfit test that fires when the
tire file is wrong (seeded simulations with known truth, both sample rates)."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from itire.daq.bridge import BridgeParams, rails_ue
from itire.estimator.frtm_fit import FrtmFitter, fit_revolution
from itire.estimator.metrics import match_truth
from itire.estimator.pipeline import run_record
from itire.estimator.segmentation import segment_record
from itire.layout import Rosette, SensorLayout
from itire.records import FLAG_POOR_FIT, FLAG_SATURATED
from itire.simulator.generate import simulate
from itire.simulator.scenario import KMH, MeasurementParams, Scenario, Segment
from itire.tire import TireParams

TABLE2_DAMPED = TireParams(cw=100.0, cv=100.0)
MOUNT_5DEG = SensorLayout((Rosette("r1", math.radians(5.0)),))  # simulated; the fit assumes 0
OTHER = TireParams(b=0.2, h=0.0025, EI=0.05, R=0.26, kw=6.0e5, kv=1.5e5, cw=60.0, cv=60.0, p0=1.3e5)


def scenario(tire, fs, speed_kmh, noise, revolutions=8, loads=((450, 0.015), (850, -0.02)), **kw):
    segs = tuple(
        Segment(revolutions=revolutions, fz_n=fz, speed_mps=speed_kmh * KMH, slip_ratio=s, mu_s=0.8, mu_d=0.6)
        for fz, s in loads
    )
    meas = MeasurementParams(ideal=False, noise_ue_rms=noise)
    return Scenario(name="trust", segments=segs, sample_rate_hz=fs, tire=tire, measurement=meas, **kw)


def estimates(sc: Scenario, fit_tire: TireParams, seed: int):
    sim = simulate(sc, seed=seed)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(fit_tire)
    return sim, [fitter.estimate(r) for r in revs]


@lru_cache(maxsize=1)
def coverage_campaign():
    """z = (estimate - truth) / sd for every revolution: 2 tires x 2 rates x 3 speeds x 2 noises."""
    zs = []
    for ti, tire in enumerate((TABLE2_DAMPED, OTHER)):
        for fs in (1000.0, 2000.0):
            for v in (20, 60, 110):
                for noise in (1.0, 5.0):
                    seed = ti * 1000 + int(fs) + v + int(noise)
                    sim, ests = estimates(scenario(tire, fs, v, noise), tire, seed=seed)
                    for e in ests:
                        assert math.isfinite(e.fz_n) and math.isfinite(e.fz_sd_n) and e.fz_sd_n > 0
                        t = sim.truth[match_truth(e, sim.truth)]
                        zs.append(((e.fz_n - t.fz_n) / e.fz_sd_n, (e.fx_n - t.fx_n) / e.fx_sd_n))
    return np.array(zs)


def test_true_load_within_two_sigma_for_90_to_98_percent():
    z = coverage_campaign()
    assert len(z) >= 24 * 14  # every configuration gave (nearly) all its revolutions
    cover = np.mean(np.abs(z) <= 2.0, axis=0)
    print(f"coverage at 2 sigma over {len(z)} revolutions: Fz {cover[0]:.3f}, Fx {cover[1]:.3f}")
    assert 0.90 <= cover[0] <= 0.98
    assert 0.90 <= cover[1] <= 0.98


def test_uncertainty_grows_as_the_samples_shrink():
    """Same loads and noise, fewer samples per revolution: larger fz_sd_n and fx_sd_n."""
    sd = []
    for v in (20, 60, 120):
        _, ests = estimates(scenario(TABLE2_DAMPED, 1000.0, v, 2.0, loads=((700, 0.02),)), TABLE2_DAMPED, 7)
        sd.append((np.median([e.fz_sd_n for e in ests]), np.median([e.fx_sd_n for e in ests])))
    sd = np.array(sd)
    assert np.all(np.diff(sd[:, 0]) > 0) and np.all(np.diff(sd[:, 1]) > 0)


ANOTHER = TireParams(b=0.2, h=0.003, EI=0.08, R=0.26, kw=9.0e5, kv=0.6e5, cw=60.0, cv=60.0, p0=1.3e5)


def poor_fit_rate(sc: Scenario, fit_tire: TireParams, seed: int = 3, rails=None) -> float:
    sim = simulate(sc, seed=seed)
    res = run_record(sim.record, fit_tire, channels=["r1.circ"], rails_ue=rails)
    ests = res.estimates
    assert len(ests) >= 14 and all(math.isfinite(e.fz_n) for e in ests)
    return float(np.mean([bool(e.flags & FLAG_POOR_FIT) for e in ests]))


@pytest.mark.parametrize("fs", [1000.0, 2000.0])
@pytest.mark.parametrize("speed_kmh", [30, 80])
def test_poor_fit_when_the_model_is_wrong(fs, speed_kmh):
    """2 ue noise: another tire's strain, a 20 % pressure error, a rosette 5 deg off its mount
    angle, clipping at the ADC rail: poor_fit on >= 90 % of revolutions."""
    b = BridgeParams(adc_full_scale_v=0.27)  # rail ~2080 ue: the 850 N peaks clip
    clipped = scenario(TABLE2_DAMPED, fs, speed_kmh, 2.0, loads=((850, 0.015), (900, -0.02)))
    clipped = replace(clipped, measurement=replace(clipped.measurement, bridge=b))
    cases = {
        "another tire": (scenario(ANOTHER, fs, speed_kmh, 2.0), None),
        "pressure +20 %": (scenario(TABLE2_DAMPED.with_(p0=1.2e5), fs, speed_kmh, 2.0), None),
        "mount +5 deg": (scenario(TABLE2_DAMPED, fs, speed_kmh, 2.0, layout=MOUNT_5DEG), None),
        "clipping": (clipped, rails_ue(b)),
    }
    rates = {k: poor_fit_rate(sc, TABLE2_DAMPED, rails=r) for k, (sc, r) in cases.items()}
    print(fs, speed_kmh, rates)
    assert all(r >= 0.9 for r in rates.values()), rates


@pytest.mark.parametrize("fs", [1000.0, 2000.0])
@pytest.mark.parametrize("noise", [1.0, 5.0])
def test_matching_tire_file_rarely_flagged(fs, noise):
    """The right tire file, 1-5 ue noise, 20-120 km/h: poor_fit on <= 5 % of revolutions."""
    rates = [
        poor_fit_rate(scenario(TABLE2_DAMPED, fs, v, noise, revolutions=10), TABLE2_DAMPED, seed=11 + v)
        for v in (20, 60, 120)
    ]
    print(fs, noise, rates)
    assert np.mean(rates) <= 0.05


@pytest.mark.parametrize(("speed_kmh", "bound"), [(30, 0.015), (90, 0.025)])
def test_contact_length_is_identified(speed_kmh, bound):
    """5 ue, 1 kHz: the reported contact length against the applied patch (rms over the
    revolutions). At 90 km/h the patch spans ~3 samples and the full basis would give ~5 %
    rms: the contact length comes from the uniform-tau refit there (FrtmFitter.contact)."""
    sc = scenario(TABLE2_DAMPED, 1000.0, speed_kmh, 5.0, revolutions=16, loads=((700, 0.02),))
    sim, ests = estimates(sc, TABLE2_DAMPED, 4)
    rel = []
    for e in ests:
        t = sim.truth[match_truth(e, sim.truth)]
        rel.append(e.contact_length_m / (2 * sc.tire.R * math.sin(t.patch_half_angle_rad)) - 1)
    assert len(rel) >= 14
    assert float(np.sqrt(np.mean(np.square(rel)))) < bound


def test_one_sample_at_the_rail_flags_its_revolution_saturated():
    """Offline (a strain CSV has no counts): one sample within half a count of the ADC rail
    flags the revolution holding it saturated (and poor_fit), no other."""
    sc = scenario(TABLE2_DAMPED, 1000.0, 30, 2.0)
    sim = simulate(sc, seed=9)
    rec = sim.record
    rails = rails_ue(BridgeParams())
    j = rec.channels.index("r1.circ")
    strain = rec.strain_ue.copy()
    k = int(np.searchsorted(rec.time_s, 0.5 * (sim.truth[5].t_start_s + sim.truth[5].t_end_s)))
    strain[k + 40, j] = rails[1]  # a single sample at the upper rail, away from the peak
    rec = replace(rec, strain_ue=strain)
    ests = run_record(rec, TABLE2_DAMPED, channels=["r1.circ"], rails_ue=rails).estimates
    hit = [e for e in ests if e.t_start_s <= rec.time_s[k + 40] <= e.t_end_s]
    assert len(hit) == 1 and hit[0].flags & FLAG_SATURATED and hit[0].flags & FLAG_POOR_FIT
    assert not any(e.flags & FLAG_SATURATED for e in ests if e is not hit[0])
    # without the rails (no bridge known) nothing is flagged saturated
    ests = run_record(rec, TABLE2_DAMPED, channels=["r1.circ"]).estimates
    assert not any(e.flags & FLAG_SATURATED for e in ests)


@pytest.mark.parametrize("offset_deg", [10.0, 15.0, 60.0, 170.0])
def test_cold_start_finds_the_patch_anywhere(offset_deg):
    """A rosette mounted far from where the layout says: the cold start searches the patch
    centre over the whole revolution, so the forces stay right (the mount check flags it)."""
    lay = SensorLayout((Rosette("r1", math.radians(offset_deg)),))
    sc = scenario(TABLE2_DAMPED, 1000.0, 30, 2.0, revolutions=6, loads=((700, 0.02),), layout=lay)
    sim = simulate(sc, seed=1)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(TABLE2_DAMPED)
    fx_true = sim.truth[0].fx_n
    for r in revs[1:]:
        # 6 tau terms, the most a search uses (FrtmFitter polishes Fz with a 7th from a fit's patch)
        omega = 2 * math.pi / r.dt_turn_s
        cold = fit_revolution(fitter.model, r.theta_rad, r.strain_ue, None, omega, n_terms=6)
        assert cold.converged
        assert cold.fz_n == pytest.approx(700.0, rel=0.005)
        assert abs(cold.fx_n - fx_true) < 0.02 * 700.0
        assert abs(math.degrees(cold.theta_c) + offset_deg) < 1.0  # the patch is offset_deg behind
        assert fitter.estimate(r).flags & FLAG_POOR_FIT  # the mount check
