"""Record in, per-revolution estimates out: what ``itire estimate``, ``itire paper``, the DAQ
replay and the live service call.

:func:`estimate_record` checks the record (:func:`check_record`: flat, saturated, too short),
segments the channels (:mod:`itire.estimator.segmentation`), estimates every revolution of every
channel (``frtm-fit``, ``sbfe`` or ``sbfe-paper``), fuses the channels into ``fused`` rows
(:mod:`itire.estimator.fusion`, when there are two or more channels) and optionally smooths
each channel's series (:mod:`itire.estimator.smoothing`). No python-can import here.

Method and segmentation
    ``sbfe-paper`` is the literal recipe: timing segmentation with integer maxima, whatever
    the record carries. ``sbfe`` and ``frtm-fit`` use the angle reference when the record has
    ``angle_rad`` (``segmentation="auto"``) and sub-sample peak timing otherwise.

Lateral (``docs/lateral.md``)
    With ``frtm-fit`` and a layout holding a rosette pair in one cross-section at different
    lateral offsets (the default r1/r2), :func:`itire.estimator.lateral_fit.lateral_pass` first
    fits the pair's lateral loads and removes the fitted lateral bending from every offset
    gauge's ``circ`` channel; the in-plane fits then run on the decoupled record. The pair's
    ``fy_n, fy_sd_n, mz_nm, mz_sd_nm, slip_angle_rad, slip_angle_sd_rad`` go on both of its rows
    and, fused by inverse variance over the pairs, on the ``fused`` row; other rows keep NaN.
    A poor lateral fit (misfit test) leaves the pair's lateral fields NaN for that revolution and
    is not subtracted (one broken gauge must not spoil its partner's in-plane fit). ``side``
    (``left``/``right``) mirrors the layout's outboard offsets into ISO y.

Progress
    Inside ``with revolution_progress(sink):`` every :func:`run_record` (also through
    :func:`estimate_record` and the calibration) calls ``sink.planned(n)`` once it has
    segmented ``n`` revolutions (all channels) and ``sink.done(k)`` as they are estimated: how
    the CLI draws a progress bar without a parameter threaded through every caller.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from itire.errors import DataError, EstimationError, InputError
from itire.estimator import lateral_fit, sbfe
from itire.estimator.frtm_fit import FitResult, FrtmFitter
from itire.estimator.fusion import FUSED, FusionParams, fuse_estimates
from itire.estimator.segmentation import SegmenterParams, segment_record
from itire.estimator.smoothing import SmootherParams, smooth_series_sd
from itire.layout import DEFAULT_LAYOUT, SensorLayout
from itire.records import FLAG_NO_N1, FLAG_SMOOTHED, Estimate, Revolution, StrainRecord
from itire.tire import TireParams

log = logging.getLogger(__name__)

METHODS: tuple[str, ...] = ("frtm-fit", "sbfe", "sbfe-paper")
SMOOTHING: tuple[str, ...] = ("none", "kalman", "rts")
FLAT_PTP_UE = 0.5  # a channel whose peak-to-peak is below this carries no signal
SATURATION_RUN = 20  # consecutive identical samples at a channel's extreme = a stuck channel ...
SATURATION_FRACTION = 0.01  # ... when also >= this fraction of the record (rejected); a single
# sample at the ADC rail only flags its revolution ``saturated`` (:func:`saturation_mask`)


class RevolutionProgress(Protocol):
    """Where :func:`run_record` reports its work (see the module docstring)."""

    def planned(self, n: int) -> None: ...

    def done(self, n: int = 1) -> None: ...


_PROGRESS: ContextVar[RevolutionProgress | None] = ContextVar("itire_revolution_progress", default=None)


@contextmanager
def revolution_progress(sink: RevolutionProgress | None) -> Iterator[None]:
    """Report the revolutions estimated in this context (this thread or task) to ``sink``."""
    token = _PROGRESS.set(sink)
    try:
        yield
    finally:
        _PROGRESS.reset(token)


@dataclass(frozen=True, slots=True)
class RecordEstimation:
    """Everything one run of the pipeline produced.

    Attributes
    ----------
    estimates : rows (sensor channels and ``fused``), ordered by revolution then channel.
    revolutions : ``{channel: [Revolution, ...]}`` as segmented.
    fits : ``{(channel, revolution): FitResult}`` (FRTM-fit only).
    """

    estimates: list[Estimate]
    revolutions: dict[str, list[Revolution]] = field(default_factory=dict)
    fits: dict[tuple[str, int], FitResult] = field(default_factory=dict)


def default_channels(record: StrainRecord) -> list[str]:
    """All ``*.circ`` channels (the circumferential grids), else all channels."""
    circ = [c for c in record.channels if c.endswith(".circ")]
    return circ or list(record.channels)


def check_record(record: StrainRecord, channels: Sequence[str], layout: SensorLayout | None = None) -> None:
    """Reject channels that cannot be estimated: flat, saturated (stuck at a rail), or of a
    rosette that ``layout`` does not have (its mount angle would be unknown).

    Raises :class:`~itire.errors.DataError` naming the record's source and the channel.
    """
    src = record.source or "<record>"
    if len(record.time_s) < 16:
        raise DataError(f"{src}: only {len(record.time_s)} samples: too short for two revolutions")
    for name in channels:
        if name not in record.channels:
            raise InputError(f"{src}: no channel {name!r} (channels: {', '.join(record.channels)})")
        rosette = name.split(".", 1)[0]
        if layout is not None and all(r.name != rosette for r in layout.rosettes):
            known = ", ".join(r.name for r in layout.rosettes)
            raise DataError(
                f"{src}: column {name!r}: rosette {rosette!r} is not in the sensor layout ({known}): "
                "its mount angle is unknown (rename the column or configure the rosette)"
            )
        x = record.channel(name)
        if not np.all(np.isfinite(x)):
            k = int(np.flatnonzero(~np.isfinite(x))[0])
            raise DataError(f"{src}: column {name!r}, row {k + 1}: not a finite number")
        ptp = float(np.ptp(x))
        if ptp < FLAT_PTP_UE:
            raise DataError(
                f"{src}: column {name!r}: flat channel (peak-to-peak {ptp:.3g} ue): no strain signal"
            )
        min_run = max(SATURATION_RUN, int(SATURATION_FRACTION * len(x)))
        for label, rail in (("upper", float(x.max())), ("lower", float(x.min()))):
            run = _longest_run(x == rail)
            if run >= min_run:
                raise DataError(
                    f"{src}: column {name!r}: saturated: {run} consecutive samples stuck at the "
                    f"{label} value {rail:g} ue"
                )
    if record.angle_rad is not None:
        turns = float(np.ptp(np.unwrap(record.angle_rad))) / (2 * math.pi)
        if turns < 2.0 - 1e-6:
            raise DataError(f"{src}: too short for two revolutions: the angle covers {turns:.2f} revolutions")


def saturation_mask(
    record: StrainRecord, rails_ue: tuple[float, float, float] | None, channels: Sequence[str] | None = None
) -> np.ndarray | None:
    """(N, C) bool: samples at the ADC rails, or None without ``rails_ue``.

    A strain CSV carries microstrain, not counts: ``rails_ue = (lower, upper, lsb)`` are the
    strains the extreme counts convert to and one count's strain (the DAQ's bridge, e.g.
    ``itire.daq.bridge.rails_ue``); a sample within half a count of a rail is at the rail.
    Channels not in ``channels`` stay False.
    """
    if rails_ue is None:
        return None
    lo, hi, lsb = float(rails_ue[0]), float(rails_ue[1]), abs(float(rails_ue[2]))
    lo, hi = min(lo, hi), max(lo, hi)
    tol = 0.5 * lsb
    x = record.strain_ue
    mask = (x >= hi - tol) | (x <= lo + tol)
    if channels is not None:
        keep = np.array([c in set(channels) for c in record.channels])
        mask &= keep[None, :]
    return mask


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    m = np.concatenate([[0], mask.astype(np.int8), [0]])
    d = np.diff(m)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return int((ends - starts).max())


def run_record(
    record: StrainRecord,
    tire: TireParams,
    method: str = "frtm-fit",
    channels: Sequence[str] | None = None,
    smooth: str = "none",
    layout: SensorLayout = DEFAULT_LAYOUT,
    strain_model: str = "bending",
    segmentation: str = "auto",
    wheel: str = "w1",
    fusion: FusionParams | None = None,
    smoother: SmootherParams | None = None,
    n_modes: int | None = None,
    rails_ue: tuple[float, float, float] | None = None,
    side: str = "left",
) -> RecordEstimation:
    """The pipeline with its intermediate products (see :func:`estimate_record`)."""
    if method not in METHODS:
        raise InputError(f"unknown method {method!r} (expected one of {', '.join(METHODS)})")
    if smooth not in SMOOTHING:
        raise InputError(f"unknown smoothing {smooth!r} (expected one of {', '.join(SMOOTHING)})")
    chans = list(channels) if channels else default_channels(record)
    check_record(record, chans, layout)
    src = record.source or "<record>"
    if method == "sbfe-paper":
        params = SegmenterParams(mode="timing", refine=False, radius_m=tire.R)
    else:
        params = SegmenterParams(mode=segmentation, radius_m=tire.R)
    sat = saturation_mask(record, rails_ue, chans)
    lateral = None
    pairs = lateral_fit.cross_section_pairs(layout, chans, side) if method == "frtm-fit" else []
    if pairs:
        lateral = lateral_fit.lateral_pass(
            record, tire, pairs, layout, params, wheel, strain_model, n_modes, sat, side
        )
        record = lateral.record
    revs = segment_record(record, chans, layout, params, wheel, saturated=sat)
    for name in chans:
        if not revs[name]:
            dur = float(record.time_s[-1] - record.time_s[0])
            raise EstimationError(
                f"{src}: column {name!r}: no complete revolution found in {dur:.3g} s "
                "(too short for two revolutions, or no periodic strain peak)"
            )
    estimates: list[Estimate] = []
    fits: dict[tuple[str, int], FitResult] = {}
    progress = _PROGRESS.get()
    if progress is not None:
        progress.planned(sum(len(revs[name]) for name in chans))
    if method == "frtm-fit":
        fitter = FrtmFitter(tire, strain_model, n_modes)
        for name in chans:
            for rev in revs[name]:
                est = fitter.estimate(rev)
                estimates.append(est)
                if fitter.last_fit is not None and math.isfinite(est.fz_n):
                    fits[(name, rev.index)] = fitter.last_fit
                if progress is not None:
                    progress.done(1)
    else:
        literal = method == "sbfe-paper"
        for name in chans:
            ests = [sbfe.estimate_revolution(rev, tire, literal) for rev in revs[name]]
            if progress is not None:
                progress.done(len(ests))
            blind = sum(1 for e in ests if e.flags & FLAG_NO_N1)
            if blind > len(ests) / 2:
                log.warning(
                    "%s: %s: the strain has negligible n = 1 content (bending strain?): the SBFE is blind "
                    "to it and returns |F| << applied; use --method frtm-fit",
                    src,
                    name,
                )
            estimates.extend(ests)
    # every estimate records the inflation pressure it used (the tire's p0)
    estimates = [e if math.isfinite(e.pressure_pa) else replace(e, pressure_pa=tire.p0) for e in estimates]
    if lateral is not None:
        estimates = _attach_lateral(estimates, lateral)
    if len(chans) >= 2:
        estimates = fuse_estimates(estimates, fusion, layout)
    if lateral is not None:
        estimates = _fuse_lateral(estimates)
    if smooth != "none":
        estimates = smooth_estimates(estimates, smooth, smoother)
    _check_speeds(estimates, src)
    order = {c: i for i, c in enumerate([*chans, FUSED])}
    estimates.sort(key=lambda e: (e.wheel, e.revolution, order.get(e.channel, len(order))))
    return RecordEstimation(estimates, revs, fits)


def _attach_lateral(estimates: list[Estimate], lateral: lateral_fit.LateralPass) -> list[Estimate]:
    """The pair's lateral estimate on both of its rows (matched by the patch passage time)."""
    by_channel: dict[str, list[lateral_fit.PairRevolution]] = {}
    for pr in lateral.revolutions:
        for ch in pr.pair.channels:
            by_channel.setdefault(ch, []).append(pr)
    peaks = {ch: np.array([p.t_peak_s for p in prs]) for ch, prs in by_channel.items()}
    out = []
    for e in estimates:
        prs = by_channel.get(e.channel)
        if not prs or not math.isfinite(e.t_peak_s):
            out.append(e)
            continue
        k = int(np.argmin(np.abs(peaks[e.channel] - e.t_peak_s)))
        pr = prs[k]
        half = 0.5 * (e.t_end_s - e.t_start_s)
        if pr.fit is None or pr.fit.poor_fit or abs(pr.t_peak_s - e.t_peak_s) > half:
            out.append(e)  # a poor lateral fit: no lateral fields, the row's in-plane fit of raw strain
            continue
        fields = lateral_fit.lateral_fields(pr.fit, pr.slip_angle_rad, pr.slip_angle_sd_rad)
        out.append(replace(e, **fields))
    return out


def _fuse_lateral(estimates: list[Estimate]) -> list[Estimate]:
    """``fused`` rows get :func:`itire.estimator.lateral_fit.fuse_lateral_rows` of their revolution."""
    groups: dict[tuple[str, int], list[Estimate]] = {}
    for e in estimates:
        if e.channel != FUSED:
            groups.setdefault((e.wheel, e.revolution), []).append(e)
    out = []
    for e in estimates:
        fields = (
            lateral_fit.fuse_lateral_rows(groups.get((e.wheel, e.revolution), ()))
            if e.channel == FUSED
            else None
        )
        out.append(replace(e, **fields) if fields else e)
    return out


#: fastest plausible peripheral speed, m/s (540 km/h): beyond it the time base is wrong
MAX_SPEED_MPS = 150.0


def _check_speeds(estimates: Sequence[Estimate], src: str) -> None:
    speeds = [e.speed_mps for e in estimates if math.isfinite(e.speed_mps)]
    if speeds and float(np.median(speeds)) > MAX_SPEED_MPS:
        raise DataError(
            f"{src}: column 'time_s': implausible speed {float(np.median(speeds)):.4g} m/s (median; "
            f"more than {MAX_SPEED_MPS:g} m/s): time_s must be in seconds"
        )


def smooth_estimates(
    estimates: Sequence[Estimate], method: str = "rts", params: SmootherParams | None = None
) -> list[Estimate]:
    """Smooth each (wheel, channel) series of estimates; sets ``FLAG_SMOOTHED``.

    Each revolution's ``fz_sd_n``/``fx_sd_n`` (when finite) is its measurement noise; the
    smoothed rows carry the smoother's posterior 1-sigma in ``fz_sd_n``/``fx_sd_n``. Default
    parameters: the fallback measurement noise from each series, ``q = 0.2 r`` (see
    :func:`itire.estimator.smoothing.smooth_series_sd`).
    """
    p = params or SmootherParams()
    groups: dict[tuple[str, str], list[Estimate]] = {}
    for e in estimates:
        groups.setdefault((e.wheel, e.channel), []).append(e)
    out: list[Estimate] = []
    for series in groups.values():
        series = sorted(series, key=lambda e: e.revolution)
        col = {a: np.array([getattr(e, a) for e in series]) for a in ("fz_n", "fx_n", "fz_sd_n", "fx_sd_n")}
        sm = smooth_series_sd(col["fz_n"], col["fx_n"], p, method, col["fz_sd_n"], col["fx_sd_n"])
        series = _smooth_lateral(series, method)
        out.extend(
            replace(
                e,
                fz_n=float(a),
                fx_n=float(b),
                fz_sd_n=float(sa),
                fx_sd_n=float(sb),
                flags=e.flags | FLAG_SMOOTHED,
            )  # fmt: skip
            for e, a, b, sa, sb in zip(series, sm.fz_n, sm.fx_n, sm.fz_sd_n, sm.fx_sd_n, strict=True)
        )
    return out


def _smooth_lateral(series: list[Estimate], method: str) -> list[Estimate]:
    """Fy and Mz of one series through the same smoother (its own fallback noise per series)."""
    fy = np.array([e.fy_n for e in series])
    if not np.isfinite(fy).any():
        return series
    mz = np.array([e.mz_nm for e in series])
    sfy = np.array([e.fy_sd_n for e in series])
    smz = np.array([e.mz_sd_nm for e in series])
    sm = smooth_series_sd(fy, mz, SmootherParams(r_fz_n=None, r_fx_n=None), method, sfy, smz)
    return [
        replace(e, fy_n=float(a), mz_nm=float(b), fy_sd_n=float(sa), mz_sd_nm=float(sb))
        for e, a, b, sa, sb in zip(series, sm.fz_n, sm.fx_n, sm.fz_sd_n, sm.fx_sd_n, strict=True)
    ]


def estimate_record(
    record: StrainRecord,
    tire: TireParams,
    method: str = "frtm-fit",
    channels: Sequence[str] | None = None,
    smooth: str = "none",
    layout: SensorLayout = DEFAULT_LAYOUT,
    strain_model: str = "bending",
    segmentation: str = "auto",
    wheel: str = "w1",
    fusion: FusionParams | None = None,
    smoother: SmootherParams | None = None,
    n_modes: int | None = None,
    rails_ue: tuple[float, float, float] | None = None,
    side: str = "left",
) -> list[Estimate]:
    """Per-revolution estimates of a strain record.

    Parameters
    ----------
    record : time series (``angle_rad`` optional).
    tire : tire parameters (``R, kw, kv, y`` for the SBFE; the whole ring for FRTM-fit).
    method : ``frtm-fit`` (default), ``sbfe`` or ``sbfe-paper``.
    channels : channels to estimate (default: all ``*.circ``).
    smooth : ``none``, ``kalman`` (causal) or ``rts`` (offline smoother).
    layout : mounting angles of the rosettes.
    strain_model : FRTM-fit's strain model, ``bending`` (default) or ``paper``.
    segmentation : ``auto`` | ``angle`` | ``timing`` (``sbfe-paper`` always uses timing).
    rails_ue : ``(lower, upper, lsb)`` microstrain of the ADC rails: a revolution holding
        any sample at a rail is flagged ``saturated`` (:func:`saturation_mask`).
    side : ``left`` or ``right``: the wheel's side, mirroring the rosettes' outboard lateral
        offsets into ISO y (the sign of Fy, Mz and the slip angle).

    Returns
    -------
    One :class:`~itire.records.Estimate` per revolution and channel, plus ``fused`` rows
    when two or more channels are estimated.

    Raises
    ------
    DataError, EstimationError : a flat or saturated channel, a record too short for two
        revolutions; the message names the record's source and the channel.
    """
    return run_record(
        record, tire, method, channels, smooth, layout, strain_model, segmentation, wheel,
        fusion, smoother, n_modes, rails_ue, side,
    ).estimates  # fmt: skip
