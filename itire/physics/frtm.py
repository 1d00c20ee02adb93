"""The Flexible Ring Tire Model (FRTM) in steady state: the closed form of Eqs. 5-15.

Conventions (the derivation and its checks: ``docs/physics.md``):

* ``phi`` is the space-fixed angle from the contact-patch centre, increasing in the
  direction of rotation; a point of the ring enters the patch at ``-phi_r`` (the leading
  edge). A gauge mounted at wheel angle ``theta_m`` is at ``phi = theta_m + Omega t``.
* Line loads act at ``phi0_i``: ``Q_w,i`` radial (positive pushes the ring towards the
  wheel centre, i.e. in the direction of positive ``w``), ``Q_v,i`` tangential (positive
  in the direction of rotation). ``Q = q * dphi`` (Eq. 11), N/m.
* Eqs. 3-4 give the rim reaction ``(Fx*, Fz*)``; the force of the road on the tire that
  itire reports is ``Fx = -Fx*`` (traction > 0) and ``Fz = -Fz*`` (load > 0).
* Strain is dimensionless here (multiply by 1e6 for microstrain); ``y > 0`` places the
  gauge between the neutral axis and the wheel centre (inner liner), so the patch
  centre is in tension.

Strain models:

``bending``
    Eq. 14 applied exactly with the inextensibility Eq. 2 (``w = -dv/dtheta``):
    ``eps = (y/R^2) sum_i sum_n (n - n^3) [A_n1 Q_v,i sin(psi) - A_n2 Q_w,i cos(psi)]``,
    ``psi = n (phi0_i - phi + gamma_n)``. It has no n = 0 and no n = 1 content.
``paper``
    Eq. 15 as printed (weight ``1/n^3``, ``n >= 1``), with the overall sign flipped so
    that the strain maximum is at the contact centre as in the paper's figures. It has
    no physical basis but reproduces the paper's numerical tests.

Everything is vectorised: the loads are reduced to Fourier coefficients (one pass over
patch points x modes), and the strain is evaluated either at arbitrary angles or on a
uniform grid with one inverse real FFT (the fast path of the simulator).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from itire.errors import ModelError
from itire.tire import TireParams

StrainModel = Literal["bending", "paper"]
STRAIN_MODELS: tuple[str, ...] = ("bending", "paper")

DEFAULT_MODES = {"bending": 400, "paper": 100}


@dataclass(frozen=True, slots=True)
class ModalTable:
    """Modal parameters of the Appendix for one tire and one angular speed.

    Arrays are indexed by mode number ``n = 0 .. n_modes``.
    """

    n: np.ndarray  # (N+1,) mode numbers
    A1: np.ndarray  # A_n1, m^2/N (n = 0 uses the 1/(2 pi) Fourier normalisation)
    A2: np.ndarray  # A_n2 = n A_n1
    ngamma: np.ndarray  # n * gamma_n, rad (zero without damping)
    omega_rad_s: float
    tire: TireParams

    @property
    def n_modes(self) -> int:
        return int(self.n[-1])


def hoop_force(tire: TireParams, omega_rad_s: float) -> float:
    """Eq. 8: sigma0 * A = p0 b R + rho A R^2 Omega^2, N."""
    return tire.p0 * tire.b * tire.R + tire.rhoA * tire.R**2 * omega_rad_s**2


def modal_table(tire: TireParams, omega_rad_s: float, n_modes: int) -> ModalTable:
    """The Appendix's ``A_n1, A_n2, gamma_n`` for ``n = 0 .. n_modes``.

    ``k_n`` uses the hoop force ``sigma0 A / R^2`` (the printed ``sigma0 / R^2`` has the
    wrong units). With zero damping the Omega^2 terms cancel in ``M_n - G_n``.
    """
    if n_modes < 2:
        raise ModelError(f"n_modes must be >= 2, got {n_modes}")
    n = np.arange(n_modes + 1, dtype=float)
    R, rhoA, W = tire.R, tire.rhoA, float(omega_rad_s)
    s0A = hoop_force(tire, W)
    one_m_n2 = 1.0 - n**2
    k_n = (
        (tire.EI / R**4 * n**2 + s0A / R**2) * one_m_n2**2
        - tire.p0 * tire.b / R * one_m_n2
        + tire.kv
        + tire.kw * n**2
        - rhoA * (1.0 + n**2) * W**2
    )
    m_n = rhoA * (1.0 + n**2)
    M_n = k_n - (n * W) ** 2 * m_n
    G_n = (n * W) * (-4.0 * rhoA * n * W)
    C_n = (n * W) * (tire.cv + tire.cw * n**2)
    D = M_n - G_n
    mag = np.hypot(D, C_n)
    if np.any(mag <= 0) or not np.all(np.isfinite(mag)):
        raise ModelError("modal stiffness M_n - G_n vanishes: the ring is unstable for these parameters")
    norm = np.full_like(n, np.pi)
    norm[0] = 2.0 * np.pi  # Fourier normalisation of the constant term
    A1 = 1.0 / (norm * mag)
    A2 = n * A1
    ngamma = np.arctan2(C_n, D)  # n * gamma_n; pi where D < 0 keeps the sign without damping
    return ModalTable(n=n, A1=A1, A2=A2, ngamma=ngamma, omega_rad_s=W, tire=tire)


def strain_weight(n: np.ndarray, model: StrainModel) -> np.ndarray:
    """Per-mode weight: ``n - n^3`` (bending) or ``-1/n^3`` for n >= 1 (paper, sign-flipped)."""
    if model == "bending":
        return n - n**3
    if model == "paper":
        w = np.zeros_like(n)
        w[1:] = -1.0 / n[1:] ** 3
        return w
    raise ModelError(f"unknown strain model {model!r} (expected one of {', '.join(STRAIN_MODELS)})")


def _load_sums(table: ModalTable, phi0: np.ndarray, Qv: np.ndarray, Qw: np.ndarray):
    """S_v, C_v, S_w, C_w per mode: sums over patch points of Q sin/cos(n phi0 + n gamma)."""
    a = np.outer(table.n, phi0) + table.ngamma[:, None]  # (N+1, P)
    s, c = np.sin(a), np.cos(a)
    return s @ Qv, c @ Qv, s @ Qw, c @ Qw


def strain_fourier(
    table: ModalTable,
    phi0: np.ndarray,
    Qv: np.ndarray,
    Qw: np.ndarray,
    model: StrainModel = "bending",
    y: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Fourier coefficients ``(alpha_n, beta_n)`` of the strain:
    ``eps(phi) = sum_n alpha_n cos(n phi) + beta_n sin(n phi)`` (dimensionless strain).

    Parameters
    ----------
    phi0 : (P,) angles of the line loads, rad.
    Qv, Qw : (P,) tangential and radial line loads, N/m (Eq. 11).
    y : gauge offset from the neutral axis, m (default ``table.tire.y``).
    """
    tire = table.tire
    K = (tire.y if y is None else y) / tire.R**2
    Sv, Cv, Sw, Cw = _load_sums(table, np.asarray(phi0, float), np.asarray(Qv, float), np.asarray(Qw, float))
    wn = strain_weight(table.n, model) * K
    # sum_i Q_v sin(psi) = Sv cos(n phi) - Cv sin(n phi); sum_i Q_w cos(psi) = Cw cos + Sw sin
    alpha = wn * (table.A1 * Sv - table.A2 * Cw)
    beta = wn * (-table.A1 * Cv - table.A2 * Sw)
    return alpha, beta


def eval_fourier(alpha: np.ndarray, beta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Evaluate ``sum_n alpha_n cos(n phi) + beta_n sin(n phi)`` at arbitrary angles (M,)."""
    n = np.arange(len(alpha), dtype=float)
    a = np.outer(np.asarray(phi, float), n)
    return np.cos(a) @ alpha + np.sin(a) @ beta


def grid_from_fourier(alpha: np.ndarray, beta: np.ndarray, m: int) -> np.ndarray:
    """The same series on the uniform grid ``phi_j = 2 pi j / m`` by one inverse real FFT."""
    if len(alpha) > m // 2:
        raise ModelError(f"grid of {m} points too coarse for {len(alpha) - 1} modes")
    X = np.zeros(m // 2 + 1, dtype=complex)
    X[: len(alpha)] = (alpha - 1j * beta) * (m / 2.0)
    X[0] = alpha[0] * m
    return np.fft.irfft(X, m)


def sample_periodic(grid: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Linear interpolation of a periodic grid (``phi_j = 2 pi j / m``) at angles ``phi``."""
    m = len(grid)
    x = np.mod(np.asarray(phi, float), 2.0 * np.pi) * (m / (2.0 * np.pi))
    i0 = np.floor(x).astype(np.intp)
    f = x - i0
    i0 %= m
    i1 = (i0 + 1) % m
    return grid[i0] * (1.0 - f) + grid[i1] * f


def strain(
    table: ModalTable,
    phi: np.ndarray,
    phi0: np.ndarray,
    Qv: np.ndarray,
    Qw: np.ndarray,
    model: StrainModel = "bending",
    y: float | None = None,
) -> np.ndarray:
    """Eq. 14 (bending) or Eq. 15 (paper) strain at angles ``phi`` (exact modal sum)."""
    alpha, beta = strain_fourier(table, phi0, Qv, Qw, model, y)
    return eval_fourier(alpha, beta, phi)


def displacements(
    table: ModalTable, phi: np.ndarray, phi0: np.ndarray, Qv: np.ndarray, Qw: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eqs. 12-13: tangential ``v`` and radial ``w`` displacement (m) at angles ``phi``."""
    Sv, Cv, Sw, Cw = _load_sums(table, np.asarray(phi0, float), np.asarray(Qv, float), np.asarray(Qw, float))
    n = table.n
    # v = sum_n A1 sum Qv cos(psi) + A2 sum Qw sin(psi);  psi = a_i - n phi
    # sum Q cos(psi) = C cos(n phi) + S sin(n phi);  sum Q sin(psi) = S cos(n phi) - C sin(n phi)
    va = table.A1 * Cv + table.A2 * Sw
    vb = table.A1 * Sv - table.A2 * Cw
    # w = -dv/dphi
    wa = -n * vb
    wb = n * va
    return eval_fourier(va, vb, phi), eval_fourier(wa, wb, phi)


def rim_forces(tire: TireParams, theta: np.ndarray, v: np.ndarray, w: np.ndarray) -> tuple[float, float]:
    """Eqs. 3-4 by the trapezoid rule on a uniform periodic grid ``theta`` (one revolution).

    Returns the road's force on the tire ``(Fx, Fz)`` in N, i.e. ``(-Fx*, -Fz*)``:
    Fx > 0 traction, Fz > 0 load.
    """
    dtheta = 2.0 * np.pi / len(theta)
    fx_star = tire.R * dtheta * np.sum(tire.kw * w * np.sin(theta) + tire.kv * v * np.cos(theta))  # Eq. 3
    fz_star = -tire.R * dtheta * np.sum(tire.kw * w * np.cos(theta) - tire.kv * v * np.sin(theta))  # Eq. 4
    return -float(fx_star), -float(fz_star)
