"""Kalman/RTS smoothing across revolutions and fusion of the sensors of one wheel."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from itire.estimator.fusion import FUSED, fuse_revolution
from itire.estimator.pipeline import estimate_record
from itire.estimator.smoothing import (
    ForceSmoother,
    SmootherParams,
    kalman_step,
    measurement_noise,
    smooth_series,
    smooth_series_sd,
)
from itire.records import FLAG_OUTLIER, FLAG_SMOOTHED, Estimate
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, load_scenario


@lru_cache(maxsize=2)
def noisy_run():
    meas = MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0)
    sc = load_scenario("paper-test-1", measurement=meas)
    return sc, simulate(sc, seed=0)


def scatter(ests, truth, channel, attr):
    """Mean over constant-load levels of the std of (estimate - truth)."""
    tr = {t.revolution: t for t in truth}
    rows = [e for e in ests if e.channel == channel]
    d = np.array([getattr(e, attr) - getattr(tr[e.revolution], attr) for e in rows])
    lv = np.array([tr[e.revolution].fz_n for e in rows])
    return float(np.mean([d[lv == v].std() for v in np.unique(lv)]))


def test_pure_step_agrees_with_the_filterpy_class():
    rng = np.random.default_rng(3)
    z = np.column_stack([np.r_[np.full(15, 500.0), np.full(15, 750.0)], np.full(30, 120.0)])
    sd = np.column_stack([rng.uniform(2.0, 6.0, 30), rng.uniform(1.0, 4.0, 30)])
    sd[4] = np.nan  # no own uncertainty: the parameters' r
    z = z + rng.normal(0, 1.0, z.shape) * np.nan_to_num(sd, nan=3.0)
    z[7] = np.nan
    p = SmootherParams(q_fz_n=1.0, q_fx_n=0.5, r_fz_n=3.0, r_fx_n=3.0, gate=5.0)
    Q, R = p.matrices()
    cls = ForceSmoother(p)
    x = P = None
    restarts = []
    for k in range(len(z)):
        Rk = measurement_noise(R, *sd[k])
        x, P, r = kalman_step(x, P, z[k], Q, Rk, p.gate)
        fz, fx, r2 = cls.step(*z[k], *sd[k])
        assert (fz, fx) == pytest.approx(tuple(x), abs=1e-9)
        assert np.allclose(P, cls.kf.P, atol=1e-9)
        assert cls.sd == pytest.approx(tuple(np.sqrt(np.diag(P))), rel=1e-12)
        assert r == r2
        if r:
            restarts.append(k)
    assert restarts == [0, 15]  # the 250 N step restarts the filter, nothing else does
    assert measurement_noise(R, 2.0, np.nan)[0, 0] == 4.0 and measurement_noise(R, 2.0, np.nan)[1, 1] == 9.0


def test_smoother_takes_each_revolutions_variance_and_its_sd_is_calibrated():
    """Per-revolution sd as R: a revolution ten times noisier than its neighbours barely moves the
    smoothed level, and the posterior sd covers the truth (seeded, many series)."""
    rng = np.random.default_rng(11)
    n, inside, total = 40, {"kalman": 0, "rts": 0}, 0
    for _ in range(50):
        truth = np.r_[np.full(n // 2, 1500.0), np.full(n // 2, 2200.0)]
        sd = rng.uniform(3.0, 12.0, n)
        fz = truth + rng.normal(0.0, 1.0, n) * sd
        fx = 100.0 + rng.normal(0.0, 1.0, n) * sd / 2
        for method in inside:
            out = smooth_series_sd(fz, fx, SmootherParams(q_fz_n=0.01, q_fx_n=0.01), method, sd, sd / 2)
            assert np.all(np.isfinite(out.fz_sd_n)) and np.all(out.fz_sd_n > 0)
            inside[method] += int(np.sum(np.abs(out.fz_n - truth) <= 2.0 * out.fz_sd_n))
            if method == "rts":
                # the smoother's sd is below every single revolution's (it averages many)
                assert np.all(out.fz_sd_n < sd)
        total += n
    for method, k in inside.items():
        assert 0.90 <= k / total <= 0.99, (method, k / total)
    # a wild revolution with a large stated sd is nearly ignored; with a small one it is not
    z = np.full(21, 1000.0)
    z[10] = 1100.0
    sd = np.full(21, 2.0)
    ungated = SmootherParams(gate=1e9)
    loose = smooth_series_sd(z, np.zeros(21), ungated, "rts", np.where(z > 1000, 200.0, sd), sd)
    tight = smooth_series_sd(z, np.zeros(21), ungated, "rts", sd, sd)
    assert abs(loose.fz_n[10] - 1000.0) < 1.0 < abs(tight.fz_n[10] - 1000.0)


def test_rts_does_not_smooth_across_a_restart():
    fz = np.r_[np.full(10, 250.0), np.full(10, 500.0)]
    out = smooth_series_sd(fz, np.zeros(20), SmootherParams(r_fz_n=2.0, r_fx_n=2.0), "rts")
    assert out.fz_n[:10] == pytest.approx(250.0, abs=1e-6)
    assert out.fz_n[10:] == pytest.approx(500.0, abs=1e-6)


def test_rts_at_least_halves_the_scatter_on_the_noisy_bending_run():
    sc, sim = noisy_run()
    raw = estimate_record(sim.record, sc.tire, channels=["r1.circ"])
    rts = estimate_record(sim.record, sc.tire, channels=["r1.circ"], smooth="rts")
    kal = estimate_record(sim.record, sc.tire, channels=["r1.circ"], smooth="kalman")
    for attr in ("fz_n", "fx_n"):
        s_raw = scatter(raw, sim.truth, "r1.circ", attr)
        s_rts = scatter(rts, sim.truth, "r1.circ", attr)
        s_kal = scatter(kal, sim.truth, "r1.circ", attr)
        assert s_rts <= 0.5 * s_raw, (attr, s_raw, s_rts)
        assert s_kal < s_raw
        assert s_rts < s_kal  # the smoother also uses the future
    assert all(e.flags & FLAG_SMOOTHED for e in rts)


def test_smoother_follows_load_steps():
    fz = np.r_[np.full(10, 250.0), np.full(10, 500.0)] + np.random.default_rng(0).normal(0, 2.0, 20)
    fx = np.full(20, 60.0)
    sz, _ = smooth_series(fz, fx, SmootherParams(), "rts")
    assert abs(sz[10] - 500.0) < 5.0 and abs(sz[9] - 250.0) < 5.0
    with pytest.raises(ValueError):
        smooth_series(fz, fx, None, "spline")


def _est(ch, fz, fx, res=1.0, t=1.0):
    return Estimate(3, ch, t - 0.25, t + 0.25, fz, fx, 2.78, "frtm-fit", residual_ue=res, t_peak_s=t)


def test_fusion_rejects_an_outlier_and_weights_by_residual():
    ests = [_est("r1.circ", 500.0, 100.0, 1.0), _est("r2.circ", 502.0, 101.0, 2.0)]
    ests.append(_est("r3.circ", 650.0, 100.0))
    fused, sensors = fuse_revolution(ests)
    assert fused.channel == FUSED and fused.revolution == 3
    assert sensors[2].flags & FLAG_OUTLIER and not sensors[0].flags & FLAG_OUTLIER
    # inverse-variance of the two inliers: weights 1 and 1/4
    assert fused.fz_n == pytest.approx((500.0 + 502.0 / 4) / 1.25)


def test_fusion_of_the_three_rosettes_reduces_the_scatter():
    sc, sim = noisy_run()
    ests = estimate_record(sim.record, sc.tire)
    assert {e.channel for e in ests} == {"r1.circ", "r2.circ", "r3.circ", FUSED}
    s1 = scatter(ests, sim.truth, "r1.circ", "fx_n")
    sf = scatter(ests, sim.truth, FUSED, "fx_n")
    assert sf < 0.75 * s1  # ~1/sqrt(3) for three independent channels
    assert not any(e.flags & FLAG_OUTLIER for e in ests)


def test_fusion_without_valid_sensors_gives_nan():
    from itire.records import FLAG_GAP

    ests = [replace(_est("r1.circ", 500.0, 100.0), flags=FLAG_GAP)]
    fused, _ = fuse_revolution(ests)
    assert np.isnan(fused.fz_n) and fused.flags & FLAG_GAP


def test_poor_fit_sensors_are_left_out_of_fusion_by_default():
    from itire.estimator.fusion import FusionParams
    from itire.records import FLAG_POOR_FIT

    good = [_est("r1.circ", 500.0, 100.0), _est("r2.circ", 504.0, 98.0)]
    poor = replace(_est("r3.circ", 520.0, 104.0), flags=FLAG_POOR_FIT)  # within the outlier screen
    fused, sensors = fuse_revolution(good + [poor])
    assert fused.fz_n == pytest.approx(502.0) and fused.fx_n == pytest.approx(99.0)
    assert not fused.flags & FLAG_POOR_FIT and sensors[2].flags == FLAG_POOR_FIT  # stored as it was
    kept, _ = fuse_revolution(good + [poor], FusionParams(exclude_poor_fit=False))
    assert kept.fz_n == pytest.approx((500.0 + 504.0 + 520.0) / 3) and kept.flags & FLAG_POOR_FIT
    # every sensor a poor fit (another tire): no fused load, the flag says why
    none, _ = fuse_revolution([replace(e, flags=FLAG_POOR_FIT) for e in good])
    assert np.isnan(none.fz_n) and none.flags & FLAG_POOR_FIT


def test_fusion_weights_by_inverse_variance_and_reports_the_fused_sd():
    ests = [
        replace(_est("r1.circ", 500.0, 100.0, 1.0), fz_sd_n=2.0, fx_sd_n=4.0, pressure_pa=1.0e5),
        replace(_est("r2.circ", 503.0, 96.0, 1.0), fz_sd_n=4.0, fx_sd_n=2.0, pressure_pa=1.0e5),
    ]
    fused, _ = fuse_revolution(ests)
    assert fused.fz_n == pytest.approx((500.0 / 4 + 503.0 / 16) / (1 / 4 + 1 / 16))
    assert fused.fx_n == pytest.approx((100.0 / 16 + 96.0 / 4) / (1 / 4 + 1 / 16))
    base = (1 / (1 / 4 + 1 / 16)) ** 0.5
    # Fz: the two agree within their sd (chi2 = 1.8 > dof 1: inflated by sqrt(1.8))
    chi2 = (500.0 - fused.fz_n) ** 2 / 4 + (503.0 - fused.fz_n) ** 2 / 16
    assert fused.fz_sd_n == pytest.approx(base * max(1.0, chi2**0.5))
    assert fused.pressure_pa == 1.0e5
    # agreeing sensors: not deflated below the inverse-variance sd
    same = [replace(e, fz_n=500.0, fx_n=100.0) for e in ests]
    f2, _ = fuse_revolution(same)
    assert f2.fz_sd_n == pytest.approx(base) and f2.fx_sd_n == pytest.approx(base)
    # one sensor without an sd: the old residual weights, no fused sd
    f3, _ = fuse_revolution([ests[0], replace(ests[1], fz_sd_n=float("nan"))])
    assert np.isnan(f3.fz_sd_n) and f3.fz_n == pytest.approx(501.5) and np.isfinite(f3.fx_sd_n)


def test_fused_sd_is_calibrated_over_many_revolutions():
    rng = np.random.default_rng(5)
    inside = total = 0
    for _ in range(400):
        sd = rng.uniform(2.0, 10.0, 3)
        fz = 1500.0 + rng.normal(0.0, 1.0, 3) * sd
        ests = [replace(_est(f"r{j + 1}.circ", fz[j], 0.0), fz_sd_n=sd[j], fx_sd_n=1.0) for j in range(3)]
        fused, _ = fuse_revolution(ests)
        inside += abs(fused.fz_n - 1500.0) <= 2.0 * fused.fz_sd_n
        total += 1
    assert 0.93 <= inside / total <= 0.995, inside / total


def test_force_smoother_is_filterpys_filter_exactly():
    """ForceSmoother.step (Python floats around filterpy's calls) gives, bit for bit, what a
    filterpy KalmanFilter driven the plain way gives (R from measurement_noise, np.isfinite on
    the measurement): leading NaNs, one NaN force, missing or zero sds, a restart."""
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(21)
    n = 60
    z = np.column_stack([np.r_[np.full(30, 800.0), np.full(30, 1300.0)], np.full(n, -150.0)])
    z += rng.normal(0.0, 4.0, z.shape)
    z[:2] = np.nan
    z[9, 1] = np.nan
    z[17, 0] = np.nan
    sd = np.column_stack([rng.uniform(2.0, 6.0, n), rng.uniform(1.0, 4.0, n)])
    sd[5, 0], sd[6, 1], sd[8] = np.nan, 0.0, np.nan
    p = SmootherParams(q_fz_n=1.0, q_fx_n=0.5, gate=5.0)
    Q, R = p.matrices()
    kf = KalmanFilter(dim_x=2, dim_z=2)
    kf.F, kf.H, kf.Q, kf.R = np.eye(2), np.eye(2), Q, R
    started, restarts = False, []
    sm = ForceSmoother(p)
    for k in range(n):
        zk, Rk = np.array(z[k], float), measurement_noise(R, *sd[k])
        if not started:
            want = (np.nan, np.nan, False)
            if np.all(np.isfinite(zk)):
                kf.x, kf.P, started = zk.copy(), Rk.copy(), True
                want = (float(zk[0]), float(zk[1]), True)
        else:
            kf.predict()
            want = (float(kf.x[0]), float(kf.x[1]), False)
            if np.all(np.isfinite(zk)):
                kf.update(zk, R=Rk)
                want = (float(kf.x[0]), float(kf.x[1]), False)
                if kf.mahalanobis > p.gate:
                    kf.x, kf.P = zk.copy(), Rk.copy()
                    want = (float(zk[0]), float(zk[1]), True)
                    restarts.append(k)
        got = sm.step(*z[k], *sd[k])
        assert np.array_equal(got[:2], want[:2], equal_nan=True) and got[2] == want[2], k
        assert np.array_equal(sm.kf.P, kf.P) and np.array_equal(sm.kf.x, kf.x)
    assert 30 in restarts  # the load step
