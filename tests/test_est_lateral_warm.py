"""The live pair's warm start (estimator/lateral_fit.py ``pair_revolution(warm=...)``,
``FrtmFitter.warm_from``): the rosettes' own in-plane fits start from the pair mean's fit of the
same revolution instead of from their last revolution. It must take fewer evaluations and give
the same forces as the cold path within a fraction of their sds: the fits stop within their
tolerance, so the start moves the last digits (on bench_stage's 1-minute drive, 1800 rosette
rows: median 0.003 sd, p99 0.3 sd, max 1.1 sd on one revolution whose patch cost has two minima;
the rms errors against the truth unchanged to 3 digits). Here, on steady corners, every Fz and
Fx within 0.5 sd, their rms within 0.1 sd, and the rms errors against the truth within 2 %; on
a varied drive at least 5 % fewer evaluations."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from lateral_sim import simulate_corner

from itire.estimator import lateral_fit
from itire.estimator.frtm_fit import FrtmFitter
from itire.estimator.segmentation import SegmenterParams, segment_record
from itire.layout import DEFAULT_LAYOUT
from itire.simulator.generate import simulate
from itire.simulator.scenario import scenario_from_dict
from itire.tire import TireParams

TIRE = TireParams()


def live(rec, warm: bool):
    """The live path's per-revolution work for the r1/r2 pair: the pair's revolution, then each
    rosette's in-plane fit of its decoupled strain (as ``EstimationStage._estimate_pair``)."""
    (pair,) = lateral_fit.cross_section_pairs(DEFAULT_LAYOUT, ["r1.circ", "r2.circ"])
    windows = segment_record(rec, ["r1.circ"], DEFAULT_LAYOUT, SegmenterParams(), "w1")["r1.circ"]
    eb = rec.channel("r2.circ")
    model = lateral_fit.lateral_model(TIRE)
    pair_fitter, fitter = FrtmFitter(TIRE), FrtmFitter(TIRE)
    rows, evals = [], 0
    for ra in windows:
        i0 = int(np.searchsorted(rec.time_s, ra.time_s[0]))
        rb = replace(ra, channel="r2.circ", strain_ue=eb[i0 : i0 + len(ra.time_s)].copy())
        lp = lateral_fit.pair_revolution(pair_fitter, model, pair, ra, rb, warm=fitter if warm else None)
        assert lp is not None and lp.fit is not None and not lp.fit.poor_fit
        for r, strain in ((ra, lp.strain_a_ue), (rb, lp.strain_b_ue)):
            est = fitter.estimate(replace(r, strain_ue=strain))
            evals += fitter.last_fit.n_eval
            rows.append((est, r.t_peak_s))
    return rows, evals


def same_forces(cold, warm, truth_of):
    """Every Fz and Fx of ``warm`` within 0.5 sd of ``cold``'s, their rms within 0.1 sd, and the
    rms errors against the truth (``truth_of(t_peak_s)``: the applied (Fz, Fx)) within 2 %."""
    assert len(cold) == len(warm) >= 16
    for k, (q, sd) in enumerate((("fz_n", "fz_sd_n"), ("fx_n", "fx_sd_n"))):
        z = np.array(
            [
                (getattr(w, q) - getattr(c, q)) / getattr(c, sd)
                for (c, _), (w, _) in zip(cold, warm, strict=True)
            ]
        )
        assert np.all(np.isfinite(z))
        assert np.max(np.abs(z)) <= 0.5, (q, z)
        assert math.sqrt(np.mean(z**2)) <= 0.1, (q, z)
        rms = [
            math.sqrt(np.mean([(getattr(e, q) - truth_of(t)[k]) ** 2 for e, t in rows]))
            for rows in (cold, warm)
        ]
        assert rms[1] <= 1.02 * rms[0], (q, rms)


@pytest.mark.parametrize(
    ("fz", "alpha_deg", "speed_kmh", "noise_ue", "seed"),
    [(800.0, 2.0, 40.0, 1.0, 1), (500.0, -4.0, 60.0, 2.0, 2), (1200.0, 1.0, 20.0, 5.0, 3)],
)
def test_warm_start_same_forces_on_steady_corners(fz, alpha_deg, speed_kmh, noise_ue, seed):
    """On a steady corner the last revolution's patch is already this one's: the count of
    evaluations moves either way (-12 % to +5 % measured), the forces stay."""
    rec, truth = simulate_corner(
        TIRE, fz, 0.1 * fz, math.radians(alpha_deg), speed_kmh=speed_kmh, noise_ue=noise_ue,
        revolutions=12, seed=seed,
    )  # fmt: skip
    cold, _ = live(rec, warm=False)
    warm, _ = live(rec, warm=True)
    same_forces(cold, warm, lambda t: (truth.fz_n, truth.fx_n))


@pytest.mark.parametrize("seed", [0, 1])
def test_warm_start_fewer_evaluations_on_a_varied_drive(seed):
    """Load, speed and slip steps every 12 revolutions at 3 ue with a 40 ue offset (as
    ``bench/bench_e2e.py``'s drive): the mean's patch of this revolution is the better start
    (measured on seeds 0-2: 311 -> 289, 327 -> 275, 311 -> 269 evaluations for 72 fits)."""
    sc = {
        "name": "warm", "sample_rate_hz": 1000.0,
        "measurement": {"ideal": False, "noise_ue_rms": 3.0, "offset_ue": 40.0},
        "segments": [
            {"revolutions": 12, "fz_n": 450, "speed_kmh": 15.0, "slip_ratio": 0.0},
            {"revolutions": 12, "fz_n": 850, "speed_kmh": 25.0, "slip_ratio": 0.02},
            {"revolutions": 12, "fz_n": 600, "speed_kmh": 12.0, "slip_ratio": -0.03},
        ],
    }  # fmt: skip
    res = simulate(scenario_from_dict(sc, "warm"), seed=seed)
    cold, n_cold = live(res.record, warm=False)
    warm, n_warm = live(res.record, warm=True)
    assert n_warm <= 0.95 * n_cold

    def truth_of(t):
        k = next(x for x in res.truth if x.t_start_s <= t < x.t_end_s)
        return k.fz_n, k.fx_n

    same_forces(cold, warm, truth_of)
