"""The logger's estimation stage: blocks -> revolutions -> per-channel estimates -> fused -> smoothed.

One :class:`EstimationStage` per service, used by one thread only (the service's estimation
worker; never the CAN receive thread). Per wheel it keeps

* a :class:`itire.estimator.segmentation.RevolutionSegmenter` over the wheel's estimated channels
  (default: every circumferential grid, ``r<k>.circ``; a gap splits a revolution, which is
  then not estimated);
* a per-channel estimator: FRTM-fit (:class:`itire.estimator.frtm_fit.FrtmFitter`, default) or the
  SBFE (:func:`itire.estimator.sbfe.estimate_revolution`), chosen by ``estimator.method``;
* a grouping of the channels' estimates by revolution index: a revolution is complete when
  every channel has reported it, or stale once a channel is two revolutions further (a
  channel lost it, e.g. to a gap);
* fusion (:func:`itire.estimator.fusion.fuse_revolution`: median/MAD outlier screen, residual
  weights), channel ``fused``;
* causal smoothing (:class:`itire.estimator.smoothing.ForceSmoother`, a random-walk Kalman filter on
  Fz and Fx per wheel that restarts on load steps), channel ``smoothed`` with ``FLAG_SMOOTHED``
  (its row fills the ``*_smooth_n`` columns).

Live pressure and temperature: each block carries the wheel's latest pressure reading and the
node's temperature (:mod:`itire.daq.pressure`); a revolution is fitted with the tire at the
latest pressure, quantised to :data:`PRESSURE_BAND_PA` (one FRTM-fit model per band, built on
first use: ~0.5 s on the estimation worker; the quantisation costs at most half a band, about
0.5 % of Fz at 0.01 bar), else the tire file's ``p0``; every estimate records the pressure it
used (``pressure_pa``) and the temperature (``temperature_c``).

Lateral (``docs/lateral.md``): with ``frtm-fit`` and a rosette pair in one cross-section at
different lateral offsets (the default r1/r2), the pair's two windows of a revolution are
estimated together (:func:`itire.estimator.lateral_fit.pair_revolution`): the in-plane fit of
their offset-weighted mean, the lateral fit of their difference, then each rosette's in-plane
fit on its strain with the fitted lateral bending removed. Both rows carry ``fy_n, fy_sd_n,
mz_nm, mz_sd_nm`` (and the slip angle when ``estimator.lateral_slip_angle`` is true: ~50 ms a
revolution, off by default live); ``fused`` fuses them over the pairs by inverse variance and
``smoothed`` runs them through a second smoother. A poor lateral fit (misfit test) gives no
lateral fields and is not subtracted. A gauge off the centreline that is in no pair
is not corrected live (offline it is). The wheel's ``side`` (``left`` default) mirrors the
outboard offsets into ISO y. ``estimator.lateral: false`` turns it off (one FRTM fit fewer per
pair and revolution).

A wheel revolution leaves the stage whole: its group (output ``"result"``,
:class:`RevolutionResult`) holds the sensors' estimates with their final flags (fusion's
``FLAG_OUTLIER`` verdict set in them), the fused and the smoothed estimate, so the service
stores the revolution's rows in one writer transaction, without an UPDATE, and the estimator
process sends one message up for it. The cost: the rosette 123.75 deg ahead of the pair (r3)
ends its revolution up to a third of a turn before the group completes, and its row (and any
alert on it) appears that much later; the fused row's latency is unchanged. Nothing waits for
ever: a group goes out when complete, when stale (a channel is two revolutions further: it lost
that revolution to a gap), before a gap or a segmentation error (``flush_pending``) and at the
end of the stream (``flush``), with the sensors it has. A child process whose stage raises
hands its pending groups up before it dies (:func:`_child_main`).

In child processes (``estimator.workers >= 1``, :class:`ProcessBackend`) each child reads its
commands from a pipe, one message per DAQ batch (its wheels' blocks packed, :func:`encode_block`).
The DAQ worker writes a batch's message itself at the batch's end
(:meth:`ProcessBackend.try_send_many`, called by the service's ``_on_batch_end``): the pipes are
enlarged to :data:`PIPE_BYTES` (1 MB), and a message is written only when it fits the room its
pipe has for certain, counted in the kernel's page-sized pipe buffers from the unread bytes
(``FIONREAD``; a four-wheel batch of ~9.6 kB is counted as 5 pages, so ~50 batches, 1.3 s, fit),
so the DAQ worker never waits for a child and no message is ever written in part. A batch that
does not fit (a child seconds behind), or that comes while an earlier one is still queued, goes
through the service's queue and its forwarding thread (``itire-estimation``,
:meth:`ProcessBackend.send_many`, which blocks), in order; the stop's flush goes that way too.
``ServiceOptions.direct_send: False`` sends everything through the queue. The thread backend
(``workers: 0``) has no pipes: the forwarding thread runs the stage.

The ``estimator:`` section of the configuration (validated by :func:`parse_estimator_settings`)::

    estimator:
      method: frtm-fit          # or sbfe
      strain_model: bending     # FRTM-fit model: bending | paper
      channels: [r1.circ, r2.circ, r3.circ]   # default: every *.circ channel of each wheel
      segmentation: auto        # auto | angle | timing
      close_early: true         # angle: a revolution out on its last sample (false: on the one after)
      workers: 1                # N: estimation in N child processes (the wheels shared out); 0: in a thread
      fusion: {k: 4.0, rel: 0.05, abs_n: 10.0, exclude_poor_fit: true}   # itire.estimator.fusion.FusionParams
      smoothing: {r_fz_n: 5.0, r_fx_n: 5.0, gate: 5.0}  # itire.estimator.smoothing.SmootherParams
"""

from __future__ import annotations

import fcntl
import math
import mmap
import pickle
import sys
import termios
from collections import deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, StrictBool
from pydantic import dataclasses as pdc

from itire.errors import ConfigError, EstimationError
from itire.records import (
    FLAG_NOT_CONVERGED,
    FLAG_SMOOTHED,
    DaqEvent,
    Estimate,
    Revolution,
    SampleBlock,
)
from itire.schema import SETTINGS, PosNum, validate

METHODS = ("frtm-fit", "sbfe")
PRESSURE_BAND_PA = 1000.0  # live pressure is quantised to 0.01 bar: one fit model per band
FUSED = "fused"
SMOOTHED = "smoothed"


_Channel = Annotated[str, Field(strict=True, min_length=1)]


@pdc.dataclass(frozen=True, slots=True, config=SETTINGS)
class FusionSettings:
    """``estimator.fusion``: :class:`itire.estimator.fusion.FusionParams` fields (None: the default)."""

    k: PosNum | None = Field(None, description="MAD multiplier of the outlier screen")
    rel: PosNum | None = Field(None, description="relative floor of the screen (fraction of Fz)")
    abs_n: PosNum | None = Field(None, description="absolute floor of the screen, N")
    exclude_poor_fit: StrictBool | None = Field(None, description="leave poor_fit sensors out (default true)")

    def params(self):
        from itire.estimator.fusion import FusionParams

        given = {k: getattr(self, k) for k in ("k", "rel", "abs_n", "exclude_poor_fit")}
        return FusionParams(**{k: v for k, v in given.items() if v is not None})


@pdc.dataclass(frozen=True, slots=True, config=SETTINGS)
class EstimatorSettings:
    """The ``estimator:`` section (see the module docstring); a new key is one line here."""

    method: Literal["frtm-fit", "sbfe"] = "frtm-fit"
    strain_model: Literal["bending", "paper"] = Field("bending", description="FRTM-fit strain model")
    channels: Annotated[tuple[_Channel, ...], Field(min_length=1)] | None = Field(
        None, description="channels estimated (default: every *.circ channel)"
    )
    segmentation: Literal["auto", "angle", "timing"] = "auto"
    close_early: StrictBool = Field(
        True,
        description="angle segmentation: a revolution closes on its last sample when the next cannot "
        "fall short of its end (false: once that sample has arrived, up to a DAQ batch later)",
    )
    workers: Annotated[int, Field(strict=True, ge=0, le=4)] = Field(
        1, description="N >= 1: estimation in N child processes, the wheels shared out; 0: in a thread"
    )
    fusion: FusionSettings = Field(
        default_factory=lambda: FusionSettings(), description="itire.estimator.fusion.FusionParams fields"
    )
    smoothing: dict[Literal["q_fz_n", "q_fx_n", "r_fz_n", "r_fx_n", "gate", "q_ratio"], PosNum] = Field(
        default_factory=dict, description="itire.estimator.smoothing.SmootherParams fields"
    )
    lateral: bool = Field(True, description="Fy and Mz from the rosette pairs (one more fit a revolution)")
    lateral_slip_angle: bool = Field(False, description="estimate the slip angle live (~50 ms a revolution)")


def parse_estimator_settings(raw: Mapping[str, Any] | None, source: str = "") -> EstimatorSettings:
    """Validate the ``estimator:`` mapping; every error names its key path."""
    raw = {} if raw is None else dict(raw) if isinstance(raw, Mapping) else raw
    return validate(EstimatorSettings, raw, source, prefix="estimator")


# --------------------------------------------------------------------------- the stage
@dataclass(frozen=True, slots=True)
class RevolutionResult:
    """What one revolution of one wheel gave: the sensors' estimates, the fused and the smoothed one."""

    wheel: str
    revolution: int
    sensors: tuple[Estimate, ...]
    fused: Estimate | None
    smoothed: Estimate | None
    revolutions: tuple[Revolution, ...] = ()  # the sensors' raw windows (for raw-strain storage)
    flag_updates: tuple[Estimate, ...] = ()  # sensors whose flags fusion changed (already set in ``sensors``)

    def rows(self) -> list[Estimate]:
        """Every row the revolution stores, in order: the sensors (final flags), fused, smoothed."""
        return [*self.sensors, *(e for e in (self.fused, self.smoothed) if e is not None)]

    def derived(self) -> list[Estimate]:
        """The fused and the smoothed estimate (those that exist)."""
        return [e for e in (self.fused, self.smoothed) if e is not None]

    def alert_group(self) -> list[Estimate]:
        """The group the alert engine evaluates (sensors and ``fused``; not the smoothed one)."""
        return list(self.sensors) + ([self.fused] if self.fused is not None else [])


class _Wheel:
    def __init__(self, wcfg, settings: EstimatorSettings) -> None:
        from itire.estimator.segmentation import RevolutionSegmenter, SegmenterParams

        self.name = wcfg.name
        self.channels = EstimationStage.channels_for(wcfg, settings)
        self.tire = wcfg.tire
        self.sample_rate_hz = wcfg.sample_rate_hz
        params = SegmenterParams(
            mode=settings.segmentation, radius_m=wcfg.tire.R, close_early=settings.close_early
        )
        self.segmenter = RevolutionSegmenter(
            wcfg.channels, wcfg.layout, params, wheel=wcfg.name, select=self.channels
        )
        self.method = settings.method
        self.fitter = None
        self.strain_model = settings.strain_model
        self.fitters: dict[float, object] = {}  # pressure band (Pa) -> FrtmFitter
        self.pressure_pa = math.nan  # latest reading
        self.temperature_c = math.nan
        if settings.method == "frtm-fit":
            self.fitter = self.fitter_for(math.nan)
        from itire.estimator.smoothing import ForceSmoother, SmootherParams

        self.layout = wcfg.layout
        self.fusion = settings.fusion.params()
        self.smoother = ForceSmoother(SmootherParams(**settings.smoothing))
        self.pending: dict[int, dict[str, Estimate]] = {}
        self.windows: dict[int, list[Revolution]] = {}
        self.newest = -(10**9)
        # lateral: the rosette pairs, a fitter per pressure band for their mean, a second smoother
        from itire.estimator import lateral_fit

        side = getattr(wcfg, "side", "left")
        on = self.fitter is not None and settings.lateral
        self.pairs = lateral_fit.cross_section_pairs(self.layout, self.channels, side) if on else []
        self.pair_of = {ch: p for p in self.pairs for ch in p.channels}
        self.pair_wait: dict[tuple[int, str], dict[str, Revolution]] = {}
        self.pair_fitters: dict[float, object] = {}
        self.lateral_model = lateral_fit.lateral_model(self.tire) if self.pairs else None
        self.slip_angle = settings.lateral_slip_angle
        self.lateral_smoother = ForceSmoother(SmootherParams(**settings.smoothing))

    def p0(self, pressure_pa: float) -> float:
        """The pressure a fit uses: the reading quantised to its band, else the tire file's p0, Pa."""
        if not math.isfinite(pressure_pa):
            return self.tire.p0
        return max(round(pressure_pa / PRESSURE_BAND_PA) * PRESSURE_BAND_PA, 0.0)

    def fitter_for(self, pressure_pa: float):
        """The FRTM-fit fitter of the pressure band (the tire with ``p0`` replaced)."""
        from itire.estimator.frtm_fit import FrtmFitter

        p0 = self.p0(pressure_pa)
        f = self.fitters.get(p0)
        if f is None:
            f = self.fitters[p0] = FrtmFitter(replace(self.tire, p0=p0), self.strain_model)
        return f


class EstimationStage:
    """Blocks in, :class:`RevolutionResult` out (see the module docstring). Not thread-safe by design."""

    def __init__(self, config, settings: EstimatorSettings | None = None, keep_windows: bool = False) -> None:
        self.settings = settings or parse_estimator_settings(config.estimator, config.source)
        self.keep_windows = keep_windows  # hand the raw windows on (for raw-strain storage)
        self.wheels = {w.name: _Wheel(w, self.settings) for w in config.wheels}
        self.revolutions = 0  # sensor revolutions estimated
        self.fresh: list[Estimate] = []  # sensor estimates not yet handed on (drained by take_fresh)
        self.estimate_errors = 0
        self.segmentation_errors = 0
        self.last_error: str | None = None
        self.events: list[DaqEvent] = []  # what the stage itself noticed (drained by _dispatch)

    def channels(self, wheel: str) -> tuple[str, ...]:
        return self.wheels[wheel].channels

    def take_fresh(self) -> list[Estimate]:
        """The sensor estimates fitted since the last call, in order (each exactly once)."""
        out, self.fresh = self.fresh, []
        return out

    @staticmethod
    def channels_for(wcfg, settings: EstimatorSettings) -> tuple[str, ...]:
        """The channels of a wheel that are estimated (default: every ``*.circ``)."""
        chans = settings.channels or tuple(c for c in wcfg.channels if c.endswith(".circ"))
        missing = [c for c in chans if c not in wcfg.channels]
        if missing:
            raise ConfigError(f"estimator.channels: {missing[0]!r} is not a channel of wheel {wcfg.name!r}")
        return tuple(chans)

    def process_block(self, block: SampleBlock) -> list[RevolutionResult]:
        """The block's complete revolutions estimated; the groups they complete, in order."""
        w = self.wheels.get(block.wheel)
        if w is None:
            return []
        out = self.flush_pending(block.wheel) if block.gap_before else []
        if math.isfinite(block.pressure_pa):
            w.pressure_pa = block.pressure_pa
        if math.isfinite(block.temperature_c):
            w.temperature_c = block.temperature_c
        skipped = w.segmenter.blocks_without_angle
        try:
            revs = w.segmenter.process_block(block)
        except (EstimationError, ArithmeticError, ValueError) as exc:  # never the end of the stage
            self.segmentation_errors += 1
            self.last_error = f"{block.wheel} segmentation: {exc}"
            t0 = float(block.time_s[0])
            self.events.append(DaqEvent(t0, "segmentation_error", block.wheel, 1, str(exc)))
            return out + self.flush_pending(block.wheel)
        out += self._estimate(w, revs, final=False)
        if w.segmenter.blocks_without_angle > skipped:  # a gap-like event: nothing joined across it
            n = int(block.time_s.shape[0])
            self.events.append(DaqEvent(float(block.time_s[0]), "no_angle", block.wheel, n,
                                        "block without the angle reference: not segmented"))  # fmt: skip
            out += self.flush_pending(block.wheel)
        return out

    def flush_pending(self, wheel: str) -> list[RevolutionResult]:
        """Emit the wheel's incomplete groups now (before a gap or silence: they cannot complete)."""
        w = self.wheels.get(wheel)
        if w is None:
            return []
        out = [self._finish(w, k, [w.pending[k][c] for c in w.channels if c in w.pending[k]])
                for k in sorted(w.pending)]  # fmt: skip
        w.pending.clear()
        w.windows.clear()
        return out

    def flush(self) -> list[RevolutionResult]:
        """End of stream: estimate what the buffered data complete, emit every pending group."""
        out = []
        for w in self.wheels.values():
            out += self._estimate(w, w.segmenter.flush(), final=True)
        return out

    def _estimate_one(self, w: _Wheel, rev: Revolution, **fields) -> Estimate:
        """The revolution's estimate with the wheel's pressure and temperature (and ``fields``)."""
        est = self._estimate_raw(w, rev)
        return replace(est, pressure_pa=w.p0(w.pressure_pa), temperature_c=w.temperature_c, **fields)

    def _estimate_raw(self, w: _Wheel, rev: Revolution) -> Estimate:
        try:
            if w.fitter is not None:
                w.fitter = w.fitter_for(w.pressure_pa)
                return w.fitter.estimate(rev)
            from itire.estimator.sbfe import estimate_revolution

            return estimate_revolution(rev, replace(w.tire, p0=w.p0(w.pressure_pa)))
        except (EstimationError, ArithmeticError, np.linalg.LinAlgError, ValueError) as exc:
            self.estimate_errors += 1
            self.last_error = f"{rev.wheel} {rev.channel} rev {rev.index}: {exc}"
            speed = 2 * math.pi * w.tire.R / rev.dt_turn_s if rev.dt_turn_s > 0 else math.nan
            return Estimate(
                rev.index, rev.channel, rev.t_start_s, rev.t_end_s, math.nan, math.nan, speed,
                w.method, flags=rev.flags | FLAG_NOT_CONVERGED, wheel=rev.wheel, t_peak_s=rev.t_peak_s,
            )  # fmt: skip

    def _estimate_pair(
        self, w: _Wheel, pair, slot: dict[str, Revolution]
    ) -> list[tuple[Revolution, Estimate]]:
        """A pair's two windows of one revolution: lateral fit, then the in-plane fits decoupled."""
        from itire.estimator import lateral_fit
        from itire.estimator.frtm_fit import FrtmFitter

        ca, cb = pair.channels
        ra, rb = slot[ca], slot[cb]
        p0 = w.p0(w.pressure_pa)
        fitter = w.pair_fitters.get(p0)
        if fitter is None:
            fitter = w.pair_fitters[p0] = FrtmFitter(replace(w.tire, p0=p0), w.strain_model)
        try:
            warm = w.fitter_for(w.pressure_pa)  # the rosettes' fits start from the mean's
            live = lateral_fit.pair_revolution(
                fitter, w.lateral_model, pair, ra, rb, slip_angle=w.slip_angle, warm=warm
            )
        except (EstimationError, ArithmeticError, np.linalg.LinAlgError, ValueError) as exc:
            self.estimate_errors += 1
            self.last_error = f"{ra.wheel} {ca}/{cb} rev {ra.index} lateral: {exc}"
            live = None
        if live is None or live.fit is None or live.fit.poor_fit:  # no lateral fields, raw strain
            return [(r, self._estimate_one(w, r)) for r in (ra, rb)]
        fields = lateral_fit.lateral_fields(live.fit, live.slip_angle_rad, live.slip_angle_sd_rad)
        out = []
        for r, strain in ((ra, live.strain_a_ue), (rb, live.strain_b_ue)):
            out.append((r, self._estimate_one(w, replace(r, strain_ue=strain), **fields)))
        return out

    def _pairs_first(
        self, w: _Wheel, revs: list[Revolution], final: bool
    ) -> list[tuple[Revolution, Estimate]]:
        """Estimates of ``revs`` in order; a pair's window waits for its partner (same index)."""
        out: list[tuple[Revolution, Estimate]] = []
        for rev in revs:
            pair = w.pair_of.get(rev.channel)
            if pair is None:
                out.append((rev, self._estimate_one(w, rev)))
                continue
            key = (rev.index, pair.channels[0])
            slot = w.pair_wait.setdefault(key, {})
            slot[rev.channel] = rev
            if len(slot) == 2:
                del w.pair_wait[key]
                out += self._estimate_pair(w, pair, slot)
        stale = [k for k in w.pair_wait if final or w.newest - k[0] >= 2 or
                 any(r.index - k[0] >= 2 for r in revs)]  # fmt: skip
        for k in stale:  # the partner is lost (a gap): estimate the lone window as it is
            for r in w.pair_wait.pop(k).values():
                out.append((r, self._estimate_one(w, r)))
        return out

    def _estimate(self, w: _Wheel, revs: list[Revolution], final: bool) -> list[RevolutionResult]:
        """Estimate ``revs``; the groups now complete (or stale), in order."""
        for rev, est in self._pairs_first(w, revs, final):
            self.revolutions += 1
            self.fresh.append(est)
            w.pending.setdefault(rev.index, {})[rev.channel] = est
            if self.keep_windows:
                w.windows.setdefault(rev.index, []).append(rev)
            w.newest = max(w.newest, rev.index)
        out: list[RevolutionResult] = []
        for k in sorted(w.pending):
            group = w.pending[k]
            if final or len(group) == len(w.channels) or w.newest - k >= 2:
                del w.pending[k]
                out.append(self._finish(w, k, [group[c] for c in w.channels if c in group]))
            else:
                break  # keep revolutions in order
        return out

    def _finish(self, w: _Wheel, k: int, sensors: list[Estimate]) -> RevolutionResult:
        from itire.estimator.fusion import fuse_revolution
        from itire.estimator.lateral_fit import fuse_lateral_rows

        fused, after = fuse_revolution(sensors, w.fusion, w.layout)
        changed = tuple(a for a, b in zip(after, sensors, strict=True) if a.flags != b.flags)
        sensors = after
        smoothed = None
        if fused is not None and not math.isfinite(fused.fz_n):
            fused = None  # no valid sensor: nothing to fuse (the sensors' rows say why)
        lateral = fuse_lateral_rows(sensors) if w.pairs else None
        if fused is not None and lateral:
            fused = replace(fused, **lateral)
        if fused is not None:
            fz, fx, _restarted = w.smoother.step(fused.fz_n, fused.fx_n, fused.fz_sd_n, fused.fx_sd_n)
            # posterior 1-sigma, when the fused sd gave the measurement noise (not the fixed fallback r)
            fz_sd, fx_sd = (
                s if math.isfinite(f) else math.nan
                for s, f in zip(w.smoother.sd, (fused.fz_sd_n, fused.fx_sd_n), strict=True)
            )
            lat_smoothed = {}
            if lateral:
                fy, mz, _ = w.lateral_smoother.step(fused.fy_n, fused.mz_nm, fused.fy_sd_n, fused.mz_sd_nm)
                fy_sd, mz_sd = w.lateral_smoother.sd
                lat_smoothed = {"fy_n": fy, "mz_nm": mz, "fy_sd_n": fy_sd, "mz_sd_nm": mz_sd}
            smoothed = replace(
                fused, channel=SMOOTHED, fz_n=fz, fx_n=fx, fz_sd_n=fz_sd, fx_sd_n=fx_sd,
                flags=fused.flags | FLAG_SMOOTHED, **lat_smoothed,
            )  # fmt: skip
        windows = tuple(w.windows.pop(k, ()))
        return RevolutionResult(w.name, k, tuple(sensors), fused, smoothed, windows, changed)


# --------------------------------------------------------------------------- backends
class _WheelsOnly:
    """The part of :class:`itire.config.Config` the stage needs (picklable, for a child process)."""

    def __init__(self, wheels, source: str) -> None:
        self.wheels = wheels
        self.estimator: dict = {}
        self.source = source


def _dispatch(stage: EstimationStage, kind: str, obj) -> list[tuple[str, object]]:
    """One command -> the ordered outputs: ("result", RevolutionResult) for each revolution group
    out (its sensors' rows in it), ("event", DaqEvent), ("done", None) after the final flush. A
    block that completes no group has no outputs (most blocks; r3's window alone is one)."""
    if kind == "block":
        results = stage.process_block(obj)
    elif kind == "flush_pending":
        results = stage.flush_pending(obj)
    elif kind == "event":
        return [("event", obj)]
    elif kind == "flush":
        results = stage.flush()
    else:
        raise ValueError(f"unknown stage command {kind!r}")
    if stage.fresh:  # the sensors' estimates travel in their groups (RevolutionResult.sensors)
        stage.fresh.clear()
    out: list[tuple[str, object]] = [("result", r) for r in results]
    if stage.events:
        out += [("event", e) for e in stage.events]
        stage.events = []
    if kind == "flush":
        out.append(("done", None))
    return out


def _flush_all_pending(stage: EstimationStage) -> list[tuple[str, object]]:
    """Every wheel's pending groups as outputs (a stage that failed: what it holds is stored)."""
    out: list[tuple[str, object]] = []
    for wheel in list(stage.wheels):
        try:
            out += [("result", r) for r in stage.flush_pending(wheel)]
        except Exception:  # pragma: no cover (a stage broken beyond its pending groups)
            continue
    stage.fresh.clear()
    return out


def _dispatch_many(stage: EstimationStage, commands) -> Iterator[list[tuple[str, object]]]:
    """The outputs of several commands (what one DAQ batch queued), in order: one list per
    command (possibly empty), each yielded as soon as it exists (its rows go on at once)."""
    for kind, obj in commands:
        yield _dispatch(stage, kind, obj)


def encode_block(block: SampleBlock) -> tuple:
    """A :class:`~itire.records.SampleBlock` as one flat tuple with its arrays in one ``bytes``
    (times, strain, saturation, angle: float64, float64, bool, float64, C order) for the pipe to
    the estimator process: pickling the dataclass and its four arrays one by one cost ~60 us a
    block, this ~7 us (there and back; :func:`decode_block`)."""
    n, ang = len(block.time_s), block.angle_rad
    parts = [
        np.ascontiguousarray(block.time_s, np.float64).tobytes(),
        np.ascontiguousarray(block.strain_ue, np.float64).tobytes(),
        np.ascontiguousarray(block.saturated, np.bool_).tobytes(),
    ]
    if ang is not None:
        parts.append(np.ascontiguousarray(ang, np.float64).tobytes())
    return (block.wheel, block.channels, block.counter0, block.gap_before, block.pressure_pa,
            block.temperature_c, n, ang is not None, b"".join(parts))  # fmt: skip


def decode_block(packed: tuple) -> SampleBlock:
    """The :class:`~itire.records.SampleBlock` of :func:`encode_block` (its arrays writable views
    of one buffer)."""
    wheel, chans, counter0, gap, pressure, temperature, n, has_angle, raw = packed
    buf, c = bytearray(raw), len(chans)
    time_s = np.frombuffer(buf, np.float64, n, 0)
    off = 8 * n
    strain = np.frombuffer(buf, np.float64, n * c, off).reshape(n, c)
    off += 8 * n * c
    sat = np.frombuffer(buf, np.bool_, n * c, off).reshape(n, c)
    off += n * c
    angle = np.frombuffer(buf, np.float64, n, off) if has_angle else None
    return SampleBlock(wheel, chans, counter0, time_s, strain, sat, angle, gap, pressure, temperature)


def _encode_command(kind: str, obj) -> tuple[str, object]:
    return ("packed_block", encode_block(obj)) if kind == "block" else (kind, obj)


def _decode_command(kind: str, obj) -> tuple[str, object]:
    return ("block", decode_block(obj)) if kind == "packed_block" else (kind, obj)


class InlineBackend:
    """The stage in the calling thread: :meth:`send` runs the command and hands outputs to ``handle``."""

    process = False

    def __init__(self, config, settings: EstimatorSettings, handle, keep_windows: bool = False) -> None:
        self.stage = EstimationStage(config, settings, keep_windows)
        self.handle = handle

    def channels(self, wheel: str) -> tuple[str, ...]:
        return self.stage.channels(wheel)

    @property
    def revolutions(self) -> int:
        return self.stage.revolutions

    @property
    def estimate_errors(self) -> int:
        return self.stage.estimate_errors

    def start(self) -> None:
        pass

    def send(self, kind: str, obj=None) -> None:
        self.send_many([(kind, obj)])

    def send_many(self, commands: list[tuple[str, object]]) -> None:
        """Several commands in order (:func:`_dispatch_many`: each output list handed on at once).
        A stage that raises hands its pending groups on first (as the child process does)."""
        outputs = _dispatch_many(self.stage, commands)
        while True:
            try:
                outs = next(outputs, None)
            except BaseException:
                outs = _flush_all_pending(self.stage)
                self._hand_on(outs)
                raise
            if outs is None:
                return
            self._hand_on(outs)

    def _hand_on(self, outs: list[tuple[str, object]]) -> None:
        for out in outs:
            self.handle(*out)
        if outs:
            self.handle("batch_end", None)

    def try_flush(self, timeout: float) -> bool:
        """The final flush (the calling thread runs it); True when it ran."""
        self.send_many([("flush", None)])
        return True

    def alive(self) -> bool:
        return True

    def join(self, timeout: float) -> bool:
        return True

    def close(self) -> None:
        pass


def _child_main(
    wheels, source: str, settings: EstimatorSettings, keep_windows: bool, rx, tx
) -> None:  # pragma: no cover (child)
    import signal
    import time

    # the parent decides when to stop (it sends "flush"); systemd signals the whole cgroup
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    stage = EstimationStage(_WheelsOnly(wheels, source), settings, keep_windows)
    tx.send(("ready", None, 0, 0, 0.0))
    cpu = time.thread_time
    stage_cpu = 0.0  # CPU seconds inside the stage (the rest of the process: pipes, wake-ups)
    seq = 0  # messages received (which one an answer is for: bench_e2e's latency by part)
    while True:
        t_idle = time.time()  # done with the previous message (host clock, like t_got: for bench_e2e)
        try:
            msg = rx.recv()
        except EOFError:  # the parent is gone
            return
        t_got = time.time()  # (host clock: where a revolution's latency goes, for bench_e2e)
        seq += 1
        cmds = [_decode_command(*c) for c in (msg[1] if msg[0] == "many" else (msg,))]
        flush = cmds[-1][0] == "flush"
        outputs = _dispatch_many(stage, cmds)
        while True:
            t0 = cpu()
            try:
                outs = next(outputs, None)
            except BaseException:  # the stage failed: its pending groups go up before the child dies
                outs = _flush_all_pending(stage)
                if outs:
                    tx.send(("batch", outs, stage.revolutions, stage.estimate_errors, stage_cpu,
                             t_idle, t_got, time.time(), seq))  # fmt: skip
                raise
            stage_cpu += cpu() - t0
            if outs is None:
                break
            # a command's outputs go up at once (latency): one message a wheel revolution; a
            # command without any (most blocks, and the one ending r3's window) sends nothing
            if outs:  # the flush's always holds "done"
                counts = (stage.revolutions, stage.estimate_errors, stage_cpu)
                tx.send(("batch", outs, *counts, t_idle, t_got, time.time(), seq))
        if flush:
            return


#: the bytes a pipe down to a child is enlarged to (Linux ``F_SETPIPE_SZ``; ~1.3 s of four wheels'
#: batches by try_send_many's count, against 16 pages in the default 64 KB): the DAQ worker's
#: batches go straight in while the child is busy (:meth:`ProcessBackend.try_send_many`); refused
#: (``/proc/sys/fs/pipe-max-size``), the pipe keeps its size and fewer batches go direct
PIPE_BYTES = 1 << 20
_PAGE = mmap.PAGESIZE  # a pipe holds its bytes in page-sized buffers, one a slot


def _pickled(cmds: list[tuple[str, object]]) -> bytes:
    """One message down to a child, for its ``Connection.recv`` (``pickle.loads``): plain
    ``pickle.dumps``, not multiprocessing's ``ForkingPickler.dumps``, which copies the copyreg
    dispatch table for every message for reducers of sockets and connections that the commands
    never hold (~2 us a message hot, ~20 us after a sleep)."""
    return pickle.dumps(cmds[0] if len(cmds) == 1 else ("many", cmds), pickle.HIGHEST_PROTOCOL)


def _pages(nbytes: int) -> int:
    """The pipe slots a message of ``nbytes`` may take at most: its bytes and 4-byte header from
    the middle of a partly filled page, the header written apart when it is large (above 16 KB)."""
    return -(-(nbytes + 4) // _PAGE) + 2


def _enlarge_pipe(fd: int, size: int = PIPE_BYTES) -> int:
    """The pipe's size in bytes after asking for ``size`` (its old size when refused), 0 when
    ``fd`` is no pipe."""
    setsz, getsz = getattr(fcntl, "F_SETPIPE_SZ", 1031), getattr(fcntl, "F_GETPIPE_SZ", 1032)
    try:
        fcntl.fcntl(fd, setsz, size)
    except OSError:
        pass
    try:
        return int(fcntl.fcntl(fd, getsz))
    except OSError:
        return 0  # (multiprocessing's Pipe(duplex=False) is os.pipe: never) no room: never direct


class ProcessBackend:
    """The stage in child processes (``spawn``), so FRTM fits run on other cores than CAN reception.

    ``estimator.workers: N`` children, the wheels shared out round-robin (wheel ``i`` to child
    ``i % N``; at most one child per wheel), each with its own stage (and its own copy of the fit
    models, ~190 MB of RSS a child). Commands go down each child's pipe in order; one reader
    thread (``itire-estimation-out``) receives every child's outputs (each child's in order; the
    wheels are independent) and calls ``handle``, then ``handle("batch_end", None)`` after the
    outputs of each command, as :class:`InlineBackend` does; so the alert engine and the writer are
    fed from one thread. A child's death (EOF on its pipe) is a failure of that thread; ``"done"``
    is handed on once every child has flushed.

    The pipes' cost is per message and wake-up, not per byte: :meth:`send_many` sends what the
    service's queue holds (the wheels' blocks of one DAQ batch) as one message a child, blocks
    travel packed (:func:`encode_block`), and a child answers only the commands that have outputs
    (a wheel revolution's group, its sensors' rows in it; most blocks complete none), each at
    once: one message up a wheel revolution.

    :meth:`try_send_many` is :meth:`send_many` for the DAQ worker, which must never wait for a
    child: it writes only when every child's message fits the room its pipe has (the pipes
    enlarged to :data:`PIPE_BYTES`), else it writes nothing and returns False (the caller then
    queues the batch for the forwarding thread's blocking :meth:`send_many`).
    """

    process = True

    def __init__(
        self,
        config,
        settings: EstimatorSettings,
        handle,
        keep_windows: bool = False,
        start_timeout_s: float = 60.0,
    ) -> None:
        import multiprocessing as mp
        import threading

        self.handle = handle
        self._channels = {w.name: EstimationStage.channels_for(w, settings) for w in config.wheels}
        n = max(1, min(int(settings.workers), len(config.wheels)))
        self._route = {w.name: i % n for i, w in enumerate(config.wheels)}
        ctx = mp.get_context("spawn")
        self._down: list = []  # parent's write ends
        self._up: list = []  # parent's read ends
        self._child_ends: list = []
        self.procs = []
        for j in range(n):
            down_r, down_w = ctx.Pipe(duplex=False)
            up_r, up_w = ctx.Pipe(duplex=False)
            wheels = [w for i, w in enumerate(config.wheels) if i % n == j]
            self.procs.append(
                ctx.Process(
                    target=_child_main,
                    args=(wheels, config.source, settings, keep_windows, down_r, up_w),
                    name="itire-estimator" if n == 1 else f"itire-estimator-{j + 1}",
                    daemon=True,
                )
            )
            self._down.append(down_w)
            self._up.append(up_r)
            self._child_ends += [down_r, up_w]
        self.start_timeout_s = start_timeout_s
        self._counts = [(0, 0, 0.0)] * n  # per child: revolutions, estimate errors, stage CPU s
        #: host times (s) of the answer being handed on: its child was done with the message before
        #: (waiting on the pipe from then), received the command list, sent the answer; and which
        #: of the child's messages (1, 2, ... in the order send_many wrote them) it answers
        self.child_times: tuple[float, float, float, int] = (math.nan, math.nan, math.nan, 0)
        self.exception: BaseException | None = None
        self.messages_down = 0  # messages written down the children's pipes (one a child a send_many)
        self.messages_direct = 0  # of which by try_send_many (the DAQ worker's own sends)
        # the room of each pipe down: its slots (pages), the wire sizes of the messages written and
        # not known to be read whole (oldest first), their bytes and their slots at most (_pages)
        self._slots = [0] * n
        self._sent: list[deque[int]] = [deque() for _ in range(n)]
        self._sent_bytes = [0] * n
        self._sent_pages = [0] * n
        self._unread = bytearray(4)
        self.messages_up = 0  # answers received (one a command with outputs: a wheel revolution's)
        self._lock = threading.Lock()
        self._closed = False
        self._thread = threading.Thread(target=self._read, name="itire-estimation-out", daemon=True)

    @property
    def proc(self):
        """The first child that has exited, else the first child (its ``pid``, ``exitcode``)."""
        return next((p for p in self.procs if p.exitcode is not None), self.procs[0])

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs if p.pid is not None]

    @property
    def revolutions(self) -> int:
        return sum(c[0] for c in self._counts)

    @property
    def estimate_errors(self) -> int:
        return sum(c[1] for c in self._counts)

    @property
    def stage_cpu_s(self) -> float:
        """The children's CPU inside the stage, as of their last answers, s."""
        return sum(c[2] for c in self._counts)

    def channels(self, wheel: str) -> tuple[str, ...]:
        return self._channels[wheel]

    def start(self) -> None:
        import atexit
        import time

        for p in self.procs:
            p.start()
        # multiprocessing's own exit handler joins daemonic children after a SIGTERM, which these
        # children ignore: a main thread that ends without close() would wait for ever. Registered
        # later, this runs first and kills the children.
        atexit.register(self.close)
        for c in self._child_ends:
            c.close()
        self._slots = [_enlarge_pipe(c.fileno()) // _PAGE for c in self._down]
        deadline = time.monotonic() + self.start_timeout_s
        for up in self._up:
            if not up.poll(max(0.0, deadline - time.monotonic())):
                for p in self.procs:
                    p.kill()
                raise RuntimeError(f"estimator process did not start within {self.start_timeout_s:.0f} s")
            msg = up.recv()
            if msg[0] != "ready":
                raise RuntimeError(f"estimator process: unexpected {msg[0]!r}")
        self._thread.start()

    def _child_of(self, kind: str, obj) -> int | None:
        """The child a command goes to (None: every child)."""
        if kind == "block":
            return self._route.get(obj.wheel, 0)
        if kind == "flush_pending":
            return self._route.get(obj, 0)
        if kind == "event":
            return self._route.get(obj.wheel, 0)
        return None

    def send(self, kind: str, obj=None) -> None:
        self.send_many([(kind, obj)])

    def _per_child(self, commands: list[tuple[str, object]]) -> list[list[tuple[str, object]]]:
        """Each child's commands, in order (blocks packed)."""
        if len(self._down) == 1:
            return [[_encode_command(kind, obj) for kind, obj in commands]]
        per: list[list[tuple[str, object]]] = [[] for _ in self._down]
        for kind, obj in commands:
            j = self._child_of(kind, obj)
            for k in range(len(per)) if j is None else (j,):
                per[k].append(_encode_command(kind, obj))
        return per

    def _write(self, j: int, msg) -> None:
        """One message down child ``j``'s pipe, its size noted (under the lock)."""
        self._down[j].send_bytes(msg)
        n = len(msg) + 4
        self._sent[j].append(n)
        self._sent_bytes[j] += n
        self._sent_pages[j] += _pages(len(msg))
        self.messages_down += 1

    def _room(self, j: int) -> int:
        """The slots of child ``j``'s pipe free for certain (under the lock): the unread bytes
        (``FIONREAD``) are the tail of the messages written, so those before it were read whole."""
        fcntl.ioctl(self._down[j].fileno(), termios.FIONREAD, self._unread)
        unread = int.from_bytes(self._unread, sys.byteorder)
        sent = self._sent[j]
        while sent and self._sent_bytes[j] - sent[0] >= unread:
            n = sent.popleft()
            self._sent_bytes[j] -= n
            self._sent_pages[j] -= _pages(n - 4)
        return self._slots[j] - self._sent_pages[j]

    def try_send_many(self, commands: list[tuple[str, object]]) -> bool:
        """:meth:`send_many` when it cannot block: every child's message fits the room its pipe
        has now, else nothing is written and False. Only this object writes the pipes (under its
        lock) and the children only read them, so the room can only grow between the check and
        the write. A child gone (its pipe broken) before anything was written: False (the
        caller's blocking path then raises); after another child's message was written: True (a
        second send would duplicate that; the death is the output thread's failure)."""
        msgs = [_pickled(c) if c else None for c in self._per_child(commands)]
        with self._lock:
            if self._closed:
                return False
            written = False
            try:
                for j, msg in enumerate(msgs):
                    if msg is None:
                        continue
                    need = _pages(len(msg))
                    # the messages not known to be read whole bound what the pipe holds: when
                    # they leave room, no FIONREAD (one in ~50 four-wheel batches)
                    if need > self._slots[j] - self._sent_pages[j] and need > self._room(j):
                        return False
                for j, msg in enumerate(msgs):
                    if msg is not None:
                        self._write(j, msg)
                        written = True
            except (OSError, ValueError):
                return written
            self.messages_direct += written
        return True

    def send_many(self, commands: list[tuple[str, object]]) -> None:
        """Several commands in order, as one message a child (blocking while a pipe is full)."""
        per = self._per_child(commands)
        with self._lock:
            for j, cmds in enumerate(per):
                try:
                    if cmds:
                        if 2 * self._sent_pages[j] > self._slots[j]:
                            self._room(j)  # forget the messages read (the sizes kept stay few)
                        self._write(j, _pickled(cmds))
                except (OSError, TypeError, ValueError):
                    if self._closed:  # closed by a stop that gave up waiting: the commands are moot
                        return
                    raise

    def try_flush(self, timeout: float) -> bool:
        """The final flush down every child's pipe without blocking on a full one (a child far
        behind or hung: the forwarding thread is gone and nobody else writes); True when every
        child got it within ``timeout`` (its answers come on the output thread, as ever)."""
        import select
        import time

        deadline = time.monotonic() + timeout
        with self._lock:
            for j, conn in enumerate(self._down):
                # writable: a page of the pipe is free, room for the few bytes of ("flush", None)
                _, ok, _ = select.select([], [conn.fileno()], [], max(0.0, deadline - time.monotonic()))
                if not ok:
                    return False
                self._write(j, _pickled([("flush", None)]))
        return True

    def _read(self) -> None:
        from multiprocessing.connection import wait

        try:
            live = dict(enumerate(self._up))
            while live:
                for conn in wait(list(live.values())):
                    j = next(k for k, c in live.items() if c is conn)
                    try:
                        _, outs, revs, errs, cpu, *times = conn.recv()
                    except EOFError:
                        code = self.procs[j].exitcode
                        raise RuntimeError(f"estimator process died (exit code {code})") from None
                    self.messages_up += 1
                    self._counts[j] = (revs, errs, cpu)
                    self.child_times = tuple(times)
                    for out in outs:
                        if out[0] == "done":
                            del live[j]  # this child has flushed
                            if not live:
                                self.handle(*out)
                            continue
                        self.handle(*out)
                    if outs:
                        self.handle("batch_end", None)
        except BaseException as exc:
            self.exception = exc
            raise

    def alive(self) -> bool:
        return self._thread.is_alive() and all(p.is_alive() for p in self.procs)

    def join(self, timeout: float) -> bool:
        """Wait for the output thread and the children; what never started (a failed start) is
        not waited for."""
        if self._thread.ident is not None:
            self._thread.join(timeout)
        for p in self.procs:
            if p.pid is not None:
                p.join(max(0.1, timeout / 10))
        return not self._thread.is_alive()

    def close(self, timeout: float = 2.0) -> None:
        """Close the pipes and end the children: they exit on EOF; after ``timeout`` they are killed
        (bounded)."""
        import atexit
        import time

        atexit.unregister(self.close)
        self._closed = True
        for c in (*self._down, *self._up):
            try:
                c.close()
            except OSError:
                pass
        deadline = time.monotonic() + timeout
        for p in self.procs:
            if p.pid is None:  # never started
                continue
            p.join(max(0.0, deadline - time.monotonic()))
            if p.is_alive():
                p.kill()
                p.join(5)
