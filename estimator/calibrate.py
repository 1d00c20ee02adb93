"""Identify estimator parameters from runs with known loads (truth tables).

SBFE (``docs/physics.md`` 4.7): the estimate is ``(k_w + k_v) / y`` times a
feature of the strain (its n = 1 content), so only that single gain is identifiable
(``k_w/y`` and ``k_v/y`` separately have a condition number ~300). With noisy features a
plain least-squares gain ``sum(F f) / sum(f^2)`` is biased towards zero; the features are
the noisy variable, so we regress the features on the applied loads instead:
``1/G = sum(F f) / sum(F^2)`` (errors in ``f`` only: unbiased). ``kw`` and ``kv`` are scaled
by the same factor so that ``(kw + kv) / y`` equals the identified gain (their ratio and
``y`` are kept).

FRTM-fit: the strain is exactly proportional to ``y`` times the loads, so a fit with the
wrong ``y`` returns ``F_est = F * y_true / y``; ``y`` is identified by the same
errors-in-estimates regression, ``y_new = y * sum(F_est F) / sum(F^2)`` over Fz and Fx.
With ``stiffness=True`` the stiffnesses ``(kw, kv)`` are then adjusted (Nelder-Mead on
their logarithms, ``y`` re-identified from the known loads at each step) to minimise the
mean squared strain residual of the fits; this is slow (each step rebuilds the unit
responses, ~1 s) and weakly determined: use it on long, varied runs.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from itire.errors import EstimationError, InputError
from itire.estimator.fusion import EXCLUDE_FLAGS
from itire.estimator.metrics import match_truth
from itire.estimator.pipeline import estimate_record
from itire.layout import DEFAULT_LAYOUT, SensorLayout
from itire.records import Estimate, StrainRecord, TruthRevolution
from itire.tire import TireParams

Run = tuple[StrainRecord, Sequence[TruthRevolution]]


@dataclass(frozen=True, slots=True)
class CalibrationResult:
    """The calibrated tire, what changed and on how many revolutions."""

    tire: TireParams
    method: str
    revolutions: int
    before: dict[str, float]
    after: dict[str, float]
    rms_error_before_n: float
    rms_error_after_n: float

    def describe(self) -> str:
        parts = [f"{k}: {self.before[k]:.6g} -> {self.after[k]:.6g}" for k in self.after]
        return (
            f"{self.method} calibration on {self.revolutions} revolutions: " + ", ".join(parts)
            + f"; rms force error {self.rms_error_before_n:.3g} N -> {self.rms_error_after_n:.3g} N"
        )  # fmt: skip


def _pairs(
    runs: Sequence[Run],
    tire: TireParams,
    method: str,
    channels: Sequence[str] | None,
    layout: SensorLayout,
    strain_model: str,
    residuals: list[float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Stacked (estimated, applied) forces ``(2 N,)`` over all runs, channels and revolutions.

    ``residuals`` (when given) collects each used estimate's fit residual, microstrain."""
    est_all, app_all = [], []
    for record, truth in runs:
        ests: list[Estimate] = estimate_record(
            record, tire, method=method, channels=channels, layout=layout, strain_model=strain_model
        )
        for e in ests:
            if (
                e.channel == "fused"
                or e.flags & EXCLUDE_FLAGS
                or not (math.isfinite(e.fz_n) and math.isfinite(e.fx_n))
            ):
                continue
            i = match_truth(e, truth)
            if i is None:
                continue
            est_all += [e.fz_n, e.fx_n]
            if residuals is not None:
                residuals.append(e.residual_ue)
            app_all += [truth[i].fz_n, truth[i].fx_n]
    if len(est_all) < 4:
        raise EstimationError("calibration: fewer than two revolutions matched the truth tables")
    return np.array(est_all), np.array(app_all)


def _rms(est: np.ndarray, app: np.ndarray) -> float:
    return float(np.sqrt(np.mean((est - app) ** 2)))


def calibrate_sbfe(
    runs: Sequence[Run],
    tire: TireParams,
    channels: Sequence[str] | None = None,
    layout: SensorLayout = DEFAULT_LAYOUT,
) -> CalibrationResult:
    """Identify the SBFE gain ``(kw + kv) / y`` (see the module docstring)."""
    est, app = _pairs(runs, tire, "sbfe", channels, layout, "paper")
    g0 = tire.sbfe_gain
    f = est / g0  # features: the estimate per unit gain
    gain = float(np.sum(app * app) / np.sum(app * f))
    s = gain / g0
    new = tire.with_(kw=tire.kw * s, kv=tire.kv * s)
    return CalibrationResult(
        new, "sbfe", len(est) // 2,
        {"kw": tire.kw, "kv": tire.kv, "gain": g0}, {"kw": new.kw, "kv": new.kv, "gain": new.sbfe_gain},
        _rms(est, app), _rms(f * gain, app),
    )  # fmt: skip


def calibrate_frtm(
    runs: Sequence[Run],
    tire: TireParams,
    channels: Sequence[str] | None = None,
    layout: SensorLayout = DEFAULT_LAYOUT,
    strain_model: str = "bending",
    stiffness: bool = False,
    max_evals: int = 40,
) -> CalibrationResult:
    """Identify ``y`` (and with ``stiffness`` also ``kw, kv``) for FRTM-fit (module docstring)."""

    n_revs = 0

    residual: list[float] = []

    def y_step(t: TireParams) -> tuple[TireParams, float, float]:
        nonlocal n_revs
        est, app = _pairs(runs, t, "frtm-fit", channels, layout, strain_model, residual)
        n_revs = len(est) // 2
        rho = float(np.sum(est * app) / np.sum(app * app))
        return t.with_(y=t.y * rho), _rms(est, app), _rms(est / rho, app)

    new, rms0, rms1 = y_step(tire)
    if stiffness:
        from scipy.optimize import minimize

        cache: dict[tuple[float, float], tuple[float, TireParams]] = {}

        def cost(p: np.ndarray) -> float:
            key = (round(float(p[0]), 6), round(float(p[1]), 6))
            if key not in cache:
                t = new.with_(kw=float(math.exp(p[0])), kv=float(math.exp(p[1])))
                residual.clear()
                t2, _, _ = y_step(t)
                cache[key] = (float(np.mean(np.square(residual))), t2)  # mean squared strain residual
            return cache[key][0]

        x0 = np.log([new.kw, new.kv])
        c0 = cost(x0)
        res = minimize(cost, x0, method="Nelder-Mead", options={"maxfev": max_evals, "xatol": 1e-3})
        r_best, new_best = cache[(round(float(res.x[0]), 6), round(float(res.x[1]), 6))]
        if r_best < c0:
            new = new_best
            _, _, rms1 = y_step(new.with_(y=new.y))
    return CalibrationResult(
        new, "frtm-fit", n_revs,
        {"kw": tire.kw, "kv": tire.kv, "y": tire.y}, {"kw": new.kw, "kv": new.kv, "y": new.y},
        rms0, rms1,
    )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Rig calibration: tire parameters from revolutions with known loads (load cell), by least
# squares over the FRTM forward model (see the module docstring of :func:`calibrate_rig`).
# ---------------------------------------------------------------------------------------------

#: parameters :func:`calibrate_rig` can fit; ``dp`` is the pressure offset (true - reading), Pa
RIG_PARAMETERS = ("y", "kw", "kv", "EI", "cw", "cv", "dp")
_LOG_PARAMETERS = ("y", "kw", "kv", "EI")  # fitted as ln(p / p_start): positive, relative steps
FD_STEP = 1e-6  # forward-difference step of the Jacobian (log units, 1e4 Pa, 100 N s/m^2, rad)
_LINEAR_SCALE = {"cw": 100.0, "cv": 100.0, "dp": 1.0e4}  # N s/m^2, N s/m^2, Pa (0.1 bar) per unit


@dataclass(frozen=True, slots=True)
class LoadCellRecord:
    """A drum rig's load-cell record: ``time_s`` (N,) s on the strain record's time axis, ``fz_n``
    (N,) N > 0 load, ``fx_n`` (N,) N > 0 traction, ``pressure_pa`` (N,) Pa gauge, or None when the
    rig does not log it (the tire file's ``p0`` then)."""

    time_s: np.ndarray
    fz_n: np.ndarray
    fx_n: np.ndarray
    pressure_pa: np.ndarray | None = None
    source: str = ""

    def window(self, t0: float, t1: float) -> tuple[float, float, float]:
        """Mean ``(Fz, Fx, pressure)`` over ``[t0, t1)`` (NaN without samples there)."""
        i0, i1 = np.searchsorted(self.time_s, [t0, t1])
        if i1 <= i0:
            return math.nan, math.nan, math.nan
        p = math.nan if self.pressure_pa is None else float(np.mean(self.pressure_pa[i0:i1]))
        return float(np.mean(self.fz_n[i0:i1])), float(np.mean(self.fx_n[i0:i1])), p


LOAD_COLUMNS = ("time_s", "fz_n", "fx_n")


def read_load_csv(path: str | Path) -> LoadCellRecord:
    """Read a load-cell CSV: columns ``time_s, fz_n, fx_n`` and optionally ``pressure_pa`` or
    ``pressure_bar``. Errors name the file, the column and the row (:class:`InputError`)."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(f"{p}: cannot read load-cell file: {exc.strerror or exc}") from None
    rows = list(csv.reader(io.StringIO(text)))
    rows = [r for r in rows if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError(f"{p}: empty load-cell file (expected a header {', '.join(LOAD_COLUMNS)})")
    head = [h.strip() for h in rows[0]]
    for c in LOAD_COLUMNS:
        if c not in head:
            raise InputError(
                f"{p}: no column {c!r} (header: {', '.join(head)}; expected {', '.join(LOAD_COLUMNS)})"
            )
    pcol = next((c for c in ("pressure_pa", "pressure_bar") if c in head), None)
    want = [*LOAD_COLUMNS, *([pcol] if pcol else [])]
    idx = [head.index(c) for c in want]
    data = np.empty((len(rows) - 1, len(want)))
    for k, r in enumerate(rows[1:]):
        for j, (c, i) in enumerate(zip(want, idx, strict=True)):
            try:
                v = float(r[i])
            except (IndexError, ValueError):
                got = r[i] if i < len(r) else "<missing>"
                raise InputError(f"{p}: row {k + 2}, column {c!r}: not a number: {got!r}") from None
            if not math.isfinite(v):
                raise InputError(f"{p}: row {k + 2}, column {c!r}: not a finite number")
            data[k, j] = v
    if len(data) < 2:
        raise InputError(f"{p}: fewer than two load-cell rows")
    if np.any(np.diff(data[:, 0]) <= 0):
        k = int(np.flatnonzero(np.diff(data[:, 0]) <= 0)[0])
        raise InputError(f"{p}: row {k + 3}, column 'time_s': time does not increase")
    pr = None
    if pcol:
        pr = data[:, 3] * (1.0e5 if pcol == "pressure_bar" else 1.0)
    return LoadCellRecord(data[:, 0], data[:, 1], data[:, 2], pr, str(p))


def write_load_csv(rec: LoadCellRecord, path: str | Path) -> None:
    """Write a load-cell CSV (``pressure_pa`` column when the record has one), atomically."""
    p = Path(path)
    cols = [rec.time_s, rec.fz_n, rec.fx_n] + ([rec.pressure_pa] if rec.pressure_pa is not None else [])
    head = ",".join([*LOAD_COLUMNS, *(["pressure_pa"] if rec.pressure_pa is not None else [])])
    body = "\n".join(",".join(repr(float(v)) for v in row) for row in zip(*cols, strict=True))
    tmp = p.with_name(f".{p.name}.tmp")
    tmp.write_text(head + "\n" + body + "\n")
    tmp.replace(p)


def load_cell_from_truth(
    truth: Sequence[TruthRevolution],
    rate_hz: float = 100.0,
    noise_n: float = 0.0,
    pressure_pa: float | None = None,
    seed: int = 0,
) -> LoadCellRecord:
    """A simulated load-cell record of a simulator run: the applied loads sampled at ``rate_hz``
    with white noise ``noise_n`` (N rms, seeded) and a constant pressure reading (Pa) or none."""
    t0, t1 = truth[0].t_start_s, truth[-1].t_end_s
    t = np.arange(t0, t1, 1.0 / rate_hz)
    starts = np.array([r.t_start_s for r in truth])
    i = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(truth) - 1)
    fz = np.array([r.fz_n for r in truth])[i]
    fx = np.array([r.fx_n for r in truth])[i]
    rng = np.random.default_rng(seed)
    if noise_n > 0:
        fz = fz + noise_n * rng.standard_normal(len(t))
        fx = fx + noise_n * rng.standard_normal(len(t))
    pr = None if pressure_pa is None else np.full(len(t), float(pressure_pa))
    return LoadCellRecord(t, fz, fx, pr, "simulated load cell")


@dataclass(frozen=True, slots=True)
class RigRevolution:
    """One revolution with its known loads: what :func:`calibrate_rig` fits.

    ``theta_rad`` (n,) sample angles from the nominal patch centre, ``strain_ue`` (n,)
    microstrain, ``omega_rad_s`` from the period, ``fz_n``/``fx_n`` the load cell's mean over
    the revolution, ``pressure_pa`` the reading (NaN: the tire file's p0), ``phi_r``/``theta_c``
    the starting patch half-angle and centre (from FRTM-fit with the starting tire)."""

    run: int
    channel: str
    index: int
    theta_rad: np.ndarray
    strain_ue: np.ndarray
    omega_rad_s: float
    fz_n: float
    fx_n: float
    pressure_pa: float
    phi_r: float
    theta_c: float


def rig_revolutions(
    runs: Sequence[tuple[StrainRecord, LoadCellRecord]],
    tire: TireParams,
    channels: Sequence[str] | None = None,
    layout: SensorLayout = DEFAULT_LAYOUT,
    strain_model: str = "bending",
    stride: int = 1,
    skip_edges: int = 1,
) -> list[RigRevolution]:
    """Cut the runs into revolutions and attach their loads (every ``stride``-th revolution of a
    steady load; ``skip_edges`` revolutions next to a load change are left out, the load cell's
    mean there mixes two loads). Starting ``phi_r, theta_c`` from FRTM-fit with ``tire``."""
    from itire.estimator.frtm_fit import FrtmFitter
    from itire.estimator.pipeline import default_channels
    from itire.estimator.segmentation import SegmenterParams, segment_record

    fitter = FrtmFitter(tire, strain_model)
    out: list[RigRevolution] = []
    for run, (record, loads) in enumerate(runs):
        chans = list(channels) if channels else default_channels(record)
        revs = segment_record(record, chans, layout, SegmenterParams(radius_m=tire.R))
        for name in chans:
            rows = []
            for rev in revs[name]:
                fz, fx, p = loads.window(rev.t_start_s, rev.t_end_s)
                if not (math.isfinite(fz) and math.isfinite(fx)) or rev.flags or len(rev.strain_ue) < 16:
                    continue
                rows.append((rev, fz, fx, p))
            keep = _steady(rows, skip_edges)
            for j, (rev, fz, fx, p) in enumerate(r for r, k in zip(rows, keep, strict=True) if k):
                if j % stride:
                    continue
                try:
                    fit = fitter.fit(rev)
                except EstimationError:
                    continue
                out.append(
                    RigRevolution(
                        run, name, rev.index, np.asarray(rev.theta_rad, float),
                        np.asarray(rev.strain_ue, float), 2.0 * math.pi / rev.dt_turn_s, fz, fx, p,
                        fit.phi_r, fit.theta_c,
                    )
                )  # fmt: skip
    if len(out) < 2:
        raise EstimationError("rig calibration: fewer than two revolutions with load-cell data")
    return out


def _steady(rows: list, skip: int) -> list[bool]:
    """Keep revolutions at least ``skip`` revolutions away from a change of the mean load (> 2 %)."""
    fz = np.array([r[1] for r in rows])
    n = len(fz)
    change = np.zeros(n, bool)
    for i in range(1, n):
        if abs(fz[i] - fz[i - 1]) > 0.02 * max(abs(fz[i - 1]), 1.0):
            change[max(0, i - skip) : i + skip] = True
    return list(~change)


@dataclass(frozen=True, slots=True)
class RigCalibration:
    """What :func:`calibrate_rig` found.

    Attributes
    ----------
    tire : the calibrated tire (``p0`` = the starting ``p0`` + ``dp``).
    names : the fitted parameters, in order.
    start, value, se : per name: starting value, fitted value, standard error (SI; ``dp`` in Pa).
    corr : (k, k) correlation matrix of the fitted parameters (in ``names`` order).
    revolutions : revolutions used.
    rms_before_ue, rms_after_ue : rms strain residual with the starting and the fitted tire.
    nfev : forward-model evaluations; ``converged`` whether least_squares met a tolerance.
    """

    tire: TireParams
    names: tuple[str, ...]
    start: dict[str, float]
    value: dict[str, float]
    se: dict[str, float]
    corr: np.ndarray
    revolutions: int
    rms_before_ue: float
    rms_after_ue: float
    nfev: int
    converged: bool

    @property
    def pressure_offset_pa(self) -> float:
        return self.value.get("dp", 0.0)

    def describe(self) -> str:
        """A table: parameter, start, fitted, standard error, change; then the correlations."""
        lines = [
            f"rig calibration on {self.revolutions} revolutions: rms strain residual "
            f"{self.rms_before_ue:.3g} -> {self.rms_after_ue:.3g} ue"
            + ("" if self.converged else " (NOT converged: raise --max-evals)"),
            f"{'param':>6} {'start':>12} {'fitted':>12} {'std err':>11} {'change':>9}",
        ]
        for n in self.names:
            a, b, s = self.start[n], self.value[n], self.se[n]
            if n == "dp":
                lines.append(f"{'dp':>6} {'0 bar':>12} {b / 1e5:>+10.4f}bar {s / 1e5:>8.4f}bar {'':>9}")
                continue
            ch = f"{(b / a - 1) * 100:+.1f}%" if a else ""
            lines.append(f"{n:>6} {a:>12.6g} {b:>12.6g} {s:>11.3g} {ch:>9}")
        lines.append("correlations: " + ", ".join(
            f"{self.names[i]}-{self.names[j]} {self.corr[i, j]:+.2f}"
            for i in range(len(self.names)) for j in range(i + 1, len(self.names))
        ))  # fmt: skip
        return "\n".join(lines)


class _Forward:
    """The FRTM strain of one revolution for a tire, in the fit's parametrisation.

    Columns at angles ``theta - theta_c``: the parabolic normal pressure of ``Fz = 1 N`` (Eq. 9
    with its ``1/cos``, :func:`itire.physics.contact.normal_pressure`), then the Legendre
    tangential stresses ``tau = P_j(phi / phi_r)`` N/m (``q_v = tau cos``, ``q_w = tau sin``);
    ``Fx = -R sum(tau dphi)``. The modal sums are evaluated exactly at the sample angles (no
    grid). Per revolution the patch trigonometry (by ``phi_r``) and the sample trigonometry (by
    ``theta_c``) are cached, so a change of the tire alone costs a few matrix products.
    """

    def __init__(self, strain_model: str, n_modes: int, n_legendre: int, patch_points: int) -> None:
        from itire.physics import frtm

        self.frtm = frtm
        self.strain_model = strain_model
        self.n = np.arange(n_modes + 1, dtype=float)
        self.n_legendre = n_legendre
        self.patch_points = patch_points
        self._tables: dict[tuple[TireParams, float], object] = {}
        self._patch: dict[int, tuple[float, tuple]] = {}
        self._samples: dict[int, tuple[float, tuple]] = {}

    def table(self, tire: TireParams, omega: float):
        key = (tire, round(omega, 6))
        t = self._tables.get(key)
        if t is None:
            if len(self._tables) > 256:
                self._tables.clear()
            t = self._tables[key] = self.frtm.modal_table(tire, omega, int(self.n[-1]))
        return t

    def _patch_data(self, i: int, R: float, phi_r: float) -> tuple:
        hit = self._patch.get(i)
        if hit is not None and hit[0] == phi_r:
            return hit[1]
        from itire.physics import contact

        phi0, dphi = contact.patch_points(phi_r, self.patch_points)
        q = 0.75 / (R * phi_r**3) * (phi_r**2 - phi0**2)
        q /= R * dphi * np.sum(q)  # R sum(q_z dphi) = 1 N (as contact.normal_pressure)
        c, s = np.cos(phi0), np.sin(phi0)
        P = np.polynomial.legendre.legvander(phi0 / phi_r, self.n_legendre - 1).T  # (L, P)
        Qv = np.vstack([np.zeros_like(phi0), P * c * dphi])  # (B, P)
        Qw = np.vstack([q / c * dphi, P * s * dphi])
        a = np.outer(self.n, phi0)
        data = (np.sin(a), np.cos(a), Qv.T, Qw.T, -R * dphi * P.sum(axis=1))
        self._patch[i] = (phi_r, data)
        return data

    def _sample_data(self, i: int, theta: np.ndarray, theta_c: float) -> tuple:
        hit = self._samples.get(i)
        if hit is not None and hit[0] == theta_c:
            return hit[1]
        a = np.outer(theta - theta_c, self.n)
        data = (np.cos(a), np.sin(a))
        self._samples[i] = (theta_c, data)
        return data

    def columns(self, i: int, tire: TireParams, rev: RigRevolution, phi_r: float, theta_c: float):
        """Unit strain columns (n, 1 + L) microstrain and the Fx per unit Legendre coefficient (L,) N."""
        table = self.table(tire, rev.omega_rad_s)
        sn, cn, Qv, Qw, f = self._patch_data(i, tire.R, phi_r)
        if np.any(table.ngamma):  # sin/cos(n phi0 + n gamma)
            cg, sg = np.cos(table.ngamma)[:, None], np.sin(table.ngamma)[:, None]
            sn, cn = sn * cg + cn * sg, cn * cg - sn * sg
        Sv, Cv, Sw, Cw = sn @ Qv, cn @ Qv, sn @ Qw, cn @ Qw  # (N+1, B), as frtm._load_sums
        wn = (self.frtm.strain_weight(self.n, self.strain_model) * (tire.y / tire.R**2))[:, None]
        alpha = wn * (table.A1[:, None] * Sv - table.A2[:, None] * Cw)
        beta = wn * (-table.A1[:, None] * Cv - table.A2[:, None] * Sw)
        C, S = self._sample_data(i, rev.theta_rad, theta_c)
        return (C @ alpha + S @ beta) * 1e6, f

    def projected(self, i: int, tire: TireParams, rev: RigRevolution, phi_r: float, theta_c: float):
        """``(s', k')``: the measured strain and the strain of the load cell's ``Fz, Fx`` (n,)
        microstrain, both with the free linear unknowns (tau shape, DC offset) projected out: the
        residual is ``s' - g k'`` for a strain scale ``g`` (``y / tire.y``)."""
        cols, f = self.columns(i, tire, rev, phi_r, theta_c)
        known = rev.fz_n * cols[:, 0] + (rev.fx_n / f[0]) * cols[:, 1]
        A = np.column_stack([cols[:, 2:] - np.outer(cols[:, 1], f[1:] / f[0]), np.ones(len(known))])
        Q, _ = np.linalg.qr(A)
        s, k = rev.strain_ue, known
        return s - Q @ (Q.T @ s), k - Q @ (Q.T @ k)


def calibrate_rig(
    revolutions: Sequence[RigRevolution],
    tire: TireParams,
    fit: Sequence[str] = ("y", "kw", "kv", "dp"),
    strain_model: str = "bending",
    n_modes: int | None = None,
    n_legendre: int = 12,
    patch_points: int = 100,
    max_evals: int = 100,
    polish: int = 20,
) -> RigCalibration:
    """Fit tire parameters to revolutions with known loads (scipy ``least_squares``).

    The residual is the strain of every revolution minus the FRTM forward model with the load
    cell's ``Fz`` and ``Fx`` imposed (:class:`_Forward`): the tire parameters in ``fit`` (any of
    :data:`RIG_PARAMETERS`; ``y, kw, kv, EI`` on a log scale, ``cw, cv >= 0`` and the pressure
    offset ``dp`` (true - reading) linear) are shared by all revolutions; each revolution's patch
    half-angle and centre are nuisance parameters (a sparse Jacobian: each touches its own
    revolution only, so a finite-difference Jacobian costs ``len(fit) + 3`` evaluations); the
    tangential-stress shape and DC offset are projected out. Because the loads are imposed, ``y``
    (a pure scale of the strain) is separated from the stiffnesses, which change its shape.

    ``n_legendre``: terms of the tangential stress. A brush law with a sliding zone has a kink
    that 5 terms (the fit's default) miss by ~0.5 ue: on the simulated campaign of
    ``bench/bench_calibrate.py`` that biased ``y``, ``kw`` and ``dp`` by ~4 standard errors; 12
    terms bring the residual to the noise and the biases within 2 standard errors.

    Standard errors: ``s^2 (J^T J)^-1`` of the whole problem (nuisances included), ``s^2`` the
    residual variance per degree of freedom (so a model error inflates them); log-scale
    parameters by the delta method.
    """
    from scipy.optimize import least_squares

    from itire.physics import frtm

    names = tuple(fit)
    bad = [n for n in names if n not in RIG_PARAMETERS]
    if bad or not names or len(set(names)) != len(names):
        raise InputError(
            f"calibrate: --fit {','.join(names)}: expected distinct names of {', '.join(RIG_PARAMETERS)}"
        )
    revs = list(revolutions)
    model = _Forward(strain_model, n_modes or frtm.DEFAULT_MODES[strain_model], n_legendre, patch_points)
    start = {n: (0.0 if n == "dp" else float(getattr(tire, n))) for n in names}
    k, nr = len(names), len(revs)
    sizes = [len(r.strain_ue) for r in revs]
    offs = np.concatenate([[0], np.cumsum(sizes)])

    def tire_of(x: np.ndarray, names: tuple[str, ...]) -> tuple[TireParams, float]:
        ch: dict[str, float] = {}
        dp = 0.0
        for n, v in zip(names, x[: len(names)], strict=True):
            if n in _LOG_PARAMETERS:
                ch[n] = start[n] * math.exp(v)
            elif n == "dp":
                dp = v * _LINEAR_SCALE[n]
            else:
                ch[n] = max(start[n] + v * _LINEAR_SCALE[n], 0.0)
        return replace(tire, **ch), dp

    def parts(x: np.ndarray, names: tuple[str, ...]) -> list[tuple[np.ndarray, np.ndarray]]:
        t, dp = tire_of(x, names)
        m, out = len(names), []
        for i, rev in enumerate(revs):
            p0 = (rev.pressure_pa if math.isfinite(rev.pressure_pa) else tire.p0) + dp
            phi_r = min(max(x[m + 2 * i], 0.01), 0.6)
            theta_c = min(max(x[m + 2 * i + 1], -0.8), 0.8)
            out.append(model.projected(i, replace(t, p0=max(p0, 0.0)), rev, phi_r, theta_c))
        return out

    def scale(pp) -> float:
        return float(sum(k @ s for s, k in pp) / sum(k @ k for _, k in pp))

    # The search: y (a pure scale of the strain) projected out as the shared linear factor g
    # (Kaufman: its derivative is left out of the Jacobian, J^T r stays exact at the optimum).
    inner = tuple(n for n in names if n != "y")
    m = len(inner)

    def fun_inner(x: np.ndarray) -> np.ndarray:
        pp = parts(x, inner)
        g = scale(pp) if "y" in names else 1.0
        return np.concatenate([s - g * k for s, k in pp])

    def fun_full(x: np.ndarray) -> np.ndarray:
        pp = parts(x, names)
        return np.concatenate([s - k for s, k in pp])

    def bounds(names_: tuple[str, ...], nx: int) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.full(nx, -np.inf), np.full(nx, np.inf)
        for j, n in enumerate(names_):
            if n in ("cw", "cv"):
                lo[j] = -start[n] / _LINEAR_SCALE[n]
        return lo, hi  # the nuisances are clipped in parts(): bounds slow the trust region down

    def jacobian(names_: tuple[str, ...], projected: bool):
        """Dense forward-difference Jacobian: each tire parameter alone (every revolution moves,
        ``g`` re-projected), the nuisances of all revolutions at once per kind (each touches its own
        revolution; ``g`` held, the Kaufman approximation)."""
        nk = len(names_)
        with_g = projected and "y" in names

        def jac(x: np.ndarray) -> np.ndarray:
            pp = parts(x, names_)
            g = scale(pp) if with_g else 1.0
            r0 = np.concatenate([a - g * b for a, b in pp])
            J = np.zeros((len(r0), len(x)))
            for j in range(nk):
                xp = x.copy()
                xp[j] += FD_STEP
                q = parts(xp, names_)
                gj = scale(q) if with_g else 1.0
                J[:, j] = (np.concatenate([a - gj * b for a, b in q]) - r0) / FD_STEP
            for c in (0, 1):
                xp = x.copy()
                xp[nk + c :: 2] += FD_STEP
                q = parts(xp, names_)
                for i in range(nr):
                    d = (q[i][0] - g * q[i][1]) - (pp[i][0] - g * pp[i][1])
                    J[offs[i] : offs[i + 1], nk + 2 * i + c] = d / FD_STEP
            return J

        return jac

    nuis = np.ravel([[r.phi_r, r.theta_c] for r in revs])
    x0 = np.concatenate([np.zeros(m), nuis])
    lo, hi = bounds(inner, len(x0))
    r0 = fun_full(np.concatenate([np.zeros(k), x0[m:]]))
    opts = dict(x_scale="jac", method="trf", tr_solver="exact", xtol=1e-7, ftol=1e-5)
    res = least_squares(fun_inner, x0, jacobian(inner, True), bounds=(lo, hi), max_nfev=max_evals, **opts)
    converged, nfev = bool(res.status > 0), int(res.nfev)
    # Polish with every parameter explicit (y included): its Jacobian gives the standard errors.
    xf = np.zeros(k + 2 * nr)
    for j, n in enumerate(names):
        if n == "y":
            xf[j] = math.log(scale(parts(res.x, inner)))
        else:
            xf[j] = res.x[inner.index(n)]
    xf[k:] = res.x[m:]
    lo, hi = bounds(names, len(xf))
    xf = np.clip(xf, lo, hi)
    res = least_squares(fun_full, xf, jacobian(names, False), bounds=(lo, hi), max_nfev=polish, **opts)
    nfev += int(res.nfev)
    J = res.jac.toarray() if hasattr(res.jac, "toarray") else np.asarray(res.jac)
    dof = max(len(res.fun) - len(res.x), 1)
    s2 = float(res.fun @ res.fun) / dof
    cov = np.linalg.pinv(J.T @ J) * s2
    cx = cov[:k, :k]
    sd_x = np.sqrt(np.maximum(np.diag(cx), 0.0))
    corr = cx / np.outer(sd_x, sd_x) if np.all(sd_x > 0) else np.full((k, k), np.nan)
    t_fit, dp = tire_of(res.x, names)
    value, se = {}, {}
    for j, n in enumerate(names):
        if n in _LOG_PARAMETERS:
            value[n] = float(getattr(t_fit, n))
            se[n] = value[n] * float(sd_x[j])
        elif n == "dp":
            value[n], se[n] = dp, float(sd_x[j]) * _LINEAR_SCALE[n]
        else:
            value[n], se[n] = float(getattr(t_fit, n)), float(sd_x[j]) * _LINEAR_SCALE[n]
    return RigCalibration(
        tire=replace(t_fit, p0=max(tire.p0 + dp, 0.0)),
        names=names, start=start, value=value, se=se, corr=corr, revolutions=nr,
        rms_before_ue=float(np.sqrt(np.mean(r0**2))), rms_after_ue=float(np.sqrt(np.mean(res.fun**2))),
        nfev=nfev, converged=converged,
    )  # fmt: skip


@dataclass(frozen=True, slots=True)
class ValidationErrors:
    """FRTM-fit's errors against the load cell on held-out runs: revolutions compared, rms and mean
    errors of Fz and Fx (N), and in % of the mean applied |Fz| and |Fx|."""

    revolutions: int
    fz_rms_n: float
    fx_rms_n: float
    fz_mean_n: float
    fx_mean_n: float
    fz_rms_pct: float
    fx_rms_pct: float


def validate_rig(
    runs: Sequence[tuple[StrainRecord, LoadCellRecord]],
    tire: TireParams,
    pressure_offset_pa: float = 0.0,
    channels: Sequence[str] | None = None,
    layout: SensorLayout = DEFAULT_LAYOUT,
    strain_model: str = "bending",
) -> ValidationErrors:
    """Run the estimator (FRTM-fit) on each run with ``tire`` (``p0`` = the run's mean pressure
    reading + ``pressure_offset_pa`` when the load cell logs pressure, else ``tire.p0``) and compare
    every sensor revolution with the load cell's mean over it."""
    d_fz, d_fx, a_fz, a_fx = [], [], [], []
    for record, loads in runs:
        t = tire
        if loads.pressure_pa is not None:
            t = replace(tire, p0=float(np.mean(loads.pressure_pa)) + pressure_offset_pa)
        for e in estimate_record(record, t, channels=channels, layout=layout, strain_model=strain_model):
            if e.channel == "fused" or e.flags & EXCLUDE_FLAGS or not math.isfinite(e.fz_n):
                continue
            fz, fx, _ = loads.window(e.t_start_s, e.t_end_s)
            if not math.isfinite(fz):
                continue
            d_fz.append(e.fz_n - fz)
            d_fx.append(e.fx_n - fx)
            a_fz.append(abs(fz))
            a_fx.append(abs(fx))
    if not d_fz:
        raise EstimationError("rig validation: no estimated revolution overlaps the load-cell data")
    dz, dx = np.array(d_fz), np.array(d_fx)
    rz, rx = float(np.sqrt(np.mean(dz**2))), float(np.sqrt(np.mean(dx**2)))
    return ValidationErrors(
        len(dz), rz, rx, float(dz.mean()), float(dx.mean()),
        100 * rz / float(np.mean(a_fz)), 100 * rx / max(float(np.mean(a_fx)), 1e-9),
    )  # fmt: skip
