"""Estimator benchmark: speed per revolution and the paper's accuracy tables.

    python bench/bench_estimator.py

Prints SBFE microseconds per revolution (target <= 100 us) and FRTM-fit milliseconds per
revolution (target <= 5 ms) at 1 kHz and 10 km/h, then the max-over-levels mean-trend
errors (the paper's metric) for numerical tests 1 and 2: sbfe and sbfe-paper on the
printed (paper) strain model, frtm-fit on the bending model, noise-free and with 5 ue rms
noise + 100 ue offset (bridge + 16-bit ADC chain), for r1.circ and the fused wheel.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from itire.estimator.frtm_fit import FrtmFitter, build_fit_model, fit_model
from itire.estimator.metrics import level_errors, max_level_errors
from itire.estimator.pipeline import estimate_record
from itire.estimator.sbfe import estimate_revolution
from itire.estimator.segmentation import SegmenterParams, segment_record
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, load_scenario

NOISY = MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0)


def timing() -> None:
    sc = load_scenario("paper-test-1", strain_model="paper")
    sim = simulate(sc, seed=0)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    n = len(revs[0].strain_ue)
    reps = 50
    t0 = time.perf_counter()
    for _ in range(reps):
        for r in revs:
            estimate_revolution(r, sc.tire)
    us = (time.perf_counter() - t0) / (reps * len(revs)) * 1e6
    print(f"SBFE (fixed)     : {us:7.1f} us/revolution  ({n} samples/rev, 1 kHz, 10 km/h; target <= 100 us)")
    t0 = time.perf_counter()
    for _ in range(reps):
        for r in revs:
            estimate_revolution(r, sc.tire, literal=True)
    us = (time.perf_counter() - t0) / (reps * len(revs)) * 1e6
    print(f"SBFE (literal)   : {us:7.1f} us/revolution")
    t0 = time.perf_counter()
    for _ in range(5):
        segment_record(sim.record, ["r1.circ"])
    us = (time.perf_counter() - t0) / (5 * len(revs)) * 1e6
    print(f"segmentation     : {us:7.1f} us/revolution (angle)")
    t0 = time.perf_counter()
    for _ in range(5):
        segment_record(sim.record, ["r1.circ"], params=SegmenterParams(mode="timing"))
    us = (time.perf_counter() - t0) / (5 * len(revs)) * 1e6
    print(f"segmentation     : {us:7.1f} us/revolution (timing)")

    t0 = time.perf_counter()
    build_fit_model(sc.tire, "bending")
    print(f"FitModel build   : {time.perf_counter() - t0:7.2f} s (once per tire/model; cached)")
    for noisy in (False, True):
        scb = load_scenario("paper-test-1", **({"measurement": NOISY} if noisy else {}))
        simb = simulate(scb, seed=0)
        revs = segment_record(simb.record, ["r1.circ"])["r1.circ"]
        model = fit_model(scb.tire, "bending")
        best = np.inf
        evals = []
        for _ in range(3):
            fitter = FrtmFitter(scb.tire, model=model)
            t0 = time.perf_counter()
            for r in revs:
                fitter.fit(r)
                evals.append(fitter.last_fit.n_eval)
            best = min(best, (time.perf_counter() - t0) / len(revs))
        label = "5 ue + 100 ue" if noisy else "noise-free   "
        print(
            f"FRTM-fit {label}: {best * 1e3:7.2f} ms/revolution (warm start, "
            f"{len(revs[0].strain_ue)} samples, "
            f"{np.mean(evals):.0f} residual evaluations/rev; target <= 5 ms)"
        )


def accuracy() -> None:
    rows = [
        ("sbfe", "paper", False, "auto"),
        ("sbfe-paper", "paper", False, "auto"),
        ("sbfe", "paper", True, "auto"),
        ("frtm-fit", "bending", False, "auto"),
        ("frtm-fit", "bending", False, "timing"),
        ("frtm-fit", "bending", True, "auto"),
        ("frtm-fit", "bending", True, "timing"),
        ("sbfe", "bending", False, "auto"),
    ]
    print()
    print("max over load levels of |mean(est) - mean(applied)| / mean(applied) (%), seed 0")
    print(f"{'test':13s} {'method':10s} {'model':8s} {'input':14s} {'segm.':7s} {'channel':8s} "
          f"{'Fz %':>9s} {'Fx %':>9s} {'speed %':>9s}")  # fmt: skip
    sims = {}
    for test in ("paper-test-1", "paper-test-2"):
        for method, model, noisy, segm in rows:
            key = (test, model, noisy)
            if key not in sims:
                sc = load_scenario(test, strain_model=model, **({"measurement": NOISY} if noisy else {}))
                sims[key] = (sc, simulate(sc, seed=0))
            sc, sim = sims[key]
            chans = ["r1.circ"] if method != "frtm-fit" else None
            logging.disable(logging.WARNING)
            ests = estimate_record(sim.record, sc.tire, method=method, channels=chans, segmentation=segm)
            logging.disable(logging.NOTSET)
            for ch in ["r1.circ"] + (["fused"] if chans is None else []):
                m = max_level_errors(level_errors(ests, sim.truth, ch))
                inp = "5ue+100ue" if noisy else "ideal"
                print(
                    f"{test:13s} {method:10s} {model:8s} {inp:14s} {segm:7s} {ch:8s} "
                    f"{m['fz_pct']:9.4f} {m['fx_pct']:9.4f} {m['speed_pct']:9.4f}"
                )


if __name__ == "__main__":
    timing()
    accuracy()
