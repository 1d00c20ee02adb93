"""FRTM-fit against speed, sample rate and noise, beside the Cramer-Rao bound.

    python bench/bench_estimator_speed.py            # the whole table (~2-4 min)
    python bench/bench_estimator_speed.py --quick    # 1 kHz, 1 ue only
    python bench/bench_estimator_speed.py --must-show  # 20-130 km/h, 1 kHz, 1-2 ue: bias +- se, bounds
    python bench/bench_estimator_speed.py --must-show --revolutions 50 --seeds 8   # finer
    python bench/bench_estimator_speed.py --flags      # poor_fit rates, matching tire file, 20-130 km/h
    python bench/bench_estimator_speed.py --prior      # the patch-centre prior off / on, 100-130 km/h
    python bench/bench_estimator_speed.py --terms 7 --no-legendre   # the table with 7 tau terms
    python bench/bench_estimator_speed.py --decompose   # 1 ue: bias + spread, CRB at the truth, CI (~3 min)
    python bench/bench_estimator_speed.py --decompose --noise 5 --rates 1   # the same at 5 ue, 1 kHz
    python bench/bench_estimator_speed.py --ml --seeds 1   # 60-120 km/h: the fitter against exact ML (~30 s)
    python bench/bench_estimator_speed.py --sweep 160    # noise-free random conditions: Fz bias, before/now

A damped Table 2 tire (cw = cv = 100 N s/m^2) with the matching tire file, four load levels
of 12 revolutions each (400 N / +0.01 slip, 700 N / +0.02, 1000 N / -0.015, 600 N free
rolling), white noise through the bridge and the 16-bit ADC, angle reference. Per row:

* mean trend: the paper's metric, max over the levels of ``|mean(est) - mean(applied)|``,
  in % (Fx over the three levels with force; at free rolling the absolute error in N);
* per-revolution rms error of Fz and Fx against the truth, N;
* the Cramer-Rao bound of Fz and Fx, N: ``sigma sqrt(diag((J^T J)^-1))`` with ``J`` the
  model's Jacobian over all fitted parameters at the fitted point and ``sigma`` the
  simulated noise (rms over the revolutions); ``ratio`` = rms error / bound;
* the estimator's own 1-sigma (median ``fz_sd_n``, ``fx_sd_n``) and the share of flagged
  revolutions; ms per fit (noisy on a shared machine).

Then the identifiability of the contact length against the number of Legendre terms of the
tangential stress (30 and 90 km/h, 1 kHz, 5 ue, fits warm-started from the previous
revolution as FrtmFitter does): the median bound on ``phi_r`` (each fit's own Jacobian)
and its rms error against the truth.

``--decompose`` (issue 9's per-revolution goal): the same scenario, ``--seeds`` noise seeds
(default 4: 192 revolutions a row), each revolution also simulated noise-free. The
noise-free fit's error is the *bias* (basis truncation, patch discretisation, speed
interpolation: deterministic); the noisy error minus it is the *spread*. The bound is
computed at the truth: the true ``phi_r``, ``theta_c = 0`` (angle reference), the linear
unknowns projected from the noise-free strain, the model of the terms the fitter uses
there (``terms_for``), the nominal noise; "CRB own" is the old column (each fit's Jacobian
at its own point). The ratio rms / CRB(truth) carries a 95 % bootstrap interval over the
revolutions. ``--ml``: per revolution the exact maximum-likelihood estimate of the same
model (a dense grid over ``phi_r`` and ``theta_c``, the linear unknowns projected out,
polished by a local fit) beside the fitter's, and how often its cost is lower.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from itire.estimator.frtm_fit import N_LEGENDRE, FrtmFitter, fit_model, fit_revolution
from itire.estimator.metrics import FX_NEAR_ZERO, level_errors, match_truth, max_fx_abs_error, truth_levels
from itire.estimator.segmentation import segment_record
from itire.simulator.generate import simulate
from itire.simulator.scenario import KMH, MeasurementParams, Scenario, Segment
from itire.tire import TireParams

TIRE = TireParams(cw=100.0, cv=100.0)
LOADS = ((400.0, 0.01), (700.0, 0.02), (1000.0, -0.015), (600.0, 0.0))
TERMS = [5]  # --terms: FrtmFitter's many_terms (the model has max(terms, 6); 7: searched with 6, then 7)


def fitter_for(terms: int) -> FrtmFitter:
    """The fitter of ``--terms``: the default one for 5."""
    return FrtmFitter(TIRE, n_legendre=max(terms, N_LEGENDRE), many_terms=terms)


def scenario(speed_kmh: float, fs: float, noise: float, revolutions: int = 12) -> Scenario:
    segs = tuple(
        Segment(revolutions=revolutions, fz_n=fz, speed_mps=speed_kmh * KMH, slip_ratio=s, mu_s=0.8, mu_d=0.6)
        for fz, s in LOADS
    )
    meas = MeasurementParams(ideal=False, noise_ue_rms=noise)
    return Scenario(name="speed", segments=segs, sample_rate_hz=fs, tire=TIRE, measurement=meas)


def row(speed_kmh: float, fs: float, noise: float, seed: int = 0) -> dict[str, float]:
    sc = scenario(speed_kmh, fs, noise)
    sim = simulate(sc, seed=seed)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    fitter = fitter_for(TERMS[0])
    fitter.model.speed(2 * math.pi * speed_kmh * KMH / TIRE.R)  # build the speed nodes first
    ests, crb, dt = [], [], 0.0
    for r in revs:
        t0 = time.perf_counter()
        e = fitter.estimate(r)
        dt += time.perf_counter() - t0
        ests.append(e)
        f = fitter.last_fit
        s = math.sqrt(f.rss / f.dof) if f is not None and f.rss > 0 else math.nan
        nan2 = (math.nan, math.nan)
        crb.append((f.fz_reported_sd_n * noise / s, f.fx_sd_n * noise / s) if f is not None else nan2)
    lv = level_errors(ests, sim.truth, "r1.circ")
    err = []
    for e in ests:
        t = sim.truth[match_truth(e, sim.truth)]
        err.append((e.fz_n - t.fz_n, e.fx_n - t.fx_n))
    err, crb = np.array(err), np.array(crb)
    rms = np.sqrt(np.nanmean(err**2, axis=0))
    bound = np.sqrt(np.nanmean(crb**2, axis=0))
    return {
        "n": len(revs[1].strain_ue),
        "fz_trend": max(x.pct["fz_pct"] for x in lv),
        "fx_trend": max(x.pct["fx_pct"] for x in lv if not math.isnan(x.pct["fx_pct"])),
        "fx0": max_fx_abs_error(lv),
        "fz_rms": rms[0],
        "fx_rms": rms[1],
        "fz_crb": bound[0],
        "fx_crb": bound[1],
        "fz_sd": float(np.median([e.fz_sd_n for e in ests])),
        "fx_sd": float(np.median([e.fx_sd_n for e in ests])),
        "flagged": float(np.mean([e.flags != 0 for e in ests])),
        "ms": dt / len(revs) * 1e3,
    }


def table(rates, noises) -> None:
    print(
        "FRTM-fit vs speed x rate x noise: damped Table 2 tire, matching tire file, seed 0, "
        f"many_terms {TERMS[0]}"
    )
    print(f"{'km/h':>5} {'kHz':>4} {'ue':>3} {'n/rev':>5} | {'Fz %':>6} {'Fx %':>6} {'|Fx0|N':>6} | "
          f"{'Fz rms':>7} {'CRB':>6} {'ratio':>5} | {'Fx rms':>7} {'CRB':>6} {'ratio':>5} | "
          f"{'sd Fz':>6} {'sd Fx':>6} {'flag':>5} {'ms':>5}")  # fmt: skip
    for fs in rates:
        for noise in noises:
            for v in (10, 30, 60, 90, 120):
                r = row(v, fs, noise)
                print(
                    f"{v:>5} {fs / 1000:>4.0f} {noise:>3.0f} {r['n']:>5} | {r['fz_trend']:>6.3f} "
                    f"{r['fx_trend']:>6.2f} {r['fx0']:>6.2f} | {r['fz_rms']:>7.2f} {r['fz_crb']:>6.2f} "
                    f"{r['fz_rms'] / r['fz_crb']:>5.2f} | {r['fx_rms']:>7.2f} {r['fx_crb']:>6.2f} "
                    f"{r['fx_rms'] / r['fx_crb']:>5.2f} | {r['fz_sd']:>6.2f} {r['fx_sd']:>6.2f} "
                    f"{r['flagged']:>5.2f} {r['ms']:>5.2f}"
                )


def bound_at(model, rev, y_ideal, phi_r, theta_c, n_terms, sigma):
    """Cramer-Rao bound (N) of Fz and Fx at given nonlinear parameters (the truth's): the model
    of ``n_terms`` tau terms, its linear unknowns projected from the noise-free strain
    ``y_ideal``, its Jacobian over every fitted parameter (Fz, tau_j, offset, phi_r, theta_c),
    ``sigma sqrt(diag(E^T (J^T J)^-1 E))`` for Fz and for ``Fx = fxc(phi_r) . tau``."""
    omega = 2 * math.pi / rev.dt_turn_s
    nb = 1 + n_terms
    B, dphi, dth = model.basis(phi_r, rev.theta_rad - theta_c, derivatives=True, omega=omega)
    A = np.column_stack([B[:, :nb], np.ones(len(y_ideal))])
    coef = np.linalg.lstsq(A, y_ideal, rcond=None)[0]
    cb = coef[:nb]
    J = np.column_stack([A, dphi[:, :nb] @ cb, -(dth[:, :nb] @ cb)])
    tau = coef[1:nb]
    E = np.zeros((J.shape[1], 2))
    E[0, 0] = 1.0
    E[1:nb, 1] = model.fx_coefficients(phi_r)[:n_terms]
    E[nb + 1, 1] = float(model.fx_coefficients_derivative(phi_r)[:n_terms] @ tau)
    X = np.linalg.solve(J.T @ J, E)
    return sigma * np.sqrt((E * X).sum(axis=0))


class _AtNoise(FrtmFitter):
    """FrtmFitter whose pooled noise is the nominal one: the noise-free run of the decomposition
    chooses its tau terms (``terms_for``) as the noisy runs do."""

    def __init__(self, terms: int, noise: float) -> None:
        super().__init__(TIRE, n_legendre=max(terms, N_LEGENDRE), many_terms=terms)
        self.level = noise

    def pooled_noise(self, channel: str) -> tuple[float, int]:
        return self.level, 1000


def _fits(revs, terms, sims_truth, noise):
    """Warm-started FrtmFitter over the revolutions: errors (n, 3) of Fz (N), Fx (N) and the
    contact half-angle (relative), and the fits."""
    fitter = _AtNoise(terms, noise)
    out, fits = [], []
    for r in revs:
        e = fitter.estimate(r)
        t = sims_truth[match_truth(e, sims_truth)]
        out.append((e.fz_n - t.fz_n, e.fx_n - t.fx_n, e.patch_half_angle_rad / t.patch_half_angle_rad - 1.0))
        fits.append(fitter.last_fit)
    return np.array(out), fits


def _ci(x: np.ndarray, den: float, rng, n_boot: int = 2000) -> tuple[float, float]:
    """95 % bootstrap interval (over revolutions) of ``rms(x) / den``."""
    i = rng.integers(0, len(x), (n_boot, len(x)))
    r = np.sqrt(np.mean(x[i] ** 2, axis=1)) / den
    return float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5))


def decompose_row(speed_kmh: float, fs: float, noise: float, seeds: int) -> dict:
    """One row of the error decomposition: bias (the same revolutions noise-free), spread (the
    noisy fits minus that bias), the bound at the truth and at each fit's own point."""
    sc = scenario(speed_kmh, fs, noise)
    ideal = simulate(replace(sc, measurement=MeasurementParams(ideal=True)), seed=0)
    truth = ideal.truth
    irevs = segment_record(ideal.record, ["r1.circ"])["r1.circ"]
    terms = TERMS[0]
    bias, ifits = _fits(irevs, terms, truth, noise)
    fitter = _AtNoise(terms, noise)
    fitter.model.speed(2 * math.pi * speed_kmh * KMH / TIRE.R)
    err, spread, own, at_truth, sig = [], [], [], [], []
    for seed in range(seeds):
        sim = simulate(sc, seed=seed)
        revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
        assert len(revs) == len(irevs)
        e, fits = _fits(revs, terms, truth, noise)
        err.append(e)
        spread.append(e - bias)
        for r, ir, f in zip(revs, irevs, fits, strict=True):
            sig.append(float(np.std(r.strain_ue - ir.strain_ue)))
            s = math.sqrt(f.rss / f.dof)
            own.append((f.fz_reported_sd_n * noise / s, f.fx_sd_n * noise / s))
    sigma = float(np.sqrt(np.mean(np.square(sig))))
    for ir in irevs:
        t = truth[int(np.searchsorted([x.t_start_s for x in truth], ir.t_peak_s, side="right")) - 1]
        phi_t = t.patch_half_angle_rad
        nl, nz = fitter.terms_for(ir, phi_t), fitter.fz_terms_for(ir, phi_t)
        b = bound_at(fitter.model, ir, ir.strain_ue, phi_t, 0.0, nl, noise)
        if nz != nl:  # Fz from a fit with more terms (FrtmFitter.fz_terms_for): its bound
            b[0] = bound_at(fitter.model, ir, ir.strain_ue, phi_t, 0.0, nz, noise)[0]
        at_truth.append(b)
    err, spread = np.concatenate(err), np.concatenate(spread)
    own, at_truth = np.array(own), np.array(at_truth)
    return {
        "n": len(irevs[1].strain_ue),
        "revs": len(err),
        "sigma": sigma,
        "rms": np.sqrt(np.mean(err**2, axis=0)),
        "bias": np.sqrt(np.mean(bias**2, axis=0)),
        "spread": np.sqrt(np.mean(spread**2, axis=0)),
        "crb_truth": np.sqrt(np.mean(at_truth**2, axis=0)),
        "crb_own": np.sqrt(np.nanmean(own**2, axis=0)),
        "err": err,
        "spread_e": spread,
        "phi_r_pct": 100 * float(np.sqrt(np.mean(err[:, 2] ** 2))),
    }


def decompose(rates, noise: float, seeds: int, speeds=(10, 30, 60, 90, 120)) -> None:
    """Per row (``noise`` ue): rms error, its bias part (noise-free fits of the same revolutions) and spread,
    the bound at the truth and at the fits' own points, the ratio with its 95 % interval."""
    rng = np.random.default_rng(0)
    print(
        f"FRTM-fit error decomposition: damped Table 2 tire, matching file, {noise:g} ue, "
        f"many_terms {TERMS[0]}, {seeds} seeds x 48 revolutions a row; CRB at the truth "
        "(phi_r true, theta_c 0, linear "
        "unknowns projected from the noise-free strain); ratio = rms / CRB(truth), [95 % bootstrap]"
    )
    for name, k in (("Fz", 0), ("Fx", 1)):
        print(f"{name}:")
        print(
            f"{'km/h':>5} {'kHz':>4} {'n/rev':>5} {'sig ue':>6} | {'rms':>6} {'bias':>6} {'spread':>6} | "
            f"{'CRB tr':>6} {'CRB own':>7} | {'ratio':>5} {'95 % CI':>11} {'spread/CRB':>10}"
            + (f" | {'phi_r rms %':>11}" if k == 0 else "")
        )
        for fs in rates:
            for v in speeds:
                key = (fs, v)
                if key not in ROWS:
                    ROWS[key] = decompose_row(v, fs, noise, seeds)
                r = ROWS[key]
                c = r["crb_truth"][k]
                lo, hi = _ci(r["err"][:, k], c, rng)
                print(
                    f"{v:>5} {fs / 1000:>4.0f} {r['n']:>5} {r['sigma']:>6.3f} | {r['rms'][k]:>6.3f} "
                    f"{r['bias'][k]:>6.3f} {r['spread'][k]:>6.3f} | {c:>6.3f} {r['crb_own'][k]:>7.3f} | "
                    f"{r['rms'][k] / c:>5.2f} [{lo:>4.2f}, {hi:>4.2f}] {r['spread'][k] / c:>10.2f}"
                    + (f" | {r['phi_r_pct']:>11.2f}" if k == 0 else "")
                )


def _projected_cost(model, rev, omega, phi_r, theta_c, nl) -> float:
    """RSS of the linear unknowns projected out at ``(phi_r, theta_c)`` (``nl`` tau terms)."""
    B = model.basis(phi_r, rev.theta_rad - theta_c, omega=omega)
    A = np.column_stack([B[:, : 1 + nl], np.ones(len(rev.theta_rad))])
    c, res, *_ = np.linalg.lstsq(A, rev.strain_ue, rcond=None)
    r = rev.strain_ue - A @ c
    return float(r @ r)


def ml_row(speed_kmh: float, fs: float, noise: float, seeds: int, grid: int = 41) -> dict:
    """The fitter against the exact maximum-likelihood estimate of the same model: per revolution a
    dense ``grid x grid`` search over ``(phi_r, theta_c)`` (phi_r +-25 % of the fitter's, theta_c
    +-0.04 rad), the linear unknowns projected out, polished by fit_revolution from the grid's
    best point; the fitter's tau terms (``terms_for``) for both, and the fitter's first fit
    (``FitResult.fz_n``: where a quiet channel's reported Fz comes from a 7-term fit,
    ``fz_terms_for``, the comparison stays with the model ML maximises)."""
    sc = scenario(speed_kmh, fs, noise)
    fitter_err, ml_err, lower_cost, gap = [], [], 0, []
    for seed in range(seeds):
        sim = simulate(sc, seed=seed)
        revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
        fitter = fitter_for(TERMS[0])
        for r in revs:
            e = fitter.estimate(r)
            f = fitter.last_fit
            t = sim.truth[match_truth(e, sim.truth)]
            nl = len(f.tau_coef)
            omega = 2 * math.pi / r.dt_turn_s
            best = (math.inf, 0.0, 0.0)
            for pr in np.linspace(0.75 * f.phi_r, 1.25 * f.phi_r, grid):
                for tc in np.linspace(f.theta_c - 0.04, f.theta_c + 0.04, grid):
                    c = _projected_cost(fitter.model, r, omega, pr, tc, nl)
                    if c < best[0]:
                        best = (c, pr, tc)
            ml = fit_revolution(fitter.model, r.theta_rad, r.strain_ue, best[1:], omega, n_terms=nl)
            if ml.rss > best[0]:  # the polish must not lose the grid's point
                ml = None
            ml_fz = ml.fz_n if ml is not None else math.nan
            ml_fx = ml.fx_n if ml is not None else math.nan
            ml_rss = ml.rss if ml is not None else best[0]
            fitter_err.append((f.fz_n - t.fz_n, f.fx_n - t.fx_n))
            ml_err.append((ml_fz - t.fz_n, ml_fx - t.fx_n))
            lower_cost += ml_rss < f.rss * (1 - 1e-6)
            gap.append(f.rss - ml_rss)
    fe, me = np.array(fitter_err), np.array(ml_err)
    return {
        "n": len(revs[1].strain_ue),
        "revs": len(fe),
        "fitter": np.sqrt(np.mean(fe**2, axis=0)),
        "ml": np.sqrt(np.nanmean(me**2, axis=0)),
        "ml_finite": int(np.isfinite(me[:, 0]).sum()),
        "lower": lower_cost,
        "gap_max": float(np.max(gap)),
    }


def ml_table(speeds, fs: float, noise: float, seeds: int) -> None:
    """Fitter vs exact ML (dense grid) per row: is the excess the search's or the problem's?"""
    print(
        f"FRTM-fit vs the maximum-likelihood estimate of the same model (dense 41 x 41 grid over phi_r, "
        f"theta_c, linear unknowns projected, polished): {fs / 1000:g} kHz, {noise:g} ue, {seeds} seed(s)"
    )
    print(
        f"{'km/h':>5} {'n/rev':>5} {'revs':>4} | {'Fz fit':>7} {'Fz ML':>7} | {'Fx fit':>7} {'Fx ML':>7} | "
        f"{'ML cost lower':>13} {'max RSS gap':>11}"
    )
    for v in speeds:
        r = ml_row(v, fs, noise, seeds)
        print(
            f"{v:>5} {r['n']:>5} {r['revs']:>4} | {r['fitter'][0]:>7.3f} {r['ml'][0]:>7.3f} | "
            f"{r['fitter'][1]:>7.3f} {r['ml'][1]:>7.3f} | {r['lower']:>6} of {r['revs']:<4} "
            f"{r['gap_max']:>11.3g}"
        )


ROWS: dict = {}

SWEEP_BINS = ((0.0, 3.2), (3.2, 4.5), (4.5, 5.5), (5.5, 7.0), (7.0, 9.0), (9.0, 12.0), (12.0, 20.0))
SWEEP_BINS += ((20.0, math.inf),)
SWEEP_VARIANTS = {  # frtm_fit constants per variant (the others as the module has them)
    "before": {"QUIET_MANY_TERMS": 5, "FZ_TERMS": 6},  # the previous stop's terms
    "now": {},
    "Fz7 to 12": {"FZ_PATCH_SAMPLES_MAX": 12.0},  # the 7-term Fz up to 12 samples across
    "Fz7 all": {"FZ_PATCH_SAMPLES_MAX": math.inf},  # ... and beyond
}


def sweep_condition(v, fs, fz, slip, mu_d, variants, revolutions: int = 8) -> tuple[float, dict]:
    """One random condition, noise-free (no noise, no ADC), a quiet channel (pooled noise 1 ue):
    per variant the rms over revolutions 4-6 (after the warm start and the centre prior settle) of
    the Fz error, Fz's bound at 1 ue at the truth for the terms its Fz comes from, the Fx error and
    its bound; and the samples across the true patch."""
    import itire.estimator.frtm_fit as ff

    seg = Segment(revolutions=revolutions, fz_n=fz, speed_mps=v * KMH, slip_ratio=slip, mu_s=0.8, mu_d=mu_d)
    sc = Scenario("sweep", (seg,), sample_rate_hz=fs, tire=TIRE, measurement=MeasurementParams(ideal=True))
    sim = simulate(sc, seed=0)
    revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
    out = {}
    for name in variants:
        saved = {k: getattr(ff, k) for k in SWEEP_VARIANTS[name]}
        try:
            for k, val in SWEEP_VARIANTS[name].items():
                setattr(ff, k, val)
            fitter = _AtNoise(TERMS[0], 1.0)
            acc = []
            for i, r in enumerate(revs[:-1]):
                e = fitter.estimate(r)
                if i < 4:
                    continue
                t = sim.truth[match_truth(e, sim.truth)]
                phi = t.patch_half_angle_rad
                nl, nz = fitter.terms_for(r, phi), fitter.fz_terms_for(r, phi)
                b = bound_at(fitter.model, r, r.strain_ue, phi, 0.0, nl, 1.0)
                bz = b[0] if nz == nl else bound_at(fitter.model, r, r.strain_ue, phi, 0.0, nz, 1.0)[0]
                acc.append((e.fz_n - t.fz_n, bz, e.fx_n - t.fx_n, b[1]))
        finally:
            for k, val in saved.items():
                setattr(ff, k, val)
        out[name] = np.sqrt(np.mean(np.square(acc), axis=0))
    return 2 * phi * len(revs[1].strain_ue) / (2 * math.pi), out


def sweep(n: int, variants, seed: int = 1) -> None:
    """Noise-free random brush-model conditions (seeded): Fz 300-1200 N, slip +-0.03, mu_d
    0.5-0.75 (mu_s 0.8), 30/60/90/120 km/h at 1 and 2 kHz; the Fz and Fx bias (rms over the
    conditions of each condition's rms) beside the bound at 1 ue, by samples across the patch."""
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        c = (
            float(rng.choice([30, 60, 90, 120])), float(rng.choice([1000.0, 2000.0])),
            float(rng.uniform(300, 1200)), float(rng.uniform(-0.03, 0.03)), float(rng.uniform(0.5, 0.75)),
        )  # fmt: skip
        rows.append(sweep_condition(*c, variants))
    print(
        f"noise-free random conditions ({n}, seed {seed}): Fz 300-1200 N, slip +-0.03, mu_d 0.5-0.75, "
        "30-120 km/h x 1/2 kHz, quiet channel; bias = rms error (N), CRB at 1 ue for the terms used"
    )
    head = f"{'across':>11} {'n':>3} |"
    for name in variants:
        head += f" {name + ': Fz bias':>18} {'CRB':>6} {'Fx bias':>7} {'CRB':>6} |"
    print(head)
    for lo, hi in SWEEP_BINS:
        sel = [o for a, o in rows if lo <= a < hi]
        if not sel:
            continue
        line = f"{lo:>5.1f}-{hi:<5.1f} {len(sel):>3} |"
        for name in variants:
            x = np.sqrt(np.mean(np.square([o[name] for o in sel]), axis=0))
            line += f" {x[0]:>18.3f} {x[1]:>6.3f} {x[2]:>7.3f} {x[3]:>6.3f} |"
        print(line)


def phase_start(speed_kmh: float, fs: float, seed: int) -> float:
    """r1's start angle for a seed: -pi plus a seed-dependent fraction of one sample's angle.
    At 80 or 100 km/h and 1 kHz a revolution is within 0.03 samples of a whole number (65.03,
    52.02): every revolution then samples the patch at the same phase, and a level's mean
    cannot average the phase-dependent error of a fit with 3-4 samples across the patch. The
    seeds spread the phase over a sample (golden-ratio steps); within a run it still drifts."""
    dtheta = speed_kmh * KMH / TIRE.R / fs
    return -math.pi + dtheta * ((seed * 0.6180339887) % 1.0)


def level_stats(speed_kmh: float, fs: float, noise: float, revolutions: int, seeds: int) -> dict:
    """Per load level, pooled over seeds (each at its own sample phase): the mean error of
    Fz and Fx against the truth (the level's bias) with its standard error, the median CRB
    (the fit's Jacobian at its fitted point, scaled to the simulated noise), the share of
    flagged revolutions and the finite count."""
    per: dict[int, list] = {}
    flagged = total = n_rev = 0
    for seed in range(seeds):
        sc = scenario(speed_kmh, fs, noise, revolutions)
        sc = Scenario(
            name=sc.name, segments=sc.segments, sample_rate_hz=fs, tire=TIRE, measurement=sc.measurement,
            start_angle_rad=phase_start(speed_kmh, fs, seed),
        )  # fmt: skip
        sim = simulate(sc, seed=seed)
        lv = truth_levels(sim.truth)
        revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
        n_rev = len(revs[1].strain_ue)
        fitter = fitter_for(TERMS[0])
        for r in revs:
            e = fitter.estimate(r)
            f = fitter.last_fit
            i = match_truth(e, sim.truth)
            if i is None:
                continue
            total += 1
            flagged += e.flags != 0
            t = sim.truth[i]
            s = math.sqrt(f.rss / f.dof) if f is not None and f.rss > 0 else math.nan
            nan2 = (math.nan, math.nan)
            crb = (f.fz_reported_sd_n * noise / s, f.fx_sd_n * noise / s) if f is not None else nan2
            per.setdefault(int(lv[i]), []).append((e.fz_n - t.fz_n, e.fx_n - t.fx_n, t.fz_n, t.fx_n, *crb))
    levels = []
    for k in sorted(per):
        a = np.array(per[k])
        finite = np.isfinite(a[:, 0]) & np.isfinite(a[:, 1])
        if not finite.all():
            bad = int((~finite).sum())
            raise SystemExit(f"{speed_kmh} km/h, {noise} ue, level {k}: {bad} non-finite estimates")
        n = len(a)
        levels.append({
            "n": n, "fz": float(np.mean(a[:, 2])), "fx": float(np.mean(a[:, 3])),
            "fz_bias": float(np.mean(a[:, 0])), "fz_se": float(np.std(a[:, 0], ddof=1) / math.sqrt(n)),
            "fx_bias": float(np.mean(a[:, 1])), "fx_se": float(np.std(a[:, 1], ddof=1) / math.sqrt(n)),
            "fz_crb": float(np.median(a[:, 4])), "fx_crb": float(np.median(a[:, 5])),
        })  # fmt: skip
    return {"levels": levels, "n_rev": n_rev, "flagged": flagged / max(total, 1)}


def must_show(revolutions: int = 50, seeds: int = 4) -> None:
    """Issue 9's figure: 20-130 km/h at 1 kHz, 1 and 2 ue, each level's bias (its mean error
    against the truth, pooled over seeds and sample phases) with its standard error, beside
    what the bound allows for the mean of a paper-sized level (2 CRB / sqrt(12), the lightest
    level's 400 N and 55.5 N of traction)."""
    print(
        f"mean trend, damped tire, correct tire file, 1 kHz, 4 levels x {revolutions} revolutions x {seeds} "
        "seeds (sample phases); the worst level's |bias| in % +- its standard error; 'allows' = 2 CRB / "
        "sqrt(12) of the 400 N level (Fz) and of its 55.5 N traction (Fx); |Fx0| the free-rolling level, N"
    )
    head = f"{'km/h':>5} {'ue':>3} {'n/rev':>5} | {'Fz %':>6} {'+-':>5} {'allows':>6} | "
    print(head + f"{'Fx %':>6} {'+-':>5} {'allows':>6} | {'|Fx0|':>5} {'+-':>5} | flag")
    for noise in (1.0, 2.0):
        for v in (20, 40, 60, 80, 90, 100, 110, 120, 130):
            st = level_stats(v, 1000.0, noise, revolutions, seeds)
            lv = st["levels"]
            fz_w = max(lv, key=lambda x: abs(x["fz_bias"]) / x["fz"])
            forced = [x for x in lv if abs(x["fx"]) >= FX_NEAR_ZERO * x["fz"]]
            fx_w = max(forced, key=lambda x: abs(x["fx_bias"]) / abs(x["fx"]))
            free = [x for x in lv if abs(x["fx"]) < FX_NEAR_ZERO * x["fz"]]
            fx0 = max(free, key=lambda x: abs(x["fx_bias"]))
            light = min(lv, key=lambda x: x["fz"])
            fz_allow = 2 * light["fz_crb"] / math.sqrt(12) / light["fz"] * 100
            fx_allow = 2 * light["fx_crb"] / math.sqrt(12) / abs(light["fx"]) * 100
            fz_pct, fz_se = (100 * fz_w[k] / fz_w["fz"] for k in ("fz_bias", "fz_se"))
            fx_pct, fx_se = (100 * fx_w[k] / abs(fx_w["fx"]) for k in ("fx_bias", "fx_se"))
            print(
                f"{v:>5} {noise:>3.0f} {st['n_rev']:>5} | {abs(fz_pct):>6.3f} {fz_se:>5.3f} "
                f"{fz_allow:>6.3f} | {abs(fx_pct):>6.2f} {fx_se:>5.2f} {fx_allow:>6.2f} | "
                f"{abs(fx0['fx_bias']):>5.2f} {fx0['fx_se']:>5.2f} | {st['flagged']:.3f}"
            )


def prior_effect(revolutions: int = 50, seeds: int = 4) -> None:
    """The patch-centre prior (FrtmFitter.centre_prior) on and off on the same revolutions (the
    bench's four levels, seeds at spread sample phases, 1 kHz): revolutions whose patch is
    found > 0.01 / > 0.02 rad off, the rms error of Fz and Fx per level, the 2-sigma coverage and
    the evaluations per revolution."""
    import itire.estimator.frtm_fit as ff

    print(
        f"patch-centre prior off / on, damped tire, matching file, 1 kHz, 4 levels x {revolutions} "
        f"revolutions x {seeds} seeds; rms per level (400 / 700 / 1000 / 600 N), N"
    )
    head = f"{'km/h':>5} {'ue':>3} {'prior':>5} | {'>0.01':>5} {'>0.02':>5} | {'Fz rms':>23} | "
    print(head + f"{'Fx rms':>23} | {'cov Fz':>6} {'Fx':>5} | evals")
    keep = ff.CENTRE_PRIOR_MIN
    for v, noise in ((120, 5.0), (120, 1.0), (100, 2.0), (130, 2.0)):
        sims = []
        for seed in range(seeds):
            sc = scenario(v, 1000.0, noise, revolutions)
            sc = replace(sc, start_angle_rad=phase_start(v, 1000.0, seed))
            sim = simulate(sc, seed=seed)
            sims.append((sim, truth_levels(sim.truth), segment_record(sim.record, ["r1.circ"])["r1.circ"]))
        for on in (False, True):
            ff.CENTRE_PRIOR_MIN = keep if on else 10**9
            rows = []
            try:
                for sim, lv, revs in sims:
                    fitter = fitter_for(TERMS[0])
                    for r in revs:
                        e = fitter.estimate(r)
                        i = match_truth(e, sim.truth)
                        t = sim.truth[i]
                        dz, dx = e.fz_n - t.fz_n, e.fx_n - t.fx_n
                        cover = (abs(dz) <= 2 * e.fz_sd_n, abs(dx) <= 2 * e.fx_sd_n)
                        rows.append((lv[i], dz, dx, fitter.last_fit.theta_c, *cover, fitter.last_fit.n_eval))
            finally:
                ff.CENTRE_PRIOR_MIN = keep
            a = np.array(rows)
            rms = [np.sqrt(np.mean(a[a[:, 0] == k][:, 1:3] ** 2, axis=0)) for k in range(len(LOADS))]
            print(
                f"{v:>5} {noise:>3.0f} {'on' if on else 'off':>5} | {int(np.sum(np.abs(a[:, 3]) > 0.01)):>5} "
                f"{int(np.sum(np.abs(a[:, 3]) > 0.02)):>5} | "
                + " ".join(f"{x[0]:>5.2f}" for x in rms)
                + " | "
                + " ".join(f"{x[1]:>5.1f}" for x in rms)
                + f" | {np.mean(a[:, 4]):>6.3f} {np.mean(a[:, 5]):>5.3f} | {np.mean(a[:, 6]):.2f}"
            )


def flag_rates() -> None:
    """Issue 9's misfit goal on a matching tire file: poor_fit on <= 5 % of revolutions, 20-130
    km/h at 1 kHz, 1, 2 and 5 ue (four levels of 25 revolutions, seeds 0 and 1: 200 a row)."""
    from itire.records import FLAG_NOT_CONVERGED, FLAG_POOR_FIT

    print("flag rates on a matching tire file (damped Table 2 tire), 1 kHz, 200 revolutions a row")
    print(f"{'km/h':>5} {'n/rev':>5} | " + " | ".join(f"{nz:.0f} ue poor_fit  any flag" for nz in (1, 2, 5)))
    for v in (20, 40, 60, 80, 100, 120, 130):
        cells, nrev = [], 0
        for noise in (1.0, 2.0, 5.0):
            poor = anyf = total = 0
            for seed in (0, 1):
                sim = simulate(scenario(v, 1000.0, noise, revolutions=25), seed=seed)
                revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
                nrev = len(revs[1].strain_ue)
                fitter = FrtmFitter(TIRE)
                for r in revs:
                    e = fitter.estimate(r)
                    poor += bool(e.flags & FLAG_POOR_FIT)
                    anyf += bool(e.flags & (FLAG_POOR_FIT | FLAG_NOT_CONVERGED))
                    total += 1
            cells.append(f"{100 * poor / total:>9.1f} % {100 * anyf / total:>7.1f} %")
        print(f"{v:>5} {nrev:>5} | " + " | ".join(cells))


def legendre_table() -> None:
    print()
    print("contact length against the Legendre terms of tau (1 kHz, 5 ue, 700 N, +0.02 slip, seed 0)")
    head = f"{'km/h':>5} {'terms':>5} | {'phi_r CRB %':>11} {'phi_r rms %':>11} | "
    print(head + f"{'Fz rms N':>8} {'Fx rms N':>8}")
    model6 = fit_model(TIRE, n_legendre=6)
    for v in (30, 90):
        seg = Segment(revolutions=20, fz_n=700.0, speed_mps=v * KMH, slip_ratio=0.02, mu_s=0.8, mu_d=0.6)
        sc = Scenario(
            name="l", segments=(seg,), tire=TIRE, measurement=MeasurementParams(ideal=False, noise_ue_rms=5.0)
        )
        sim = simulate(sc, seed=0)
        t = sim.truth[0]
        revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
        for terms in range(1, 7):
            out = []
            for r in revs:
                f = fit_revolution(
                    model6, r.theta_rad, r.strain_ue, None, 2 * math.pi / r.dt_turn_s, n_terms=terms
                )
                s = math.sqrt(f.rss / f.dof)
                out.append(
                    (f.phi_r_sd * 5.0 / s, f.phi_r - t.patch_half_angle_rad, f.fz_n - t.fz_n, f.fx_n - t.fx_n)
                )
            a = np.array(out)
            phi = t.patch_half_angle_rad
            print(
                f"{v:>5} {terms:>5} | {np.median(a[:, 0]) / phi * 100:>11.2f} "
                f"{np.sqrt(np.mean(a[:, 1] ** 2)) / phi * 100:>11.2f} | "
                f"{np.sqrt(np.mean(a[:, 2] ** 2)):>8.2f} {np.sqrt(np.mean(a[:, 3] ** 2)):>8.2f}"
            )


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 kHz and 1 ue only")
    ap.add_argument("--no-legendre", action="store_true", help="skip the Legendre-terms table")
    ap.add_argument("--must-show", action="store_true", help="issue 9's 20-130 km/h, 1 kHz table only")
    ap.add_argument(
        "--flags", action="store_true", help="poor_fit rates on a matching tire file, 20-130 km/h"
    )
    ap.add_argument(
        "--terms", type=int, default=5, help="tau terms from 12 samples across the patch (default 5)"
    )
    ap.add_argument(
        "--decompose", action="store_true", help="1 ue rows: rms = bias + spread, CRB at the truth, ratio CI"
    )
    ap.add_argument("--seeds", type=int, default=4, help="seeds a row of --decompose and of --must-show")
    ap.add_argument("--revolutions", type=int, default=50, help="--must-show, --prior: revolutions a level")
    ap.add_argument("--prior", action="store_true", help="the patch-centre prior off and on, 100-130 km/h")
    ap.add_argument("--rates", default="1,2", help="kHz of --decompose (default 1,2)")
    ap.add_argument("--noise", type=float, default=1.0, help="noise of --decompose, ue rms (default 1)")
    ap.add_argument("--speeds", default="10,30,60,90,120", help="km/h of --decompose (default all five)")
    ap.add_argument(
        "--ml", action="store_true", help="60-120 km/h, 1 kHz: the fitter against the exact ML estimate"
    )
    ap.add_argument("--sweep", type=int, default=0, help="N noise-free random conditions: Fz bias by variant")
    ap.add_argument("--variants", default="before,now", help="--sweep variants: " + ", ".join(SWEEP_VARIANTS))
    args = ap.parse_args()
    TERMS[0] = args.terms
    if args.sweep:
        sweep(args.sweep, args.variants.split(","))
        raise SystemExit(0)
    if args.ml:
        ml_table((60, 90, 120), 1000.0, args.noise, args.seeds)
        raise SystemExit(0)
    if args.decompose:
        rates = tuple(1000.0 * float(x) for x in args.rates.split(","))
        decompose(rates, args.noise, args.seeds, tuple(int(x) for x in args.speeds.split(",")))
        raise SystemExit(0)
    if args.flags:
        flag_rates()
        raise SystemExit(0)
    if args.must_show:
        must_show(args.revolutions, args.seeds)
        raise SystemExit(0)
    if args.prior:
        prior_effect(args.revolutions, args.seeds)
        raise SystemExit(0)
    if args.quick:
        table((1000.0,), (1.0,))
    else:
        table((1000.0, 2000.0), (1.0, 5.0))
    if not args.no_legendre:
        legendre_table()
