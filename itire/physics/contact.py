"""Contact patch: the normal pressure, the brush model and the line loads (Eqs. 9-11).

Conventions (as :mod:`itire.physics.frtm`): ``phi`` is the space-fixed angle from the patch
centre in the direction of rotation; tread material enters the patch at the leading edge
``phi_f = -phi_r`` and leaves it at ``+phi_r``. ``tau`` is the tangential stress on the
ring (N/m, positive in the direction of rotation); traction (driving, slip ratio > 0)
means ``tau < 0``. The force itire reports is the road's force on the tire:
``Fx = -R sum(tau dphi)`` (> 0 traction) and ``Fz = R sum(q_z dphi)`` (> 0 load).

The patch is discretised into ``patch_points`` equal steps ``dphi = 2 phi_r / P`` with the
loads at the midpoints ``phi_0,i = -phi_r + (i + 1/2) dphi``.

* Normal pressure (Eq. 9/10 text): ``q_z = 3/4 Fz/(R phi_r^3) (phi_r^2 - phi^2)``, rescaled
  so that ``R sum(q_z dphi) = Fz`` exactly (the midpoint rule alone is 1 - 1/(2 P^2) low).
* Brush model (Eq. 10): ``tau_adh = (phi_f - phi) k_x eps_x``, negative for driving. A point
  adheres while ``|tau_adh| <= mu_s q_z``; elsewhere it slides with
  ``tau = -mu_d q_z sign(eps_x)``. ``k_x`` is in N/m per rad per unit slip; unless given it
  is set from the slip stiffness at the reference load: in full adhesion
  ``Fx = 2 R k_x phi_r^2 eps_x``, so ``k_x = C_slip / (2 R phi_r(fz_ref)^2)``.
* Line loads (Eqs. 9, 11): ``q_w = q_z / cos(phi) + tau sin(phi)``, ``q_v = tau cos(phi)``,
  ``Q = q dphi`` (N/m). The vertical resultant ``q_w cos - q_v sin`` is exactly ``q_z``.

Patch laws (``ContactParams.patch_law``):

``fixed``
    ``phi_r = phi_r_ref (Fz / fz_ref) ** exponent`` (default 0.15 rad sqrt(Fz / 500 N)).
``self-consistent``
    The ring conforms to a flat road at the patch centre and at its edges. The road is a
    line at distance ``d`` from the wheel centre, so a ring point at ``phi`` touches it when
    ``R - w(phi) = d / cos(phi)``. Eliminating ``d`` between the centre and the edges gives
    the condition solved here for ``phi_r`` (``w`` from :func:`itire.physics.frtm.displacements`
    under the normal pressure alone, ``tau = 0``, at ``Omega = 0``; the mean of ``w(+phi_r)``
    and ``w(-phi_r)``, which are equal for the symmetric pressure)::

        f(phi_r) = w(0) - w(phi_r) cos(phi_r) - R (1 - cos(phi_r)) = 0

    ``w`` is linear in Fz at fixed ``phi_r``, so ``f = Fz g(phi_r) - R (1 - cos phi_r)``;
    the root is found by :func:`scipy.optimize.brentq` on ``[sc_phi_min, sc_phi_max]`` and
    cached per (Fz, tire, params). ``sc_modes`` modes are used for ``w`` (``w`` converges
    like ``n^-4``). Below a minimum load no root exists in the bracket (the ring's own
    bending stiffness resists flattening): a :class:`~itire.errors.ModelError` says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np
from scipy.optimize import brentq

from itire.errors import ConfigError, ModelError
from itire.physics import frtm
from itire.schema import plain
from itire.tire import TireParams

PATCH_LAWS: tuple[str, ...] = ("fixed", "self-consistent")


@dataclass(frozen=True, slots=True)
class ContactParams:
    """Contact-patch and friction parameters the paper does not give (defaults: docs/physics.md 3).

    Attributes
    ----------
    patch_law : "fixed" or "self-consistent" (see the module docstring).
    phi_r_ref : patch half-angle at ``fz_ref`` for the fixed law, rad.
    fz_ref : reference load of the fixed law and of the slip stiffness, N.
    exponent : exponent of the fixed law.
    slip_stiffness_n : slip stiffness at ``fz_ref``, N per unit slip; sets ``k_x``.
    k_x : bristle stiffness, N/m per rad per unit slip (overrides ``slip_stiffness_n``).
    patch_points : number of midpoints on ``[-phi_r, phi_r]``.
    sc_modes : modes used for the ring displacement in the self-consistent law.
    sc_phi_min, sc_phi_max : bracket of the self-consistent root, rad.
    """

    patch_law: str = "fixed"
    phi_r_ref: float = 0.15
    fz_ref: float = 500.0
    exponent: float = 0.5
    slip_stiffness_n: float = 7500.0
    k_x: float | None = None
    patch_points: int = 100
    sc_modes: int = 400
    sc_phi_min: float = 0.01
    sc_phi_max: float = 1.2

    def __post_init__(self) -> None:
        if self.patch_law not in PATCH_LAWS:
            raise ConfigError(f"patch_law: expected one of {', '.join(PATCH_LAWS)}, got {self.patch_law!r}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "patch_law" or (f.name == "k_x" and value is None):
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ConfigError(f"{f.name}: expected a finite number, got {plain(value)}")
        for name in ("phi_r_ref", "fz_ref", "slip_stiffness_n", "sc_phi_min", "sc_phi_max"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name}: must be > 0, got {plain(getattr(self, name))}")
        if self.k_x is not None and self.k_x <= 0:
            raise ConfigError(f"k_x: must be > 0, got {plain(self.k_x)}")
        if self.phi_r_ref >= math.pi / 2:
            raise ConfigError(f"phi_r_ref: must be < pi/2 rad, got {plain(self.phi_r_ref)}")
        if not isinstance(self.patch_points, int) or self.patch_points < 2:
            raise ConfigError(f"patch_points: must be an integer >= 2, got {plain(self.patch_points)}")
        if not isinstance(self.sc_modes, int) or self.sc_modes < 2:
            raise ConfigError(f"sc_modes: must be an integer >= 2, got {plain(self.sc_modes)}")
        if not self.sc_phi_min < self.sc_phi_max < math.pi / 2:
            raise ConfigError(
                "sc_phi_min < sc_phi_max < pi/2 required, "
                f"got {plain(self.sc_phi_min)}, {plain(self.sc_phi_max)}"
            )


@dataclass(frozen=True, slots=True)
class ContactLoads:
    """The discretised contact loads of one steady state.

    Attributes
    ----------
    phi0 : (P,) load angles (patch midpoints), rad.
    Qv, Qw : (P,) tangential and radial line loads ``q dphi`` (Eq. 11), N/m.
    q_z : (P,) normal pressure, N/m (per unit angle divided by R: ``R sum(q_z dphi) = Fz``).
    tau : (P,) tangential stress, N/m, < 0 for traction.
    sliding : (P,) bool, True where the bristle slides.
    fx_n : applied longitudinal force ``-R sum(tau dphi)``, N (> 0 traction).
    fz_n : applied normal load, N.
    phi_r : patch half-angle, rad.
    dphi : patch step, rad.
    """

    phi0: np.ndarray
    Qv: np.ndarray
    Qw: np.ndarray
    q_z: np.ndarray
    tau: np.ndarray
    sliding: np.ndarray
    fx_n: float
    fz_n: float
    phi_r: float
    dphi: float

    @property
    def sliding_fraction(self) -> float:
        return float(np.mean(self.sliding))


def patch_points(phi_r: float, n_points: int) -> tuple[np.ndarray, float]:
    """Midpoints ``(P,)`` and step of ``[-phi_r, phi_r]`` divided into ``n_points`` steps."""
    dphi = 2.0 * phi_r / n_points
    return -phi_r + (np.arange(n_points) + 0.5) * dphi, dphi


def normal_pressure(fz_n: float, phi_r: float, tire: TireParams, n_points: int) -> tuple:
    """Parabolic ``q_z`` (N/m) at the midpoints, normalised so ``R sum(q_z dphi) = Fz``."""
    phi0, dphi = patch_points(phi_r, n_points)
    q = 0.75 * fz_n / (tire.R * phi_r**3) * (phi_r**2 - phi0**2)
    q *= fz_n / (tire.R * dphi * np.sum(q))
    return phi0, dphi, q


def patch_half_angle(fz_n: float, tire: TireParams, params: ContactParams) -> float:
    """Contact-patch half-angle ``phi_r`` (rad) for the normal load ``fz_n`` (N) by the patch law."""
    if not (fz_n > 0 and math.isfinite(fz_n)):
        raise ModelError(f"normal load must be > 0 N, got {plain(fz_n)}")
    if params.patch_law == "fixed":
        phi_r = params.phi_r_ref * (fz_n / params.fz_ref) ** params.exponent
        if phi_r >= math.pi / 2:
            raise ModelError(f"fixed patch law gives phi_r = {phi_r:.3f} rad >= pi/2 at Fz = {fz_n} N")
        return float(phi_r)
    return _self_consistent_phi_r(
        float(fz_n), tire, params.patch_points, params.sc_modes, params.sc_phi_min, params.sc_phi_max
    )


def self_consistent_residual(
    phi_r: float, fz_n: float, tire: TireParams, n_points: int = 100, n_modes: int = 400
) -> float:
    """``f(phi_r) = w(0) - w_edge cos(phi_r) - R (1 - cos phi_r)`` in m (module docstring).

    ``w_edge`` is the mean of ``w(+phi_r)`` and ``w(-phi_r)`` under the normal pressure alone.
    """
    table = _static_table(tire, n_modes)
    phi0, dphi, q = normal_pressure(fz_n, phi_r, tire, n_points)
    Qw = q / np.cos(phi0) * dphi  # Eqs. 9, 11 with tau = 0
    Qv = np.zeros_like(Qw)
    _, w = frtm.displacements(table, np.array([0.0, phi_r, -phi_r]), phi0, Qv, Qw)
    w_edge = 0.5 * (w[1] + w[2])
    return float(w[0] - w_edge * math.cos(phi_r) - tire.R * (1.0 - math.cos(phi_r)))


@lru_cache(maxsize=16)
def _static_table(tire: TireParams, n_modes: int) -> frtm.ModalTable:
    return frtm.modal_table(tire, 0.0, n_modes)


@lru_cache(maxsize=4096)
def _self_consistent_phi_r(
    fz_n: float, tire: TireParams, n_points: int, n_modes: int, lo: float, hi: float
) -> float:
    def f(p: float) -> float:
        return self_consistent_residual(p, fz_n, tire, n_points, n_modes)

    f_lo, f_hi = f(lo), f(hi)
    if not (f_lo > 0 > f_hi):
        raise ModelError(
            f"self-consistent patch law: no root in [{lo}, {hi}] rad at Fz = {fz_n} N "
            f"(f = {f_lo:.3g}, {f_hi:.3g} m); the load is outside the law's range"
        )
    return float(brentq(f, lo, hi, xtol=1e-10, rtol=1e-12))


def bristle_stiffness(tire: TireParams, params: ContactParams) -> float:
    """``k_x`` in N/m per rad per unit slip: given, or ``C_slip / (2 R phi_r(fz_ref)^2)``."""
    if params.k_x is not None:
        return float(params.k_x)
    phi_r = patch_half_angle(params.fz_ref, tire, params)
    return float(params.slip_stiffness_n / (2.0 * tire.R * phi_r**2))


def line_loads(
    fz_n: float,
    slip_ratio: float,
    mu_s: float,
    mu_d: float,
    phi_r: float | None,
    tire: TireParams,
    params: ContactParams,
) -> ContactLoads:
    """Line loads on the patch for one steady state (Eqs. 9-11 with the brush model Eq. 10).

    Parameters
    ----------
    fz_n : normal load, N (> 0).
    slip_ratio : longitudinal slip ``eps_x`` (> 0 driving).
    mu_s, mu_d : static and dynamic friction coefficients.
    phi_r : patch half-angle, rad; ``None`` takes :func:`patch_half_angle`.
    """
    if not (fz_n > 0 and math.isfinite(fz_n)):
        raise ModelError(f"normal load must be > 0 N, got {plain(fz_n)}")
    if not (0 <= mu_d <= mu_s):
        raise ModelError(f"friction: need 0 <= mu_d <= mu_s, got mu_d={plain(mu_d)}, mu_s={plain(mu_s)}")
    if phi_r is None:
        phi_r = patch_half_angle(fz_n, tire, params)
    if not 0 < phi_r < math.pi / 2:
        raise ModelError(f"patch half-angle must be in (0, pi/2), got {plain(phi_r)}")
    phi0, dphi, q_z = normal_pressure(fz_n, phi_r, tire, params.patch_points)
    k_x = bristle_stiffness(tire, params)
    phi_f = -phi_r  # leading edge
    tau_adh = (phi_f - phi0) * k_x * slip_ratio  # Eq. 10, adhesion
    sliding = np.abs(tau_adh) > mu_s * q_z
    tau = np.where(sliding, -mu_d * q_z * np.sign(slip_ratio), tau_adh)  # Eq. 10, sliding
    c, s = np.cos(phi0), np.sin(phi0)
    q_w = q_z / c + tau * s  # Eq. 9
    q_v = tau * c
    return ContactLoads(
        phi0=phi0,
        Qv=q_v * dphi,  # Eq. 11
        Qw=q_w * dphi,
        q_z=q_z,
        tau=tau,
        sliding=sliding,
        fx_n=float(-tire.R * dphi * np.sum(tau)),
        fz_n=float(fz_n),
        phi_r=float(phi_r),
        dphi=float(dphi),
    )
