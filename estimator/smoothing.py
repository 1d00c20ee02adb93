"""Smoothing of per-revolution forces across revolutions (filterpy).

State ``x = [Fz, Fx]`` (N), a random walk: ``x_k = x_{k-1} + w``, ``w ~ N(0, Q)``, ``Q =
diag(q_fz^2, q_fx^2)``; measurement ``z_k = x_k + v``, ``v ~ N(0, R_k)``. ``R_k`` is the
revolution's own variance ``diag(fz_sd_n^2, fx_sd_n^2)`` when the estimate carries a finite
uncertainty (the fit's Jacobian and the measured strain noise), else the fixed ``R =
diag(r_fz^2, r_fx^2)`` of :class:`SmootherParams`. The filter adapts ``Fz, Fx`` with an
effective memory of about ``r / q`` revolutions; its posterior covariance ``P`` gives the
smoothed estimate's 1-sigma (``sqrt(P_ii)``).

Load steps (the paper's tests change the load every ten revolutions): an innovation
whose normalised squared size ``y^T S^-1 y`` (filterpy's Mahalanobis distance, squared)
exceeds ``gate^2`` restarts the filter at the measurement (``x = z, P = R_k``); the RTS
smoother then does not smooth across it (a huge process noise at that step). A NaN
measurement (a revolution flagged short or a gap) is a prediction only.

One implementation of the filter, filterpy's:

* :func:`kalman_step` is the pure step, on filterpy's functional API
  (:func:`filterpy.kalman.predict`, :func:`filterpy.kalman.update` with ``return_all`` for
  the innovation ``y`` and its covariance ``S``);
* :class:`ForceSmoother` wraps a :class:`filterpy.kalman.KalmanFilter` for live, causal use
  (its gate is the filter's own ``mahalanobis``); the two agree (tested);
* :func:`smooth_series` / :func:`smooth_series_sd` run the causal filter (:func:`kalman_step`)
  or the RTS smoother (:func:`filterpy.kalman.rts_smoother`) over a whole series offline;
  with ``r_*_n = None`` and no per-revolution uncertainty they estimate the measurement
  noise from the series (robust: ``1.4826 median|diff| / sqrt(2)``).

filterpy (which imports scipy.stats, ~0.5 s) is imported on first use, so building the CLI
or starting the logger's main process does not pay for it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

EYE2 = np.eye(2)


def _kalman_filter(dim_x: int, dim_z: int):
    """A filterpy ``KalmanFilter`` (filterpy imported on first use)."""
    from filterpy.kalman import KalmanFilter

    return KalmanFilter(dim_x=dim_x, dim_z=dim_z)


RESET_Q = 1e12  # process variance marking a restart for the RTS smoother, N^2
DEFAULT_R_N = 5.0  # measurement noise of the live filter when not given, N


@dataclass(frozen=True, slots=True)
class SmootherParams:
    """Noise parameters, N: process ``q_*`` per revolution, measurement ``r_*``; ``gate`` in sigmas.

    ``r_* = None``: 5 N for the live filter; estimated from the series by :func:`smooth_series`.
    ``q_* = None``: ``q_ratio * r`` (an effective memory of about ``1 / q_ratio`` revolutions).
    ``r_*`` is the fallback measurement noise: a revolution with a finite ``fz_sd_n``/``fx_sd_n``
    brings its own (see the module docstring).
    """

    q_fz_n: float | None = None
    q_fx_n: float | None = None
    r_fz_n: float | None = None
    r_fx_n: float | None = None
    gate: float = 5.0
    q_ratio: float = 0.2

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(Q, R)``, 2 x 2 diagonal, N^2."""
        r_fz = DEFAULT_R_N if self.r_fz_n is None else self.r_fz_n
        r_fx = DEFAULT_R_N if self.r_fx_n is None else self.r_fx_n
        q_fz = self.q_ratio * r_fz if self.q_fz_n is None else self.q_fz_n
        q_fx = self.q_ratio * r_fx if self.q_fx_n is None else self.q_fx_n
        return np.diag([q_fz**2, q_fx**2]), np.diag([r_fz**2, r_fx**2])


def measurement_noise(R: np.ndarray, fz_sd_n: float = math.nan, fx_sd_n: float = math.nan) -> np.ndarray:
    """``R_k``: the revolution's own variances where finite and > 0, else the fallback ``R`` (2 x 2, N^2)."""
    # a float array's own copy: np.array's argument handling is most of the cost of a 2 x 2
    out = R.copy() if type(R) is np.ndarray and R.dtype == np.float64 else np.array(R, float)
    for i, sd in enumerate((fz_sd_n, fx_sd_n)):
        if math.isfinite(sd) and sd > 0:
            out[i, i] = sd * sd
    return out


def kalman_step(
    x: np.ndarray | None, P: np.ndarray | None, z: np.ndarray, Q: np.ndarray, R: np.ndarray, gate: float
) -> tuple[np.ndarray, np.ndarray, bool]:
    """One predict + update of the random-walk filter (filterpy's functional API).

    Parameters
    ----------
    x, P : (2,) state and (2, 2) covariance, or None before the first measurement.
    z : (2,) measurement ``[Fz, Fx]`` (NaN entries: prediction only).
    Q, R : (2, 2) process and measurement covariances (``R`` this revolution's, see
        :func:`measurement_noise`).
    gate : restart when ``y^T S^-1 y > gate^2``.

    Returns
    -------
    (x, P, restarted)
    """
    from filterpy.kalman import predict, update

    z = np.asarray(z, float)
    if x is None:
        if not np.all(np.isfinite(z)):
            return None, None, False  # type: ignore[return-value]
        return z.copy(), np.array(R, float), True
    xp, Pp = predict(x, P, EYE2, Q)
    if not np.all(np.isfinite(z)):
        return xp, Pp, False
    xn, Pn, y, _K, S, _ll = update(xp, Pp, z, R, EYE2, return_all=True)
    if float(y @ np.linalg.solve(S, y)) > gate * gate:
        return z.copy(), np.array(R, float), True
    return xn, Pn, False


class ForceSmoother:
    """Causal Kalman smoothing of ``[Fz, Fx]`` per revolution (filterpy ``KalmanFilter``).

    :meth:`step` feeds one revolution (with its own uncertainty when known); :attr:`sd` is
    the posterior 1-sigma of the last step, N.
    """

    def __init__(self, params: SmootherParams | None = None) -> None:
        self.params = params or SmootherParams()
        Q, R = self.params.matrices()
        kf = _kalman_filter(2, 2)
        kf.F = np.eye(2)
        kf.H = np.eye(2)
        kf.Q = Q
        kf.R = R
        self.kf = kf
        self.R = R
        self.started = False

    @property
    def sd(self) -> tuple[float, float]:
        """Posterior 1-sigma ``(fz_sd_n, fx_sd_n)`` of the last step, N (NaN before the first)."""
        if not self.started:
            return math.nan, math.nan
        return float(math.sqrt(self.kf.P[0, 0])), float(math.sqrt(self.kf.P[1, 1]))

    def step(
        self, fz_n: float, fx_n: float, fz_sd_n: float = math.nan, fx_sd_n: float = math.nan
    ) -> tuple[float, float, bool]:
        """Feed one revolution; returns ``(fz, fx, restarted)`` smoothed.

        ``fz_sd_n``, ``fx_sd_n``: the revolution's 1-sigma, N (its measurement noise; NaN: the
        parameters' ``r_*``)."""
        kf, p = self.kf, self.params
        # around filterpy's calls, Python floats where numpy calls were (what np.isfinite gives,
        # without its fixed cost: the filter runs twice a wheel revolution)
        finite = math.isfinite(fz_n) and math.isfinite(fx_n)
        if not finite and self.started:  # a prediction only
            kf.predict()
            return float(kf.x[0]), float(kf.x[1]), False
        if not finite:
            return float("nan"), float("nan"), False
        z = np.array([fz_n, fx_n], float)
        R = measurement_noise(self.R, fz_sd_n, fx_sd_n)
        if not self.started:
            kf.x = z  # (fresh arrays: nothing else holds them)
            kf.P = R
            self.started = True
            return float(z[0]), float(z[1]), True
        kf.predict()
        kf.update(z, R=R)
        if kf.mahalanobis > p.gate:
            kf.x = z.copy()
            kf.P = R.copy()
            return float(z[0]), float(z[1]), True
        return float(kf.x[0]), float(kf.x[1]), False


def robust_noise(v: np.ndarray) -> float:
    """Measurement noise (std) of a piecewise-constant series from its first differences."""
    v = np.asarray(v, float)
    d = np.diff(v[np.isfinite(v)])
    if len(d) < 3:
        return float("nan")
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


@dataclass(frozen=True, slots=True)
class SmoothedSeries:
    """A smoothed series: forces and their posterior 1-sigma, (n,) N (NaN before the first measurement)."""

    fz_n: np.ndarray
    fx_n: np.ndarray
    fz_sd_n: np.ndarray
    fx_sd_n: np.ndarray


def smooth_series(
    fz_n: np.ndarray, fx_n: np.ndarray, params: SmootherParams | None = None, method: str = "rts"
) -> tuple[np.ndarray, np.ndarray]:
    """Smooth a series of per-revolution forces (N,) offline: ``method`` "kalman" (causal) or "rts".

    ``r_*_n = None`` in ``params`` estimates the measurement noise from the series. The forces
    of :func:`smooth_series_sd` (which also takes per-revolution uncertainties).
    """
    out = smooth_series_sd(fz_n, fx_n, params, method)
    return out.fz_n, out.fx_n


def smooth_series_sd(
    fz_n: np.ndarray,
    fx_n: np.ndarray,
    params: SmootherParams | None = None,
    method: str = "rts",
    fz_sd_n: np.ndarray | None = None,
    fx_sd_n: np.ndarray | None = None,
) -> SmoothedSeries:
    """Smooth a series and report the posterior 1-sigma of every revolution.

    Parameters
    ----------
    fz_n, fx_n : (n,) per-revolution forces, N (NaN: no measurement).
    params : noise parameters; ``r_*_n = None`` estimates the fallback measurement noise from
        the series (used where a revolution has no finite uncertainty of its own).
    method : ``"kalman"`` (causal) or ``"rts"`` (Rauch-Tung-Striebel, uses the future).
    fz_sd_n, fx_sd_n : (n,) each revolution's 1-sigma, N, or None: its measurement noise
        ``R_k`` (see :func:`measurement_noise`).
    """
    p = params or SmootherParams()
    fz = np.asarray(fz_n, float)
    fx = np.asarray(fx_n, float)
    n = len(fz)
    sz = np.full(n, np.nan) if fz_sd_n is None else np.asarray(fz_sd_n, float)
    sx = np.full(n, np.nan) if fx_sd_n is None else np.asarray(fx_sd_n, float)
    if p.r_fz_n is None or p.r_fx_n is None:
        r_fz = p.r_fz_n if p.r_fz_n is not None else _fallback_noise(fz, sz)
        r_fx = p.r_fx_n if p.r_fx_n is not None else _fallback_noise(fx, sx)
        p = replace(p, r_fz_n=r_fz, r_fx_n=r_fx)
    if method not in ("kalman", "rts"):
        raise ValueError(f"unknown smoothing method {method!r} (expected kalman or rts)")
    Q, R = p.matrices()
    xs = np.full((n, 2), np.nan)
    Ps = np.full((n, 2, 2), np.nan)
    Qs = np.zeros((n, 2, 2))
    x = P = None
    for k in range(n):
        Rk = measurement_noise(R, float(sz[k]), float(sx[k]))
        x, P, restarted = kalman_step(x, P, np.array([fz[k], fx[k]]), Q, Rk, p.gate)
        Qs[k] = np.eye(2) * RESET_Q if restarted else Q
        if x is not None:
            xs[k], Ps[k] = x, P
    first = np.flatnonzero(np.isfinite(xs[:, 0]))
    if method == "rts" and len(first):
        from filterpy.kalman import rts_smoother

        k0 = int(first[0])
        Fs = np.repeat(np.eye(2)[None], n - k0, axis=0)
        # rts_smoother(k) uses Q of the step k -> k+1: the restart marker of step k+1
        Qn = np.concatenate([Qs[k0 + 1 :], Q[None]])
        sm, Psm, _, _ = rts_smoother(xs[k0:].copy(), Ps[k0:].copy(), Fs, Qn)
        xs[k0:] = sm.reshape(-1, 2)
        Ps[k0:] = Psm
    sd = np.sqrt(np.maximum(np.diagonal(Ps, axis1=1, axis2=2), 0.0))
    return SmoothedSeries(xs[:, 0].copy(), xs[:, 1].copy(), sd[:, 0].copy(), sd[:, 1].copy())


def _fallback_noise(v: np.ndarray, sd: np.ndarray) -> float:
    """The fallback measurement noise of a series: the median of its own uncertainties when it has
    any, else :func:`robust_noise`, else :data:`DEFAULT_R_N`."""
    ok = np.isfinite(sd) & (sd > 0)
    r = float(np.median(sd[ok])) if ok.any() else robust_noise(v)
    return r if math.isfinite(r) and r > 0 else DEFAULT_R_N
