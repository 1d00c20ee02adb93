"""Kalman/RTS smoothing across revolutions and fusion of the sensors of one wheel."""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from itire.estimator.fusion import FUSED, fuse_revolution
from itire.estimator.pipeline import estimate_record
from itire.estimator.smoothing import ForceSmoother, SmootherParams, kalman_step, smooth_series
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
    z = z + rng.normal(0, 3.0, z.shape)
    z[7] = np.nan
    p = SmootherParams(q_fz_n=1.0, q_fx_n=0.5, r_fz_n=3.0, r_fx_n=3.0, gate=5.0)
    Q, R = p.matrices()
    cls = ForceSmoother(p)
    x = P = None
    restarts = []
    for k in range(len(z)):
        x, P, r = kalman_step(x, P, z[k], Q, R, p.gate)
        fz, fx, r2 = cls.step(*z[k])
        assert (fz, fx) == pytest.approx(tuple(x), abs=1e-9)
        assert np.allclose(P, cls.kf.P, atol=1e-9)
        assert r == r2
        if r:
            restarts.append(k)
    assert restarts == [0, 15]  # the 250 N step restarts the filter, nothing else does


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
