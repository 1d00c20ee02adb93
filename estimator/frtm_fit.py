"""FRTM-fit: per-revolution least-squares inversion of the full FRTM strain solution.

For a fixed contact patch the strain of Eq. 14 (or the printed Eq. 15) is linear in the
line loads (``docs/physics.md`` section 2). One revolution is parametrised by

* linear unknowns: the normal load ``Fz`` (parabolic pressure of Eq. 9, including its
  ``1/cos(phi)`` factor, normalised so that ``R sum(q_z dphi) = Fz``), the tangential
  stress ``tau(phi) = sum_j c_j P_j(phi / phi_r)`` (Legendre, ``n_legendre = 3`` terms; it
  enters Eq. 9 as ``q_w += tau sin(phi)``, ``q_v = tau cos(phi)``) and a DC strain offset;
* nonlinear unknowns: the patch half-angle ``phi_r`` and the patch-centre angle
  ``theta_c`` (the sample angles are ``theta - theta_c`` from the patch centre).

Variable projection: for given ``(phi_r, theta_c)`` the linear unknowns come from one small
linear least-squares problem; a Levenberg-Marquardt search on the two nonlinear unknowns
minimises the projected residual. ``Fx = -R sum(tau dphi)`` (> 0 traction), which for the
Legendre basis is ``-2 R phi_r c_0`` (the ``P_1``, ``P_2`` terms integrate to ~0).

Speed: the unit strain responses (Fourier coefficients by :func:`itire.physics.frtm.strain_fourier`,
then a fine periodic table by :func:`itire.physics.frtm.grid_from_fourier`) are computed once per
(tire, strain model, modes) on a grid of ``phi_r`` values (:class:`FitModel`, cached by
:func:`fit_model`), interpolated in ``phi_r`` by Catmull-Rom cubics (C1, so the search sees
a smooth cost) and in angle linearly. A fit then costs a few hundred microseconds per
residual evaluation; :class:`FrtmFitter` warm-starts each revolution from the previous one.

The model is built at ``Omega = 0``: with zero damping the deflection is independent of the
speed (``docs/physics.md`` section 0); with damping (``cw``, ``cv`` > 0) the phase lag ``gamma_n`` depends on
``Omega`` and a model per speed would be needed (not done: documented limitation).

Contact length is reported as the chord ``2 R sin(phi_r)``, m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from itire.errors import EstimationError
from itire.physics import frtm
from itire.records import FLAG_NOT_CONVERGED, FLAG_POOR_FIT, FLAG_SHORT, Estimate, Revolution
from itire.tire import TireParams

TWO_PI = 2.0 * math.pi
MIN_SAMPLES = 64
POOR_FIT_FRACTION = 0.05  # rms residual above 5 % of the signal's rms -> FLAG_POOR_FIT


def legendre(x: np.ndarray, n_terms: int) -> np.ndarray:
    """Legendre polynomials ``P_0 .. P_{n_terms-1}`` at ``x``: (n_terms, len(x))."""
    x = np.asarray(x, float)
    out = np.empty((n_terms, len(x)))
    out[0] = 1.0
    if n_terms > 1:
        out[1] = x
    for j in range(2, n_terms):
        out[j] = ((2 * j - 1) * x * out[j - 1] - (j - 1) * out[j - 2]) / j
    return out


@dataclass(frozen=True, slots=True)
class FitModel:
    """Precomputed unit strain responses over a ``phi_r`` grid.

    Attributes
    ----------
    tire, strain_model, n_modes : the FRTM the responses belong to.
    phi_r_grid : (G,) uniform patch half-angles, rad.
    tables : (G, m, B) strain (microstrain) on the periodic grid ``phi_j = 2 pi j / m`` of
        each unit load: B = 1 + n_legendre (Fz = 1 N, then tau = P_j(phi/phi_r) N/m).
    fx_per_coef : (G, n_legendre) ``-R sum(P_j dphi)``: Fx (N) per unit coefficient.
    patch_points : midpoints of the patch discretisation.
    wrapped : (G, m + 2, B) ``tables`` followed by its first two angle rows (``tables`` is a
        view of it), so the angle interpolation needs no index wrap-around.
    """

    tire: TireParams
    strain_model: str
    n_modes: int
    phi_r_grid: np.ndarray
    tables: np.ndarray
    fx_per_coef: np.ndarray
    patch_points: int
    wrapped: np.ndarray

    @property
    def n_legendre(self) -> int:
        return self.tables.shape[2] - 1

    @property
    def m(self) -> int:
        return self.tables.shape[1]

    def basis(self, phi_r: float, theta: np.ndarray, derivatives: bool = False):
        """Unit responses at sample angles ``theta`` (rad from the patch centre).

        Returns (n, B) microstrain per unit load; with ``derivatives`` also their
        derivatives with respect to ``phi_r`` and to ``theta`` (both (n, B), per rad).
        Cubic (Catmull-Rom) in ``phi_r``, linear in angle.
        """
        g, w = _catmull_rom(self.phi_r_grid, phi_r)
        m = self.m
        x = theta * (m / TWO_PI)
        x %= m  # [0, m]: m itself only by rounding, which the two wrap rows cover
        i0 = x.astype(np.intp)
        f = (x - i0)[:, None]
        n = len(i0)
        rows = self.wrapped[g : g + 4].take(np.concatenate([i0, i0 + 1]), axis=1)  # (4, 2n, B)
        nb = rows.shape[2]
        if not derivatives:
            a = (w[0] @ rows.reshape(4, -1)).reshape(2 * n, nb)
            a0 = a[:n]
            return a0 + (a[n:] - a0) * f
        both = (w @ rows.reshape(4, -1)).reshape(2, 2 * n, nb)
        a0 = both[0, :n]
        da = both[0, n:] - a0
        d0 = both[1, :n]
        return a0 + da * f, d0 + (both[1, n:] - d0) * f, da * (m / TWO_PI)

    def fx_coefficients(self, phi_r: float) -> np.ndarray:
        g, w = _catmull_rom(self.phi_r_grid, phi_r)
        return w[0] @ self.fx_per_coef[g : g + 4]


def _catmull_rom(grid: np.ndarray, x: float) -> tuple[int, np.ndarray]:
    """First index and (2, 4) weights of the Catmull-Rom cubic at ``x`` (clamped): row 0 the
    weights, row 1 their derivatives with respect to ``x``."""
    g0 = float(grid[0])
    h = float(grid[1]) - g0
    u = (x - g0) / h
    i = int(math.floor(u))
    i = min(max(i, 1), len(grid) - 3)
    t = min(max(u - i, 0.0), 1.0)
    t2 = t * t
    t3 = t2 * t
    return i - 1, np.array(
        [
            [-0.5 * t3 + t2 - 0.5 * t, 1.5 * t3 - 2.5 * t2 + 1.0, -1.5 * t3 + 2.0 * t2 + 0.5 * t,
             0.5 * t3 - 0.5 * t2],
            [(-1.5 * t2 + 2.0 * t - 0.5) / h, (4.5 * t2 - 5.0 * t) / h, (-4.5 * t2 + 4.0 * t + 0.5) / h,
             (1.5 * t2 - t) / h],
        ]
    )  # fmt: skip


def build_fit_model(
    tire: TireParams,
    strain_model: str = "bending",
    n_modes: int | None = None,
    phi_r_min: float = 0.02,
    phi_r_max: float = 0.5,
    phi_r_step: float = 0.004,
    m: int = 4096,
    patch_points: int = 100,
    n_legendre: int = 5,
) -> FitModel:
    """Compute the unit strain responses (see :class:`FitModel`); ~0.5 s for 400 modes."""
    n_modes = frtm.DEFAULT_MODES[strain_model] if n_modes is None else n_modes
    table = frtm.modal_table(tire, 0.0, n_modes)
    grid = np.arange(phi_r_min - phi_r_step, phi_r_max + 2.5 * phi_r_step, phi_r_step)
    grid = grid[grid > 1e-3]
    B = 1 + n_legendre
    wrapped = np.empty((len(grid), m + 2, B))
    tables = wrapped[:, :m]
    fx_per = np.empty((len(grid), n_legendre))
    R = tire.R
    for gi, phi_r in enumerate(grid):
        dphi = 2.0 * phi_r / patch_points
        phi0 = -phi_r + (np.arange(patch_points) + 0.5) * dphi
        c, s = np.cos(phi0), np.sin(phi0)
        q_z = 0.75 / (R * phi_r**3) * (phi_r**2 - phi0**2)  # Eq. 9, Fz = 1 N
        q_z /= R * dphi * np.sum(q_z)  # R sum(q_z dphi) = 1 N exactly
        loads = [(np.zeros(patch_points), q_z / c * dphi)]
        P = legendre(phi0 / phi_r, n_legendre)
        for j in range(n_legendre):
            loads.append((P[j] * c * dphi, P[j] * s * dphi))  # Eq. 9/11: q_v = tau cos, q_w = tau sin
            fx_per[gi, j] = -R * dphi * np.sum(P[j])
        for b, (Qv, Qw) in enumerate(loads):
            alpha, beta = frtm.strain_fourier(table, phi0, Qv, Qw, strain_model)
            tables[gi, :, b] = frtm.grid_from_fourier(alpha, beta, m) * 1e6
    wrapped[:, m:] = tables[:, :2]
    return FitModel(tire, strain_model, n_modes, grid, tables, fx_per, patch_points, wrapped)


@lru_cache(maxsize=8)
def fit_model(
    tire: TireParams, strain_model: str = "bending", n_modes: int | None = None, n_legendre: int = 5
) -> FitModel:
    """Cached :func:`build_fit_model` with default resolution."""
    return build_fit_model(tire, strain_model, n_modes, n_legendre=n_legendre)


@dataclass(frozen=True, slots=True)
class FitResult:
    """One revolution's fit.

    Attributes
    ----------
    fz_n, fx_n : road force on the tire, N (Fz > 0 load, Fx > 0 traction).
    phi_r : patch half-angle, rad.
    theta_c : patch-centre angle in the revolution's ``theta`` frame, rad.
    tau_coef : (n_legendre,) Legendre coefficients of tau, N/m.
    offset_ue : fitted DC strain offset, microstrain.
    residual_ue : rms residual, microstrain.
    signal_ue : rms of the mean-removed signal, microstrain.
    converged : the search met its tolerance inside the bounds.
    n_eval : residual evaluations used.
    """

    fz_n: float
    fx_n: float
    phi_r: float
    theta_c: float
    tau_coef: np.ndarray
    offset_ue: float
    residual_ue: float
    signal_ue: float
    converged: bool
    n_eval: int


def _solve(A: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear least squares by column-scaled normal equations (A is n x k, k small).

    Returns the solution and ``A.T @ A`` (the search reuses it)."""
    M = A.T @ A
    s = 1.0 / np.sqrt(M.diagonal() + 1e-300)
    return np.linalg.solve(M * s * s[:, None], (A.T @ y) * s) * s, M


def fit_revolution(
    model: FitModel,
    theta: np.ndarray,
    strain_ue: np.ndarray,
    start: tuple[float, float] | None = None,
    max_iter: int = 40,
    theta_c_bound: float = 0.6,
    rtol: float = 1e-6,
    xtol: float = 5e-6,
) -> FitResult:
    """Variable-projection fit of one revolution.

    The search is Levenberg-Marquardt on ``(phi_r, theta_c)`` with the Kaufman Jacobian of
    the projected residual ``-(I - A A+) (dA/dp) c`` (``dA/dp`` from the tables' Catmull-Rom
    and angle-slope derivatives: no finite differences).

    Parameters
    ----------
    model : the precomputed responses.
    theta : (n,) sample angles from the (nominal) patch centre, rad.
    strain_ue : (n,) measured strain, microstrain.
    start : warm start ``(phi_r, theta_c)``; None scans ``phi_r`` coarsely first.
    max_iter : Levenberg-Marquardt iterations.
    theta_c_bound : ``|theta_c|`` limit, rad.
    rtol, xtol : converged when an accepted step lowers the cost by less than ``rtol``
        (relative) or moves both unknowns by less than ``xtol`` rad. The defaults keep Fx
        within ~0.1 N of a tightly converged fit at 5 ue noise (1e-5 would save a third of
        the evaluations for ~0.3 N).
    """
    theta = np.asarray(theta, float)
    y = np.asarray(strain_ue, float)
    n = len(y)
    nb = model.tables.shape[2]
    lo, hi = float(model.phi_r_grid[1]), float(model.phi_r_grid[-3])
    n_eval = 0

    def evaluate(p: np.ndarray, derivatives: bool):
        nonlocal n_eval
        n_eval += 1
        res = model.basis(float(p[0]), theta - float(p[1]), derivatives)
        A = np.empty((n, nb + 1))
        A[:, :nb] = res[0] if derivatives else res
        A[:, nb] = 1.0  # the DC offset
        coef, AtA = _solve(A, y)
        r = y - A @ coef
        return float(r @ r), r, coef, A, AtA, res

    def clip(p: np.ndarray) -> np.ndarray:
        return np.array([min(max(p[0], lo), hi), min(max(p[1], -theta_c_bound), theta_c_bound)])

    if start is None:
        cands = np.linspace(lo, hi, 16)
        costs = [evaluate(np.array([c, 0.0]), False)[0] for c in cands]
        p = np.array([cands[int(np.argmin(costs))], 0.0])
    else:
        p = clip(np.asarray(start, float))
    cost, r, coef, A, AtA, (_, dphi, dth) = evaluate(p, True)
    lam = 1e-3
    converged = False
    ridge = 1e-12 * np.eye(nb + 1)
    rhs = np.zeros((nb + 1, 4))
    for _ in range(max_iter):
        cb = coef[:-1]
        # Golub-Pereyra: J_k = -[(I - A A+) dA_k c + (A+)^T dA_k^T r]; dA/dtheta_c = -dB/dtheta
        V = np.column_stack([dphi @ cb, -(dth @ cb)])
        rhs[:, :2] = A.T @ V
        rhs[:nb, 2] = dphi.T @ r  # dA_k^T r (the DC column's derivative is 0)
        rhs[:nb, 3] = -(dth.T @ r)
        G = np.linalg.solve(AtA + ridge, rhs)
        J = A @ (G[:, :2] - G[:, 2:]) - V
        g = J.T @ r
        H = J.T @ J
        improved = False
        for _ in range(10):
            try:
                delta = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            q = clip(p + delta)
            c_new, r_new, coef_new, A_new, AtA_new, res_new = evaluate(q, True)
            if c_new <= cost:
                step = np.abs(q - p)
                rel = (cost - c_new) / max(cost, 1e-30)
                p, cost, r, coef, A, AtA = q, c_new, r_new, coef_new, A_new, AtA_new
                _, dphi, dth = res_new
                lam = max(lam / 4.0, 1e-9)
                improved = True
                if rel < rtol or np.all(step < xtol):
                    converged = True
                break
            lam *= 4.0
            if lam > 1e8:
                break
        if not improved:
            converged = True  # no descent left at this resolution: a (local) minimum
        if converged:
            break
    phi_r, theta_c = float(p[0]), float(p[1])
    if not (lo < phi_r < hi) or abs(theta_c) >= theta_c_bound:
        converged = False
    nl = model.n_legendre
    tau = coef[1 : 1 + nl]
    fx = float(model.fx_coefficients(phi_r) @ tau)
    return FitResult(
        fz_n=float(coef[0]),
        fx_n=fx,
        phi_r=phi_r,
        theta_c=theta_c,
        tau_coef=np.array(tau),
        offset_ue=float(coef[-1]),
        residual_ue=math.sqrt(cost / n),
        signal_ue=float(np.std(y)),
        converged=converged,
        n_eval=n_eval,
    )


class FrtmFitter:
    """Fits revolutions one after the other, warm-starting each from the last (per channel).

    Parameters
    ----------
    tire : tire parameters.
    strain_model : ``"bending"`` (default) or ``"paper"``.
    n_modes : modes of the responses (default :data:`itire.physics.frtm.DEFAULT_MODES`).
    model : a prebuilt :class:`FitModel` (overrides the three above).
    """

    def __init__(
        self,
        tire: TireParams,
        strain_model: str = "bending",
        n_modes: int | None = None,
        model: FitModel | None = None,
        n_legendre: int = 5,
    ) -> None:
        self.model = model if model is not None else fit_model(tire, strain_model, n_modes, n_legendre)
        self.tire = self.model.tire
        self._warm: dict[str, tuple[float, float, float]] = {}  # channel -> (phi_r, theta_c, residual)
        self.last_fit: FitResult | None = None

    def fit(self, rev: Revolution) -> FitResult:
        """Fit one revolution; raises EstimationError when it is too short."""
        if len(rev.strain_ue) < MIN_SAMPLES:
            raise EstimationError(
                f"{rev.channel}: revolution {rev.index} has {len(rev.strain_ue)} samples; "
                f"FRTM-fit needs >= {MIN_SAMPLES}"
            )
        warm = self._warm.get(rev.channel)
        res = fit_revolution(self.model, rev.theta_rad, rev.strain_ue, None if warm is None else warm[:2])
        if warm is not None and (not res.converged or res.residual_ue > 3.0 * warm[2] + 1.0):
            cold = fit_revolution(self.model, rev.theta_rad, rev.strain_ue, None)
            if cold.residual_ue < res.residual_ue:
                res = cold
        self._warm[rev.channel] = (res.phi_r, res.theta_c, res.residual_ue)
        self.last_fit = res
        return res

    def estimate(self, rev: Revolution) -> Estimate:
        """An :class:`~itire.records.Estimate` (method ``frtm-fit``) for one revolution."""
        speed = TWO_PI * self.tire.R / rev.dt_turn_s  # Eq. 22
        if len(rev.strain_ue) < MIN_SAMPLES:
            nan = float("nan")
            return Estimate(
                rev.index, rev.channel, rev.t_start_s, rev.t_end_s, nan, nan, speed, "frtm-fit",
                flags=rev.flags | FLAG_SHORT, wheel=rev.wheel, t_peak_s=rev.t_peak_s,
            )  # fmt: skip
        res = self.fit(rev)
        flags = rev.flags
        if not res.converged:
            flags |= FLAG_NOT_CONVERGED
        if res.residual_ue > POOR_FIT_FRACTION * max(res.signal_ue, 1e-9):
            flags |= FLAG_POOR_FIT
        return Estimate(
            revolution=rev.index,
            channel=rev.channel,
            t_start_s=rev.t_start_s,
            t_end_s=rev.t_end_s,
            fz_n=res.fz_n,
            fx_n=res.fx_n,
            speed_mps=speed,
            method="frtm-fit",
            patch_half_angle_rad=res.phi_r,
            contact_length_m=2.0 * self.tire.R * math.sin(res.phi_r),
            residual_ue=res.residual_ue,
            flags=flags,
            wheel=rev.wheel,
            t_peak_s=rev.t_peak_s + res.theta_c * rev.dt_turn_s / TWO_PI,
        )
