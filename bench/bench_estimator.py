"""Estimator benchmark: speed per revolution and the paper's accuracy tables.

    python bench/bench_estimator.py

Prints SBFE microseconds per revolution (target <= 100 us), then FRTM-fit milliseconds per
revolution timed side by side with SBFE on the same revolutions (issue 12: <= 1 ms and <= 20x
SBFE at 1 kHz, 10 km/h, 5 ue + 100 ue; also 2 kHz and 120 km/h; ``--timing`` stops there,
``--scaling`` prints only the fit time against samples per revolution; ``--stages`` the quiet
channel's evaluations a revolution by search stage and at the load changes; ``--profile`` where a warm
revolution's time goes (cProfile, own time per function; ``--profile quiet`` only the quiet-channel
cases, any words of the labels); ``--against FILE`` times
another copy of ``frtm_fit.py`` against this one, e.g. ``git show main:estimator/frtm_fit.py >
/tmp/main_fit.py``), then the max-over-levels mean-trend
errors (the paper's metric) for numerical tests 1 and 2: sbfe and sbfe-paper on the
printed (paper) strain model, frtm-fit on the bending model, noise-free and with 5 ue rms
noise + 100 ue offset (bridge + 16-bit ADC chain), for r1.circ and the fused wheel.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from itire.estimator.frtm_fit import FrtmFitter, build_fit_model, fit_model
from itire.estimator.metrics import level_errors, max_level_errors
from itire.estimator.pipeline import estimate_record
from itire.estimator.sbfe import estimate_revolution
from itire.estimator.segmentation import SegmenterParams, segment_record
from itire.simulator.generate import simulate
from itire.simulator.scenario import KMH, MeasurementParams, Scenario, Segment, load_scenario
from itire.tire import TireParams

NOISY = MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0)
DAMPED = TireParams(cw=100.0, cv=100.0)


def _side_by_side(revs, tire, model, rounds: int = 9) -> dict[str, float]:
    """SBFE and FRTM-fit on the same revolutions, interleaved pass by pass (a shared machine's
    load hits both alike), in CPU time of this process (time.process_time: a process waiting for
    a core is not charged): the best pass of each, per revolution, and the median of the
    per-pass ratios. The fitter is warm (one pass first); its cold start is timed apart. Each round
    times SBFE's estimate_revolution (an Estimate), FrtmFitter.fit (the fit alone, ``fit_ms``) and
    FrtmFitter.estimate (the Estimate the logger stores: the fit, its misfit test and flags,
    ``est_ms``); the fitter's estimates keep the channel's patch-centre prior as in the service."""
    fitter = FrtmFitter(tire, model=model)
    t0 = time.process_time()
    fitter.estimate(revs[0])
    cold = time.process_time() - t0
    cold_evals = fitter.last_fit.n_eval
    for r in revs[1:]:
        fitter.estimate(r)
    sb, ft, es, ratios, est_ratios, evals = [], [], [], [], [], []
    for _ in range(rounds):
        t0 = time.process_time()
        for r in revs:
            estimate_revolution(r, tire, literal=True)
        t1 = time.process_time()
        for r in revs:
            fitter.fit(r)
            evals.append(fitter.last_fit.n_eval)
        t2 = time.process_time()
        for r in revs:
            fitter.estimate(r)
        t3 = time.process_time()
        sb.append((t1 - t0) / len(revs))
        ft.append((t2 - t1) / len(revs))
        es.append((t3 - t2) / len(revs))
        ratios.append(ft[-1] / sb[-1])
        est_ratios.append(es[-1] / sb[-1])
    return {
        "sbfe_us": min(sb) * 1e6,
        "fit_ms": min(ft) * 1e3,
        "ratio": float(np.median(ratios)),
        "est_ms": min(es) * 1e3,
        "est_ratio": float(np.median(est_ratios)),
        "evals": float(np.mean(evals)),
        "cold_ms": cold * 1e3,
        "cold_evals": cold_evals,
        "n": len(revs[1].strain_ue),
    }


def _damped_case(v_kmh: float, fs: float, noise_ue: float = 5.0) -> Scenario:
    """The damped tire at ``v_kmh`` and ``fs`` Hz, ``noise_ue`` rms + 100 ue: 400 N / +0.01 and
    1000 N / -0.015, eight revolutions each."""
    seg = tuple(
        Segment(8, fz, v_kmh * KMH, s, mu_s=0.8, mu_d=0.6) for fz, s in ((400.0, 0.01), (1000.0, -0.015))
    )
    meas = (
        NOISY if noise_ue == 5.0 else MeasurementParams(ideal=False, noise_ue_rms=noise_ue, offset_ue=100.0)
    )
    return Scenario("t", seg, sample_rate_hz=fs, tire=DAMPED, measurement=meas)


def _four_levels(v_kmh: float, fs: float, noise_ue: float) -> Scenario:
    """bench_estimator_speed's four levels (400 N / +0.01, 700 N / +0.02, 1000 N / -0.015, 600 N
    free rolling), 12 revolutions each, on the damped tire, ``noise_ue`` rms + 100 ue: each load once
    a pass (the two-level cases see each load again after 8 revolutions)."""
    seg = tuple(
        Segment(12, fz, v_kmh * KMH, s, mu_s=0.8, mu_d=0.6)
        for fz, s in ((400.0, 0.01), (700.0, 0.02), (1000.0, -0.015), (600.0, 0.0))
    )
    meas = MeasurementParams(ideal=False, noise_ue_rms=noise_ue, offset_ue=100.0)
    return Scenario("t4", seg, sample_rate_hz=fs, tire=DAMPED, measurement=meas)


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
    print()
    print(
        "FRTM-fit beside SBFE (sbfe-paper), side by side on the same revolutions, CPU time, best of 9 passes;"
    )
    print("warm fits (FrtmFitter from the previous revolution), the channel's one cold start apart.")
    print("Timing on a shared machine is noisy: read the ratio. Goal (issue 12): <= 1 ms, <= 20x SBFE.")
    head = f"{'case':40s} {'n/rev':>5} {'SBFE us':>8} {'fit ms':>7} {'ratio':>6} {'evals':>6} | "
    print(head + f"{'est ms':>7} {'ratio':>6} | {'cold ms':>7} {'evals':>5}")
    cases = [
        ("paper-test-1, 1 kHz, 10 km/h, ideal", load_scenario("paper-test-1"), None),
        ("paper-test-1, 1 kHz, 10 km/h, 5+100 ue", load_scenario("paper-test-1", measurement=NOISY), None),
    ]
    for v, fs in ((10, 1000.0), (10, 2000.0), (120, 1000.0), (120, 2000.0)):
        cases.append((f"damped, {fs / 1000:.0f} kHz, {v} km/h, 5+100 ue", _damped_case(v, fs), None))
    # a quiet channel (<= 2 ue): 5-term search, 6-term polish at 10 km/h (FrtmFitter.stages_for);
    # at 90 km/h, 2 kHz (5.5-9 samples across the patch) Fz from a second, 7-term fit (fz_terms_for)
    cases.append(("damped, 1 kHz, 10 km/h, 1+100 ue", _damped_case(10, 1000.0, 1.0), None))
    cases.append(("damped, 2 kHz, 90 km/h, 1+100 ue", _damped_case(90, 2000.0, 1.0), None))
    cases.append(("damped, 1 kHz, 10 km/h, 1+100 ue, 4 levels", _four_levels(10, 1000.0, 1.0), None))
    for label, scb, _ in cases:
        simb = simulate(scb, seed=0)
        revs = segment_record(simb.record, ["r1.circ"])["r1.circ"]
        model = fit_model(scb.tire, "bending")
        model.speed(2 * math.pi / revs[1].dt_turn_s)  # the speed nodes built first
        r = _side_by_side(revs, scb.tire, model)
        print(
            f"{label:40s} {r['n']:>5} {r['sbfe_us']:>8.1f} {r['fit_ms']:>7.3f} {r['ratio']:>6.1f} "
            f"{r['evals']:>6.1f} | {r['est_ms']:>7.3f} {r['est_ratio']:>6.1f} | {r['cold_ms']:>7.2f} "
            f"{r['cold_evals']:>5}"
        )


def scaling() -> None:
    """FRTM-fit time against samples per revolution (issue 12's "how the cost grows"): the
    damped tire, 5 ue + 100 ue, 400 N / +0.01 and 1000 N / -0.015 levels, side by side with
    SBFE, from 43 to 2080 samples a revolution."""
    print()
    print("FRTM-fit time against samples per revolution (damped tire, 5+100 ue, CPU time, best of 9)")
    head = f"{'kHz':>4} {'km/h':>5} {'n/rev':>5} | {'SBFE us':>8} {'fit ms':>7} {'ratio':>6} {'evals':>6} | "
    print(head + f"{'us/sample':>9} {'us/eval':>8}")
    for fs, v in (
        (2000.0, 5),
        (1000.0, 5),
        (1000.0, 10),
        (1000.0, 20),
        (1000.0, 40),
        (1000.0, 80),
        (1000.0, 120),
    ):
        scb = _damped_case(v, fs)
        revs = segment_record(simulate(scb, seed=0).record, ["r1.circ"])["r1.circ"]
        model = fit_model(scb.tire, "bending")
        model.speed(2 * math.pi / revs[1].dt_turn_s)
        r = _side_by_side(revs, scb.tire, model)
        print(
            f"{fs / 1000:>4.0f} {v:>5} {r['n']:>5} | {r['sbfe_us']:>8.1f} {r['fit_ms']:>7.3f} "
            f"{r['ratio']:>6.1f} {r['evals']:>6.1f} | {r['fit_ms'] * 1e3 / r['n']:>9.2f} "
            f"{r['fit_ms'] * 1e3 / r['evals']:>8.1f}"
        )


def profile(passes: int = 20) -> None:
    """Where a warm revolution's time goes: cProfile over ``passes`` passes of warm
    ``FrtmFitter.estimate`` calls (the service's path) per case, own time per function and
    revolution for the fit's functions and the numpy/LAPACK calls cProfile sees (methods and
    wrappers; operators such as ``@`` are charged to the function that uses them). cProfile adds
    ~0.5-1 us to every call it sees, so the profiled total is above the plain one printed beside
    it: read the shares."""
    import cProfile
    import pstats

    cases = [
        ("paper-test-1, 1 kHz, 10 km/h, 5+100 ue", load_scenario("paper-test-1", measurement=NOISY)),
        ("damped, 1 kHz, 10 km/h, 5+100 ue", _damped_case(10, 1000.0)),
        ("damped, 1 kHz, 120 km/h, 5+100 ue", _damped_case(120, 1000.0)),
        ("damped, 1 kHz, 10 km/h, 1+100 ue (quiet)", _damped_case(10, 1000.0, 1.0)),
        ("damped, 2 kHz, 90 km/h, 1+100 ue (quiet, 7-term Fz)", _damped_case(90, 2000.0, 1.0)),
        ("damped, 1 kHz, 10 km/h, 1+100 ue, 4 levels (quiet)", _four_levels(10, 1000.0, 1.0)),
    ]
    only = [c for c in cases if any(w in c[0] for w in _PROFILE_ONLY)] if _PROFILE_ONLY else cases
    for label, scb in only:
        revs = segment_record(simulate(scb, seed=0).record, ["r1.circ"])["r1.circ"]
        model = fit_model(scb.tire, "bending")
        model.speed(2 * math.pi / revs[1].dt_turn_s)
        fitter = FrtmFitter(scb.tire, model=model)
        for r in revs:
            fitter.estimate(r)
        evals = 0
        t0 = time.process_time()
        for _ in range(passes):
            for r in revs:
                fitter.estimate(r)
                evals += fitter.last_fit.n_eval
        nrev = passes * len(revs)
        plain = (time.process_time() - t0) / nrev * 1e6
        pr = cProfile.Profile()
        pr.enable()
        for _ in range(passes):
            for r in revs:
                fitter.estimate(r)
        pr.disable()
        rows = {}
        for (path, _, name), (_, ncalls, tt, ct, _) in pstats.Stats(pr).stats.items():
            key = name if "frtm_fit" in path or path == "~" else f"{name} ({path.rsplit('/', 1)[-1]})"
            c, t, cum = rows.get(key, (0, 0.0, 0.0))
            rows[key] = (c + ncalls, t + tt, cum + ct)
        total = sum(t for _, t, _ in rows.values())
        print()
        print(f"{label}: {len(revs[1].strain_ue)} samples/rev, {evals / nrev:.2f} evaluations/rev, "
              f"{plain:.0f} us/rev plain, {total / nrev * 1e6:.0f} us/rev under cProfile")  # fmt: skip
        print(f"  {'function (own time)':58s} {'calls/rev':>9} {'us/rev':>7} {'share':>6} {'cum us/rev':>10}")
        for key, (c, t, cum) in sorted(rows.items(), key=lambda kv: -kv[1][1])[:16]:
            c, t, cum = c / nrev, t / nrev * 1e6, cum / nrev * 1e6
            print(f"  {key[:58]:58s} {c:9.2f} {t:7.1f} {t / (total / nrev * 1e6):6.1%} {cum:10.1f}")


def _load_changes(fzs: list[float]) -> list[bool]:
    """A revolution at a load change: its estimated Fz more than 10 % off the revolution before's."""
    return [i > 0 and abs(fzs[i] - fzs[i - 1]) > 0.1 * fzs[i - 1] for i in range(len(fzs))]


def _stage_row(label: str, fits: list, change: list[bool], passes: int) -> None:
    """One ``--stages`` row: evaluations a revolution by stage, the load changes a pass, the
    evaluations of a revolution at a load change and of the rest, the load changes' share."""
    ev = np.array([f.stage_evals for f in fits], float)
    change = np.array(change)
    tot = ev.sum(axis=1)
    ch, st = tot[change], tot[~change]
    print(
        f"{label:44s} {tot.mean():>5.2f} | "
        f"{ev[:, 0].mean():>5.2f} {ev[:, 1].mean():>6.2f} {ev[:, 2].mean():>5.2f} | "
        f"{change.sum() / passes:>5.1f} {ch.mean() if len(ch) else math.nan:>6.1f} {st.mean():>6.2f} "
        f"{ch.sum() / tot.sum():>6.1%}"
    )


def stages() -> None:
    """Evaluations a revolution by stage (``FitResult.stage_evals``: the first search with its warm
    start's rescale, the polish, the 7-term Fz fit) on the quiet channel's cases: ``--timing``'s
    (warm, three passes after a first; a pass repeats the same revolutions, so a load's revolutions
    of the pass before are in the polish offsets' pool) and ``bench_estimator_speed``'s four levels
    in one pass from the cold start (each load once; 4 seeds; the cold start left out). Load
    changes: :func:`_load_changes`; their share of all evaluations."""
    print("evaluations a revolution by stage, 1 ue + 100 ue, damped Table 2 tire")
    head = f"{'case':44s} {'all':>5} | {'first':>5} {'polish':>6} {'Fz':>5} | "
    print(head + f"{'loads':>5} {'at one':>6} {'steady':>6} {'share':>6}")
    print(f"{'':44s} {'':>5} | {'':>5} {'':>6} {'':>5} | {'/pass':>5} {'':>6} {'':>6} {'(load)':>6}")
    for label, scb in (
        ("timing: 1 kHz, 10 km/h, two levels", _damped_case(10, 1000.0, 1.0)),
        ("timing: 2 kHz, 90 km/h, two levels", _damped_case(90, 2000.0, 1.0)),
        ("timing: 1 kHz, 10 km/h, four levels", _four_levels(10, 1000.0, 1.0)),
    ):
        revs = segment_record(simulate(scb, seed=0).record, ["r1.circ"])["r1.circ"]
        fitter = FrtmFitter(scb.tire)
        fzs = [fitter.estimate(r).fz_n for r in revs]
        fits, change = [], []
        for _ in range(3):
            last = fzs[-1]
            fzs = []
            for r in revs:
                fzs.append(fitter.estimate(r).fz_n)
                fits.append(fitter.last_fit)
            change += _load_changes([last, *fzs])[1:]
        _stage_row(label, fits, change, 3)
    from bench_estimator_speed import TIRE, scenario  # its four levels, 12 revolutions each

    for v, fs in ((10, 1000.0), (10, 2000.0), (30, 1000.0), (30, 2000.0), (60, 2000.0), (90, 2000.0)):
        fits, change = [], []
        for seed in range(4):
            revs = segment_record(simulate(scenario(v, fs, 1.0), seed=seed).record, ["r1.circ"])["r1.circ"]
            fitter = FrtmFitter(TIRE)
            fzs = [fitter.estimate(r).fz_n for r in revs[:1]]
            for r in revs[1:]:
                fzs.append(fitter.estimate(r).fz_n)
                fits.append(fitter.last_fit)
            change += _load_changes(fzs)[1:]
        _stage_row(f"speed: {fs / 1000:.0f} kHz, {v} km/h, four levels, one pass", fits, change, 4)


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


_PROFILE_ONLY: list[str] = []  # --profile [WORDS]: only the cases whose label contains one of them
_AGAINST = ((120, 1000.0), (120, 2000.0), (10, 1000.0))  # (km/h, Hz) of --against's damped cases


def against(path: str, rounds: int = 15) -> None:
    """Another ``frtm_fit.py`` (``path``, e.g. main's) against this one, loaded side by side in
    one process, passes interleaved over the same revolutions (with SBFE's), CPU time: per case
    the best pass of each, their evaluations, each one's median ratio to SBFE and the median of
    the per-pass ratios this / other. Both make Estimates with their own default model."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("other_frtm_fit", path)
    other = importlib.util.module_from_spec(spec)
    sys.modules["other_frtm_fit"] = other  # dataclasses look their module up
    spec.loader.exec_module(other)
    print(f"this frtm_fit against {path}: CPU time, best of {rounds} interleaved passes, + 100 ue offset")
    head = f"{'case':36s} {'n/rev':>5} | {'other ms':>8} {'evals':>5} {'x SBFE':>6} | "
    print(head + f"{'this ms':>7} {'evals':>5} {'x SBFE':>6} | this/other")
    cases = [(f"damped, {fs / 1000:.0f} kHz, {v} km/h, 5 ue", _damped_case(v, fs)) for v, fs in _AGAINST]
    cases.append(("paper-test-1, 1 kHz, 10 km/h, 5 ue", load_scenario("paper-test-1", measurement=NOISY)))
    cases.append(("damped, 1 kHz, 10 km/h, 1 ue", _damped_case(10, 1000.0, 1.0)))  # a quiet channel
    cases.append(("damped, 2 kHz, 90 km/h, 1 ue", _damped_case(90, 2000.0, 1.0)))  # ... and its 7-term Fz
    cases.append(("damped, 1 kHz, 10 km/h, 1 ue, 4 levels", _four_levels(10, 1000.0, 1.0)))
    for label, scb in cases:
        tire = scb.tire
        revs = segment_record(simulate(scb, seed=0).record, ["r1.circ"])["r1.circ"]
        fa, fb = other.FrtmFitter(tire), FrtmFitter(tire)
        for f in (fa, fb):
            f.model.speed(2 * math.pi / revs[1].dt_turn_s)
            for r in revs:
                f.estimate(r)
        t = np.zeros((rounds, 3))
        ev = np.zeros(2)
        for k in range(rounds):
            t0 = time.process_time()
            for r in revs:
                fa.estimate(r)
                ev[0] += fa.last_fit.n_eval
            t1 = time.process_time()
            for r in revs:
                fb.estimate(r)
                ev[1] += fb.last_fit.n_eval
            t2 = time.process_time()
            for r in revs:
                estimate_revolution(r, tire, literal=True)
            t[k] = (t1 - t0, t2 - t1, time.process_time() - t2)
        t /= len(revs)
        ev /= rounds * len(revs)
        print(
            f"{label:36s} {len(revs[1].strain_ue):>5} | "
            f"{t[:, 0].min() * 1e3:>8.3f} {ev[0]:>5.1f} {np.median(t[:, 0] / t[:, 2]):>6.1f} | "
            f"{t[:, 1].min() * 1e3:>7.3f} {ev[1]:>5.1f} {np.median(t[:, 1] / t[:, 2]):>6.1f} | "
            f"{np.median(t[:, 1] / t[:, 0]):>10.3f}"
        )


if __name__ == "__main__":
    import sys

    if "--against" in sys.argv[1:]:
        against(sys.argv[sys.argv.index("--against") + 1])
        raise SystemExit(0)
    if "--profile" in sys.argv[1:]:
        _PROFILE_ONLY.extend(a for a in sys.argv[sys.argv.index("--profile") + 1 :] if not a.startswith("-"))
        profile()
        raise SystemExit(0)
    if "--stages" in sys.argv[1:]:
        stages()
        raise SystemExit(0)
    if "--scaling" in sys.argv[1:]:
        scaling()
        raise SystemExit(0)
    timing()
    if "--timing" not in sys.argv[1:]:
        accuracy()
