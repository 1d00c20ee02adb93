"""The Strain-Based Forces Estimator (SBFE), Eqs. 16-22 of the paper.

Two variants act on one :class:`~itire.records.Revolution`:

``sbfe_paper``
    The literal recipe: the window between two consecutive maxima centred on the first
    (the segmenter's ``refine=False`` mode), ``theta = 0`` at the strain peak, uniform
    ``dtheta = 2 pi / N``, forward Euler for the strain integral (Eq. 19), no offset
    removal, sums over the ``N`` window samples (Eq. 21).
``sbfe``
    The same physics with the fixes of ``docs/physics.md`` section 4: the
    window mean removed (a DC offset would integrate into a ramp, 4.2), the trapezoid rule
    on the samples' own angles treated as one periodic revolution (forward Euler lags by
    half a sample, 4.1), and the angle reference or sub-sample peak timing from the
    segmenter (4.3).

Both reduce to ``pi R^3 (k_w + k_v) / y`` times the n = 1 Fourier coefficient of the strain
(``docs/physics.md`` section 1): on physically consistent bending strain that is ~0 and the SBFE is
blind (the documented limitation; :func:`n1_fraction` detects it). With the sign-flipped
printed model (``strain_model="paper"``) the literal Eq. 21 with ``theta`` the gauge's angle
from the patch centre gives ``Fz > 0`` and ``Fx > 0`` for traction directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from itire.records import FLAG_NO_N1, FLAG_SHORT, Estimate, Revolution
from itire.tire import TireParams

TWO_PI = 2.0 * math.pi
MIN_SAMPLES = 16
N1_MIN_FRACTION = 0.05  # below this share of n = 1 in the rms, the SBFE is blind


@dataclass(frozen=True, slots=True)
class SbfeResult:
    """Forces of one revolution (road on tire): ``fz_n > 0`` load, ``fx_n > 0`` traction; N, m/s."""

    fz_n: float
    fx_n: float
    speed_mps: float
    n1_fraction: float


def periodic_trapezoid_weights(theta: np.ndarray) -> np.ndarray:
    """Quadrature weights of the trapezoid rule over one full period of samples ``theta``.

    ``theta`` (n,) increasing and spanning less than 2 pi; the interval from the last
    sample to the first + 2 pi closes the period. Weights sum to 2 pi.
    """
    th = np.asarray(theta, float)
    ext = np.concatenate([[th[-1] - TWO_PI], th, [th[0] + TWO_PI]])
    return 0.5 * (ext[2:] - ext[:-2])


def n1_fraction(theta: np.ndarray, strain_ue: np.ndarray) -> float:
    """Share of the n = 1 harmonic in the (mean-removed) rms of one revolution, 0..1."""
    th = np.asarray(theta, float)
    return _n1(periodic_trapezoid_weights(th), np.asarray(strain_ue, float), np.cos(th), np.sin(th))


def _n1(wts: np.ndarray, e: np.ndarray, c: np.ndarray, s: np.ndarray) -> float:
    e = e - (wts @ e) / TWO_PI
    a1 = (wts * e) @ c / math.pi
    b1 = (wts * e) @ s / math.pi
    ms = (wts * e) @ e / TWO_PI
    if ms <= 0:
        return 0.0
    return float(math.hypot(a1, b1) / math.sqrt(2.0 * ms))


def sbfe_forces(
    theta: np.ndarray,
    strain_ue: np.ndarray,
    tire: TireParams,
    literal: bool = False,
) -> tuple[float, float]:
    """Eqs. 17-21 on one revolution.

    Parameters
    ----------
    theta : (n,) angle of each sample from the patch centre, rad, increasing, one revolution.
    strain_ue : (n,) circumferential strain, microstrain.
    tire : uses ``R, kw, kv, y``.
    literal : forward Euler with ``dtheta = 2 pi / n`` and no mean removal (the paper) or
        periodic trapezoid weights after removing the window mean (fixed).

    Returns
    -------
    (fx_n, fz_n) : road force on the tire, N (Fx > 0 traction, Fz > 0 load).
    """
    fx, fz, _ = _sbfe(np.asarray(theta, float), np.asarray(strain_ue, float), tire, literal, False)
    return fx, fz


def _sbfe(th: np.ndarray, strain_ue: np.ndarray, tire: TireParams, literal: bool, n1: bool):
    eps = strain_ue * 1e-6
    R, y = tire.R, tire.y
    s, c = np.sin(th), np.cos(th)
    if literal:
        n = len(eps)
        dth = TWO_PI / n
        zeta = np.empty(n)
        zeta[0] = 0.0
        np.cumsum(eps[:-1] * dth, out=zeta[1:])  # Eq. 19 (forward Euler)
        wts = np.full(n, dth)
    else:
        wts = periodic_trapezoid_weights(th)
        eps = eps - (wts @ eps) / TWO_PI  # window-mean removal (docs/physics.md 4.2)
        zeta = np.empty(len(eps))
        zeta[0] = 0.0
        np.cumsum(0.5 * (eps[1:] + eps[:-1]) * np.diff(th), out=zeta[1:])  # trapezoid
    w = -(R**2 / y) * eps  # Eq. 17/20
    v = (R**2 / y) * zeta  # Eq. 18/20
    fx = R * (wts @ (tire.kw * w * s + tire.kv * v * c))  # Eq. 21 (a)
    fz = -R * (wts @ (tire.kw * w * c - tire.kv * v * s))  # Eq. 21 (b)
    frac = _n1(wts if not literal else periodic_trapezoid_weights(th), strain_ue, c, s) if n1 else math.nan
    return float(fx), float(fz), frac


def estimate_revolution(rev: Revolution, tire: TireParams, literal: bool = False) -> Estimate:
    """SBFE estimate of one revolution (``method`` ``sbfe`` or ``sbfe-paper``).

    Sets ``FLAG_NO_N1`` when the n = 1 content is below ``N1_MIN_FRACTION`` of the rms
    (bending strain: the SBFE then returns |F| << applied) and ``FLAG_SHORT`` below
    ``MIN_SAMPLES`` samples.
    """
    method = "sbfe-paper" if literal else "sbfe"
    flags = rev.flags
    speed = TWO_PI * tire.R / rev.dt_turn_s  # Eq. 22
    if len(rev.strain_ue) < MIN_SAMPLES:
        nan = float("nan")
        return Estimate(
            rev.index, rev.channel, rev.t_start_s, rev.t_end_s, nan, nan, speed, method,
            flags=flags | FLAG_SHORT, wheel=rev.wheel, t_peak_s=rev.t_peak_s,
        )  # fmt: skip
    th, eps = np.asarray(rev.theta_rad, float), np.asarray(rev.strain_ue, float)
    fx, fz, frac = _sbfe(th, eps, tire, literal, True)
    if frac < N1_MIN_FRACTION:
        flags |= FLAG_NO_N1
    return Estimate(
        revolution=rev.index,
        channel=rev.channel,
        t_start_s=rev.t_start_s,
        t_end_s=rev.t_end_s,
        fz_n=fz,
        fx_n=fx,
        speed_mps=speed,
        method=method,
        flags=flags,
        wheel=rev.wheel,
        t_peak_s=rev.t_peak_s,
    )
