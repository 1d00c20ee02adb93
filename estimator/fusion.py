"""Fusion of the sensors of one wheel into one estimate per revolution (channel ``fused``).

Per revolution index: the valid sensor estimates (finite forces, none of
:data:`EXCLUDE_FLAGS`, and not ``poor_fit`` unless ``FusionParams.exclude_poor_fit`` is False: a
revolution the model does not explain is stored, not fused) are screened against their median
(median/MAD outlier rejection, with a floor so that two or three nearly identical sensors are
not declared outliers by a tiny MAD); the speed comes from the rosettes mounted with the
reference one when present (see :func:`_reference_speed`). Rejected sensors are returned with
``FLAG_OUTLIER`` set.

Weights. ``Fz`` and ``Fx`` are each averaged with inverse-variance weights ``1 / sd^2``
(the sensors' ``fz_sd_n``, ``fx_sd_n``) when every inlier has a finite, positive one; the
fused sd is then ``sqrt(1 / sum(1 / sd^2))`` (independent sensor errors), inflated by the
Birge ratio ``sqrt(chi2 / (n - 1))`` when the inliers scatter more than their stated sd
(``chi2 = sum((F_i - F) / sd_i)^2``; never deflated), so that a model error common to the
rosettes, which no single sd knows of, widens rather than hides. Without sensor sds the
forces, like the other averaged values (patch angle, contact length, residual, noise, misfit),
take weights ``1 / residual^2`` when every inlier has a fit residual (FRTM-fit), equal weights
otherwise, and the fused sd is NaN. Pressure and temperature are the inliers' mean.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from itire.layout import DEFAULT_LAYOUT, SensorLayout
from itire.records import (
    FLAG_GAP,
    FLAG_NOT_CONVERGED,
    FLAG_OUTLIER,
    FLAG_POOR_FIT,
    FLAG_SATURATED,
    FLAG_SHORT,
    Estimate,
)

EXCLUDE_FLAGS = FLAG_GAP | FLAG_SATURATED | FLAG_SHORT | FLAG_NOT_CONVERGED
FUSED = "fused"


@dataclass(frozen=True, slots=True)
class FusionParams:
    """Outlier screen: reject when ``|F - median| > max(k * 1.4826 MAD, rel * |median Fz|, abs_n)``.

    Attributes
    ----------
    k : MAD multiplier.
    rel : relative floor (fraction of the median Fz), applied to Fz and Fx.
    abs_n : absolute floor, N.
    exclude_poor_fit : leave ``poor_fit`` sensor estimates out (default); False fuses them.
    """

    k: float = 4.0
    rel: float = 0.05
    abs_n: float = 10.0
    exclude_poor_fit: bool = True

    def exclude_flags(self) -> int:
        """The flags that keep a sensor estimate out of the fusion."""
        return EXCLUDE_FLAGS | (FLAG_POOR_FIT if self.exclude_poor_fit else 0)


def fuse_revolution(
    estimates: Sequence[Estimate],
    params: FusionParams | None = None,
    layout: SensorLayout = DEFAULT_LAYOUT,
) -> tuple[Estimate | None, list[Estimate]]:
    """Fuse the sensor estimates of one revolution.

    Parameters
    ----------
    estimates : estimates of one wheel and one revolution index, one per channel.

    Returns
    -------
    (fused, sensors) : the ``fused`` estimate (None without any input) and the sensor
    estimates, outliers flagged ``FLAG_OUTLIER``.
    """
    p = params or FusionParams()
    ests = list(estimates)
    if not ests:
        return None, []
    excluded = p.exclude_flags()
    valid = [
        i
        for i, e in enumerate(ests)
        if math.isfinite(e.fz_n) and math.isfinite(e.fx_n) and not (e.flags & excluded)
    ]
    flags_union = 0
    for e in ests:
        flags_union |= e.flags
    base = ests[valid[0]] if valid else ests[0]
    t_ref = [_reference_time(e, layout) for e in ests]
    if not valid:
        nan = float("nan")
        fused = Estimate(
            base.revolution, FUSED, min(e.t_start_s for e in ests), max(e.t_end_s for e in ests),
            nan, nan, nan, base.method, flags=flags_union, wheel=base.wheel,
            t_peak_s=float(np.nanmedian(t_ref)),
        )  # fmt: skip
        return fused, ests
    # a handful of numbers: plain floats (numpy's per-call overhead was most of fusion's cost), the
    # same operations in numpy's order (its sums of fewer than 8 terms run left to right: _sum)
    fz = [ests[i].fz_n for i in valid]
    fx = [ests[i].fx_n for i in valid]
    inl = [True] * len(valid)
    if len(valid) >= 3:
        for v in (fz, fx):
            med = _median(v)
            mad = 1.4826 * _median([abs(x - med) for x in v])
            lim = max(p.k * mad, p.rel * abs(_median(fz)), p.abs_n)
            inl = [ok and abs(x - med) <= lim for ok, x in zip(inl, v, strict=True)]
    out = list(ests)
    for j, i in enumerate(valid):
        if not inl[j]:
            out[i] = replace(ests[i], flags=ests[i].flags | FLAG_OUTLIER)
    sel = [valid[j] for j in range(len(valid)) if inl[j]]
    res = [ests[i].residual_ue for i in sel]
    if all(math.isfinite(r) and r > 0 for r in res):
        w = [1.0 / (r * r) for r in res]
    else:
        w = [1.0] * len(sel)
    total = _sum(w)
    w = [x / total for x in w]

    def avg(attr: str, weights: list[float] = w) -> float:
        return _weighted_mean(weights, [getattr(ests[i], attr) for i in sel])

    fz_n, fz_sd = _inverse_variance([ests[i].fz_n for i in sel], [ests[i].fz_sd_n for i in sel])
    fx_n, fx_sd = _inverse_variance([ests[i].fx_n for i in sel], [ests[i].fx_sd_n for i in sel])
    if not math.isfinite(fz_sd):
        fz_n = avg("fz_n")
    if not math.isfinite(fx_sd):
        fx_n = avg("fx_n")
    flags = 0
    for i in sel:
        flags |= ests[i].flags
    equal = [1.0] * len(sel)
    fused = Estimate(
        revolution=base.revolution,
        channel=FUSED,
        t_start_s=min(e.t_start_s for e in ests),
        t_end_s=max(e.t_end_s for e in ests),
        fz_n=fz_n,
        fx_n=fx_n,
        speed_mps=_reference_speed(ests, sel, w, layout),
        method=base.method,
        patch_half_angle_rad=avg("patch_half_angle_rad"),
        contact_length_m=avg("contact_length_m"),
        residual_ue=avg("residual_ue"),
        flags=flags,
        wheel=base.wheel,
        t_peak_s=_median([t_ref[i] for i in sel]),
        fz_sd_n=fz_sd,
        fx_sd_n=fx_sd,
        noise_ue=avg("noise_ue"),
        misfit=avg("misfit"),
        pressure_pa=avg("pressure_pa", equal),
        temperature_c=avg("temperature_c", equal),
    )
    return fused, out


def _inverse_variance(values: Sequence[float], sds: Sequence[float]) -> tuple[float, float]:
    """Inverse-variance mean and its 1-sigma (Birge-inflated, see the module docstring).

    ``(nan, nan)`` unless every sd is finite and > 0."""
    v = [float(x) for x in values]
    sd = [float(x) for x in sds]
    if len(v) == 0 or not all(math.isfinite(x) and x > 0 for x in sd):
        return float("nan"), float("nan")
    wi = [1.0 / (x * x) for x in sd]
    sw = _sum(wi)
    mean = _sum([a * b for a, b in zip(wi, v, strict=True)]) / sw
    s = math.sqrt(1.0 / sw)
    if len(v) >= 2:
        chi2 = _sum([a * ((b - mean) * (b - mean)) for a, b in zip(wi, v, strict=True)])
        s *= max(1.0, math.sqrt(chi2 / (len(v) - 1)))
    return mean, s


def _sum(xs: Sequence[float]) -> float:
    """``float(np.sum(xs))``: left to right below 8 terms (numpy's pairwise sum starts at 8)."""
    if len(xs) >= 8:
        return float(np.sum(np.asarray(xs, float)))
    r = 0.0
    for x in xs:
        r += x
    return r


def _median(xs: Sequence[float]) -> float:
    """``float(np.median(xs))`` of a short list (NaN if it is empty or any is NaN, as numpy's)."""
    if not xs or any(x != x for x in xs):
        return float("nan")
    return float(statistics.median(xs))


def _weighted_mean(weights: Sequence[float], values: Sequence[float]) -> float:
    """Weighted mean over the finite ``values`` (NaN if none is)."""
    pairs = [(wi, float(x)) for wi, x in zip(weights, values, strict=True) if math.isfinite(x)]
    if not pairs:
        return float("nan")
    return _sum([wi * x for wi, x in pairs]) / _sum([wi for wi, _ in pairs])


def _reference_speed(ests: Sequence[Estimate], sel: list[int], w: list[float], layout: SensorLayout) -> float:
    """Speed of the reference turn: from the inliers mounted with the reference rosette (mount
    angle 0) when there are any; rosettes elsewhere see a turn shifted in time, which differs
    under acceleration."""
    ref = [j for j, i in enumerate(sel) if abs(_mount(ests[i].channel, layout)) < 1e-9]
    use = ref or list(range(len(sel)))
    return _weighted_mean([w[j] for j in use], [ests[sel[j]].speed_mps for j in use])


def _mount(channel: str, layout: SensorLayout) -> float:
    try:
        return layout.mount_angle(channel)
    except KeyError:
        return 0.0


def _reference_time(e: Estimate, layout: SensorLayout) -> float:
    """Reference-equivalent patch time: when r1 passes the patch centre in this turn."""
    a = _mount(e.channel, layout)
    dt = e.t_end_s - e.t_start_s
    return e.t_peak_s + a / (2 * math.pi) * dt


def fuse_estimates(
    estimates: Sequence[Estimate],
    params: FusionParams | None = None,
    layout: SensorLayout = DEFAULT_LAYOUT,
) -> list[Estimate]:
    """Fuse a whole list (several wheels/revolutions): sensors (outliers flagged) + ``fused`` rows."""
    groups: dict[tuple[str, int], list[Estimate]] = {}
    for e in estimates:
        if e.channel != FUSED:
            groups.setdefault((e.wheel, e.revolution), []).append(e)
    out: list[Estimate] = []
    for key in sorted(groups):
        fused, sensors = fuse_revolution(groups[key], params, layout)
        out.extend(sensors)
        if fused is not None:
            out.append(fused)
    return out
