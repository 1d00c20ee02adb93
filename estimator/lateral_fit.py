"""Lateral-fit: Fy, Mz (and the slip angle where identifiable) per revolution from a rosette pair.

The model (``docs/lateral.md`` has the derivation)
    Two rosettes of one cross-section at lateral offsets ``z_a != z_b`` (ISO y) see the same
    in-plane strain; their circumferential difference is the band's lateral bending alone,
    ``d(phi) = eps_a - eps_b = -(z_a - z_b) u''(phi) / R^2`` (microstrain). ``u''`` is linear
    in the lateral line load ``q_y`` on the patch (:mod:`itire.physics.lateral`, the
    out-of-plane band equation mode by mode), so for a fixed patch (half-angle ``phi_r`` and
    centre from the in-plane FRTM-fit of the same revolution) the difference is linear in

    * the Legendre coefficients of ``q_y(x) = sum_k c_k P_k(x / a)`` on ``[-a, a]``
      (:data:`N_TERMS` = 4; ``a = R phi_r``, ``x = -R phi`` forward), N/m;
    * a DC offset (the two gauges' offsets differ).

    ``Fy = sum q_y dx = 2 a c_0`` (+ left) and ``Mz = sum (x q_y - u q_x) dx`` (+ counter-
    clockwise seen from above): ``2 a^2 c_1 / 3`` minus ``Fx`` times the band's mean lateral
    deflection over the patch (``q_x`` taken uniform; the term is 0.1-0.4 N m at 100 N of Fx
    and 1-4 deg, not negligible beside Mz near the friction limit). The n = 0 deflection that
    carries Fy through the sidewalls is invisible in ``u''``; the shape of ``u''`` around the
    patch carries it through the model, as the bending strain carries Fz in-plane.

Speed
    The unit response is a tabulated periodic grid of ``u''`` for a unit line load (one inverse
    FFT per tire, :class:`LateralModel`) interpolated at ``phi - phi_j`` for the patch points:
    no table over ``phi_r``. Per revolution the interpolation reduces the sample angles once and
    reads a two-period copy of the grid with its forward differences (no modulo per element);
    the patch's Legendre basis is cached (it does not depend on ``phi_r``); the deflection
    weights use that the deflection between patch points depends on their lag only (79 angles,
    not 40 x 40); the fit and its two nested refits are leading blocks of one scaled normal
    matrix, inverted in one batched call. The same equations as the direct formulas, equal to
    rounding (``tests/test_est_lateral_fast.py``); ``docs/lateral.md`` has the figures.

Uncertainty and misfit (as :mod:`itire.estimator.frtm_fit`)
    The noise level ``sigma`` is measured from the residual's second differences away from the
    patch (:func:`itire.estimator.frtm_fit.residual_noise`, pooled over recent revolutions by
    :func:`lateral_pass`); ``sigma^2 (A^T A)^-1`` gives the noise part of ``fy_sd_n`` and
    ``mz_sd_nm`` (not ``RSS / (n - p)``: the residual also holds model error, which at 1500 N
    made Fy's sd twice its error). Added in quadrature:

    * the truncation of ``q_y`` to :data:`N_TERMS` terms, estimated by the next term of the
      quantity's parity: the change of Fy (``P_0``'s weight, even) when the next even term is
      fitted too, of Mz (``P_1``'s first moment, odd) when the next odd term is, less the
      variance noise alone gives that change (nested least squares: the difference of the two
      variances). For Fy it follows the brush's adhesion/sliding kink at small slip angles
      (0.5-1 deg: 0.04-0.07 N, what noise-free runs show); for Mz it is the 0.15-0.36 % that
      four terms leave even with the true patch handed over (it used to be an empirical floor,
      ``MZ_CENTRE_RES_RAD = 1e-4`` rad: the next term, P_4, is even and barely moves Mz);
    * Mz only: the patch centre handed over by the in-plane fit, ``|Fy| R theta_c_sd``
      (``FitResult.theta_c_sd``, that fit's covariance).

    ``patch_sd`` propagates given patch uncertainties by refits instead, not used by the
    pipeline (the in-plane fit's ``phi_r_sd`` made Mz's sd 10-100 times its actual error).
    ``misfit`` is the reduced chi-square against the pooled noise; ``poor_fit`` when it exceeds
    :func:`itire.estimator.frtm_fit.misfit_limit` plus a model tolerance of :data:`MODEL_TOL` of
    the difference's peak-to-peak.

Slip angle
    Through the brush model of the tire file (``kby``, the friction coefficients): the
    ``alpha`` whose patch (:func:`itire.physics.lateral.lateral_patch` at the revolution's Fz,
    Fx) carries the fitted Fy, on the rising branch of ``|Fy(alpha)|``; its 1-sigma is
    ``fy_sd / |dFy/dalpha|``. Not identifiable (NaN) where ``|Fy| + 2 sd`` reaches the least
    ``|Fy|`` after the peak of ``|Fy(alpha)|`` (scanned on :data:`SLIP_SCAN_RAD`): static
    friction above dynamic makes ``|Fy(alpha)|`` rise above the sliding value and fall back, and
    with Fx it creeps up again as the sliding direction turns lateral, so such an Fy has more
    than one slip angle (and in full sliding Fy hardly depends on it), or where the sd exceeds
    :data:`ALPHA_SD_MAX_RAD`.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from statistics import median

import numpy as np
from numpy.polynomial import legendre as npleg
from scipy.optimize import brentq

from itire.errors import EstimationError, ModelError
from itire.estimator.frtm_fit import FrtmFitter, misfit_limit, residual_noise
from itire.estimator.segmentation import SegmenterParams, segment_record
from itire.layout import Rosette, SensorLayout, lateral_offset_y_m
from itire.physics import frtm
from itire.physics import lateral as lat
from itire.physics.contact import ContactParams
from itire.records import StrainRecord
from itire.tire import TireParams

N_TERMS = 4  # Legendre terms of q_y on the patch (3 leaves a 6-9 % Fx bias on the pair's in-plane rows)
PATCH_POINTS = 40  # patch points of the fit's q_y
GRID_POINTS = 8192  # periodic grid of the unit response of u''
N_MODES = 400  # modes of the unit response
MODEL_TOL = 2e-3  # rms model error tolerated by the misfit test, fraction of the peak-to-peak
NOISE_FLOOR_UE = 0.05  # the misfit test's noise level is at least this
ALPHA_SD_MAX_RAD = math.radians(2.0)  # a slip angle less certain than this is not reported
MIN_DZ_M = 1e-3  # a pair closer than this laterally has no lateral lever
SLIP_CONTACT = ContactParams(patch_points=40)  # the slip-angle inversion's patch (40 points: 0.1 %)
SLIP_MODES = 60  # and its band modes (u converges like n^-4)
#: slip angles scanned for the shape of |Fy(alpha)| (peak, trough) before the root is bracketed
SLIP_SCAN_RAD = np.radians([0.25, 0.5, 1, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10, 13, 16, 20, 25, 30, 38, 45])


@dataclass(frozen=True, slots=True)
class LateralFit:
    """One revolution's lateral fit.

    Attributes
    ----------
    fy_n, fy_sd_n : lateral force (+ left, ISO 8855) and its 1 sigma, N.
    mz_nm, mz_sd_nm : aligning moment (+ counter-clockwise from above) and its 1 sigma, N m.
    coef : (K,) Legendre coefficients of ``q_y``, N/m.
    offset_ue : fitted DC of the difference, microstrain.
    residual_ue : rms residual of the difference, microstrain.
    noise_ue : noise level measured from the residual away from the patch, microstrain.
    noise_dof : second differences behind ``noise_ue``.
    dof : samples minus fitted parameters.
    rss : residual sum of squares, microstrain^2.
    poor_fit : the misfit test failed.
    columns : (n, K) the design's ``u''`` columns at the fit's angles (before the ``-z/R^2``
        scale), for :func:`gauge_strain` without a second design matrix.
    fy_fz_cov : not used (0); kept for a joint fit.
    """

    fy_n: float
    fy_sd_n: float
    mz_nm: float
    mz_sd_nm: float
    coef: np.ndarray
    offset_ue: float
    residual_ue: float
    noise_ue: float
    noise_dof: int
    dof: int
    rss: float
    poor_fit: bool
    signal_ue: float = math.nan
    columns: np.ndarray | None = None

    @property
    def misfit(self) -> float:
        ref = max(self.noise_ue, NOISE_FLOOR_UE) if math.isfinite(self.noise_ue) else NOISE_FLOOR_UE
        return self.rss / max(self.dof, 1) / ref**2


class LateralModel:
    """Precomputed unit response of one tire: ``u''(psi)`` of a unit line load at ``psi = 0``.

    ``curvature_grid[j]`` is ``u''`` (m per rad^2) at ``psi_j = 2 pi j / m`` for ``Qy = 1`` N/m
    (a force of ``R`` N); from :func:`itire.physics.lateral.band_stiffness`.

    The interpolation of :meth:`unit_curvature` reads two periods of the grid and its forward
    differences (``_ext``, ``_ext_d``), so that after one reduction of the sample angles into
    ``[-pi, pi)`` (one period up) every sample-minus-patch-point angle lands inside them without
    a second modulo; :meth:`weights` reads the deflection grid so (``_dext``, ``_dext_d``). The
    patch's Legendre basis does not depend on ``phi_r`` (:func:`_basis`, cached).
    """

    def __init__(self, tire: TireParams, n_modes: int = N_MODES, grid_points: int = GRID_POINTS) -> None:
        self.tire = tire
        S = lat.band_stiffness(tire, n_modes)
        n = np.arange(n_modes + 1, dtype=float)
        c = np.full(n_modes + 1, 1.0 / np.pi)
        c[0] = 1.0 / (2.0 * np.pi)
        a = -(n**2) * c / S  # Fourier cos coefficients of u'' of a unit load at 0
        self.curvature_grid = frtm.grid_from_fourier(a, np.zeros_like(a), grid_points)
        self.curvature_grid.setflags(write=False)
        self.deflection_grid = frtm.grid_from_fourier(c / S, np.zeros_like(a), grid_points)
        self.deflection_grid.setflags(write=False)
        self.m = grid_points
        self._ext, self._ext_d = _two_periods(self.curvature_grid)
        self._dext, self._dext_d = _two_periods(self.deflection_grid)

    def design(
        self,
        phi: np.ndarray,
        phi_r: float,
        dz_m: float,
        n_terms: int = N_TERMS,
        patch_points: int = PATCH_POINTS,
        columns: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Design matrix (n, K + 1) of the difference (microstrain per N/m of each Legendre
        coefficient, then the offset column), the Fy and ``sum x q_y dx`` weights (K,) of the
        coefficients, and the weights (K,) of the band's mean deflection over the patch (m).
        ``columns``: :meth:`columns` of the same arguments, when the caller has them."""
        R = self.tire.R
        if columns is None:
            columns = self.columns(phi, phi_r, n_terms, patch_points)
        A = np.empty((len(phi), n_terms + 1))
        A[:, :n_terms] = (-dz_m / R**2 * 1e6) * columns
        A[:, n_terms] = 1.0
        w_fy, w_mz, w_u = self.weights(phi_r, n_terms, patch_points)
        return A, w_fy, w_mz, w_u

    def weights(
        self, phi_r: float, n_terms: int = N_TERMS, patch_points: int = PATCH_POINTS
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The Fy weights (K,) of the coefficients (N per N/m), their ``sum x q_y dx`` weights
        (N m per N/m) and the weights (K,) of the band's mean lateral deflection over the patch
        (m per N/m): midpoint sums over the patch of :data:`PATCH_POINTS` points.

        The deflection at patch point ``i`` of a unit load at ``j`` depends on ``i - j`` only
        (``phi0_i - phi0_j = (i - j) dphi``): the grid is interpolated at ``2 Pp - 1`` angles
        and each load point's mean over the patch is a window sum of them."""
        R = self.tire.R
        dphi = 2.0 * phi_r / patch_points
        xi, P, p_sum, xi_p, lags, hi, lo = _basis(n_terms, patch_points)
        dx = R * dphi
        w_fy = dx * p_sum
        w_mz = (dx * R * phi_r) * xi_p
        # the deflection at the lags -(Pp-1) .. Pp-1 times dphi (|lag dphi| < 2 phi_r): one period
        # up in grid units, inside the two-period grid while phi_r < pi
        if phi_r < math.pi:
            x = lags * (dphi * self.m / (2.0 * math.pi))
            x += self.m
            i0 = x.astype(np.intp)
            x -= i0
            t = self._dext[i0] + x * self._dext_d[i0]
        else:
            t = frtm.sample_periodic(self.deflection_grid, lags * dphi)
        cs = np.concatenate(([0.0], np.cumsum(t)))
        # load point j: the mean over i of t[i - j + Pp - 1], i = 0 .. Pp - 1 (a window sum)
        w_u = ((cs[hi] - cs[lo]) @ P) * (dphi / patch_points)
        return w_fy, w_mz, w_u

    def unit_curvature(self, phi: np.ndarray, phi_r: float, patch_points: int = PATCH_POINTS) -> np.ndarray:
        """(n, Pp): ``u''`` at ``phi`` of a unit line load at each patch point (the grid
        interpolated linearly at n x ``patch_points`` angles: the costly part of :meth:`design`).

        The same interpolation as :func:`itire.physics.frtm.sample_periodic` at ``phi - phi0_j``
        (equal to rounding): the angles are reduced once, in grid units, into ``[m / 2, 3 m / 2)``
        (``[-pi, pi)`` one period up), so that ``x - phi0_j`` (``|phi0_j| < m / 4`` as
        ``phi_r < pi / 2``) stays in ``(m / 4, 7 m / 4)`` of the two-period grid."""
        m = self.m
        s = m / (2.0 * math.pi)
        if not phi_r < math.pi / 2:
            phi0, _ = _patch(phi_r, patch_points)
            return frtm.sample_periodic(self.curvature_grid, np.subtract.outer(np.asarray(phi, float), phi0))
        xs = np.asarray(phi, float) * s
        xs += 0.5 * m
        xs = np.mod(xs, m)
        xs += 0.5 * m
        x = np.subtract.outer(xs, _basis(1, patch_points)[0] * (-phi_r * s))  # phi0_j = -phi_r xi_j
        i0 = x.astype(np.intp)  # x > 0: truncation is the floor
        x -= i0
        return self._ext[i0] + x * self._ext_d[i0]

    def columns(
        self,
        phi: np.ndarray,
        phi_r: float,
        n_terms: int = N_TERMS,
        patch_points: int = PATCH_POINTS,
        unit: np.ndarray | None = None,
    ) -> np.ndarray:
        """(n, K): ``u''`` at ``phi`` (m per N/m) of each Legendre term of ``q_y`` on the patch, the
        design's columns before their ``-z/R^2`` scale; ``unit``: :meth:`unit_curvature` of the
        same ``phi, phi_r``, when the caller has it."""
        P = _basis(n_terms, patch_points)[1]
        g = self.unit_curvature(phi, phi_r, patch_points) if unit is None else unit
        return g @ (P * (2.0 * phi_r / patch_points))


def _patch(phi_r: float, patch_points: int) -> tuple[np.ndarray, float]:
    dphi = 2.0 * phi_r / patch_points
    return -phi_r + (np.arange(patch_points) + 0.5) * dphi, dphi


def _two_periods(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A periodic grid over two periods and its forward differences (``value = ext[i] + f d[i]``
    for ``0 <= i < 2 m``), read-only."""
    ext = np.concatenate([grid, grid, grid[:1]])
    out = (ext[:-1].copy(), np.diff(ext))
    for a in out:
        a.setflags(write=False)
    return out


@lru_cache(maxsize=32)
def _basis(n_terms: int, patch_points: int) -> tuple[np.ndarray, ...]:
    """The patch's Legendre basis, independent of ``phi_r``: ``xi = x / a`` (+ forward) at the
    patch points (Pp,), ``P = P_k(xi)`` (Pp, K), its column sums (K,), ``xi @ P`` (K,), the
    lags ``-(Pp-1) .. Pp-1`` (as floats) of :meth:`LateralModel.weights` and the window-sum
    bounds ``2 Pp - 1 - j``, ``Pp - 1 - j`` of its load points; read-only."""
    xi = 1.0 - (np.arange(patch_points) + 0.5) * (2.0 / patch_points)  # -phi0 / phi_r
    P = npleg.legvander(xi, n_terms - 1)
    j = np.arange(patch_points)
    lags = np.arange(1 - patch_points, patch_points, dtype=float)
    out = (xi, P, P.sum(axis=0), xi @ P, lags, 2 * patch_points - 1 - j, patch_points - 1 - j)
    for a in out:
        a.setflags(write=False)
    return out


@lru_cache(maxsize=8)
def lateral_model(tire: TireParams, n_modes: int = N_MODES, grid_points: int = GRID_POINTS) -> LateralModel:
    """A cached :class:`LateralModel` per tire."""
    return LateralModel(tire, n_modes, grid_points)


def fit_lateral(
    model: LateralModel,
    phi: np.ndarray,
    diff_ue: np.ndarray,
    dz_m: float,
    phi_r: float,
    *,
    n_terms: int = N_TERMS,
    noise_ue: float | None = None,
    noise_dof: int | None = None,
    fx_n: float = 0.0,
    patch_sd: tuple[float, float] | None = None,
    centre_sd: float = 0.0,
) -> LateralFit:
    """Fit one revolution's pair difference.

    Parameters
    ----------
    phi : (n,) sample angles from the patch centre, rad (the in-plane fit's centre removed).
    diff_ue : (n,) ``eps_a - eps_b`` of the circumferential grids, microstrain.
    dz_m : ``z_a - z_b``, the pair's lateral offsets in ISO y, m (``|dz| >= MIN_DZ_M``).
    phi_r : patch half-angle from the in-plane fit, rad.
    noise_ue, noise_dof : a pooled noise level for the misfit test (default: this revolution's).
    fx_n : the revolution's longitudinal force (in-plane fit), N, for Mz's ``-u q_x`` term.
    patch_sd : 1 sigma of the patch centre and of ``phi_r`` (rad) from the in-plane fit: their
        effect on Fy and Mz (refits under the shifted patch) is added in quadrature.
    centre_sd : 1 sigma of the patch centre from the in-plane fit (``FitResult.theta_c_sd``),
        rad: ``|Fy| R centre_sd`` is added in quadrature to Mz's sd.
    """
    phi = np.asarray(phi, float)
    d = np.asarray(diff_ue, float)
    if abs(dz_m) < MIN_DZ_M:
        raise EstimationError(f"rosette pair {abs(dz_m) * 1e3:.3g} mm apart laterally: no lateral lever")
    p = n_terms + 1
    if len(d) <= p + 2 or not (0 < phi_r < math.pi / 2):
        raise EstimationError(f"lateral fit: {len(d)} samples, phi_r {phi_r!r}: nothing to fit")
    # one design with the next two Legendre terms: its first K columns (and the offset) are the fit's
    G1 = model.columns(phi, phi_r, n_terms + 2)
    A1, w_fy1, w_mz1, w_u1 = model.design(phi, phi_r, dz_m, n_terms + 2, columns=G1)
    if math.isfinite(fx_n):
        w_mz1 = w_mz1 - fx_n * w_u1
    # the columns reordered so that the fit and its two nested refits (the next term of each
    # parity, below) are leading blocks: the K terms, the offset, then terms K and K + 1
    order, blocks, fill = _nested_order(n_terms)
    A1 = A1[:, order]
    wfr = np.append(w_fy1, 0.0)[order]  # the offset weighs 0
    wmr = np.append(w_mz1, 0.0)[order]
    nested = len(d) > p + 3
    sc = 1.0 / np.sqrt(np.einsum("ij,ij->j", A1, A1) + 1e-300)  # column scaling
    As = A1 * sc
    M = As.T @ As
    # the leading blocks' inverses in one call: each block padded to the full size with the
    # identity (block diagonal, so its inverse's block is the block's inverse)
    Minv = np.linalg.inv(np.where(blocks, M, fill) if nested else M[:p, :p])
    ss = sc[:, None] * sc[None, :]
    b_all = As.T @ d
    M0 = Minv[0, :p, :p] if nested else Minv
    x = M0 @ b_all[:p] * sc[:p]
    cov1 = M0 * ss[:p, :p]
    r = d - A1[:, :p] @ x
    rss = float(r @ r)
    dof = len(d) - p
    s2 = rss / dof
    wf, wm = wfr[:p], wmr[:p]
    fy, mz = float(wf @ x), float(wm @ x)
    nz, ndof = residual_noise(phi, r, 0.0, phi_r)
    if noise_ue is not None and math.isfinite(noise_ue):
        nz_ref, ndof_ref = float(noise_ue), int(noise_dof or ndof)
    else:
        nz_ref, ndof_ref = nz, ndof
    if math.isfinite(nz_ref):
        s2 = nz_ref**2  # the noise measured away from the patch: RSS / dof also holds model error
    cov = s2 * cov1
    fy_var = float(wf @ cov @ wf)
    mz_var = float(wm @ cov @ wm)
    if nested:
        # the truncation error of K terms, estimated by the next term of each one's parity: the
        # change of Fy (the even P_0's weight) when the next even term is fitted too, of Mz (the
        # odd P_1's first moment) when the next odd term is; less what noise alone makes of that
        # change (nested least squares under the same s^2: the difference of the two variances).
        # By parity the next term of the other kind hardly moves it: with K = 4 the fifth term
        # (P_4) left Mz's truncation (0.15-0.36 % noise-free, the old empirical floor) unseen.
        for j, (wr, w0, q) in enumerate(((wfr, wf, fy), (wmr, wm, mz))):
            k = 1 if (n_terms + j) % 2 == 0 else 2  # the block with the next term of parity j
            size = p + k
            c1 = Minv[k, :size, :size] * ss[:size, :size]
            x1 = Minv[k, :size, :size] @ b_all[:size] * sc[:size]
            wj = wr[:size]
            dq = float(wj @ x1) - q
            var = max(dq**2 - s2 * (float(wj @ c1 @ wj) - float(w0 @ cov1 @ w0)), 0.0)
            if j == 0:
                fy_var += var
            else:
                mz_var += var
    if patch_sd is not None:
        # the patch centre and half-angle come from the in-plane fit with their own 1 sigma:
        # the linear fit's response to each (refit under the shifted patch) adds in quadrature
        for k, sd in enumerate(patch_sd):
            if not (math.isfinite(sd) and sd > 0):
                continue
            h = 2e-4 if k == 0 else 2e-4 * phi_r
            dfy = dmz = 0.0
            for sign in (1.0, -1.0):
                Ak, wfk, wmk, wuk = model.design(
                    phi + sign * h * (k == 0), phi_r + sign * h * (k == 1), dz_m, n_terms
                )
                xk = np.linalg.lstsq(Ak, d, rcond=None)[0]
                wmk = wmk - fx_n * wuk if math.isfinite(fx_n) else wmk
                dfy += sign * float(wfk @ xk[:n_terms])
                dmz += sign * float(wmk @ xk[:n_terms])
            fy_var += (dfy / (2 * h) * sd) ** 2
            mz_var += (dmz / (2 * h) * sd) ** 2
    # the patch centre handed over by the in-plane fit (its 1 sigma from that fit's covariance)
    # moves the fitted q_y along x by R times its error: Mz by |Fy| R times it
    mz_var += (abs(fy) * model.tire.R * _finite(centre_sd)) ** 2
    fy_sd, mz_sd = math.sqrt(max(fy_var, 0.0)), math.sqrt(max(mz_var, 0.0))
    ref = max(nz_ref, NOISE_FLOOR_UE) if math.isfinite(nz_ref) else NOISE_FLOOR_UE
    tol = MODEL_TOL * float(d.max() - d.min())
    poor = not (rss / dof <= misfit_limit(dof, ndof_ref) * ref**2 + tol**2)
    return LateralFit(
        fy_n=fy, fy_sd_n=fy_sd, mz_nm=mz, mz_sd_nm=mz_sd, coef=x[:n_terms], offset_ue=float(x[n_terms]),
        residual_ue=math.sqrt(rss / len(d)), noise_ue=nz, noise_dof=ndof, dof=dof, rss=rss, poor_fit=poor,
        signal_ue=_std(d), columns=G1[:, :n_terms],
    )  # fmt: skip


def _std(d: np.ndarray) -> float:
    """``np.std(d)`` to rounding, without its argument handling (two numpy calls, not eight)."""
    c = d - float(d.sum()) / len(d)
    return math.sqrt(float(c @ c) / len(d))


@lru_cache(maxsize=8)
def _nested_order(n_terms: int) -> tuple[list[int], np.ndarray, np.ndarray]:
    """For :func:`fit_lateral`'s design of ``n_terms + 2`` terms and the offset: the column order
    (the K terms, the offset, terms K and K + 1), the masks (3, p, p) of its leading blocks of
    ``K + 1``, ``K + 2`` and ``K + 3`` columns, and the identity that pads them."""
    p = n_terms + 3
    order = [*range(n_terms), n_terms + 2, n_terms, n_terms + 1]
    blocks = np.zeros((3, p, p), bool)
    for k in range(3):
        blocks[k, : n_terms + 1 + k, : n_terms + 1 + k] = True
    fill = np.broadcast_to(np.eye(p), (3, p, p))
    blocks.setflags(write=False)
    return order, blocks, fill


def predicted_curvature_strain(
    model: LateralModel, fit: LateralFit, phi: np.ndarray, phi_r: float, z_m: float
) -> np.ndarray:
    """The fitted lateral strain ``-z u''/R^2`` (microstrain, no offset) at a gauge at ISO ``z``
    and angles ``phi`` from the patch centre: what to remove from its circumferential grid."""
    K = len(fit.coef)
    A = model.design(phi, phi_r, z_m, K)[0]
    return A[:, :K] @ fit.coef


def gauge_strain(model: LateralModel, fit: LateralFit, z_m: float) -> np.ndarray:
    """:func:`predicted_curvature_strain` at the fit's own angles, from the fit's design columns
    (no second interpolation of the grid): the same operations on the same columns."""
    if fit.columns is None:
        raise ValueError("this LateralFit carries no design columns")
    return ((-z_m / model.tire.R**2 * 1e6) * fit.columns) @ fit.coef


# --------------------------------------------------------------------------- slip angle
def slip_angle_from_fy(
    tire: TireParams,
    fz_n: float,
    fx_n: float,
    fy_n: float,
    fy_sd_n: float,
    *,
    contact: ContactParams | None = None,
    mu_s: float = lat.DEFAULT_MU_S,
    mu_d: float = lat.DEFAULT_MU_D,
    phi_r: float | None = None,
    fz_sd_n: float = 0.0,
    fx_sd_n: float = 0.0,
) -> tuple[float, float]:
    """ISO slip angle (rad) and its 1 sigma giving ``fy_n`` through the brush; NaN, NaN where not
    identifiable (see the module docstring). ``fz_sd_n``, ``fx_sd_n``: the in-plane 1 sigma,
    which moves the sliding value ``|Fy|`` (``~ sqrt((mu_d Fz)^2 - Fx^2)``) and so the margin.
    A scan of 19 patches per rounded load state (cached), then about 10 solves."""
    nan = (math.nan, math.nan)
    if not all(math.isfinite(v) for v in (fz_n, fx_n, fy_n, fy_sd_n)) or fz_n <= 0:
        return nan
    if abs(fx_n) >= 0.98 * mu_d * fz_n:
        return nan
    params = contact or SLIP_CONTACT

    def fy_of(a: float) -> float:
        return lat.lateral_patch(
            tire, fz_n, fx_n, a, contact=params, mu_s=mu_s, mu_d=mu_d, phi_r=phi_r, n_modes=SLIP_MODES,
            slip_xtol=1e-9,
        ).fy_n  # fmt: skip

    try:
        # |Fy(alpha)| rises to a peak (mu_s > mu_d), falls back as the patch slides and, with
        # Fx, creeps up again as the sliding direction turns lateral: only values below the
        # least |Fy| after the peak have one root
        f = _slip_scan(tire, round(fz_n, 0), round(fx_n / max(fz_n, 1.0), 3), params, mu_s, mu_d, phi_r)
        k_peak = int(np.argmax(np.diff(f) > 0)) if np.any(np.diff(f) > 0) else len(f) - 1
        trough = float(np.max(f[k_peak:]))  # the least |Fy| after the peak
        sat = abs(trough)
        d_fz = sat / fz_n * (mu_d * fz_n) ** 2 / max(sat**2, 1e-9)  # d|Fy_sat|/dFz
        d_fx = abs(fx_n) / max(sat, 1e-9)  # d|Fy_sat|/d|Fx|
        margin = math.hypot(fy_sd_n, d_fz * _finite(fz_sd_n), d_fx * _finite(fx_sd_n))
        if abs(fy_n) + 2.0 * margin >= sat:
            return nan
        target = -abs(fy_n)  # alpha >= 0 gives Fy <= 0; odd symmetry for the other sign
        if target == 0.0:
            a = 0.0
        else:
            k = int(np.argmax(f <= target))  # first scan point past the target (scan of a
            lo = 0.0 if k == 0 else float(SLIP_SCAN_RAD[k - 1])  # rounded Fz, Fx: check it)
            hi = (
                float(SLIP_SCAN_RAD[min(k + 1, k_peak)])
                if fy_of(float(SLIP_SCAN_RAD[k])) > target
                else float(SLIP_SCAN_RAD[k])
            )
            if lo > 0 and fy_of(lo) <= target:
                lo = 0.0
            a = brentq(lambda x: fy_of(x) - target, lo, hi, xtol=1e-7)
        h = 1e-4
        slope = (fy_of(a + h) - fy_of(max(a - h, 0.0))) / (a + h - max(a - h, 0.0))
    except ModelError:
        return nan
    if not slope < 0:
        return nan
    sd = fy_sd_n / abs(slope)
    if not sd <= ALPHA_SD_MAX_RAD:
        return nan
    return (a if fy_n <= 0 else -a), float(sd)


#: revolutions of a pair whose in-plane patch centres measure the centre's scatter (and the least)
CENTRE_POOL = 16
CENTRE_POOL_MIN = 5
#: the in-plane fit's systematic patch-centre error, rad, in quadrature with the scatter between
#: revolutions, which cannot show it (the same on every revolution of a steady state): noise-free
#: 1.5e-4 rad at 1500 N and 3.3e-4 rad at 120 km/h, 1 kHz. Once the quiet-channel
#: tau terms cut the scatter at 1500 N, 1 uE to a third, the scatter alone left Mz's sd a third
#: short of its -0.5 % bias there. 7e-5 rad is a fitted value, not a derived one: with 1e-4 the 30
#: mixed cases cover 98.6 % (above the 90-98 % band), with 5e-5 the 1500 N regime's error/sd
#: scale is 1.61 (bound 1.6); at 7e-5 1.55, and the mixed cases 97.9 % (tests/test_est_lateral.py)
CENTRE_MODEL_RAD = 7e-5
#: the live pairs' centre pools, one per pair fitter (:func:`pair_revolution`)
_LIVE_CENTRES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def pool_centre(pool: list[float], theta_c: float) -> None:
    """Append a revolution's in-plane patch centre (rad) to a pair's pool, keeping the last
    :data:`CENTRE_POOL`."""
    if math.isfinite(theta_c):
        pool.append(float(theta_c))
        del pool[:-CENTRE_POOL]


def centre_sd(theta_c_sd: float, pool: Sequence[float]) -> float:
    """The 1 sigma (rad) of the patch centre a pair's lateral fit is handed: measured from the
    scatter of the previous revolutions' centres when the pool holds at least
    :data:`CENTRE_POOL_MIN` of them, else the in-plane fit's own ``theta_c_sd``.

    The angle reference fixes where the patch is, so revolution to revolution the fitted centre
    moves by its error alone: noise, and the in-plane fit's model error, which depends on where
    the samples fall on the patch and so changes from one revolution to the next (noise-free,
    1.5e-4 rad at 1500 N and 3.3e-4 rad at 120 km/h and 1 kHz, 4-15x the fit's covariance; at
    120 km/h the covariance, scaled by RSS/dof, is also 2-4x too large with noise). The scale of
    successive differences, ``median(|d theta|) / (0.6745 sqrt 2)``, measures it and is robust
    to a step of the true centre (a load change moving the pressure centroid)."""
    if len(pool) >= CENTRE_POOL_MIN:
        # np.median(np.abs(np.diff(pool))) in Python floats: the same differences, the middle one
        # (or the mean of the two middle ones) of at most CENTRE_POOL - 1; ~10 times cheaper
        d = [abs(float(b) - float(a)) for a, b in zip(pool[:-1], pool[1:], strict=True)]
        scatter = median(d) / (0.6745 * math.sqrt(2.0))
    else:
        scatter = theta_c_sd
    return math.hypot(scatter, CENTRE_MODEL_RAD)


def _finite(x: float) -> float:
    return float(x) if math.isfinite(x) else 0.0


@lru_cache(maxsize=1024)
def _slip_scan(tire, fz_n: float, fx_rel: float, params, mu_s, mu_d, phi_r) -> np.ndarray:
    """``Fy`` (N) on :data:`SLIP_SCAN_RAD` at a rounded load state (1 N, 0.001 Fz), cached: the
    revolutions of a steady state share it."""
    return np.array(
        [
            lat.lateral_patch(
                tire, fz_n, fx_rel * fz_n, float(x), contact=params, mu_s=mu_s, mu_d=mu_d, phi_r=phi_r,
                n_modes=SLIP_MODES, slip_xtol=1e-9,
            ).fy_n
            for x in SLIP_SCAN_RAD
        ]
    )  # fmt: skip


# --------------------------------------------------------------------------- a record
@dataclass(frozen=True, slots=True)
class RosettePair:
    """Two rosettes of one cross-section (same mount angle) at different lateral offsets.

    ``z_a``, ``z_b``: their offsets in ISO y (m, mirrored for the wheel's side).
    """

    a: Rosette
    b: Rosette
    z_a: float
    z_b: float

    @property
    def channels(self) -> tuple[str, str]:
        return f"{self.a.name}.circ", f"{self.b.name}.circ"

    @property
    def dz_m(self) -> float:
        return self.z_a - self.z_b


def cross_section_pairs(
    layout: SensorLayout, channels: Sequence[str], side: str = "left", angle_tol_rad: float = 1e-6
) -> list[RosettePair]:
    """Pairs of rosettes whose ``circ`` channels are in ``channels``, at the same mount angle
    (within ``angle_tol_rad``) and at least :data:`MIN_DZ_M` apart laterally; each rosette in
    at most one pair (the first partner in layout order)."""
    have = set(channels)
    ros = [r for r in layout.rosettes if f"{r.name}.circ" in have]
    used: set[str] = set()
    pairs: list[RosettePair] = []
    for i, a in enumerate(ros):
        if a.name in used:
            continue
        for b in ros[i + 1 :]:
            if b.name in used:
                continue
            same = abs(_wrap(a.mount_angle_rad - b.mount_angle_rad)) <= angle_tol_rad
            if same and abs(a.lateral_offset_m - b.lateral_offset_m) >= MIN_DZ_M:
                za, zb = lateral_offset_y_m(a, side), lateral_offset_y_m(b, side)  # type: ignore[arg-type]
                pairs.append(RosettePair(a, b, za, zb))
                used.update((a.name, b.name))
                break
    return pairs


def _wrap(x: float) -> float:
    return (x + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class PairRevolution:
    """The lateral estimate of one revolution of one rosette pair.

    ``fz_n``, ``fx_n``, ``phi_r``, ``theta_c`` come from the in-plane fit of the pair's
    offset-weighted mean (no lateral strain in it); ``sl`` is the revolution's sample range
    in the record; ``theta_rad`` its samples' angles (the segmenter's, patch centre not removed).
    """

    pair: RosettePair
    index: int
    t_peak_s: float
    fz_n: float
    fx_n: float
    phi_r: float
    theta_c: float
    sl: slice
    theta_rad: np.ndarray
    fit: LateralFit | None
    slip_angle_rad: float = math.nan
    slip_angle_sd_rad: float = math.nan
    inplane_flags: int = 0


@dataclass(frozen=True, slots=True)
class LateralPass:
    """What :func:`lateral_pass` returns: the per-pair revolutions and the record with the
    fitted lateral strain removed from every offset gauge's ``circ`` channel."""

    revolutions: tuple[PairRevolution, ...]
    record: StrainRecord
    pairs: tuple[RosettePair, ...]


def lateral_pass(
    record: StrainRecord,
    tire: TireParams,
    pairs: Sequence[RosettePair],
    layout: SensorLayout,
    seg_params: SegmenterParams,
    wheel: str = "w1",
    strain_model: str = "bending",
    n_modes: int | None = None,
    saturated: np.ndarray | None = None,
    side: str = "left",
    slip_angle: bool = True,
) -> LateralPass:
    """Estimate the lateral loads of every pair's revolutions and decouple the in-plane channels.

    Per pair: the offset-weighted mean ``(z_b eps_a - z_a eps_b) / (z_b - z_a)`` is the in-plane
    strain alone; it is segmented and FRTM-fitted (patch half-angle, centre, Fz, Fx); the pair
    difference ``eps_a - eps_b`` on the same samples is fitted by :func:`fit_lateral`. Then every
    ``circ`` channel of a rosette off the centreline loses the fitted ``-z u''/R^2`` over the
    revolution's samples (at its own angle), so that the in-plane fit that follows sees in-plane
    strain only.
    """
    model = lateral_model(tire)
    time = record.time_s
    out: list[PairRevolution] = []
    for pair in pairs:
        ca, cb = pair.channels
        ea, eb = record.channel(ca), record.channel(cb)
        mean = (pair.z_b * ea - pair.z_a * eb) / (pair.z_b - pair.z_a)
        diff = ea - eb
        sat = None
        if saturated is not None:
            ia, ib = record.channels.index(ca), record.channels.index(cb)
            sat = (saturated[:, ia] | saturated[:, ib])[:, None]
        tmp = StrainRecord(time, mean[:, None], (ca,), record.angle_rad, record.source)
        revs = segment_record(tmp, [ca], layout, seg_params, wheel, saturated=sat)[ca]
        fitter = FrtmFitter(tire, strain_model, n_modes)
        noise_pool: list[tuple[float, int]] = []
        centre_pool: list[float] = []
        for rev in revs:
            est = fitter.estimate(rev)
            res = fitter.last_fit
            i0 = int(np.searchsorted(time, rev.time_s[0]))
            sl = slice(i0, i0 + len(rev.time_s))
            if res is None or not math.isfinite(est.fz_n):
                continue
            fit = None
            slip = (math.nan, math.nan)
            phi = rev.theta_rad - res.theta_c
            sd_c = centre_sd(res.theta_c_sd, centre_pool)  # from the previous revolutions
            pool_centre(centre_pool, res.theta_c)
            try:
                pooled = float(np.median([s for s, _ in noise_pool])) if noise_pool else None
                pdof = int(sum(d for _, d in noise_pool)) if noise_pool else None
                fit = fit_lateral(
                    model, phi, diff[sl], pair.dz_m, res.phi_r, noise_ue=pooled, noise_dof=pdof,
                    fx_n=res.fx_n, centre_sd=sd_c,
                )  # fmt: skip
                if math.isfinite(fit.noise_ue) and fit.noise_ue > 0:
                    noise_pool.append((fit.noise_ue, fit.noise_dof))
                    del noise_pool[:-32]
                if slip_angle:
                    slip = slip_angle_from_fy(
                        tire,
                        res.fz_n,
                        res.fx_n,
                        fit.fy_n,
                        fit.fy_sd_n,
                        fz_sd_n=est.fz_sd_n,
                        fx_sd_n=est.fx_sd_n,
                    )
            except EstimationError:
                fit = None
            out.append(
                PairRevolution(
                    pair, rev.index, rev.t_peak_s + res.theta_c * rev.dt_turn_s / (2 * math.pi),
                    res.fz_n, res.fx_n, res.phi_r, res.theta_c, sl, rev.theta_rad, fit, slip[0], slip[1],
                    est.flags,
                )
            )  # fmt: skip
    corrected = record.strain_ue.copy()
    offsets = {r.name: lateral_offset_y_m(r, side) for r in layout.rosettes}  # type: ignore[arg-type]
    mounts = {r.name: r.mount_angle_rad for r in layout.rosettes}
    first = pairs[0] if pairs else None
    for j, ch in enumerate(record.channels):
        ros, _, grid = ch.partition(".")
        z = offsets.get(ros, 0.0)
        if grid != "circ" or z == 0.0 or first is None:
            continue
        home = next((p for p in pairs if ros in (p.a.name, p.b.name)), first)
        for pr in out:
            if pr.pair is not home or pr.fit is None or pr.fit.poor_fit:
                continue  # a poor lateral fit is not subtracted: the in-plane fits see the raw strain
            shift = _wrap(mounts[ros] - home.a.mount_angle_rad)
            phi = pr.theta_rad - pr.theta_c + shift
            corrected[pr.sl, j] -= predicted_curvature_strain(model, pr.fit, phi, pr.phi_r, z)
    rec = StrainRecord(time, corrected, record.channels, record.angle_rad, record.source)
    return LateralPass(tuple(out), rec, tuple(pairs))


def fuse_lateral(values: Sequence[tuple[float, float]]) -> tuple[float, float]:
    """Inverse-variance mean of ``(value, sd)`` pairs with a finite sd (an sd of 0, from noise-free
    data, makes the exact values' mean with sd 0); NaN, NaN if none."""
    ok = [(v, s) for v, s in values if math.isfinite(v) and math.isfinite(s) and s >= 0]
    if not ok:
        return math.nan, math.nan
    exact = [v for v, s in ok if s == 0]  # noise-free data: an exact value outweighs the rest
    if exact:
        return float(np.mean(exact)), 0.0
    w = np.array([1.0 / s**2 for _, s in ok])
    v = np.array([x for x, _ in ok])
    return float(w @ v / w.sum()), float(1.0 / math.sqrt(w.sum()))


LATERAL_FIELDS = ("fy_n", "fy_sd_n", "mz_nm", "mz_sd_nm", "slip_angle_rad", "slip_angle_sd_rad")


def lateral_fields(fit: LateralFit, slip_angle_rad: float, slip_angle_sd_rad: float) -> dict[str, float]:
    """The :class:`~itire.records.Estimate` lateral fields of one pair's fit."""
    return dict(
        fy_n=fit.fy_n, fy_sd_n=fit.fy_sd_n, mz_nm=fit.mz_nm, mz_sd_nm=fit.mz_sd_nm,
        slip_angle_rad=slip_angle_rad, slip_angle_sd_rad=slip_angle_sd_rad,
    )  # fmt: skip


def fuse_lateral_rows(rows: Sequence) -> dict[str, float] | None:
    """The lateral fields of a ``fused`` row from a revolution's sensor rows: each by inverse
    variance over the pairs (a pair's two rows carry the same values and count once), rows with
    ``poor_fit`` or without a lateral estimate left out; None when none is left."""
    from itire.records import FLAG_POOR_FIT

    seen: dict[tuple[float, float, float], object] = {}
    for e in rows:
        if math.isfinite(e.fy_n) and not e.flags & FLAG_POOR_FIT:
            seen.setdefault((e.fy_n, e.mz_nm, e.fy_sd_n), e)
    if not seen:
        return None
    rs = list(seen.values())
    fy, fy_sd = fuse_lateral([(r.fy_n, r.fy_sd_n) for r in rs])
    mz, mz_sd = fuse_lateral([(r.mz_nm, r.mz_sd_nm) for r in rs])
    sa, sa_sd = fuse_lateral([(r.slip_angle_rad, r.slip_angle_sd_rad) for r in rs])
    return dict(fy_n=fy, fy_sd_n=fy_sd, mz_nm=mz, mz_sd_nm=mz_sd, slip_angle_rad=sa, slip_angle_sd_rad=sa_sd)


@dataclass(frozen=True, slots=True)
class LivePair:
    """One revolution of a pair estimated live (:func:`pair_revolution`)."""

    fit: LateralFit | None
    slip_angle_rad: float
    slip_angle_sd_rad: float
    strain_a_ue: np.ndarray  # the rosettes' circumferential strain with the lateral bending removed
    strain_b_ue: np.ndarray


def pair_revolution(
    fitter: FrtmFitter,
    model: LateralModel,
    pair: RosettePair,
    rev_a,
    rev_b,
    *,
    slip_angle: bool = False,
    centre_pool: list[float] | None = None,
    warm: FrtmFitter | None = None,
) -> LivePair | None:
    """The live form of :func:`lateral_pass` for one revolution of a pair whose two windows are
    the same samples (one cross-section): the in-plane fit of the offset-weighted mean (with
    ``fitter``, kept apart from the sensors' fitters for its warm start), the lateral fit of the
    difference, and both windows with the fitted lateral bending removed (not when the lateral
    fit is poor). None when the windows differ or the in-plane fit fails.

    ``centre_pool``: the pair's recent in-plane patch centres for Mz's sd (:func:`centre_sd`),
    updated here; by default one pool per ``fitter`` (a pair's fitter lives as long as the pair).

    ``warm``: the fitter of the rosettes' own in-plane fits (which follow): their next fits of
    the pair's channels start from the mean's fit (:meth:`FrtmFitter.warm_from`), this
    revolution's patch, rather than from their last revolution's."""
    from dataclasses import replace

    ea, eb = rev_a.strain_ue, rev_b.strain_ue
    if len(ea) != len(eb) or not np.array_equal(rev_a.time_s, rev_b.time_s):
        return None
    mean = (pair.z_b * ea - pair.z_a * eb) / (pair.z_b - pair.z_a)
    try:
        res = fitter.fit(replace(rev_a, strain_ue=mean))
    except EstimationError:
        return None
    if not math.isfinite(res.fz_n):
        return None
    if warm is not None:
        for ch in pair.channels:
            warm.warm_from(ch, res)
    phi = rev_a.theta_rad - res.theta_c
    pool = centre_pool if centre_pool is not None else _LIVE_CENTRES.setdefault(fitter, [])
    sd_c = centre_sd(res.theta_c_sd, pool)
    pool_centre(pool, res.theta_c)
    try:
        fit = fit_lateral(model, phi, ea - eb, pair.dz_m, res.phi_r, fx_n=res.fx_n, centre_sd=sd_c)
    except (EstimationError, np.linalg.LinAlgError):
        return LivePair(None, math.nan, math.nan, ea, eb)
    slip = (math.nan, math.nan)
    if fit.poor_fit:
        return LivePair(fit, math.nan, math.nan, ea, eb)
    if slip_angle:
        slip = slip_angle_from_fy(
            fitter.tire, res.fz_n, res.fx_n, fit.fy_n, fit.fy_sd_n, fz_sd_n=res.fz_sd_n, fx_sd_n=res.fx_sd_n
        )
    # the gauges sit on the fit's own angles: its design columns serve (one grid interpolation)
    ca = ea - gauge_strain(model, fit, pair.z_a)
    cb = eb - gauge_strain(model, fit, pair.z_b)
    return LivePair(fit, slip[0], slip[1], ca, cb)
