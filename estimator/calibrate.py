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

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from itire.errors import EstimationError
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
