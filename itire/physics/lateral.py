"""Out-of-plane ring and combined-slip brush: the lateral force Fy and the aligning moment Mz.

The derivation and its numerical checks are in ``docs/lateral.md``. Conventions:

* Axes are ISO 8855 (x forward, y left, z up). ``Fy > 0`` is a force of the road on the tire
  to the left, ``Mz > 0`` counter-clockwise seen from above, ``Fx > 0`` traction.
* Slip angle (ISO 8855): ``alpha`` is the angle from the wheel's x axis to the velocity of
  the wheel centre, positive counter-clockwise seen from above, ``tan(alpha) = v_y / v_x``.
  A positive ``alpha`` (the wheel moving to the left of its heading) gives ``Fy < 0`` (the
  road pushes the tire back to the right) and an aligning moment ``Mz > 0``.
* ``phi`` is the space-fixed angle from the patch centre in the direction of rotation, as
  in :mod:`itire.physics.frtm`; the patch point at ``phi`` sits at ``x = -R phi`` on the road
  (arc length), so the leading edge ``phi = -phi_r`` is at ``x = +a = R phi_r``.
* ``u(phi)`` is the lateral deflection of the band's centreline relative to the rim, m, + in
  ISO y. A gauge at lateral offset ``z`` (ISO y from the band centreline) sees the extra
  circumferential strain ``-z u''(phi) / R^2`` (``'`` = d/dphi).

Band equation (quasi-static in the space-fixed frame), mode by mode::

    EIy/R^4 u'''' - T/R^2 u'' + ky u = q_y,     u_n = q_n / S_n,
    S_n = EIy n^4/R^4 + (T_p + rhoA R^2 Omega^2) n^2/R^2 - rhoA Omega^2 n^2 + ky

with ``T_p = p0 b R`` the inflation tension. Rotation adds the centrifugal tension
``rhoA R^2 Omega^2`` and the convective inertia ``rhoA Omega^2 u''`` of material moving
through a fixed deflected shape; the two cancel exactly, so without lateral damping the
deflection does not depend on speed (as in-plane). ``speed_mps`` is accepted so that callers
state it and a damped extension keeps the signature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from itire.errors import ModelError
from itire.physics.contact import (
    ContactLoads,
    ContactParams,
    bristle_stiffness,
    normal_pressure,
    patch_half_angle,
)
from itire.schema import plain
from itire.tire import TireParams

#: modes of the lateral band model (u converges like n^-4, u'' like n^-2 times the load's decay)
DEFAULT_LATERAL_MODES = 200
#: friction defaults (as the simulator's segments)
DEFAULT_MU_S = 0.8
DEFAULT_MU_D = 0.55


@dataclass(frozen=True, slots=True)
class LateralPatch:
    """The solved combined-slip contact patch of one steady state.

    Attributes
    ----------
    x_m : (P,) patch points along the road, m, + forward (leading edge at ``+a``).
    qy_n_per_m : (P,) lateral line load of the road on the band, N/m, + to the left (ISO 8855).
    sliding : (P,) bool, True where the bristle slides.
    fy_n : lateral force of the road on the tire, N, + to the left.
    mz_nm : aligning moment, N m, + counter-clockwise seen from above.
    iterations : fixed-point iterations of the coupled patch.
    converged : the sliding set settled and the load changed less than the tolerance.
    qx_n_per_m : (P,) longitudinal line load of the road on the band, N/m, + forward
        (combined slip: one friction budget with ``qy``).
    qz_n_per_m : (P,) normal pressure, N/m (``sum(qz) dx = Fz``).
    phi0_rad : (P,) the patch points as angles from the patch centre (``x = -R phi``).
    dphi_rad : patch step, rad.
    phi_r_rad : patch half-angle, rad.
    fx_n, fz_n : the longitudinal force (+ traction) and normal load of the patch, N.
    slip_ratio : the longitudinal slip that gives ``fx_n`` under combined slip.
    slip_angle_rad : the slip angle solved for, rad (ISO 8855).
    residual_m : max change of ``u`` (m) over the patch in the last iteration.
    u_m : (P,) lateral band deflection at the patch points, m, + to the left.
    """

    x_m: np.ndarray
    qy_n_per_m: np.ndarray
    sliding: np.ndarray
    fy_n: float
    mz_nm: float
    iterations: int
    converged: bool
    qx_n_per_m: np.ndarray | None = None
    qz_n_per_m: np.ndarray | None = None
    phi0_rad: np.ndarray | None = None
    dphi_rad: float = float("nan")
    phi_r_rad: float = float("nan")
    fx_n: float = 0.0
    fz_n: float = 0.0
    slip_ratio: float = 0.0
    slip_angle_rad: float = 0.0
    residual_m: float = 0.0
    u_m: np.ndarray | None = None

    def contact_loads(self) -> ContactLoads:
        """The in-plane line loads of this patch for :mod:`itire.physics.frtm` (Eqs. 9, 11).

        Under combined slip the longitudinal stress is the one that shares the friction
        budget with ``qy``; feed this to the FRTM so the in-plane strain is consistent.
        """
        phi0 = self.phi0_rad
        tau = -self.qx_n_per_m  # stress on the ring, + in the direction of rotation
        c, s = np.cos(phi0), np.sin(phi0)
        q_w = self.qz_n_per_m / c + tau * s
        q_v = tau * c
        return ContactLoads(
            phi0=phi0,
            Qv=q_v * self.dphi_rad,
            Qw=q_w * self.dphi_rad,
            q_z=self.qz_n_per_m,
            tau=tau,
            sliding=self.sliding,
            fx_n=float(self.fx_n),
            fz_n=float(self.fz_n),
            phi_r=float(self.phi_r_rad),
            dphi=float(self.dphi_rad),
        )


# --------------------------------------------------------------------------- the band
def band_stiffness(tire: TireParams, n_modes: int = DEFAULT_LATERAL_MODES, *, speed_mps: float = 0.0):
    """Modal stiffness ``S_n`` (N/m^2) of the band for ``n = 0 .. n_modes``, shape (N+1,).

    ``S_n = EIy n^4/R^4 + (p0 b R + rhoA R^2 Omega^2) n^2/R^2 - rhoA Omega^2 n^2 + ky``; the two
    Omega terms cancel (module docstring).
    """
    return _band_stiffness(tire, int(n_modes), float(speed_mps) / tire.R).copy()


@lru_cache(maxsize=64)
def _band_stiffness(tire: TireParams, n_modes: int, omega: float) -> np.ndarray:
    if n_modes < 1:
        raise ModelError(f"lateral n_modes must be >= 1, got {n_modes}")
    n = np.arange(n_modes + 1, dtype=float)
    R = tire.R
    tension = tire.p0 * tire.b * R + tire.rhoA * R**2 * omega**2
    S = tire.EIy * n**4 / R**4 + tension * n**2 / R**2 - tire.rhoA * omega**2 * n**2 + tire.ky
    S.setflags(write=False)
    return S


def _norm(n_modes: int) -> np.ndarray:
    c = np.full(n_modes + 1, 1.0 / np.pi)
    c[0] = 1.0 / (2.0 * np.pi)
    return c


def deflection_fourier(
    tire: TireParams,
    phi0: np.ndarray,
    Qy: np.ndarray,
    n_modes: int = DEFAULT_LATERAL_MODES,
    *,
    speed_mps: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Fourier coefficients ``(a_n, b_n)`` of ``u(phi) = sum a_n cos(n phi) + b_n sin(n phi)``, m.

    Parameters
    ----------
    phi0 : (P,) angles of the lateral line loads, rad.
    Qy : (P,) lateral line loads ``q_y dphi`` (N/m; ``Fy = R sum(Qy)``), + to the left.
    """
    S = band_stiffness(tire, n_modes, speed_mps=speed_mps)
    n = np.arange(n_modes + 1, dtype=float)
    a = np.outer(n, np.asarray(phi0, float))
    g = _norm(n_modes) / S
    return g * (np.cos(a) @ Qy), g * (np.sin(a) @ Qy)


def deflection(tire, phi, phi0, Qy, n_modes: int = DEFAULT_LATERAL_MODES, *, speed_mps: float = 0.0):
    """Lateral deflection ``u`` (m, + left) at angles ``phi`` (M,) from line loads ``Qy`` at ``phi0``."""
    a, b = deflection_fourier(tire, phi0, Qy, n_modes, speed_mps=speed_mps)
    n = np.arange(len(a), dtype=float)
    x = np.outer(np.asarray(phi, float), n)
    return np.cos(x) @ a + np.sin(x) @ b


def influence_matrix(
    tire: TireParams, phi_at: np.ndarray, phi0: np.ndarray, n_modes: int = DEFAULT_LATERAL_MODES,
    *, speed_mps: float = 0.0,
) -> np.ndarray:  # fmt: skip
    """``G`` (M, P): ``u(phi_at) = G @ Qy`` for line loads ``Qy`` at ``phi0``, m per (N/m)."""
    S = band_stiffness(tire, n_modes, speed_mps=speed_mps)
    n = np.arange(n_modes + 1, dtype=float)
    g = _norm(n_modes) / S
    ca, sa = np.cos(np.outer(phi_at, n)), np.sin(np.outer(phi_at, n))
    c0, s0 = np.cos(np.outer(n, phi0)), np.sin(np.outer(n, phi0))
    return (ca * g) @ c0 + (sa * g) @ s0


# --------------------------------------------------------------------------- the patch
@lru_cache(maxsize=256)
def _patch_influence(tire: TireParams, phi_r: float, n_points: int, n_modes: int, speed_mps: float):
    """``G`` (P, P) over the patch midpoints and the leading-edge row ``g`` (P,), cached."""
    phi0 = -phi_r + (np.arange(n_points) + 0.5) * (2.0 * phi_r / n_points)
    at = np.concatenate([phi0, [-phi_r]])
    M = influence_matrix(tire, at, phi0, n_modes, speed_mps=speed_mps)
    M.setflags(write=False)
    return M[:-1], M[-1]


def _patch_solve(
    tire: TireParams,
    phi0: np.ndarray,
    dphi: float,
    qz: np.ndarray,
    tan_a: float,
    slip_ratio: float,
    k_x: float,
    mu_s: float,
    mu_d: float,
    G: np.ndarray,
    g_lead: np.ndarray,
    max_iter: int,
    tol_m: float,
):
    """The coupled patch at one slip ratio: (qx, qy, sliding, u, iterations, converged, residual)."""
    R = tire.R
    x = -R * phi0
    a = R * (-phi0[0] + 0.5 * dphi)  # leading edge
    kb = tire.kby
    # longitudinal adhesion stress of the road on the band (+ forward): contact.py's
    # tau_adh = (phi_f - phi) k_x eps on the ring, qx = -tau
    phi_f = phi0[0] - 0.5 * dphi  # leading edge, -phi_r
    qx_adh = -(phi_f - phi0) * k_x * slip_ratio
    base = (a - x) * tan_a  # rigid-carcass lateral bristle deflection (ISO sign: q = -kb * ...)
    H = G - g_lead[None, :]  # u(x) - u(a) per unit Qy
    P = len(phi0)
    qy = np.zeros(P)
    u_rel = np.zeros(P)
    sliding = np.zeros(P, dtype=bool)
    converged, it, resid = False, 0, float("inf")
    for it in range(1, max_iter + 1):
        qy_adh = -kb * (base + u_rel)
        mag = np.hypot(qx_adh, qy_adh)
        new_sliding = mag > mu_s * qz
        with np.errstate(invalid="ignore", divide="ignore"):
            dir_y = np.where(mag > 0, qy_adh / np.where(mag > 0, mag, 1.0), 0.0)
        qy_s = mu_d * qz * dir_y
        A = ~new_sliding
        qy_new = np.where(new_sliding, qy_s, 0.0)
        if A.any():
            # adhesion points: qy_A = -kb (base_A + H_AA Qy_A dphi... ) with Qy = qy dphi
            HA = H[np.ix_(A, A)] * dphi
            rhs = -kb * (base[A] + H[np.ix_(A, new_sliding)] @ (qy_s[new_sliding] * dphi))
            M = np.eye(int(A.sum())) + kb * HA
            qy_new[A] = np.linalg.solve(M, rhs)
        u_new = H @ (qy_new * dphi)
        resid = float(np.max(np.abs(u_new - u_rel))) if it > 1 else float("inf")
        settled = np.array_equal(new_sliding, sliding)
        qy, u_rel, sliding = qy_new, u_new, new_sliding
        if settled and resid <= tol_m:
            converged = True
            break
    qx = np.where(sliding, 0.0, qx_adh)
    mag = np.hypot(qx_adh, -kb * (base + u_rel))
    with np.errstate(invalid="ignore", divide="ignore"):
        dir_x = np.where(mag > 0, qx_adh / np.where(mag > 0, mag, 1.0), 0.0)
    qx = np.where(sliding, mu_d * qz * dir_x, qx_adh)
    return qx, qy, sliding, u_rel, it, converged, resid


def lateral_patch(
    tire: TireParams,
    fz_n: float,
    fx_n: float,
    slip_angle_rad: float,
    *,
    speed_mps: float = 0.0,
    contact: ContactParams | None = None,
    mu_s: float = DEFAULT_MU_S,
    mu_d: float = DEFAULT_MU_D,
    phi_r: float | None = None,
    n_modes: int = DEFAULT_LATERAL_MODES,
    max_iter: int = 100,
    tol_m: float = 1e-10,
    slip_xtol: float = 1e-14,
) -> LateralPatch:
    """Solve the combined-slip brush on the flexible band for one steady state.

    Bristles (lateral stiffness ``tire.kby``, longitudinal as :mod:`itire.physics.contact`)
    stick to the road from the leading edge; in adhesion the road's lateral load on the band is
    ``q_y = -kby [(a - x) tan(alpha) + u(x) - u(a)]`` (ISO sign), the bristle base following the
    band's own deflection ``u``, which depends on ``q_y`` through the band model. Where the
    total shear ``hypot(q_x, q_y)`` exceeds ``mu_s q_z`` the point slides with ``mu_d q_z``
    along the adhesion shear's direction: one friction budget for Fx and Fy. The slip ratio is
    solved so that the patch carries ``fx_n``.

    Parameters
    ----------
    tire : the tire (uses ``kby``, ``EIy``, ``ky``, ``p0``, ``b``, ``R``).
    fz_n : normal load, N (> 0).
    fx_n : longitudinal force, N (+ traction); ``|fx_n| < mu_d fz_n``.
    slip_angle_rad : ISO 8855 slip angle, rad (``|alpha| < 80 deg``); ``alpha > 0`` gives ``Fy < 0``.
    speed_mps : peripheral speed, m/s (cancels without lateral damping; module docstring).
    contact : the patch law and the longitudinal bristles (default :class:`ContactParams`).
    mu_s, mu_d : static and dynamic friction coefficients.
    phi_r : patch half-angle, rad (default: the patch law at ``fz_n``).
    n_modes : modes of the band model.
    max_iter, tol_m : the coupled patch's iteration limit and tolerance on ``u``, m.
    slip_xtol : absolute tolerance of the slip ratio solved for ``fx_n``.

    Returns
    -------
    LateralPatch
        ``fy_n = sum(q_y) dx``; ``mz_nm = sum(x q_y - u q_x) dx`` (about the patch centre).
    """
    params = contact or ContactParams()
    if not (fz_n > 0 and math.isfinite(fz_n)):
        raise ModelError(f"normal load must be > 0 N, got {plain(fz_n)}")
    if not (0 <= mu_d <= mu_s):
        raise ModelError(f"friction: need 0 <= mu_d <= mu_s, got mu_d={plain(mu_d)}, mu_s={plain(mu_s)}")
    if not (math.isfinite(slip_angle_rad) and abs(slip_angle_rad) < math.radians(80.0)):
        raise ModelError(f"slip angle must be finite and below 80 deg, got {plain(slip_angle_rad)} rad")
    if not (math.isfinite(fx_n) and abs(fx_n) < mu_d * fz_n):
        raise ModelError(f"|Fx| must be below mu_d Fz = {mu_d * fz_n:.6g} N, got {plain(fx_n)}")
    if phi_r is None:
        phi_r = patch_half_angle(fz_n, tire, params)
    phi0, dphi, qz_ring = normal_pressure(fz_n, phi_r, tire, params.patch_points)
    # normal_pressure's q is per unit arc length with R sum(q dphi) = Fz: the same q as N/m on x
    qz = qz_ring
    k_x = bristle_stiffness(tire, params)
    G, g_lead = _patch_influence(tire, float(phi_r), params.patch_points, int(n_modes), float(speed_mps))
    tan_a = math.tan(slip_angle_rad)
    dx = tire.R * dphi

    def solve(eps: float):
        return _patch_solve(tire, phi0, dphi, qz, tan_a, eps, k_x, mu_s, mu_d, G, g_lead, max_iter, tol_m)

    def fx_of(eps: float) -> float:
        return float(np.sum(solve(eps)[0]) * dx)

    eps = 0.0
    if fx_n != 0.0:
        from scipy.optimize import brentq

        # bracket from the full-adhesion slope Fx = 2 R k_x phi_r^2 eps (sliding needs more slip)
        lo, hi = 0.0, 1.25 * fx_n / (2.0 * tire.R * k_x * phi_r**2)
        while abs(fx_of(hi)) < abs(fx_n):
            lo, hi = hi, 2.0 * hi
            if abs(hi) > 1e3:
                raise ModelError(f"no slip ratio gives Fx = {fx_n:.6g} N at Fz = {fz_n:.6g} N")
        eps = float(brentq(lambda e: fx_of(e) - fx_n, lo, hi, xtol=slip_xtol, rtol=1e-12))
    qx, qy, sliding, u_rel, it, conv, resid = solve(eps)
    x = -tire.R * phi0
    u = G @ (qy * dphi)
    return LateralPatch(
        x_m=x,
        qy_n_per_m=qy,
        sliding=sliding,
        fy_n=float(np.sum(qy) * dx),
        mz_nm=float(np.sum(x * qy - u * qx) * dx),
        iterations=int(it),
        converged=bool(conv),
        qx_n_per_m=qx,
        qz_n_per_m=qz,
        phi0_rad=phi0,
        dphi_rad=float(dphi),
        phi_r_rad=float(phi_r),
        fx_n=float(np.sum(qx) * dx),
        fz_n=float(fz_n),
        slip_ratio=eps,
        slip_angle_rad=float(slip_angle_rad),
        residual_m=resid,
        u_m=u,
    )


# --------------------------------------------------------------------------- strain
def curvature_fourier(
    tire: TireParams, patch: LateralPatch, n_modes: int = DEFAULT_LATERAL_MODES, *, speed_mps: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Fourier coefficients of ``u''(phi)`` (m per rad^2): ``-n^2`` times those of ``u``."""
    a, b = deflection_fourier(
        tire, patch.phi0_rad, patch.qy_n_per_m * patch.dphi_rad, n_modes, speed_mps=speed_mps
    )
    n2 = np.arange(n_modes + 1, dtype=float) ** 2
    return -n2 * a, -n2 * b


def lateral_strain_ue(
    tire: TireParams,
    patch: LateralPatch,
    phi_rad: np.ndarray,
    lateral_offset_y_m: float,
    *,
    speed_mps: float = 0.0,
    n_modes: int = DEFAULT_LATERAL_MODES,
) -> np.ndarray:
    """Extra circumferential strain, microstrain (tension +), at a gauge whose lateral offset from the
    band centreline is lateral_offset_y_m (ISO y, + to the left), at angles phi_rad from the patch
    centre (the same angle convention as itire.physics.frtm.strain).

    ``eps = -z u''(phi) / R^2 * 1e6`` with ``z = lateral_offset_y_m``; shape of ``phi_rad`` (M,).
    Add it to the in-plane strain of the same gauge (``circ`` grid). The ``lat`` and ``diag``
    grids get nothing of their own from this model (``docs/lateral.md``).
    """
    a, b = curvature_fourier(tire, patch, n_modes, speed_mps=speed_mps)
    phi = np.asarray(phi_rad, float)
    n = np.arange(len(a), dtype=float)
    x = np.multiply.outer(phi, n)
    upp = np.cos(x) @ a + np.sin(x) @ b
    return -float(lateral_offset_y_m) * upp / tire.R**2 * 1e6


def lateral_strain_grid_ue(
    tire: TireParams,
    patch: LateralPatch,
    m: int,
    lateral_offset_y_m: float,
    *,
    speed_mps: float = 0.0,
    n_modes: int = DEFAULT_LATERAL_MODES,
) -> np.ndarray:
    """:func:`lateral_strain_ue` on the uniform grid ``phi_j = 2 pi j / m`` (one inverse FFT), (m,).

    Interpolate it like the in-plane grid (:func:`itire.physics.frtm.sample_periodic`).
    """
    from itire.physics import frtm

    a, b = curvature_fourier(tire, patch, n_modes, speed_mps=speed_mps)
    return -float(lateral_offset_y_m) / tire.R**2 * 1e6 * frtm.grid_from_fourier(a, b, m)


def cornering_stiffness_rigid(tire: TireParams, phi_r: float) -> float:
    """The brush's closed form on a rigid carcass: ``C_alpha = 2 kby a^2`` (N/rad), ``a = R phi_r``.

    Small ``alpha``: ``Fy = -C_alpha alpha`` (ISO sign). The flexible band lowers it.
    """
    return 2.0 * tire.kby * (tire.R * phi_r) ** 2
