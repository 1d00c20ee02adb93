"""The FRTM fit's search at the car's top speed: the patch-centre prior from the angle
reference and the two-stage search's warm start (1 kHz, 90-130 km/h: 2-4 samples across the
patch). Seeded simulations with known truth; the damped Table 2 tire and its own file."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

import itire.estimator.frtm_fit as ff
from itire.estimator.frtm_fit import CentrePrior, FrtmFitter, fit_revolution
from itire.estimator.metrics import match_truth, truth_levels
from itire.estimator.segmentation import segment_record
from itire.layout import Rosette, SensorLayout
from itire.records import FLAG_POOR_FIT
from itire.simulator.generate import simulate
from itire.simulator.scenario import KMH, MeasurementParams, Scenario, Segment
from itire.tire import TireParams

TIRE = TireParams(cw=100.0, cv=100.0)
LOADS = ((400.0, 0.01), (700.0, 0.02), (1000.0, -0.015), (600.0, 0.0))  # bench_estimator_speed's
WRONG_PATCH_RAD = 0.01  # |theta_c| beyond this (0.57 deg, 7 % of a sample at 120 km/h): a wrong patch


def scenario(speed_kmh, noise, revolutions, loads=LOADS, layout=None) -> Scenario:
    segs = tuple(
        Segment(revolutions=revolutions, fz_n=fz, speed_mps=speed_kmh * KMH, slip_ratio=s, mu_s=0.8, mu_d=0.6)
        for fz, s in loads
    )
    kw = {} if layout is None else {"layout": layout}
    meas = MeasurementParams(ideal=False, noise_ue_rms=noise)
    return Scenario(name="search", segments=segs, tire=TIRE, measurement=meas, **kw)


def run(sc: Scenario, seed: int):
    """(theta_c, Fz error, Fx error, poor_fit, evaluations, truth level) per revolution, the
    fitter, the revolutions."""
    sim = simulate(sc, seed=seed)
    lv = truth_levels(sim.truth)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(TIRE)
    out = []
    for r in revs:
        e = fitter.estimate(r)
        i = match_truth(e, sim.truth)
        t = sim.truth[i]
        f = fitter.last_fit
        poor = bool(e.flags & FLAG_POOR_FIT)
        out.append((f.theta_c, e.fz_n - t.fz_n, e.fx_n - t.fx_n, poor, f.n_eval, lv[i]))
    a = np.array(out)
    assert len(a) >= sc.revolutions - 2 and np.all(np.isfinite(a[:, 1:3]))
    return a, fitter, revs


@lru_cache(maxsize=4)
def one_revolution():
    """A 400 N revolution at 120 km/h, 1 kHz, 5 ue (43 samples) and the fitter's model."""
    _, fitter, revs = run(scenario(120, 5.0, 6, loads=((400.0, 0.01),)), seed=2)
    return revs[3], fitter.model


def test_centre_prior_is_the_maximum_a_posteriori_estimate():
    """With a CentrePrior the search minimises RSS + noise^2 ((theta_c - c) / sd)^2: no nearby
    point is lower; theta_c moves toward the prior's centre, its sd shrinks, and rss is the
    data's own residual at the fitted point."""
    rev, model = one_revolution()
    omega = 2 * math.pi / rev.dt_turn_s
    free = fit_revolution(model, rev.theta_rad, rev.strain_ue, (0.13, 0.0), omega, n_terms=3, search_terms=1)
    prior = CentrePrior(centre_rad=free.theta_c + 0.02, sd_rad=0.005, noise_ue=5.0)
    fit = fit_revolution(
        model, rev.theta_rad, rev.strain_ue, (0.13, 0.0), omega, n_terms=3, search_terms=1, centre_prior=prior
    )
    assert fit.converged

    def at(phi_r, theta_c):  # the data's RSS with the linear unknowns projected at a fixed point
        start = (phi_r, theta_c)
        return fit_revolution(model, rev.theta_rad, rev.strain_ue, start, omega, n_terms=3, max_iter=0).rss

    def objective(phi_r, theta_c):
        return at(phi_r, theta_c) + prior.weight * (theta_c - prior.centre_rad) ** 2

    best = objective(fit.phi_r, fit.theta_c)
    assert fit.rss == pytest.approx(at(fit.phi_r, fit.theta_c), rel=1e-9)  # no penalty in rss
    s2 = fit.rss / fit.dof
    for dp, dt in ((0.004, 0.0), (-0.004, 0.0), (0.0, 0.004), (0.0, -0.004)):
        assert objective(fit.phi_r + dp, fit.theta_c + dt) > best - 0.05 * s2
    assert abs(fit.theta_c - prior.centre_rad) < abs(free.theta_c - prior.centre_rad) - 0.005
    assert fit.theta_c_sd < min(free.theta_c_sd, prior.sd_rad)


@pytest.mark.parametrize("seed", [1, 2])
def test_prior_keeps_the_patch_where_the_channel_has_it_at_120_kmh(seed, monkeypatch):
    """120 km/h, 1 kHz, 5 ue, four levels of 25 revolutions: without the prior the least squares
    puts the patch more than 0.01 rad off on ~6 % of the revolutions (a lower cost at a wrong
    patch, Fz up to 8 % off); with it on <= 2 %, and the forces' rms error is no larger."""
    sc = scenario(120, 5.0, 25)
    with_prior, _, _ = run(sc, seed)
    monkeypatch.setattr(ff, "CENTRE_PRIOR_MIN", 10**9)  # never enough history: no prior
    without, _, _ = run(sc, seed)
    n = len(with_prior)
    wrong_with = int(np.sum(np.abs(with_prior[:, 0]) > WRONG_PATCH_RAD))
    wrong_without = int(np.sum(np.abs(without[:, 0]) > WRONG_PATCH_RAD))
    assert wrong_without >= 0.04 * n, wrong_without  # the problem is there without the prior
    assert wrong_with <= 0.02 * n, wrong_with
    rms = lambda a, k: float(np.sqrt(np.mean(a[:, k] ** 2)))  # noqa: E731
    assert rms(with_prior, 1) <= rms(without, 1) * 1.02
    assert rms(with_prior, 2) <= rms(without, 2) * 1.02


def test_prior_learns_a_small_mount_offset_and_a_large_one_is_still_flagged():
    """120 km/h, 2 ue: a rosette 1 deg off its configured mount: the prior centres on the offset
    the data show (the forces as good as with a true mount); 5 deg off: poor_fit on every
    revolution (the mount check), and no prior is learnt from flagged revolutions."""
    loads = ((450.0, 0.015), (850.0, -0.02))
    errs = {}
    for deg in (0.0, 1.0, 5.0):
        lay = SensorLayout((Rosette("r1", math.radians(deg)),))
        a, fitter, revs = run(scenario(120, 2.0, 12, loads=loads, layout=lay), seed=7)
        errs[deg] = tuple(float(np.mean(x)) for x in (np.abs(a[:, 1]), np.abs(a[:, 2]), a[:, 3]))
        prior = fitter.centre_prior(revs[-1])
        if deg < 5.0:
            assert prior is not None
            assert abs(math.degrees(prior.centre_rad) + deg) < 0.25  # the patch deg behind r1's mount
        else:
            assert prior is None
    assert errs[0.0][2] == 0.0 and errs[1.0][2] <= 0.1
    assert errs[1.0][0] <= 1.25 * errs[0.0][0] and errs[1.0][1] <= 1.25 * errs[0.0][1]
    assert errs[5.0][2] >= 0.9


def test_first_stage_warm_start_at_120_kmh():
    """bench_estimator_speed's 120 km/h, 1 kHz, 5 ue row (seed 0): the fourth revolution's
    uniform-tau stage used to start at the last revolution's 3-term patch, 80 times the noise
    away in its own cost; it stalled there and the polish found a patch 0.03 rad off (Fz +8 %,
    the level's mean +0.97 %). Starting where the last first stage ended, no revolution is
    0.02 rad off and every level's mean Fz is within 0.5 %."""
    a, _, _ = run(scenario(120, 5.0, 12), seed=0)
    assert np.all(np.abs(a[:, 0]) < 0.02)
    for k, (fz, _) in enumerate(LOADS):
        level = a[a[:, 5] == k]
        assert len(level) >= 10
        assert abs(float(np.mean(level[:, 1]))) < 0.005 * fz


@pytest.mark.parametrize("seed", [3, 4])
def test_two_stage_search_stops_short_but_near_its_minimum(seed, monkeypatch):
    """120 km/h, 1 kHz, 5 ue: the two-stage search (uniform-tau stage stopped at 0.1 s^2 of
    predicted decrease left, polish at 0.05) takes <= 9.5 evaluations a warm revolution (main's
    search: 11.5 and 13.2 on these seeds), and its forces are those of the same search run to
    full convergence from the same start within 0.15 sigma (median; 0.35 sigma for 90 %), where
    that search converged at a cost no higher."""
    segs = tuple(
        Segment(revolutions=10, fz_n=fz, speed_mps=120 * KMH, slip_ratio=s, mu_s=0.8, mu_d=0.6)
        for fz, s in LOADS
    )
    sc = Scenario(
        name="stop", segments=segs, tire=TIRE, measurement=MeasurementParams(ideal=False, noise_ue_rms=5.0)
    )
    revs = segment_record(simulate(sc, seed=seed).record, ["r1.circ"])["r1.circ"]
    calls = []
    plain = ff.fit_revolution

    def spy(*args, **kw):
        res = plain(*args, **kw)
        calls.append((args, kw, res))
        return res

    monkeypatch.setattr(ff, "fit_revolution", spy)
    fitter = FrtmFitter(TIRE)
    warm = []
    for r in revs:
        calls.clear()
        fitter.estimate(r)
        if r.index > 0 and len(calls) == 1:  # a warm fit that needed no restart
            warm.append(calls[0])
    assert len(warm) >= 0.9 * (len(revs) - 1)
    evals = [res.n_eval for _, kw, res in warm]
    assert all(kw.get("search_terms") is not None for _, kw, _ in warm)  # two-stage at 120 km/h
    assert float(np.mean(evals)) <= 9.5, np.mean(evals)
    monkeypatch.setattr(ff, "STOP_FRACTION", 0.0)
    monkeypatch.setattr(ff, "SEARCH_STOP", 0.0)
    monkeypatch.setattr(ff, "POLISH_STOP", 0.0)
    dz, dx = [], []
    for args, kw, quick in warm[6:]:  # from the seventh: the centre prior is on
        full = plain(*args, **{**kw, "max_iter": 200, "rtol": 1e-14, "xtol": 1e-10})
        if full.converged and full.rss <= quick.rss * (1 + 1e-9):
            dz.append(abs(quick.fz_n - full.fz_n) / full.fz_sd_n)
            dx.append(abs(quick.fx_n - full.fx_n) / full.fx_sd_n)
    assert len(dz) >= 0.75 * len(warm[6:])
    for d in (dz, dx):
        assert float(np.median(d)) <= 0.15 and float(np.percentile(d, 90)) <= 0.35, (np.median(d), max(d))


def _quiet_runs(seed: int, loads, revolutions: int) -> np.ndarray:
    """(Fz, Fx, Fz sd, Fx sd, evaluations, contact phi_r, phi_r sd) of each warm revolution at
    10 km/h, 1 kHz, 1 ue (a quiet channel: a 5-term search, 6-term polish)."""
    sc = scenario(10, 1.0, revolutions, loads=loads)
    revs = segment_record(simulate(sc, seed=seed).record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(TIRE)
    out = []
    for r in revs:
        e = fitter.estimate(r)
        f = fitter.last_fit
        if r.index > 0:
            out.append((e.fz_n, e.fx_n, e.fz_sd_n, e.fx_sd_n, f.n_eval, f.contact_phi_r, f.phi_r_sd))
    return np.array(out)


def _same_forces(a: np.ndarray, b: np.ndarray, median: float = 0.05, worst: float = 0.3) -> None:
    assert len(a) == len(b) >= 18
    for d in (np.abs(a[:, 0] - b[:, 0]) / b[:, 2], np.abs(a[:, 1] - b[:, 1]) / b[:, 3]):
        assert float(np.median(d)) <= median and float(np.max(d)) <= worst, (np.median(d), np.max(d))


@pytest.mark.parametrize("seed", [5, 6])
def test_polish_starts_where_the_last_polish_went(seed, monkeypatch):
    """A quiet channel's polish starts at its first stage's end plus where the last revolution's
    polish went from its own (FrtmFitter._polish_offset): fewer evaluations (6.6 -> 5.1 a
    revolution over six seeds) than the polish from the first stage's end, and the same forces
    within 0.05 sigma (median; 0.3 sigma for all): both stop near the same minimum."""
    loads = ((400.0, 0.01), (700.0, 0.02))
    offset = _quiet_runs(seed, loads, 10)
    monkeypatch.setattr(FrtmFitter, "_polish_offset", staticmethod(lambda pool, search: None))
    plain = _quiet_runs(seed, loads, 10)
    assert np.mean(offset[:, 4]) <= 0.85 * np.mean(plain[:, 4]), (np.mean(offset[:, 4]), np.mean(plain[:, 4]))
    _same_forces(offset, plain)


@pytest.mark.parametrize("seed", [5, 6])
def test_quiet_first_stage_ends_on_its_newton_step(seed, monkeypatch):
    """A quiet channel's 5-term first stage gives only the patch (the contact length and the
    polish's start): it stops on its Newton step, unevaluated, once <= SEARCH_NEWTON s^2 is left
    (measured 0.73-0.78x the evaluations of the search that evaluates the step's end first; 0.79-0.85x
    at SEARCH_NEWTON = 2). The contact patch moves by a small fraction of its sd (median measured
    <= 6e-4 sigma, mean 0.13-0.16) and the polished forces stay (median <= 0.005 sigma, all <= 0.04)."""
    loads = ((400.0, 0.01), (700.0, 0.02))
    newton = _quiet_runs(seed, loads, 10)
    monkeypatch.setattr(ff, "SEARCH_NEWTON", 0.0)
    plain = _quiet_runs(seed, loads, 10)
    assert np.mean(newton[:, 4]) <= 0.92 * np.mean(plain[:, 4]), (np.mean(newton[:, 4]), np.mean(plain[:, 4]))
    dphi = np.abs(newton[:, 5] - plain[:, 5]) / plain[:, 6]
    assert float(np.median(dphi)) <= 0.05 and float(np.mean(dphi)) <= 0.2, (np.median(dphi), np.mean(dphi))
    _same_forces(newton, plain)


@pytest.mark.parametrize("seed", [5, 6])
def test_polish_offset_from_a_recent_revolution_at_that_load(seed, monkeypatch):
    """After a load change the last revolution's polish offset is another load's (the 6-term patch
    lies -0.001 rad from the 5-term one at 400 N, +0.004 at 1000 N): the polish starts from the
    offset of a recent revolution whose first stage ended at this patch (within POLISH_OFFSET_MOVE).
    Alternating 400 N / 1000 N levels of 4 revolutions: from the third level on, <= 0.93x the
    evaluations of a fitter that keeps only the last offset (measured 0.81-0.88x), the same forces."""
    loads = ((400.0, 0.01), (1000.0, -0.015)) * 3
    pool = _quiet_runs(seed, loads, 4)
    monkeypatch.setattr(ff, "POLISH_OFFSET_POOL", 1)
    last = _quiet_runs(seed, loads, 4)
    assert np.mean(pool[8:, 4]) <= 0.93 * np.mean(last[8:, 4]), (np.mean(pool[8:, 4]), np.mean(last[8:, 4]))
    _same_forces(pool, last)


@pytest.mark.parametrize("seed", [5, 6])
def test_quiet_polish_ends_on_its_newton_step(seed, monkeypatch):
    """A quiet channel's polish ends on its Newton step once <= QUIET_NEWTON_END s^2 is left: the
    step's end is evaluated but not tested (no second derivatives, no gradient there). What it
    reports is a full evaluation's at that point: refitting at the reported patch with no search
    step (``max_iter=0``: the gradient's own Schur complement) gives the same Fz, Fx, RSS and sds
    (to 1e-9). Against the polish that tests every end (QUIET_NEWTON_END = 0), the forces stay within
    0.05 sigma (median; 0.3 for all) in no more evaluations."""
    loads = ((400.0, 0.01), (700.0, 0.02))
    sc = scenario(10, 1.0, 10, loads=loads)
    revs = segment_record(simulate(sc, seed=seed).record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(TIRE)
    checked = 0
    for r in revs:
        prior = fitter.centre_prior(r)
        fitter.estimate(r)
        f = fitter.last_fit
        assert f.stage_evals[0] >= 1  # (their sum is n_eval by construction: not a check)
        if r.index == 0 or f.contact_phi_r == f.phi_r:
            continue
        assert f.stage_evals[1] >= 1  # a two-stage search: its polish evaluated
        again = fit_revolution(
            fitter.model, r.theta_rad, r.strain_ue, (f.phi_r, f.theta_c), f.omega_rad_s,
            max_iter=0, n_terms=len(f.tau_coef), centre_prior=prior,
        )  # fmt: skip
        for name in ("fz_n", "fx_n", "rss", "fz_sd_n", "fx_sd_n", "phi_r_sd", "theta_c_sd"):
            assert getattr(again, name) == pytest.approx(getattr(f, name), rel=1e-9, abs=1e-12), name
        checked += 1
    assert checked >= 18
    newton = _quiet_runs(seed, loads, 10)
    monkeypatch.setattr(ff, "QUIET_NEWTON_END", 0.0)
    plain = _quiet_runs(seed, loads, 10)
    assert np.mean(newton[:, 4]) <= np.mean(plain[:, 4]), (np.mean(newton[:, 4]), np.mean(plain[:, 4]))
    _same_forces(newton, plain)


def _fz_runs(seed: int) -> np.ndarray:
    """(Fz, its sd, the Fz fit's evaluations) of each warm revolution at 90 km/h, 2 kHz, 1 ue (the
    four levels) that has a 7-term Fz fit (5.5-9 samples across the patch)."""
    sc = scenario(90, 1.0, 12)
    sc = Scenario(sc.name, sc.segments, sample_rate_hz=2000.0, tire=TIRE, measurement=sc.measurement)
    revs = segment_record(simulate(sc, seed=seed).record, ["r1.circ"])["r1.circ"]
    fitter = FrtmFitter(TIRE)
    out = []
    for r in revs:
        fitter.estimate(r)
        f = fitter.last_fit
        if r.index > 0 and math.isfinite(f.fz_polished_n):
            out.append((f.fz_polished_n, f.fz_polished_sd_n, f.stage_evals[2]))
    return np.array(out)


def test_fz_fit_steps_capped_in_phi_r(monkeypatch):
    """A quiet channel's 7-term Fz fit starts at the 6-term fit's end, where its cost is flat or
    indefinite in phi_r: its steps there move phi_r by at most FZ_STEP_MAX_CELLS of the grid
    (0.002 rad). Over 4 seeds of bench_estimator_speed's four levels: fewer evaluations in it
    (<= 0.92x; measured 0.86x) than with uncapped steps, the same Fz within 0.05 sigma (median;
    0.2 for 95 %; measured 0.00, 0.06 and 0.42 at most)."""
    capped = np.concatenate([_fz_runs(seed) for seed in range(4)])
    monkeypatch.setattr(ff, "FZ_STEP_MAX_CELLS", 0.0)
    free = np.concatenate([_fz_runs(seed) for seed in range(4)])
    assert len(capped) == len(free) >= 100
    assert np.mean(capped[:, 2]) <= 0.92 * np.mean(free[:, 2]), (np.mean(capped[:, 2]), np.mean(free[:, 2]))
    d = np.abs(capped[:, 0] - free[:, 0]) / free[:, 1]
    med, p95 = float(np.median(d)), float(np.percentile(d, 95))
    assert med <= 0.05 and p95 <= 0.2, (med, p95)
    assert float(np.max(d)) <= 0.6, np.max(d)  # one of 140 measured 0.42: the flat valley's other end
