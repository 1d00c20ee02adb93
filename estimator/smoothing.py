"""Smoothing of per-revolution forces across revolutions (filterpy).

State ``x = [Fz, Fx]`` (N), a random walk: ``x_k = x_{k-1} + w``, ``w ~ N(0, Q)``, ``Q =
diag(q_fz^2, q_fx^2)``; measurement ``z_k = x_k + v``, ``v ~ N(0, R)``, ``R = diag(r_fz^2,
r_fx^2)``. The filter adapts ``Fz, Fx`` with an effective memory of about ``r / q``
revolutions.

Load steps (the paper's tests change the load every ten revolutions): an innovation
whose normalised squared size ``y^T S^-1 y`` exceeds ``gate^2`` restarts the filter at the
measurement (``x = z, P = R``); the RTS smoother then does not smooth across it (a huge
process noise at that step). A NaN measurement (a revolution flagged short or a gap) is
a prediction only.

* :func:`kalman_step` is the pure step; :class:`ForceSmoother` wraps a
  :class:`filterpy.kalman.KalmanFilter` for live, causal use (the two agree, tested);
* :func:`smooth_series` runs the causal filter or the RTS smoother
  (:meth:`filterpy.kalman.KalmanFilter.rts_smoother`) over a whole series offline; with
  ``r_*_n = None`` it estimates the measurement noise from the series (robust:
  ``1.4826 median|diff| / sqrt(2)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


def _kalman_filter(dim_x: int, dim_z: int):
    """A filterpy ``KalmanFilter``; filterpy (which imports scipy.stats, ~0.5 s) is imported on
    first use, so building the CLI or starting the logger's main process does not pay for it."""
    from filterpy.kalman import KalmanFilter

    return KalmanFilter(dim_x=dim_x, dim_z=dim_z)


RESET_Q = 1e12  # process variance marking a restart for the RTS smoother, N^2
DEFAULT_R_N = 5.0  # measurement noise of the live filter when not given, N


@dataclass(frozen=True, slots=True)
class SmootherParams:
    """Noise parameters, N: process ``q_*`` per revolution, measurement ``r_*``; ``gate`` in sigmas.

    ``r_* = None``: 5 N for the live filter; estimated from the series by :func:`smooth_series`.
    ``q_* = None``: ``q_ratio * r`` (an effective memory of about ``1 / q_ratio`` revolutions).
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


def kalman_step(
    x: np.ndarray | None, P: np.ndarray | None, z: np.ndarray, Q: np.ndarray, R: np.ndarray, gate: float
) -> tuple[np.ndarray, np.ndarray, bool]:
    """One predict + update of the random-walk filter.

    Parameters
    ----------
    x, P : (2,) state and (2, 2) covariance, or None before the first measurement.
    z : (2,) measurement ``[Fz, Fx]`` (NaN entries: prediction only).
    Q, R : (2, 2) process and measurement covariances.
    gate : restart when ``y^T S^-1 y > gate^2``.

    Returns
    -------
    (x, P, restarted)
    """
    z = np.asarray(z, float)
    if x is None:
        if not np.all(np.isfinite(z)):
            return None, None, False  # type: ignore[return-value]
        return z.copy(), R.copy(), True
    xp = x
    Pp = P + Q  # predict (F = I)
    if not np.all(np.isfinite(z)):
        return xp.copy(), Pp, False
    y = z - xp
    S = Pp + R
    d2 = float(y @ np.linalg.solve(S, y))
    if d2 > gate * gate:
        return z.copy(), R.copy(), True
    K = Pp @ np.linalg.inv(S)
    xn = xp + K @ y
    I_KH = np.eye(2) - K
    Pn = I_KH @ Pp @ I_KH.T + K @ R @ K.T  # Joseph form, as filterpy
    return xn, Pn, False


class ForceSmoother:
    """Causal Kalman smoothing of ``[Fz, Fx]`` per revolution (filterpy ``KalmanFilter``)."""

    def __init__(self, params: SmootherParams | None = None) -> None:
        self.params = params or SmootherParams()
        Q, R = self.params.matrices()
        kf = _kalman_filter(2, 2)
        kf.F = np.eye(2)
        kf.H = np.eye(2)
        kf.Q = Q
        kf.R = R
        self.kf = kf
        self.started = False

    def step(self, fz_n: float, fx_n: float) -> tuple[float, float, bool]:
        """Feed one revolution; returns ``(fz, fx, restarted)`` smoothed."""
        kf, p = self.kf, self.params
        z = np.array([fz_n, fx_n], float)
        if not self.started:
            if not np.all(np.isfinite(z)):
                return float("nan"), float("nan"), False
            kf.x = z.copy()
            kf.P = kf.R.copy()
            self.started = True
            return float(z[0]), float(z[1]), True
        kf.predict()
        if not np.all(np.isfinite(z)):
            return float(kf.x[0]), float(kf.x[1]), False
        y = z - kf.H @ kf.x
        S = kf.H @ kf.P @ kf.H.T + kf.R
        if float(y @ np.linalg.solve(S, y)) > p.gate**2:
            kf.x = z.copy()
            kf.P = kf.R.copy()
            return float(z[0]), float(z[1]), True
        kf.update(z)
        return float(kf.x[0]), float(kf.x[1]), False


def robust_noise(v: np.ndarray) -> float:
    """Measurement noise (std) of a piecewise-constant series from its first differences."""
    v = np.asarray(v, float)
    d = np.diff(v[np.isfinite(v)])
    if len(d) < 3:
        return float("nan")
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def smooth_series(
    fz_n: np.ndarray, fx_n: np.ndarray, params: SmootherParams | None = None, method: str = "rts"
) -> tuple[np.ndarray, np.ndarray]:
    """Smooth a series of per-revolution forces (N,) offline: ``method`` "kalman" (causal) or "rts".

    ``r_*_n = None`` in ``params`` estimates the measurement noise from the series.
    """
    p = params or SmootherParams()
    fz = np.asarray(fz_n, float)
    fx = np.asarray(fx_n, float)
    if p.r_fz_n is None or p.r_fx_n is None:
        r_fz = p.r_fz_n if p.r_fz_n is not None else robust_noise(fz)
        r_fx = p.r_fx_n if p.r_fx_n is not None else robust_noise(fx)
        r_fz = r_fz if math.isfinite(r_fz) and r_fz > 0 else DEFAULT_R_N
        r_fx = r_fx if math.isfinite(r_fx) and r_fx > 0 else DEFAULT_R_N
        p = replace(p, r_fz_n=r_fz, r_fx_n=r_fx)
    Q, R = p.matrices()
    n = len(fz)
    xs = np.full((n, 2), np.nan)
    Ps = np.zeros((n, 2, 2))
    Qs = np.zeros((n, 2, 2))
    x = P = None
    for k in range(n):
        x, P, restarted = kalman_step(x, P, np.array([fz[k], fx[k]]), Q, R, p.gate)
        Qs[k] = np.eye(2) * RESET_Q if restarted else Q
        if x is not None:
            xs[k], Ps[k] = x, P
    if method == "kalman":
        return xs[:, 0].copy(), xs[:, 1].copy()
    if method != "rts":
        raise ValueError(f"unknown smoothing method {method!r} (expected kalman or rts)")
    first = np.flatnonzero(np.isfinite(xs[:, 0]))
    if len(first) == 0:
        return xs[:, 0].copy(), xs[:, 1].copy()
    k0 = int(first[0])
    kf = _kalman_filter(2, 2)
    kf.F, kf.H, kf.Q, kf.R = np.eye(2), np.eye(2), Q, R
    Fs = np.repeat(np.eye(2)[None], n - k0, axis=0)
    sm, _, _, _ = kf.rts_smoother(xs[k0:].copy(), Ps[k0:].copy(), Fs, Qs[k0:])
    out = xs.copy()
    out[k0:] = sm.reshape(-1, 2)
    return out[:, 0].copy(), out[:, 1].copy()
