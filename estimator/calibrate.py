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
from itire.fileio import write_atomic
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
    rig does not log it (the tire file's ``p0`` then). For the lateral calibration
    (:func:`calibrate_lateral`): ``fy_n`` (N,) N, + to the left (ISO 8855), ``mz_nm`` (N,) N m,
    + counter-clockwise seen from above, ``slip_angle_rad`` (N,) the rig's ISO slip angle, rad;
    each None when not logged."""

    time_s: np.ndarray
    fz_n: np.ndarray
    fx_n: np.ndarray
    pressure_pa: np.ndarray | None = None
    source: str = ""
    fy_n: np.ndarray | None = None
    mz_nm: np.ndarray | None = None
    slip_angle_rad: np.ndarray | None = None

    def window(self, t0: float, t1: float) -> tuple[float, float, float]:
        """Mean ``(Fz, Fx, pressure)`` over ``[t0, t1)`` (NaN without samples there)."""
        i0, i1 = np.searchsorted(self.time_s, [t0, t1])
        if i1 <= i0:
            return math.nan, math.nan, math.nan
        p = math.nan if self.pressure_pa is None else float(np.mean(self.pressure_pa[i0:i1]))
        return float(np.mean(self.fz_n[i0:i1])), float(np.mean(self.fx_n[i0:i1])), p

    def lateral_window(self, t0: float, t1: float) -> tuple[float, float, float]:
        """Mean ``(Fy, Mz, slip angle)`` over ``[t0, t1)`` (NaN without samples or the column)."""
        i0, i1 = np.searchsorted(self.time_s, [t0, t1])

        def mean(a: np.ndarray | None) -> float:
            return math.nan if a is None or i1 <= i0 else float(np.mean(a[i0:i1]))

        return mean(self.fy_n), mean(self.mz_nm), mean(self.slip_angle_rad)

    def lateral_window_sd(self, t0: float, t1: float) -> tuple[float, float]:
        """The sd of the means of ``(Fy, Mz)`` over ``[t0, t1)``: the samples' sd over the root of
        their count (NaN with fewer than two samples or without the column)."""
        i0, i1 = np.searchsorted(self.time_s, [t0, t1])

        def sd(a: np.ndarray | None) -> float:
            if a is None or i1 - i0 < 2:
                return math.nan
            return float(np.std(a[i0:i1], ddof=1) / math.sqrt(i1 - i0))

        return sd(self.fy_n), sd(self.mz_nm)


LOAD_COLUMNS = ("time_s", "fz_n", "fx_n")
#: optional columns of a load-cell CSV, each a group of alternatives (at most one of a group):
#: name -> factor to SI (the record's unit: Pa, N, N m, rad)
OPTIONAL_LOAD_COLUMNS = (
    {"pressure_pa": 1.0, "pressure_bar": 1.0e5},
    {"fy_n": 1.0},
    {"mz_nm": 1.0},
    {"slip_angle_rad": 1.0, "slip_angle_deg": math.pi / 180.0},
)


def read_load_csv(path: str | Path) -> LoadCellRecord:
    """Read a load-cell CSV: columns ``time_s, fz_n, fx_n``, optionally ``pressure_pa`` or
    ``pressure_bar``, ``fy_n``, ``mz_nm`` and ``slip_angle_rad`` or ``slip_angle_deg`` (ISO 8855
    signs). Errors name the file, the column and the row (:class:`InputError`)."""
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
    optional: list[tuple[str, float]] = []
    for group in OPTIONAL_LOAD_COLUMNS:
        present = [c for c in group if c in head]
        if len(present) > 1:
            raise InputError(f"{p}: columns {' and '.join(map(repr, present))}: give one of the two")
        optional += [(c, group[c]) for c in present]
    want = [*LOAD_COLUMNS, *(c for c, _ in optional)]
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
    extra = {c.rsplit("_", 1)[0]: data[:, 3 + j] * f for j, (c, f) in enumerate(optional)}
    return LoadCellRecord(
        data[:, 0], data[:, 1], data[:, 2], extra.get("pressure"), str(p),
        extra.get("fy"), extra.get("mz"), extra.get("slip_angle"),
    )  # fmt: skip


def write_load_csv(rec: LoadCellRecord, path: str | Path) -> None:
    """Write a load-cell CSV (``pressure_pa``, ``fy_n``, ``mz_nm``, ``slip_angle_rad`` columns when
    the record has them), atomically."""
    p = Path(path)
    extra = [
        (name, a)
        for name, a in (
            ("pressure_pa", rec.pressure_pa), ("fy_n", rec.fy_n), ("mz_nm", rec.mz_nm),
            ("slip_angle_rad", rec.slip_angle_rad),
        )
        if a is not None
    ]  # fmt: skip
    cols = [rec.time_s, rec.fz_n, rec.fx_n] + [a for _, a in extra]
    head = ",".join([*LOAD_COLUMNS, *(n for n, _ in extra)])
    body = "\n".join(",".join(repr(float(v)) for v in row) for row in zip(*cols, strict=True))
    write_atomic(p, head + "\n" + body + "\n")


def load_cell_from_truth(
    truth: Sequence[TruthRevolution],
    rate_hz: float = 100.0,
    noise_n: float = 0.0,
    pressure_pa: float | None = None,
    seed: int = 0,
    lateral: bool = False,
    noise_nm: float = 0.0,
) -> LoadCellRecord:
    """A simulated load-cell record of a simulator run: the applied loads sampled at ``rate_hz``
    with white noise ``noise_n`` (N rms, seeded) and a constant pressure reading (Pa) or none.
    With ``lateral`` also ``fy_n`` (noise ``noise_n``), ``mz_nm`` (noise ``noise_nm``, N m) and
    the applied slip angle (exact)."""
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
    if not lateral:
        return LoadCellRecord(t, fz, fx, pr, "simulated load cell")
    fy = np.array([r.fy_n for r in truth])[i] + noise_n * rng.standard_normal(len(t))
    mz = np.array([r.mz_nm for r in truth])[i] + noise_nm * rng.standard_normal(len(t))
    alpha = np.array([r.slip_angle_rad for r in truth])[i]
    return LoadCellRecord(t, fz, fx, pr, "simulated load cell", fy, mz, alpha)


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


# ---------------------------------------------------------------------------------------------
# Lateral rig calibration: the out-of-plane band (ky, EIy), a scale of the rosettes' lateral
# offsets and the lateral bristles (kby) from revolutions with a known Fy (and Mz, slip angle).
# ---------------------------------------------------------------------------------------------

#: parameters :func:`calibrate_lateral` can fit: the band's sidewall foundation ``ky`` and in-plane
#: bending stiffness ``EIy`` (tire file), ``offset_scale`` (the true lateral offsets of the
#: rosettes over the configured ones, the same factor for every rosette) and the lateral bristle
#: stiffness ``kby`` (needs the rig's slip angle); each fitted as ln(p / p_start)
LATERAL_PARAMETERS = ("ky", "EIy", "offset_scale", "kby")
#: Legendre terms of q_y in the calibration's residual (the fit's 4 plus room for the brush's
#: adhesion/sliding kink, so that q_y's truncation is not read as a band stiffness)
LATERAL_CAL_TERMS = 6
#: floors of the weights' sd: the load cell's Fy and Mz means (N, N m), the strain (microstrain)
FY_SD_FLOOR_N = 0.01
MZ_SD_FLOOR_NM = 1e-4
NOISE_FLOOR_UE = 0.05


@dataclass(frozen=True, slots=True)
class LateralRigRevolution:
    """One revolution of one rosette pair with its known lateral loads: what
    :func:`calibrate_lateral` fits.

    ``phi_rad`` (n,) sample angles from the patch centre of the pair's in-plane fit, rad;
    ``diff_ue`` (n,) the pair's circumferential difference ``eps_a - eps_b``, microstrain;
    ``dz_m`` the configured ``z_a - z_b`` (ISO y), m; ``phi_r`` the in-plane fit's patch
    half-angle, rad; ``fz_n``, ``fx_n`` the load cell's (N); ``fy_n`` (N, + left), ``mz_nm``
    (N m, + counter-clockwise from above; NaN: not logged), ``slip_angle_rad`` (ISO; NaN: not
    logged) the load cell's means over the revolution, ``fy_sd_n``, ``mz_sd_nm`` the sd of those
    means (N, N m); ``noise_ue`` the pair difference's noise (the lateral fit's, microstrain);
    ``pressure_pa`` the load cell's pressure reading (NaN: the tire file's ``p0``): the inflation
    tension ``p0 b R`` is part of the band's stiffness."""

    run: int
    pair: str
    index: int
    phi_rad: np.ndarray
    diff_ue: np.ndarray
    dz_m: float
    phi_r: float
    fz_n: float
    fx_n: float
    fy_n: float
    mz_nm: float
    slip_angle_rad: float
    noise_ue: float
    pressure_pa: float = math.nan
    fy_sd_n: float = math.nan
    mz_sd_nm: float = math.nan


def lateral_rig_revolutions(
    runs: Sequence[tuple[StrainRecord, LoadCellRecord]],
    tire: TireParams,
    layout: SensorLayout = DEFAULT_LAYOUT,
    side: str = "left",
    strain_model: str = "bending",
    stride: int = 1,
    skip_edges: int = 1,
    pressure_offset_pa: float = 0.0,
) -> list[LateralRigRevolution]:
    """Cut the runs into the revolutions of every rosette pair (:func:`itire.estimator.lateral_fit.
    cross_section_pairs`) and attach the load cell's Fy (required), Mz and slip angle.

    The pair's in-plane fit (its offset-weighted mean: no lateral strain, whatever a common
    scale of the offsets) gives the patch centre and half-angle; revolutions next to a change
    of the mean Fz or Fy (2 %), flagged ones and those without a finite Fy are left out. With a
    pressure reading in the load cell, each run is fitted at its mean reading plus
    ``pressure_offset_pa`` (the in-plane calibration's ``dp``)."""
    from itire.estimator import lateral_fit
    from itire.estimator.pipeline import default_channels
    from itire.estimator.segmentation import SegmenterParams

    out: list[LateralRigRevolution] = []
    params = SegmenterParams(radius_m=tire.R)
    for run, (record, loads) in enumerate(runs):
        if loads.fy_n is None:
            src = loads.source or "load cell"
            raise InputError(f"{src}: no column 'fy_n': the lateral calibration needs Fy")
        run_tire = tire
        p_run = math.nan
        if loads.pressure_pa is not None:
            p_run = float(np.mean(loads.pressure_pa)) + pressure_offset_pa
            run_tire = replace(tire, p0=max(p_run, 0.0))
        pairs = lateral_fit.cross_section_pairs(layout, default_channels(record), side)
        if not pairs:
            raise InputError(
                f"{record.source or '<record>'}: no rosette pair of one cross-section at different "
                "lateral offsets (lateral_offset_mm): nothing to calibrate the lateral model on"
            )
        lp = lateral_fit.lateral_pass(
            record, run_tire, pairs, layout, params, strain_model=strain_model, side=side, slip_angle=False
        )
        for pair in pairs:
            ca, cb = pair.channels
            diff = record.channel(ca) - record.channel(cb)
            rows = []
            for pr in lp.revolutions:
                if pr.pair is not pair or pr.fit is None or pr.inplane_flags & EXCLUDE_FLAGS:
                    continue
                t = record.time_s[pr.sl]
                fz, fx, _ = loads.window(float(t[0]), float(t[-1]))
                fy, mz, alpha = loads.lateral_window(float(t[0]), float(t[-1]))
                fy_sd, mz_sd = loads.lateral_window_sd(float(t[0]), float(t[-1]))
                if not all(math.isfinite(v) for v in (fz, fx, fy)):
                    continue
                # a noise-free load cell: the sd floor keeps the weights finite
                fy_sd = max(fy_sd, FY_SD_FLOOR_N) if math.isfinite(fy_sd) else FY_SD_FLOOR_N
                mz_sd = max(mz_sd, MZ_SD_FLOOR_NM) if math.isfinite(mz_sd) else MZ_SD_FLOOR_NM
                rows.append((pr, fz, fx, fy, mz, alpha, fy_sd, mz_sd))
            keep = [a and b for a, b in zip(
                _steady(rows, skip_edges), _steady([(r[0], r[3]) for r in rows], skip_edges), strict=True
            )]  # fmt: skip
            for j, (pr, fz, fx, fy, mz, alpha, fy_sd, mz_sd) in enumerate(
                r for r, k in zip(rows, keep, strict=True) if k
            ):
                if j % stride:
                    continue
                nz = pr.fit.noise_ue if math.isfinite(pr.fit.noise_ue) else NOISE_FLOOR_UE
                out.append(
                    LateralRigRevolution(
                        run, f"{pair.a.name}-{pair.b.name}", pr.index,
                        np.asarray(pr.theta_rad - pr.theta_c, float), np.asarray(diff[pr.sl], float),
                        pair.dz_m, pr.phi_r, fz, fx, fy, mz, alpha,
                        max(nz, NOISE_FLOOR_UE), p_run, fy_sd, mz_sd,
                    )
                )  # fmt: skip
    if len(out) < 2:
        raise EstimationError("lateral calibration: fewer than two revolutions with a known Fy")
    return out


@dataclass(frozen=True, slots=True)
class LateralCalibration:
    """What :func:`calibrate_lateral` found.

    Attributes
    ----------
    tire : the calibrated tire (``ky``, ``EIy``, ``kby`` as fitted).
    offset_scale : the fitted scale of the rosettes' lateral offsets (1: as configured).
    names : the fitted parameters, in order.
    start, value, se : per name: starting value, fitted value, standard error.
    corr : (k, k) correlation matrix of the fitted parameters (``names`` order).
    identifiable_without_loads : per strain-fitted name, whether the strain alone (Fy, Mz not
        imposed) determines it: False for ``offset_scale`` (a pure scale of the strain).
    revolutions : revolutions used; ``uses_mz``: the load cell's Mz was imposed too.
    misfit_before, misfit_after : reduced chi-square of the weighted residuals (strain over its
        measured noise, the load cell's Fy, Mz over the sd of their means) with the start and
        the fit (about 1 when the model explains the data).
    fy_rms_before_n, fy_rms_after_n : rms of the brush's Fy at the rig's slip angles minus the
        load cell's (``kby`` fitted; NaN otherwise).
    nfev : residual evaluations; ``converged`` whether least_squares met a tolerance.
    """

    tire: TireParams
    offset_scale: float
    names: tuple[str, ...]
    start: dict[str, float]
    value: dict[str, float]
    se: dict[str, float]
    corr: np.ndarray
    identifiable_without_loads: dict[str, bool]
    revolutions: int
    uses_mz: bool
    misfit_before: float
    misfit_after: float
    fy_rms_before_n: float
    fy_rms_after_n: float
    nfev: int
    converged: bool

    def describe(self) -> str:
        """A table: parameter, start, fitted, standard error, change; the correlations; what the
        strain alone cannot tell."""
        used = "Fy and Mz" if self.uses_mz else "Fy"
        lines = [
            f"lateral calibration on {self.revolutions} pair revolutions (strain and the load cell's "
            f"{used}): reduced chi-square {self.misfit_before:.4g} -> {self.misfit_after:.4g}"
            + ("" if self.converged else " (NOT converged: raise --max-evals)"),
            f"{'param':>12} {'start':>12} {'fitted':>12} {'std err':>11} {'change':>9}",
        ]
        for n in self.names:
            a, b, s = self.start[n], self.value[n], self.se[n]
            lines.append(f"{n:>12} {a:>12.6g} {b:>12.6g} {s:>11.3g} {(b / a - 1) * 100:>+8.1f}%")
        if len(self.names) > 1:
            lines.append("correlations: " + ", ".join(
                f"{self.names[i]}-{self.names[j]} {self.corr[i, j]:+.2f}"
                for i in range(len(self.names)) for j in range(i + 1, len(self.names))
            ))  # fmt: skip
        blind = [n for n, ok in self.identifiable_without_loads.items() if not ok]
        if blind:
            lines.append(
                f"not identifiable from the strain alone (without the load cell): {', '.join(blind)}"
            )
        if math.isfinite(self.fy_rms_after_n):
            lines.append(
                f"Fy of the brush at the rig's slip angles vs the load cell: rms {self.fy_rms_before_n:.3g} "
                f"-> {self.fy_rms_after_n:.3g} N"
            )
        return "\n".join(lines)


class _LateralResidual:
    """Per revolution, the weighted residual of the pair difference and of the load cell's Fy (and
    Mz) against the lateral band model, ``q_y``'s Legendre coefficients and the DC offset
    projected out (weighted linear least squares; the loads are measurements with their own
    uncertainty, not constraints: the strain alone fixes Fy to ~0.05 N, better than a load cell's
    mean over one revolution)."""

    def __init__(self, revs: Sequence[LateralRigRevolution], use_mz: bool, n_terms: int) -> None:
        self.revs = list(revs)
        self.use_mz = use_mz
        self.n_terms = n_terms

    def residual(self, tire: TireParams, scale: float) -> np.ndarray:
        """The stacked, weighted residuals of every revolution (strain samples, then Fy, Mz),
        each in units of its own 1 sigma."""
        from itire.estimator.lateral_fit import LateralModel

        models: dict[float, LateralModel] = {}
        out = []
        for r in self.revs:
            p0 = round(r.pressure_pa, 0) if math.isfinite(r.pressure_pa) else tire.p0
            model = models.get(p0)
            if model is None:
                model = models[p0] = LateralModel(replace(tire, p0=max(p0, 0.0)))
            A, w_fy, w_mz, w_u = model.design(r.phi_rad, r.phi_r, scale * r.dz_m, self.n_terms)
            rows = [A / r.noise_ue, np.append(w_fy, 0.0)[None, :] / r.fy_sd_n]
            y = [r.diff_ue / r.noise_ue, [r.fy_n / r.fy_sd_n]]
            if self.use_mz:
                rows.append(np.append(w_mz - r.fx_n * w_u, 0.0)[None, :] / r.mz_sd_nm)
                y.append([r.mz_nm / r.mz_sd_nm])
            B, v = np.vstack(rows), np.concatenate(y)
            Q, _ = np.linalg.qr(B)
            out.append(v - Q @ (Q.T @ v))
        return np.concatenate(out)

    def free_columns(self) -> int:
        return self.n_terms + 1


def _brush_fy(tire: TireParams, r: LateralRigRevolution) -> float:
    """The brush's Fy (N, + left) at the revolution's slip angle and the load cell's Fz, Fx: the
    full patch (the default 100 points and band modes, not the slip-angle inversion's faster 40
    points and 60 modes, whose ~0.1 % in Fy would move kby by ~0.7 %: Fy depends on kby only
    through the bristles' share of the lateral compliance)."""
    from itire.physics import lateral as lat

    if math.isfinite(r.pressure_pa):
        tire = replace(tire, p0=max(r.pressure_pa, 0.0))
    return lat.lateral_patch(tire, r.fz_n, r.fx_n, r.slip_angle_rad, slip_xtol=1e-9).fy_n


def calibrate_lateral(
    revolutions: Sequence[LateralRigRevolution],
    tire: TireParams,
    fit: Sequence[str] = ("ky", "EIy", "offset_scale"),
    use_mz: bool | None = None,
    n_terms: int = LATERAL_CAL_TERMS,
    max_evals: int = 100,
) -> LateralCalibration:
    """Fit the lateral model's parameters to pair revolutions with a known Fy (scipy ``least_squares``).

    The residual is the pair difference of every revolution minus the lateral band model
    (:class:`itire.estimator.lateral_fit.LateralModel`) with the load cell's ``Fy`` (and ``Mz``
    when every revolution has it and ``use_mz`` is not False) imposed on ``q_y``'s Legendre
    coefficients; the remaining shape of ``q_y`` (``n_terms`` terms) and the DC offset are
    projected out per revolution; the patch (centre, half-angle) is the in-plane fit's. ``ky``
    and ``EIy`` change the shape of ``u''`` around the patch, ``offset_scale`` multiplies the
    whole difference: with the loads imposed it is fixed by the strain's size. Without the load
    cell it is a pure scale of the strain (the free ``q_y`` absorbs it): such a scale cannot be
    detected from the strain, which :attr:`LateralCalibration.identifiable_without_loads` states.

    ``kby`` (the lateral bristles) does not change the strain for a given ``q_y``: it sets how
    ``Fy`` follows the slip angle. It is fitted second, given the fitted band, to the load cell's
    Fy at the rig's slip angles through the brush (:func:`itire.physics.lateral.lateral_patch`
    with the default friction coefficients and the patch law, as the estimator's slip-angle
    inversion uses them), its standard error from those force residuals plus the band's
    uncertainty propagated through the brush (the fit is sequential).

    Standard errors: ``s^2 (J^T J)^-1``, ``s^2`` the residual variance per degree of freedom
    (samples less the projected columns and the parameters); log-scale parameters by the delta
    method.
    """
    from scipy.optimize import least_squares

    names = tuple(fit)
    bad = [n for n in names if n not in LATERAL_PARAMETERS]
    if bad or not names or len(set(names)) != len(names):
        raise InputError(
            f"calibrate: --fit {','.join(names)}: expected distinct names of {', '.join(LATERAL_PARAMETERS)}"
        )
    revs = list(revolutions)
    have_mz = all(math.isfinite(r.mz_nm) for r in revs)
    if use_mz and not have_mz:
        raise InputError("lateral calibration: Mz imposed but the load cell has no finite 'mz_nm' everywhere")
    use_mz = have_mz if use_mz is None else bool(use_mz)
    strain_names = tuple(n for n in names if n != "kby")
    start = {n: (1.0 if n == "offset_scale" else float(getattr(tire, n))) for n in names}
    resid = _LateralResidual(revs, use_mz, n_terms)

    def tire_of(x: np.ndarray, names_: tuple[str, ...]) -> tuple[TireParams, float]:
        ch = {n: start[n] * math.exp(v) for n, v in zip(names_, x, strict=True)}
        sc = ch.pop("offset_scale", 1.0)
        return (replace(tire, **ch) if ch else tire), sc

    def fun(x: np.ndarray) -> np.ndarray:
        t, sc = tire_of(x, strain_names)
        return resid.residual(t, sc)

    k = len(strain_names)
    r0 = fun(np.zeros(k))
    dof = max(len(r0) - len(revs) * resid.free_columns() - k, 1)
    value: dict[str, float] = {}
    se: dict[str, float] = {}
    cov_x = np.zeros((0, 0))
    nfev, converged, r1 = 0, True, r0
    t_fit, scale = tire, 1.0
    if k:
        res = least_squares(fun, np.zeros(k), method="trf", x_scale="jac", xtol=1e-8, ftol=1e-8,
                            diff_step=1e-5, max_nfev=max_evals)  # fmt: skip
        nfev, converged, r1 = int(res.nfev), bool(res.status > 0), res.fun
        J = np.asarray(res.jac)
        s2 = float(r1 @ r1) / dof
        cov_x = np.linalg.pinv(J.T @ J) * s2
        t_fit, scale = tire_of(res.x, strain_names)
        for j, n in enumerate(strain_names):
            value[n] = scale if n == "offset_scale" else float(getattr(t_fit, n))
            se[n] = value[n] * math.sqrt(max(cov_x[j, j], 0.0))
    # which parameters the strain alone determines: the same Jacobian without the loads imposed
    blind = _identifiable_without_loads(revs, t_fit, scale, strain_names, n_terms)
    fy0 = fy1 = math.nan
    kby_var = 0.0
    cross = np.zeros(k)
    if "kby" in names:
        fit_revs = [r for r in revs if math.isfinite(r.slip_angle_rad)]
        if len(fit_revs) < 2:
            raise InputError(
                "lateral calibration: kby needs the slip angle (a slip_angle_rad or slip_angle_deg column)"
            )
        fy_cell = np.array([r.fy_n for r in fit_revs])
        cache: dict[float, np.ndarray] = {}

        def fy_res(x: np.ndarray) -> np.ndarray:
            key = round(float(x[0]), 9)
            if key not in cache:
                tk = replace(t_fit, kby=start["kby"] * math.exp(float(x[0])))
                cache[key] = np.array([_brush_fy(tk, r) for r in fit_revs]) - fy_cell
            return cache[key]

        f0 = fy_res(np.zeros(1))
        rk = least_squares(fy_res, np.zeros(1), method="trf", diff_step=1e-4, xtol=1e-8, max_nfev=max_evals)
        nfev += int(rk.nfev)
        converged = converged and bool(rk.status > 0)
        fy0, fy1 = float(np.sqrt(np.mean(f0**2))), float(np.sqrt(np.mean(rk.fun**2)))
        Jk = np.asarray(rk.jac)[:, 0]
        jj = max(float(Jk @ Jk), 1e-300)
        kby_var = float(rk.fun @ rk.fun) / max(len(rk.fun) - 1, 1) / jj  # the load cell's scatter
        t_fit = replace(t_fit, kby=start["kby"] * math.exp(float(rk.x[0])))
        # the band's uncertainty moves kby too (a sequential fit): kby's log moves by G times the
        # band's logs, G = -(Jk^T Jk)^-1 Jk^T J_band; its variance gains G cov G^T, and kby
        # correlates with the band through G cov
        G = np.zeros(k)
        for j, n in enumerate(strain_names):
            if n in ("ky", "EIy"):
                h = 1e-4
                tb = replace(t_fit, **{n: getattr(t_fit, n) * math.exp(h)})
                col = (np.array([_brush_fy(tb, r) for r in fit_revs]) - fy_cell - rk.fun) / h
                G[j] = -float(Jk @ col) / jj
        cross = G @ cov_x if k else np.zeros(0)
        kby_var += float(G @ cov_x @ G) if k else 0.0
        value["kby"] = t_fit.kby
        se["kby"] = t_fit.kby * math.sqrt(kby_var)
    # the covariance in ``names`` order (log scale: relative), for the correlations
    cov = np.zeros((len(names), len(names)))
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            if a in strain_names and b in strain_names:
                cov[i, j] = cov_x[strain_names.index(a), strain_names.index(b)]
            elif a == b == "kby":
                cov[i, j] = kby_var
            elif a == "kby":
                cov[i, j] = cross[strain_names.index(b)]
            elif b == "kby":
                cov[i, j] = cross[strain_names.index(a)]
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    corr = cov / np.outer(sd, sd) if np.all(sd > 0) else np.full(cov.shape, np.nan)
    return LateralCalibration(
        tire=t_fit, offset_scale=scale, names=names, start=start, value=value, se=se, corr=corr,
        identifiable_without_loads=blind, revolutions=len(revs), uses_mz=use_mz,
        misfit_before=float(r0 @ r0) / dof, misfit_after=float(r1 @ r1) / dof,
        fy_rms_before_n=fy0, fy_rms_after_n=fy1, nfev=nfev, converged=converged,
    )  # fmt: skip


def _identifiable_without_loads(
    revs: Sequence[LateralRigRevolution], tire: TireParams, scale: float, names: tuple[str, ...], n_terms: int
) -> dict[str, bool]:
    """Per name: does the pair difference alone (``q_y`` entirely free, no load imposed) change
    when the parameter does? A parameter whose projected Jacobian column is below 1e-6 of the
    largest is a pure scale of what ``q_y`` can already do (``offset_scale``)."""
    from itire.estimator.lateral_fit import LateralModel

    if not names:
        return {}

    def free_resid(t: TireParams, sc: float) -> np.ndarray:
        out = []
        for r in revs[: min(len(revs), 8)]:
            p0 = r.pressure_pa if math.isfinite(r.pressure_pa) else t.p0
            A = LateralModel(replace(t, p0=max(p0, 0.0))).design(r.phi_rad, r.phi_r, sc * r.dz_m, n_terms)[0]
            Q, _ = np.linalg.qr(A)
            out.append(r.diff_ue - Q @ (Q.T @ r.diff_ue))
        return np.concatenate(out)

    base = free_resid(tire, scale)
    h = 1e-4
    norms = {}
    for n in names:
        if n == "offset_scale":
            d = free_resid(tire, scale * math.exp(h)) - base
        else:
            d = free_resid(replace(tire, **{n: getattr(tire, n) * math.exp(h)}), scale) - base
        norms[n] = float(np.linalg.norm(d)) / h
    top = max(norms.values())
    return {n: bool(v > 1e-6 * top) if top > 0 else False for n, v in norms.items()}


def scaled_layout(layout: SensorLayout, scale: float) -> SensorLayout:
    """``layout`` with every rosette's lateral offset multiplied by ``scale``."""
    return SensorLayout(
        tuple(replace(r, lateral_offset_m=r.lateral_offset_m * scale) for r in layout.rosettes)
    )


@dataclass(frozen=True, slots=True)
class LateralValidationErrors:
    """The lateral fits' Fy and Mz against the load cell on held-out runs: pair revolutions
    compared, rms and mean errors (N, N m), rms in % of the mean applied |Fy|, |Mz|, and the
    share (%) of those fits flagged ``poor_fit`` (the estimator then reports no Fy for them)."""

    revolutions: int
    fy_rms_n: float
    fy_mean_n: float
    mz_rms_nm: float
    mz_mean_nm: float
    fy_rms_pct: float
    mz_rms_pct: float
    poor_fit_pct: float


def validate_lateral(
    runs: Sequence[tuple[StrainRecord, LoadCellRecord]],
    tire: TireParams,
    layout: SensorLayout = DEFAULT_LAYOUT,
    side: str = "left",
    strain_model: str = "bending",
    pressure_offset_pa: float = 0.0,
) -> LateralValidationErrors:
    """Run the estimator's lateral pass (:func:`itire.estimator.lateral_fit.lateral_pass`: the
    pair's in-plane fit, then the lateral fit) with ``tire`` and ``layout`` on each run and compare
    every pair revolution's Fy and Mz with the load cell's mean over it (Mz only where the load
    cell logs it), whether the fit is flagged ``poor_fit`` or not (the share flagged is reported:
    a wrong band or offsets show as a misfit). ``p0``: the run's mean pressure reading +
    ``pressure_offset_pa`` when the load cell logs pressure, else ``tire.p0``."""
    from itire.estimator import lateral_fit
    from itire.estimator.pipeline import default_channels
    from itire.estimator.segmentation import SegmenterParams

    dfy, dmz, afy, amz, poor = [], [], [], [], []
    for record, loads in runs:
        if loads.fy_n is None:
            raise InputError(f"{loads.source or 'load cell'}: no column 'fy_n': cannot validate Fy")
        t = tire
        if loads.pressure_pa is not None:
            t = replace(tire, p0=max(float(np.mean(loads.pressure_pa)) + pressure_offset_pa, 0.0))
        pairs = lateral_fit.cross_section_pairs(layout, default_channels(record), side)
        lp = lateral_fit.lateral_pass(
            record, t, pairs, layout, SegmenterParams(radius_m=t.R), strain_model=strain_model, side=side,
            slip_angle=False,
        )  # fmt: skip
        for pr in lp.revolutions:
            if pr.fit is None:
                continue
            ts = record.time_s[pr.sl]
            fy, mz, _ = loads.lateral_window(float(ts[0]), float(ts[-1]))
            if not math.isfinite(fy):
                continue
            dfy.append(pr.fit.fy_n - fy)
            afy.append(abs(fy))
            poor.append(pr.fit.poor_fit)
            if math.isfinite(mz):
                dmz.append(pr.fit.mz_nm - mz)
                amz.append(abs(mz))
    if not dfy:
        raise EstimationError("lateral validation: no lateral fit overlaps the load cell's Fy")
    fy_e = np.array(dfy)
    mz_e = np.array(dmz) if dmz else np.full(1, math.nan)
    rf, rm = float(np.sqrt(np.mean(fy_e**2))), float(np.sqrt(np.mean(mz_e**2)))
    ref_mz = float(np.mean(amz)) if amz else math.nan
    return LateralValidationErrors(
        len(fy_e), rf, float(fy_e.mean()), rm, float(mz_e.mean()),
        100 * rf / max(float(np.mean(afy)), 1e-9), 100 * rm / max(ref_mz, 1e-9), 100 * float(np.mean(poor)),
    )  # fmt: skip
