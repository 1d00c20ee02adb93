"""FRTM-fit on the bending strain model: the paper's numerical tests, noise + offset,
timing segmentation, warm start, regeneration."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

import itire.estimator.frtm_fit as ff
from itire.estimator.frtm_fit import FrtmFitter, fit_model, fit_revolution, legendre
from itire.estimator.metrics import level_errors, max_level_errors
from itire.estimator.pipeline import run_record
from itire.estimator.regenerate import regenerate_revolution
from itire.estimator.segmentation import segment_record
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, load_scenario

NOISY = MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0)


@lru_cache(maxsize=8)
def run(test: str, model: str = "bending", noisy: bool = False):
    kw = {"measurement": NOISY} if noisy else {}
    sc = load_scenario(test, strain_model=model, **kw)
    return sc, simulate(sc, seed=0)


@lru_cache(maxsize=16)
def estimated(test: str, noisy: bool = False, segmentation: str = "auto", model: str = "bending"):
    sc, sim = run(test, model, noisy)
    return run_record(
        sim.record, sc.tire, "frtm-fit", ["r1.circ"], strain_model=model, segmentation=segmentation
    )


def max_err(test, noisy=False, segmentation="auto", model="bending"):
    _, sim = run(test, model, noisy)
    res = estimated(test, noisy, segmentation, model)
    finite = [e for e in res.estimates if math.isfinite(e.fz_n) and math.isfinite(e.fx_n)]
    # every revolution the segmenter cut has a finite estimate (a level without one is inf)
    assert len(finite) == len(res.revolutions["r1.circ"]) >= len(sim.truth) - 2
    return max_level_errors(level_errors(res.estimates, sim.truth, "r1.circ"))


@pytest.mark.parametrize("test", ["paper-test-1", "paper-test-2"])
def test_noise_free_meets_the_papers_figures(test):
    err = max_err(test)
    assert err["fz_pct"] <= 0.1
    assert err["fx_pct"] <= 0.62
    assert err["speed_pct"] <= 0.01


@pytest.mark.parametrize("test", ["paper-test-1", "paper-test-2"])
def test_noise_and_offset(test):
    """5 ue rms white noise + 100 ue offset through the bridge/ADC chain (seed 0)."""
    err = max_err(test, noisy=True)
    assert err["fz_pct"] <= 0.5
    assert err["fx_pct"] <= 3.0


def test_fit_reports_patch_contact_length_residual():
    """Patch half-angle and contact length against what the simulator applied (not against
    the formula the estimator uses)."""
    sc, sim = run("paper-test-1")
    res = estimated("paper-test-1")
    truth = {t.revolution: t for t in sim.truth}
    assert len(res.estimates) >= len(sim.truth) - 1
    for e in res.estimates:
        t = truth[e.revolution]
        assert e.patch_half_angle_rad == pytest.approx(t.patch_half_angle_rad, rel=0.02)
        applied_chord = 2 * sc.tire.R * math.sin(t.patch_half_angle_rad)
        assert e.contact_length_m == pytest.approx(applied_chord, rel=0.02)
        assert e.residual_ue < 0.01 * np.std(res.revolutions["r1.circ"][0].strain_ue) * 10
        assert e.flags == 0
        assert e.method == "frtm-fit"


def test_timing_segmentation_without_angle():
    """No angle column: the patch-centre angle is a fitted unknown, so Fx survives."""
    err = max_err("paper-test-1", segmentation="timing")
    assert err["fz_pct"] <= 0.1
    assert err["fx_pct"] <= 0.62
    assert err["speed_pct"] <= 0.05


def test_paper_model_option():
    err = max_err("paper-test-2", model="paper")
    assert err["fz_pct"] <= 0.1 and err["fx_pct"] <= 1.1


def test_warm_start_agrees_with_cold_fit():
    sc, sim = run("paper-test-1", "bending", True)
    res = estimated("paper-test-1", True)
    model = fit_model(sc.tire, "bending")
    for rev in res.revolutions["r1.circ"][12:16]:
        warm = res.fits[("r1.circ", rev.index)]
        # the same tau terms as the warm fit (FrtmFitter.terms_for), from a cold start
        cold = fit_revolution(model, rev.theta_rad, rev.strain_ue, None, n_terms=len(warm.tau_coef))
        assert warm.converged and cold.converged
        assert warm.fz_n == pytest.approx(cold.fz_n, abs=0.05)
        assert warm.fx_n == pytest.approx(cold.fx_n, abs=0.2)


def test_offset_is_fitted_not_integrated():
    sc, sim = run("paper-test-1", "bending", True)
    res = estimated("paper-test-1", True)
    offsets = [f.offset_ue for f in res.fits.values()]
    assert np.mean(offsets) == pytest.approx(100.0, abs=3.0)


def test_regenerated_strain_matches_the_measurement():
    """The paper's Figs. 13/21: the FRTM regenerated from the estimates overlays the strain."""
    sc, sim = run("paper-test-1")
    res = estimated("paper-test-1")
    model = fit_model(sc.tire, "bending")
    by_index = {e.revolution: e for e in res.estimates}
    for rev in res.revolutions["r1.circ"][::10]:
        reg = regenerate_revolution(model, rev, by_index[rev.index], res.fits[("r1.circ", rev.index)])
        assert reg.r2 > 0.9999
        assert reg.rms_ue == pytest.approx(by_index[rev.index].residual_ue, rel=1e-6)
    # from the forces alone (uniform tau): still a close overlay
    rev = res.revolutions["r1.circ"][15]
    reg = regenerate_revolution(model, rev, by_index[rev.index])
    assert reg.r2 > 0.99


def test_too_few_samples_for_the_parameters_still_report_speed():
    """No fixed sample minimum: a revolution with fewer samples than fitted parameters + 2
    gives NaN forces flagged short, and the speed from its period all the same."""
    from itire.errors import EstimationError
    from itire.records import FLAG_SHORT, Revolution

    sc, _ = run("paper-test-1")
    rev = Revolution(0, "r1.circ", np.arange(6.0), np.zeros(6), np.linspace(-3, 3, 6), 5.0, 0.04, True)
    fitter = FrtmFitter(sc.tire)
    with pytest.raises(EstimationError, match="needs"):
        fitter.fit(rev)
    est = fitter.estimate(rev)
    assert math.isnan(est.fz_n) and est.flags & FLAG_SHORT
    assert est.speed_mps == pytest.approx(2 * math.pi * sc.tire.R / 0.04)


def test_legendre_basis():
    x = np.linspace(-1, 1, 5)
    P = legendre(x, 3)
    assert np.allclose(P[2], 0.5 * (3 * x**2 - 1))


def test_warm_search_is_short_and_ends_at_the_minimum(monkeypatch):
    """The Newton search (exact Hessian of the projected cost): a warm fit of a steady
    revolution takes 2-3 evaluations, and where it stops (predicted decrease left <= 0.02 s^2)
    the forces are those of a search run to full convergence within 0.15 sigma (the old
    Levenberg-Marquardt search on the Gauss-Newton curvature took 15-17 on this case)."""
    sc, sim = run("paper-test-1", "bending", True)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(sc.tire)
    for r in revs[:2]:
        fitter.fit(r)
    evals, starts = [], []
    for r in revs[2:10]:  # one load level (250 N), warm from the previous revolution
        starts.append(fitter._warm[r.channel][:2])
        evals.append(fitter.fit(r).n_eval)
    assert len(evals) == 8 and float(np.median(evals)) <= 4.0, evals
    quick = [
        fit_revolution(fitter.model, r.theta_rad, r.strain_ue, s)
        for r, s in zip(revs[2:10], starts, strict=True)
    ]
    monkeypatch.setattr(ff, "STOP_FRACTION", 0.0)
    full = [
        fit_revolution(fitter.model, r.theta_rad, r.strain_ue, s, max_iter=200, rtol=1e-14, xtol=1e-10)
        for r, s in zip(revs[2:10], starts, strict=True)
    ]
    assert all(f.converged for f in full)
    for q, f in zip(quick, full, strict=True):
        assert f.rss <= q.rss * (1 + 1e-9)  # the full search is at least as low ...
        assert abs(q.fz_n - f.fz_n) <= 0.15 * f.fz_sd_n  # ... and no different within the noise
        assert abs(q.fx_n - f.fx_n) <= 0.15 * f.fx_sd_n
        assert f.n_eval > q.n_eval


def _fz_bound_1ue(model, rev, phi_r: float, n_terms: int) -> float:
    """Cramer-Rao bound of Fz (N) at 1 ue white noise for the model of ``n_terms`` tau terms at the
    true patch (``phi_r``, centre at 0: angle reference), every fitted parameter free (Fz, tau,
    offset, phi_r, theta_c); the linear unknowns projected from the noise-free strain."""
    omega = 2 * math.pi / rev.dt_turn_s
    nb = 1 + n_terms
    B, dphi, dth = model.basis(phi_r, rev.theta_rad, derivatives=True, omega=omega)
    A = np.column_stack([B[:, :nb], np.ones(len(rev.theta_rad))])
    cb = np.linalg.lstsq(A, rev.strain_ue, rcond=None)[0][:nb]
    J = np.column_stack([A, dphi[:, :nb] @ cb, -(dth[:, :nb] @ cb)])
    return float(np.sqrt(np.linalg.inv(J.T @ J)[0, 0]))


@pytest.mark.parametrize(
    ("speed_kmh", "rate_hz", "terms", "limit"),
    [(10, 1000.0, (6, 6), 0.6), (30, 2000.0, (6, 6), 0.6), (90, 2000.0, (6, 7), 1.15)],
)
def test_quiet_channel_fz_bias_below_its_bound(speed_kmh, rate_hz, terms, limit):
    """The tau basis's truncation bias in Fz, from noise-free revolutions of a brush-model patch
    with a sliding zone (1000 N / -0.015 and 700 N / +0.02, damped tire, angle reference), the
    two levels where it is largest, against the Cramer-Rao bound at 1 ue on a quiet channel
    (rms over the revolutions). Many samples across the patch (10 km/h 1 kHz, 30 km/h 2 kHz,
    >= 12): 6 terms polished from the 5-term search, measured 0.54 and 0.48 x the bound (5 terms
    alone, as before: 1.38 and 2.02 x); 5.5-9 samples (90 km/h 2 kHz): Fz from a 7-term fit,
    1.05 x (6 terms alone: 1.66 x). The terms the fitter chose are checked (``terms``: forces,
    Fz)."""
    from itire.estimator.metrics import match_truth
    from itire.simulator.scenario import KMH, Scenario, Segment
    from itire.tire import TireParams

    tire = TireParams(cw=100.0, cv=100.0)
    segs = tuple(
        Segment(revolutions=8, fz_n=fz, speed_mps=speed_kmh * KMH, slip_ratio=s, mu_s=0.8, mu_d=0.6)
        for fz, s in ((1000.0, -0.015), (700.0, 0.02))
    )
    sc = Scenario("bias", segs, sample_rate_hz=rate_hz, tire=tire, measurement=MeasurementParams(ideal=True))
    sim = simulate(sc, seed=0)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(tire)
    err, bound, used = [], [], set()
    for r in revs:
        e = fitter.estimate(r)
        t = sim.truth[match_truth(e, sim.truth)]
        if r.index % 8 < 2:  # each level's first two: the warm start and the noise pool settle
            continue
        f = fitter.last_fit
        nz = fitter.fz_terms_for(r, t.patch_half_angle_rad)
        used.add((len(f.tau_coef), nz if math.isfinite(f.fz_polished_n) else len(f.tau_coef)))
        err.append(e.fz_n - t.fz_n)
        bound.append(_fz_bound_1ue(fitter.model, r, t.patch_half_angle_rad, nz))
    rms, crb = float(np.sqrt(np.mean(np.square(err)))), float(np.sqrt(np.mean(np.square(bound))))
    assert len(err) == 12 and all(math.isfinite(x) for x in err)
    assert used == {terms}
    assert rms <= limit * crb


def test_noisy_channel_keeps_the_single_search():
    """A channel above QUIET_NOISE_UE (5 ue) is fitted in one search as before: 5 tau terms with
    many samples across the patch, no second stage, no separate Fz fit (the logger's time)."""
    sc, sim = run("paper-test-1", "bending", True)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(sc.tire)
    for r in revs[:12]:
        fitter.estimate(r)
        f = fitter.last_fit
        assert fitter.stages_for(r, f.phi_r) == (5, None)
        assert len(f.tau_coef) == 5 and math.isnan(f.fz_polished_n)
