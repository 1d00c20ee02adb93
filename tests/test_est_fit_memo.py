"""The fit's end-point basis handed to the next fit (estimator/frtm_fit.py ``_EndBasis``): the live
pair's rosettes are fitted on the samples of their mean's fit and start where it ended, so their
first evaluation reuses its gathered rows, ``A^T``, ``A^T A`` and derivatives. That must change
no number: every estimate of the live pair path equal, bit for bit, to the same path with the
memo cleared before each fit, and the memo must actually serve (else the test shows nothing)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from lateral_sim import simulate_corner

from itire.estimator import frtm_fit, lateral_fit
from itire.estimator.frtm_fit import FrtmFitter
from itire.estimator.segmentation import SegmenterParams, segment_record
from itire.layout import DEFAULT_LAYOUT
from itire.tire import TireParams

TIRE = TireParams()


def live_rows(rec) -> list[dict]:
    """The live path for the r1/r2 pair (``EstimationStage._estimate_pair``): the pair's
    revolution (the mean's fit, the lateral fit), then each rosette's fit of its decoupled strain."""
    (pair,) = lateral_fit.cross_section_pairs(DEFAULT_LAYOUT, ["r1.circ", "r2.circ"])
    windows = segment_record(rec, ["r1.circ"], DEFAULT_LAYOUT, SegmenterParams(), "w1")["r1.circ"]
    eb = rec.channel("r2.circ")
    model = lateral_fit.lateral_model(TIRE)
    pair_fitter, fitter = FrtmFitter(TIRE), FrtmFitter(TIRE)
    rows = []
    for ra in windows:
        i0 = int(np.searchsorted(rec.time_s, ra.time_s[0]))
        rb = replace(ra, channel="r2.circ", strain_ue=eb[i0 : i0 + len(ra.time_s)].copy())
        lp = lateral_fit.pair_revolution(pair_fitter, model, pair, ra, rb, warm=fitter)
        assert lp is not None and lp.fit is not None
        for r, strain in ((ra, lp.strain_a_ue), (rb, lp.strain_b_ue)):
            rows.append(fitter.estimate(replace(r, strain_ue=strain)).as_row())
            rows[-1]["n_eval"] = fitter.last_fit.n_eval
    return rows


def same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize(
    ("fz", "alpha_deg", "speed_kmh", "noise_ue", "seed", "serves"),
    [
        (500.0, -4.0, 15.0, 3.0, 2, True),
        (1200.0, 1.0, 90.0, 5.0, 3, True),
        (900.0, 3.0, 25.0, 3.0, 4, True),
        # quiet rosettes (6 terms) beside a mean of 5 (its noise differs): other unit loads, no reuse
        (800.0, 2.0, 40.0, 1.0, 1, False),
    ],
)
def test_end_basis_changes_no_number(monkeypatch, fz, alpha_deg, speed_kmh, noise_ue, seed, serves):
    rec, _ = simulate_corner(
        TIRE, fz, 0.1 * fz, math.radians(alpha_deg), speed_kmh=speed_kmh, noise_ue=noise_ue,
        revolutions=8, seed=seed,
    )  # fmt: skip
    served = [0]
    solve = frtm_fit._solve

    def spy(At, y, scale=None, M=None):
        served[0] += M is not None  # an evaluation that took A^T A from the memo
        return solve(At, y, scale, M)

    monkeypatch.setattr(frtm_fit, "_solve", spy)
    with_memo = live_rows(rec)
    if serves:  # most rosette fits start on the mean's end
        assert served[0] >= len(with_memo) // 2, served

    fit = frtm_fit.fit_revolution

    def cleared(model, *a, **k):
        model._local.end_bases = ()
        return fit(model, *a, **k)

    monkeypatch.setattr(frtm_fit, "fit_revolution", cleared)
    served[0] = 0
    without = live_rows(rec)
    assert served[0] == 0
    assert len(with_memo) == len(without) >= 10
    for a, b in zip(with_memo, without, strict=True):
        diff = {k: (a[k], b[k]) for k in a if not same(a[k], b[k])}
        assert not diff, diff


def test_end_basis_not_used_on_other_samples(monkeypatch):
    """The same point and speed on other sample angles (shifted by a fraction of a sample)
    evaluates afresh: no evaluation takes the memo, and the fit equals one with the memo cleared
    (a basis from the wrong angles would move it)."""
    rec, _ = simulate_corner(TIRE, 700.0, 50.0, 0.02, speed_kmh=30.0, noise_ue=2.0, revolutions=4, seed=5)
    rev = segment_record(rec, ["r1.circ"], DEFAULT_LAYOUT, SegmenterParams(), "w1")["r1.circ"][1]
    model = frtm_fit.fit_model(TIRE)
    omega = 2 * math.pi / rev.dt_turn_s
    served = [0]
    solve = frtm_fit._solve

    def spy(At, y, scale=None, M=None):
        served[0] += M is not None
        return solve(At, y, scale, M)

    monkeypatch.setattr(frtm_fit, "_solve", spy)
    cold = FrtmFitter(TIRE).fit(rev)
    first = frtm_fit.fit_revolution(model, rev.theta_rad, rev.strain_ue, (cold.phi_r, cold.theta_c), omega)
    start = (first.phi_r, first.theta_c)
    again = frtm_fit.fit_revolution(model, rev.theta_rad, rev.strain_ue + 3.0, start, omega)
    assert served[0] >= 1  # the same samples: served
    frtm_fit.fit_revolution(model, rev.theta_rad, rev.strain_ue, (cold.phi_r, cold.theta_c), omega)  # `first`
    served[0] = 0
    shifted = rev.theta_rad + 1e-4
    a = frtm_fit.fit_revolution(model, shifted, rev.strain_ue, start, omega)
    assert served[0] == 0
    model._local.end_bases = ()
    b = frtm_fit.fit_revolution(model, shifted, rev.strain_ue, start, omega)
    assert first.n_eval >= 2 and again.n_eval >= 1
    for f in ("fz_n", "fx_n", "phi_r", "theta_c", "rss", "fz_sd_n", "fx_sd_n", "n_eval"):
        assert getattr(a, f) == getattr(b, f), f
