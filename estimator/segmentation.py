"""Revolution segmentation: cut strain channels into one-revolution windows.

Two ways to know where a revolution is:

``angle``
    The record carries the reference angle (``angle_rad``, r1's angle from the patch
    centre). A gauge at mounting angle ``a`` is at ``theta = angle + a``; revolution ``k``
    is the window where the unwrapped ``theta`` lies in ``[2 pi k - pi, 2 pi k + pi)``
    (one exact revolution of angle). ``t_peak`` is the interpolated time of
    ``theta = 2 pi k`` and ``dt_turn`` the time between the interpolated crossings of the
    window bounds (sub-sample). A window closes as soon as the samples show it whole: either a
    sample at or past ``2 pi k + pi`` is there, or the last sample's successor, one step on at
    the current rate, lies past it by more than :func:`close_margin` (see
    :meth:`AngleStrategy.window_end`): a live window whose last sample ends a DAQ block is
    then emitted with that block instead of one batch later.
``timing``
    No angle: the paper's recipe (Sect. 2, Fig. 3): two consecutive strain maxima, a
    window of that length centred on the first. The maxima come from a period-tracking
    detector (``docs/physics.md`` section 4.4): the period is estimated from
    the autocorrelation restricted to plausible speeds (the shortest lag whose peak is
    close to the best one, so it does not lock on 2x or 3x the period), then every next
    maximum is the best one within 0.5-1.5 periods of the last. ``refine=True`` fits a
    least-squares parabola around the maximum (sub-sample peak time) and
    ``theta = 2 pi (t - t_peak) / dt_turn``; ``refine=False`` is the literal recipe: integer
    sample maxima, a window of exactly ``N`` samples (the distance between the maxima),
    ``theta_k = 2 pi (k - k_peak) / N`` and ``dt_turn = N / fs``.

The revolution index is consistent across the channels of one wheel: it is derived from
the reference-equivalent patch time (``t_peak + a / Omega``, the time the reference rosette
``r1`` passes the patch centre in the same turn), so ``r3`` (mounted 123.75 deg ahead)
gets the index of the ``r1`` revolution it belongs to.

The two are strategies behind one interface, :class:`SegmentationStrategy`
(:class:`AngleStrategy`, :class:`TimingStrategy`; :func:`make_strategy` builds one by name).
:class:`RevolutionSegmenter` holds the wheel's :class:`SampleBuffer` and one strategy (by
``SegmenterParams.mode``; ``auto``: angle when the first block carries it, else timing); it is
incremental (the live service feeds it DAQ blocks) and :func:`segment_record` is the pure
whole-record function built on it. A gap (a DAQ block with ``gap_before``) splits the
revolution it falls in: that revolution is not emitted.
"""

from __future__ import annotations

import math
import operator
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from itire.errors import EstimationError
from itire.layout import DEFAULT_LAYOUT, SensorLayout
from itire.records import FLAG_OK, FLAG_SATURATED, Revolution, SampleBlock, StrainRecord

TWO_PI = 2.0 * math.pi
EARLY_MIN_CORR = 0.85  # an early period estimate (few samples) must correlate this well
#: resolution of the angle reference on the bus (``ITIRE_ANGLE.ANGLE``: 2 pi / 65536 rad a bit)
ANGLE_RESOLUTION_RAD = TWO_PI / 65536


@dataclass(frozen=True, slots=True)
class SegmenterParams:
    """Settings of the timing (peak) detector.

    Attributes
    ----------
    mode : ``"auto"`` (angle when the data carry it, else timing), ``"angle"`` or ``"timing"``.
    refine : sub-sample parabolic peak (True) or the paper's integer maxima (False).
    radius_m : tire radius, m: converts the plausible speed range into periods.
    speed_range_mps : plausible peripheral speeds, m/s (bounds the autocorrelation lags).
    init_s : data (s) collected before the period is estimated in timing mode (the whole
        record when it is shorter; :meth:`RevolutionSegmenter.flush` forces it). Without a
        convincing period there the detector slides on by ``init_s / 4``.
    max_buffer_s : the buffer never holds more than this (s): a revolution that takes longer
        (standstill, no periodic strain) is abandoned, so memory stays bounded.
    max_decel_mps2 : angle mode: the largest peripheral deceleration (and acceleration) of the
        wheel, m/s^2, with ``radius_m`` the margin of a window closed on its last sample's
        predicted successor (:func:`close_margin`). 3 g by default.
    close_early : angle mode: close a window on the predicted successor of its last sample
        (False: only once a sample past the window's end has arrived).
    """

    mode: str = "auto"
    refine: bool = True
    radius_m: float = 0.23
    speed_range_mps: tuple[float, float] = (0.5, 60.0)
    init_s: float = 4.0
    max_buffer_s: float = 15.0
    max_decel_mps2: float = 3.0 * 9.81
    close_early: bool = True


def wrap_angle(a: np.ndarray | float) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return np.mod(np.asarray(a, float) + math.pi, TWO_PI) - math.pi


def estimate_period(
    x: np.ndarray, min_lag: int, max_lag: int, tol: float = 0.75, min_corr: float = 0.5
) -> float:
    """Fundamental period (samples, sub-sample) of a periodic signal by autocorrelation.

    Parameters
    ----------
    x : (N,) signal.
    min_lag, max_lag : plausible period range, samples.
    tol : the shortest lag whose autocorrelation peak reaches ``tol`` times the best
        peak in range wins (a guard against locking on 2x or 3x the period).
    min_corr : the best peak's normalised autocorrelation must reach this (noise alone
        gives ~0.05; a rolling tire's strain ~0.99).

    Returns ``nan`` when no convincing peak is found.
    """
    x = np.asarray(x, float) - np.mean(x)
    n = len(x)
    max_lag = min(max_lag, n - 2)
    if max_lag <= min_lag + 2:
        return math.nan
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    X = np.fft.rfft(x, nfft)
    ac = np.fft.irfft(X * np.conj(X), nfft)[: max_lag + 2]
    ac = ac / (n - np.arange(len(ac)))  # unbiased: compensates the shrinking overlap
    if ac[0] <= 0:
        return math.nan
    # peaks count only after the autocorrelation has first dropped below half its zero-lag
    # value (noise wiggles on its initial decay are not periods)
    below = np.flatnonzero(ac[: max_lag + 1] < 0.5 * ac[0])
    if len(below) == 0:
        return math.nan
    min_lag = max(min_lag, int(below[0]))
    if max_lag <= min_lag + 2:
        return math.nan
    seg = ac[min_lag : max_lag + 1]
    i = np.arange(1, len(seg) - 1)
    peaks = i[(seg[i] > seg[i - 1]) & (seg[i] >= seg[i + 1])]
    if len(peaks) == 0:
        return math.nan
    best = seg[peaks].max()
    if best < min_corr * ac[0]:
        return math.nan
    k = int(peaks[np.flatnonzero(seg[peaks] >= tol * best)[0]])
    y0, y1, y2 = seg[k - 1], seg[k], seg[k + 1]
    den = y0 - 2 * y1 + y2
    d = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    return float(min_lag + k + d)


def refine_peak(x: np.ndarray, i: int, half: int) -> float:
    """Sub-sample position of the maximum near ``i``: least-squares parabola over ``i +- half``.

    Returns a fractional index; falls back to ``i`` when the fit is not concave or
    its vertex leaves the fitted span.
    """
    lo, hi = max(0, i - half), min(len(x), i + half + 1)
    if hi - lo < 3:
        return float(i)
    u = np.arange(lo, hi, dtype=float) - i
    c2, c1, _ = np.polyfit(u, x[lo:hi], 2)
    if c2 >= 0:
        return float(i)
    d = -c1 / (2 * c2)
    if abs(d) > half:
        return float(i)
    return float(i + d)


class SampleBuffer:
    """The wheel's buffered samples, shared by the channels and read by the strategy.

    The samples live in preallocated arrays (renewed when full, with room for as many samples
    again as are held): appending a block writes it after the last sample and dropping moves the
    start, so a block costs three slice assignments instead of three concatenations of the whole
    buffer; a whole record in one block takes arrays of its own size. The
    attributes are views of the held samples, renewed by :meth:`append` and :meth:`drop`: valid
    until the next of those (copy what is kept).

    Attributes
    ----------
    t : (N,) time, s.
    x : (N, C) strain, microstrain, one column per channel of the blocks.
    sat : (N, C) bool, samples at the ADC rails.
    n0 : absolute sample index of ``t[0]`` (samples dropped so far).
    """

    __slots__ = ("t", "x", "sat", "n0", "_t", "_x", "_sat", "_a", "_b")

    def __init__(self, n_channels: int, capacity: int = 1024) -> None:
        self._t = np.empty(capacity)
        self._x = np.empty((capacity, n_channels))
        self._sat = np.zeros((capacity, n_channels), bool)
        self._a = self._b = 0  # the held samples are [_a, _b) of the arrays
        self.n0 = 0
        self._views()

    def _views(self) -> None:
        a, b = self._a, self._b
        self.t, self.x, self.sat = self._t[a:b], self._x[a:b], self._sat[a:b]

    def __len__(self) -> int:
        return self._b - self._a

    def append(self, t: np.ndarray, x: np.ndarray, sat: np.ndarray) -> None:
        n = len(t)
        if self._b + n > len(self._t):
            self._make_room(n)
        b, e = self._b, self._b + n
        self._t[b:e] = t
        self._x[b:e] = x
        self._sat[b:e] = sat
        self._b = e
        self._views()

    def _make_room(self, n: int) -> None:
        """Move the held samples to the start of new arrays with room for ``n`` more."""
        a, b = self._a, self._b
        self._t, self._x, self._sat = (_moved(arr, a, b, n) for arr in (self._t, self._x, self._sat))
        self._a, self._b = 0, b - a

    def drop(self, k: int) -> None:
        """Forget the first ``k`` samples."""
        self._a = min(self._a + k, self._b)
        if self._a == self._b:
            self._a = self._b = 0
        self.n0 += k
        self._views()


class _Channel:
    """A segmented channel: its column in the blocks, its mounting angle (rad) and its count."""

    __slots__ = ("name", "col", "mount", "done")

    def __init__(self, name: str, col: int, mount: float) -> None:
        self.name = name
        self.col = col
        self.mount = mount
        self.done = 0


class SegmentationStrategy(ABC):
    """One way of knowing where a revolution is (see the module docstring), for the channels of
    one wheel. :class:`RevolutionSegmenter` owns the :class:`SampleBuffer` and calls these; a
    strategy keeps only its own per-channel state.

    Parameters
    ----------
    channels : (name, column, mount angle in rad) of the channels to segment.
    params : detector settings.
    wheel : label copied into the revolutions.
    """

    name: str = ""
    needs_angle: bool = False  # a block without the angle reference cannot be segmented

    def __init__(
        self, channels: Sequence[tuple[str, int, float]], params: SegmenterParams, wheel: str
    ) -> None:
        self.params = params
        self.wheel = wheel
        self.channels = [self._channel(*c) for c in channels]

    def _channel(self, name: str, col: int, mount: float) -> _Channel:
        return _Channel(name, col, mount)

    @abstractmethod
    def append(self, time_s: np.ndarray, angle_rad: np.ndarray | None) -> None:
        """A block is about to join the buffer (the angle strategy unwraps its angle)."""

    def emit(self, buf: SampleBuffer, final: bool) -> list[Revolution]:
        """The revolutions of every channel that the buffer now completes."""
        out: list[Revolution] = []
        for st in self.channels:
            out.extend(self._emit_channel(buf, st, final))
        return out

    @abstractmethod
    def _emit_channel(self, buf: SampleBuffer, st: _Channel, final: bool) -> list[Revolution]:
        """The revolutions of one channel that the buffer now completes."""

    @abstractmethod
    def close_before_gap(self, buf: SampleBuffer) -> list[Revolution]:
        """A gap follows the buffer: the revolutions that are complete without what comes next."""

    @abstractmethod
    def reset(self, buf: SampleBuffer) -> None:
        """The buffer was dropped (gap, missing angle): acquire again from ``buf.n0``."""

    @abstractmethod
    def keep_from(self, buf: SampleBuffer) -> int:
        """Index of the first buffered sample a pending revolution still needs."""

    @abstractmethod
    def abandon(self, buf: SampleBuffer, keep_from: int) -> None:
        """The pending revolutions are given up; the buffer keeps samples from ``keep_from`` on."""

    @abstractmethod
    def dropped(self, k: int) -> None:
        """The buffer forgot its first ``k`` samples."""

    @property
    def samples_outside(self) -> int:
        """Samples that fell in no window (the angle strategy's early close; 0 here)."""
        return 0

    def _revolution(
        self,
        buf: SampleBuffer,
        st: _Channel,
        k: int,
        i0: int,
        i1: int,
        theta: np.ndarray,
        t_pk: float,
        dt_turn: float,
        referenced: bool,
    ) -> Revolution:
        flags = FLAG_SATURATED if buf.sat[i0:i1, st.col].any() else FLAG_OK
        st.done += 1
        return Revolution(
            index=k,
            channel=st.name,
            time_s=buf.t[i0:i1].copy(),
            strain_ue=buf.x[i0:i1, st.col].copy(),
            theta_rad=np.asarray(theta, float),  # (every caller's is a fresh array)
            t_peak_s=float(t_pk),
            dt_turn_s=float(dt_turn),
            angle_referenced=referenced,
            wheel=self.wheel,
            flags=flags,
        )


class _AngleChannel(_Channel):
    __slots__ = ("next_k", "closed_at", "outside")

    def __init__(self, name: str, col: int, mount: float) -> None:
        super().__init__(name, col, mount)
        self.next_k: int | None = None  # next revolution to emit
        self.closed_at: int | None = None  # absolute index after a window closed on a prediction
        self.outside = 0  # samples that fell in no window (a prediction undone: see window_end)


def close_margin(dt_s: np.ndarray | float, alpha_rad_s2: float) -> np.ndarray | float:
    """How far past a window's end (rad) the predicted next sample must lie to close the window.

    The angle reference reaches the segmenter as the DAQ's per-sample extrapolation of the node's
    ``ITIRE_ANGLE`` points (``ANGLE`` + ``OMEGA`` at 100 Hz, the angle quantised to
    :data:`ANGLE_RESOLUTION_RAD`). The prediction is ``theta_j + (theta_j - theta_{j-1})``: the
    last step repeated. Between two angle points the DAQ's steps are equal (one ``OMEGA``), so
    the prediction is exact to rounding; within one sample period the wheel itself can change
    its step by at most ``alpha dt^2`` (``alpha`` = the deceleration bound over the radius: 3 g
    at 0.23 m is 128 rad/s^2, 1.3e-4 rad at 1 kHz); where a new angle point starts, its
    quantisation moves the angle by up to a bit at each of the two points. The margin is the sum
    of both: ``alpha dt^2 + 2 ANGLE_RESOLUTION_RAD`` (3.2e-4 rad at 1 kHz: 3 % of a step at
    10 km/h, 1 % at 30 km/h, so 97-99 % of the windows close on their last sample).

    What it does not cover: at a new angle point the DAQ's extrapolation from the previous one is
    corrected by the true angle's curvature over one angle-frame interval ``T`` (10 ms),
    ``alpha T^2 / 2``: up to 6.4e-3 rad under 3 g, half a step at 10 km/h. A margin covering that
    would leave a quarter to a half of the windows ending a block waiting for the next one. So
    under hard braking, when an angle point falls on the sample after a window's end, that
    sample may land short of the end: it then belongs to no window (counted,
    :attr:`RevolutionSegmenter.samples_outside`); the window keeps its samples and its end time
    comes from the prediction (wrong by less than one sample period).

    Parameters
    ----------
    dt_s : the last sample period(s), s.
    alpha_rad_s2 : the angular deceleration bound, rad/s^2.
    """
    return alpha_rad_s2 * dt_s * dt_s + 2.0 * ANGLE_RESOLUTION_RAD


class _AngleBlock(NamedTuple):
    """A block's unwrapped angle, ready to store (``src + c``; ``c`` None: ``src`` as it is), with
    its first, second-to-last and last angle (rad) and time (s) as Python floats (NaN for the
    second-to-last of a 1-sample block) and whether both are non-decreasing within it."""

    src: np.ndarray
    c: float | None
    n: int
    psi_first: float
    psi_prev: float
    psi_last: float
    t_first: float
    t_prev: float
    t_last: float
    mono: bool


class AngleStrategy(SegmentationStrategy):
    """``angle``: revolutions cut at exact turns of the reference angle (``angle_rad``)."""

    name = "angle"
    needs_angle = True

    def __init__(
        self, channels: Sequence[tuple[str, int, float]], params: SegmenterParams, wheel: str
    ) -> None:
        super().__init__(channels, params, wheel)
        self._alpha = params.max_decel_mps2 / params.radius_m  # rad/s^2, for close_margin
        # unwrapped reference angle of the buffered samples: _psi, a view of [_pa, _pb) of a
        # preallocated array (as SampleBuffer's), aligned with the buffer
        self._store = np.empty(1024)
        self._pa = self._pb = 0
        self._psi = self._store[:0]
        self._last_psi: tuple[float, float, float] | None = None  # (t, psi, rate) at buffer end
        self._tail: tuple[float, float, float] | None = None  # emit's (last psi, prediction, margin)

    def _channel(self, name: str, col: int, mount: float) -> _AngleChannel:
        return _AngleChannel(name, col, mount)

    def append(self, time_s: np.ndarray, angle_rad: np.ndarray | None) -> None:
        self.write(self.prepare(time_s, angle_rad))

    def prepare(self, time_s: np.ndarray, angle_rad: np.ndarray | None) -> _AngleBlock:
        """The block's angle unwrapped and continued from the buffer's end (the continuation's
        state moves on: call once a block, in order); :meth:`write` stores it."""
        angle = _as_array(angle_rad, _F64)
        # most blocks hold no wrap: np.unwrap's result is then the angle itself (its corrections
        # are all 0), at a tenth of its cost on a 25-sample block. The test on Python floats (the
        # same differences and comparisons as numpy's, a few us less on 25 samples); a block with
        # a non-finite angle takes numpy's test, as before
        a = angle.tolist()
        n = len(a)
        if n < 2:
            src = angle
        elif math.isfinite(sum(a)) and max(map(abs, map(operator.sub, a[1:], a))) < math.pi:
            src = angle
        elif float(np.abs(np.diff(angle)).max()) < math.pi:
            src = angle
        else:
            src = np.unwrap(angle)
        if src is angle:
            first, prev, last = a[0], (a[-2] if n >= 2 else math.nan), a[-1]
        else:
            first, prev, last = float(src[0]), float(src[-2]), float(src[-1])
        t = time_s.tolist()
        t_first, t_end = t[0], t[-1]
        c = None
        if self._last_psi is not None:
            t_last, psi_last, rate = self._last_psi
            predicted = psi_last + rate * (t_first - t_last)
            c = TWO_PI * round((predicted - first) / TWO_PI)
            first, prev, last = first + c, prev + c, last + c
        if n >= 2:
            rate = (last - first) / (t_end - t_first)
        elif self._last_psi is not None:
            rate = self._last_psi[2]
        else:
            rate = 0.0
        self._last_psi = (t_end, last, rate)
        # non-decreasing angle and time within the block (adding c keeps the order)
        u = a if src is angle else src.tolist()
        mono = all(map(operator.le, u, u[1:])) and all(map(operator.le, t, t[1:]))
        return _AngleBlock(src, c, n, first, prev, last, t_first, t[-2] if n >= 2 else math.nan, t_end, mono)

    def write(self, blk: _AngleBlock) -> None:
        """Store a prepared block's angle after the buffered ones."""
        n = blk.n
        if self._pb + n > len(self._store):
            self._store = _moved(self._store, self._pa, self._pb, n)
            self._pa, self._pb = 0, self._pb - self._pa
        b = self._pb
        out = self._store[b : b + n]
        if blk.c is None:
            out[:] = blk.src
        else:
            np.add(blk.src, blk.c, out=out)
        self._pb = b + n
        self._psi = self._store[self._pa : self._pb]

    def all_wait(self, last: float, prev: float, t_last: float, t_prev: float) -> bool:
        """Every channel's pending window cannot close on a buffer ending with these two samples
        (angle, time): what :meth:`emit` would find without building anything."""
        tail = (last, 2.0 * last - prev, close_margin(t_last - t_prev, self._alpha))
        return all(st.next_k is not None and self._cannot_close(st, tail) for st in self.channels)

    def emit(self, buf: SampleBuffer, final: bool) -> list[Revolution]:
        """The revolutions of every channel that the buffer now completes.

        A channel whose pending window cannot close yet (most blocks) is passed over on the
        buffer's last two samples (Python floats), before anything is built for it."""
        psi = self._psi
        out: list[Revolution] = []
        self._tail = None
        if not final and len(psi):
            last = float(psi[-1])
            if len(psi) >= 2:
                reach = 2.0 * last - float(psi[-2])  # the predicted successor of the last sample
                t = buf.t
                margin = close_margin(float(t[-1]) - float(t[-2]), self._alpha)
            else:
                reach, margin = -math.inf, 0.0  # no prediction from one sample
            self._tail = (last, reach, margin)
        for st in self.channels:
            if st.next_k is not None and self._waits(st):
                continue
            out.extend(self._emit_channel(buf, st, final))
        return out

    def _waits(self, st: _AngleChannel) -> bool:
        """Not at the end of the stream, the channel's pending window cannot close on the buffer
        as it is (most blocks): theta_u not needed. Conservative by 1e-9 rad (psi + mount rounds
        differently from theta_u): :meth:`window_end` decides the others. It looks at the last
        sample only, so a window whose early end lies on an earlier sample (the angle's step
        halved within a sample: not a rolling wheel) is emitted with a later block, cut the same."""
        return self._tail is not None and self._cannot_close(st, self._tail)

    def _cannot_close(self, st: _AngleChannel, tail: tuple[float, float, float]) -> bool:
        """The channel's pending window cannot close on a buffer whose last sample is at angle
        ``last`` with the predicted successor ``reach`` and the close margin ``margin`` (``tail``):
        the one rule :meth:`_waits` and :meth:`all_wait` apply."""
        last, reach, margin = tail
        end = TWO_PI * st.next_k + math.pi - st.mount - 1e-9
        return last < end and (not self.params.close_early or reach < end + margin)

    def _emit_channel(self, buf: SampleBuffer, st: _AngleChannel, final: bool) -> list[Revolution]:
        psi = self._psi
        t = buf.t
        if st.next_k is None:
            # the first window fully inside
            st.next_k = int(math.ceil((psi[0] + st.mount + math.pi - 1e-9) / TWO_PI))
        theta_u = psi + st.mount  # unwrapped gauge angle
        out = []
        n = len(theta_u)
        step = float(theta_u[-1] - theta_u[-2]) if n >= 2 else 0.0
        while True:
            if out and self._waits(st):  # the next window (most often incomplete)
                break
            k = st.next_k
            lo, hi = TWO_PI * k - math.pi, TWO_PI * k + math.pi
            i0 = int(theta_u.searchsorted(lo, "left"))
            i1, predicted = self.window_end(theta_u, t, i0, hi)
            if i1 >= n and not predicted:
                # at the end of the stream a window missing less than one sample step is complete
                if not (final and n >= 2 and step > 0 and hi - theta_u[-1] < step):
                    break
                i1 = n
                predicted = True
            st.next_k = k + 1
            if st.closed_at is not None:  # samples between a predicted end and this window
                st.outside += max(0, buf.n0 + i0 - st.closed_at)
            st.closed_at = buf.n0 + i1 if predicted else None
            if i1 - i0 < 8:
                continue
            t_lo = _cross(t, theta_u, i0, lo)
            if predicted:  # extrapolate the end crossing by one step from the last sample
                j = i1 - 1
                tj, th_j, th_p = float(t[j]), float(theta_u[j]), float(theta_u[j - 1])
                t_hi = tj + (hi - th_j) / (th_j - th_p) * (tj - float(t[j - 1]))
            else:
                t_hi = _cross(t, theta_u, i1, hi)
            ic = int(theta_u.searchsorted(TWO_PI * k, "left"))
            t_pk = _cross(t, theta_u, ic, TWO_PI * k)
            dt_turn = t_hi - t_lo
            # reference-equivalent index: r1 passes the centre at theta_u - mount = 2 pi k' ...
            k_ref = int(round((TWO_PI * k - st.mount) / TWO_PI))
            out.append(
                self._revolution(buf, st, k_ref, i0, i1, theta_u[i0:i1] - TWO_PI * k, t_pk, dt_turn, True)
            )
        return out

    def window_end(self, theta_u: np.ndarray, t: np.ndarray, i0: int, hi: float) -> tuple[int, bool]:
        """Where the window from ``i0`` ending at the gauge angle ``hi`` ends.

        The end (exclusive) is the first sample at or past ``hi`` or, before it, the sample after
        the first ``j`` whose predicted successor ``2 theta_j - theta_{j-1}`` lies past ``hi`` by
        more than :func:`close_margin` of its period ``t_j - t_{j-1}`` (with ``close_early``).
        Both look at samples up to ``j`` only, so the live (block by block) and the whole-record
        segmentation cut the same windows wherever the blocks end.

        Parameters
        ----------
        theta_u : (N,) unwrapped gauge angle, rad, increasing.
        t : (N,) time, s.
        i0 : the window's first sample.
        hi : the window's end, rad.

        Returns
        -------
        (end, predicted) : ``end`` N when neither is in the buffer yet; ``predicted`` True when the
        end comes from the prediction (the sample at ``end``, if any, may still lie below ``hi``:
        it then belongs to no window).
        """
        i1 = int(theta_u.searchsorted(hi, "left"))
        if not self.params.close_early:
            return i1, False
        a = max(i0, 1)
        if i1 <= a:
            return i1, False
        th, tt = theta_u[a - 1 : i1], t[a - 1 : i1]
        dt = tt[1:] - tt[:-1]  # np.diff's operation, without its wrapper
        hit = 2.0 * th[1:] - th[:-1] >= hi + close_margin(dt, self._alpha)
        j = int(hit.argmax())  # the first True
        if hit[j]:
            return a + j + 1, True
        return i1, False

    def close_before_gap(self, buf: SampleBuffer) -> list[Revolution]:
        """Every window the buffer holds whole (as at the end of the stream)."""
        return _in_completion_order(self.emit(buf, final=True)) if len(buf) >= 3 else []

    def reset(self, buf: SampleBuffer) -> None:
        self._pa = self._pb = 0
        self._psi = self._store[:0]
        for st in self.channels:
            st.next_k = None
            st.closed_at = None

    def keep_from(self, buf: SampleBuffer) -> int:
        keep = len(buf)
        for st in self.channels:
            if st.next_k is None:
                return 0
            lo = TWO_PI * st.next_k - math.pi - st.mount
            keep = min(keep, int(self._psi.searchsorted(lo, "left")) - 2)
        return keep

    def abandon(self, buf: SampleBuffer, keep_from: int) -> None:
        for st in self.channels:
            st.next_k = None
            st.closed_at = None

    @property
    def samples_outside(self) -> int:
        """Samples that fell in no window: the successor of a window closed on its prediction
        landed short of the window's end (see :func:`close_margin`), summed over the channels."""
        return sum(st.outside for st in self.channels)

    def dropped(self, k: int) -> None:
        self._pa = min(self._pa + k, self._pb)
        self._psi = self._store[self._pa : self._pb]


class _TimingChannel(_Channel):
    __slots__ = ("period", "last_peak", "half", "prev_t", "origin", "tried", "acq_len", "emitted_last")

    def __init__(self, name: str, col: int, mount: float) -> None:
        super().__init__(name, col, mount)
        self.period = math.nan  # samples
        self.last_peak = math.nan  # absolute fractional sample index of the pending peak
        self.half = 1  # half-width (samples) of the peak smoothing / parabola
        self.prev_t = math.nan  # time of the peak before the pending one (acceleration model)
        self.origin = 0  # absolute sample index from which the detector looks (acquisition)
        self.tried = 0  # early period estimates tried from this origin
        self.acq_len = 0  # samples the period was found in (the acquisition window)
        self.emitted_last = False  # the revolution centred on last_peak was emitted early


class TimingStrategy(SegmentationStrategy):
    """``timing``: revolutions between consecutive strain maxima (period-tracking peak detector)."""

    name = "timing"

    def __init__(
        self, channels: Sequence[tuple[str, int, float]], params: SegmenterParams, wheel: str
    ) -> None:
        super().__init__(channels, params, wheel)
        self._passages: dict[int, float] = {}  # revolution index -> reference-equivalent patch time

    def _channel(self, name: str, col: int, mount: float) -> _TimingChannel:
        return _TimingChannel(name, col, mount)

    def append(self, time_s: np.ndarray, angle_rad: np.ndarray | None) -> None:
        pass  # the strain alone says where the revolutions are

    def dropped(self, k: int) -> None:
        pass  # the channels' positions are absolute sample indices

    def _index(self, t_ref: float, dt_turn: float) -> int:
        """Index of the turn whose reference passage is at ``t_ref``.

        The nearest known passage (any channel) gives the index: the same one within half a
        turn, else extrapolated by whole turns from it (at most a few turns away), so a
        changing speed does not accumulate an error. The first passage seen is index 0.
        """
        if not self._passages:
            self._passages[0] = t_ref
            return 0
        k_near, t_near = min(self._passages.items(), key=lambda kv: abs(kv[1] - t_ref))
        k = k_near + int(round((t_ref - t_near) / dt_turn))
        if k not in self._passages:
            self._passages[k] = t_ref
            if len(self._passages) > 256:  # bounded memory for the live service
                for old in sorted(self._passages)[:64]:
                    del self._passages[old]
        return k

    def close_before_gap(self, buf: SampleBuffer) -> list[Revolution]:
        """A pending peak whose whole window precedes the gap is emitted with the last period
        (its closing maximum fell in or after the gap)."""
        out = []
        n = len(buf)
        for st in self.channels:
            if not (math.isfinite(st.last_peak) and math.isfinite(st.period)):
                continue
            p0 = st.last_peak - buf.n0
            if p0 + 0.5 * st.period + 1 < n:
                rev = self._timing_revolution(buf, st, p0, p0 + st.period)
                if rev is not None:
                    out.append(rev)
        return out

    def reset(self, buf: SampleBuffer) -> None:
        for st in self.channels:
            st.last_peak = math.nan  # re-acquire after the gap (the period is kept)
            st.emitted_last = False
            st.prev_t = math.nan
            st.origin = buf.n0

    def keep_from(self, buf: SampleBuffer) -> int:
        keep = len(buf)
        for st in self.channels:
            if not math.isfinite(st.last_peak) or not math.isfinite(st.period):
                i = st.origin - buf.n0 - 2  # still acquiring: keep from its origin
            else:
                i = int(math.floor(st.last_peak - buf.n0 - 0.8 * st.period)) - 2
            keep = min(keep, i)
        return keep

    def abandon(self, buf: SampleBuffer, keep_from: int) -> None:
        for st in self.channels:
            st.last_peak = math.nan
            st.emitted_last = False
            st.prev_t = math.nan
            st.origin = max(st.origin, buf.n0 + keep_from)

    def _emit_channel(self, buf: SampleBuffer, st: _TimingChannel, final: bool) -> list[Revolution]:
        p = self.params
        t, x = buf.t, buf.x[:, st.col]
        n = len(t)
        dt = float((t[-1] - t[0]) / (n - 1))
        lo = max(3, int(TWO_PI * p.radius_m / p.speed_range_mps[1] / dt))
        hi = int(math.ceil(TWO_PI * p.radius_m / p.speed_range_mps[0] / dt))
        n_init = max(8, int(round(p.init_s / dt)) + 1)
        while not math.isfinite(st.period):
            # the period from the channel's usable data (st.origin on): first early, from the
            # windows of _early_lengths(lo) as soon as they are filled (accepted when the
            # autocorrelation reaches EARLY_MIN_CORR, a rolling tire's ~0.99, and the window
            # holds two of the periods found: the first revolution within ~2 revolutions of
            # data), then from init_s; without a convincing period there (standstill,
            # noise), slide by init_s / 4. The windows do not depend on how data arrive.
            o = max(0, st.origin - buf.n0)
            avail = n - o
            lengths = _early_lengths(lo, n_init)
            while st.tried < len(lengths) and lengths[st.tried] <= avail:
                L = lengths[st.tried]
                st.tried += 1
                seg = x[o : o + L]
                per = estimate_period(seg, lo, min(hi, L // 2 - 2), min_corr=EARLY_MIN_CORR)
                if math.isfinite(per) and L >= 2.0 * per + 4:
                    st.period, st.half, st.acq_len = per, _peak_half_width(seg, per), L
                    break
            if math.isfinite(st.period):
                break
            if avail < n_init and not final:
                return []
            seg = x[o : o + min(n_init, avail)]
            st.period = estimate_period(seg, lo, min(hi, len(seg) // 2))
            if math.isfinite(st.period):
                st.half = _peak_half_width(seg, st.period)
                st.acq_len = len(seg)
                break
            if avail <= n_init:
                return []
            st.origin = buf.n0 + o + max(1, n_init // 4)
            st.tried = 0
        x0 = max(0, st.origin - buf.n0)
        out = []
        while True:
            T = st.period
            half = st.half
            if not math.isfinite(st.last_peak):
                peaks = self._acquire(x, x0, st.acq_len or n_init, T, half, final)
                if not peaks:
                    return out
                got = 0
                for p0, p1 in zip(peaks[:-1], peaks[1:], strict=True):
                    st.period = p1 - p0
                    rev = self._timing_revolution(buf, st, p0, p1)
                    if rev is not None:
                        out.append(rev)
                        got += 1
                if got == 0 and len(peaks) >= 2:
                    # the first peak's window starts before the data: the revolution centred on
                    # the last peak, timed by the period behind it, comes out now instead of a
                    # period later (the first estimate within ~2 revolutions of data)
                    q0, q1 = peaks[-2], peaks[-1]
                    rev = self._timing_revolution(buf, st, q1, 2.0 * q1 - q0)
                    if rev is not None:
                        out.append(rev)
                        st.emitted_last = True
                st.last_peak = peaks[-1] + buf.n0
                continue
            a = int(math.floor(st.last_peak - buf.n0 + 0.5 * T))
            b = int(math.ceil(st.last_peak - buf.n0 + 1.5 * T))
            if b + half + 1 > n:
                # incomplete search window: search what there is once it reaches past the
                # expected peak (1.1 periods; 1.25 at the end of the stream); a maximum still
                # rising at the end of the data is at the search edge (None): wait for more
                reach = 1.25 if final else 1.1
                if (n - 1) < st.last_peak - buf.n0 + reach * T + half:
                    break
            nxt = self._best_peak(x, a, min(b, n - 1), half)
            if nxt is None:
                break
            p0, p1 = st.last_peak - buf.n0, nxt
            st.last_peak = p1 + buf.n0
            st.period = p1 - p0
            if st.emitted_last:  # the revolution centred on p0 is out already
                st.emitted_last = False
                continue
            rev = self._timing_revolution(buf, st, p0, p1)
            if rev is not None:
                out.append(rev)
        return out

    def _acquire(self, x: np.ndarray, x0: int, n_init: int, T: float, half: int, final: bool) -> list[float]:
        """First peaks of a channel: an anchor in the last period of the acquisition window
        (where the period was found, so the signal is there), then backwards to the start
        while the maxima stay comparable to the anchor (not noise before the wheel rolled)."""
        n = len(x)
        if n - x0 < n_init and not final:
            return []
        end = min(n, x0 + n_init)
        anchor = self._best_peak(x, max(x0, int(end - 1.5 * T)), int(end - 0.5 * T), half)
        if anchor is None:
            anchor = self._best_peak(x, x0, x0 + int(T), half)
        if anchor is None:
            return []
        base = float(np.median(x[x0:end]))

        def height(q: float) -> float:
            i = int(round(q))
            return float(np.mean(x[max(0, i - half) : i + half + 1])) - base

        h0 = height(anchor)
        peaks = [anchor]
        while True:
            a, b = int(math.floor(peaks[0] - 1.5 * T)), int(math.ceil(peaks[0] - 0.5 * T))
            if b - max(a, x0) < 3:
                break
            q = self._best_peak(x, max(a, x0), b, half)
            if q is None or height(q) < 0.15 * h0:
                break
            peaks.insert(0, q)
        return peaks

    def _best_peak(self, x: np.ndarray, a: int, b: int, half: int) -> float | None:
        """Best maximum of ``x[a:b]`` (smoothed for the search), refined; None at an edge."""
        a = max(a, 0)
        if b - a < 3:
            return None
        w = max(1, half)
        lo, hi = max(0, a - w), min(len(x), b + w)
        seg = x[lo:hi]
        if w > 1:
            seg = np.convolve(seg, np.ones(w) / w, mode="same")
        j = int(np.argmax(seg[a - lo : b - lo])) + a
        if j <= a or j >= b - 1:
            return None  # the best value sits at the search edge: not a maximum
        if not self.params.refine:
            # literal recipe: the largest raw sample near the smoothed maximum
            k0, k1 = max(0, j - w), min(len(x), j + w + 1)
            return float(k0 + int(np.argmax(x[k0:k1])))
        return refine_peak(x, j, half)

    def _timing_revolution(
        self, buf: SampleBuffer, st: _TimingChannel, p0: float, p1: float
    ) -> Revolution | None:
        t = buf.t
        idx = np.arange(len(t), dtype=float)
        if self.params.refine:
            t0 = float(np.interp(p0, idx, t))
            if p1 <= len(t) - 1:
                t1 = float(np.interp(p1, idx, t))
            else:  # closing a revolution at a gap with the last period
                t1 = t0 + (p1 - p0) * float((t[-1] - t[0]) / (len(t) - 1))
            c1, c2 = _angle_model(st.prev_t, t0, t1)
            st.prev_t = t0
            u_lo, u_hi = _angle_time(c1, c2, -math.pi), _angle_time(c1, c2, math.pi)
            dt_turn = u_hi - u_lo
            i0 = int(np.searchsorted(t, t0 + u_lo, "left"))
            i1 = int(np.searchsorted(t, t0 + u_hi, "left"))
            ts = (t[-1] - t[0]) / (len(t) - 1)
            if (i0 == 0 and t[0] > t0 + u_lo + 0.5 * ts) or i1 >= len(t):
                return None
            u = t[i0:i1] - t0
            theta = c1 * u + c2 * u * u
            t_pk = float(t0)
        else:
            k0, k1 = int(round(p0)), int(round(p1))
            N = k1 - k0
            i0 = k0 - N // 2
            i1 = i0 + N
            if i0 < 0 or i1 > len(t):
                return None
            theta = TWO_PI * (np.arange(i0, i1) - k0) / N
            dt_turn = float(N * (t[-1] - t[0]) / (len(t) - 1))
            t_pk = float(t[k0])
        if i1 - i0 < 8:
            return None
        k = self._index(t_pk + st.mount * dt_turn / TWO_PI, dt_turn)
        return self._revolution(buf, st, k, i0, i1, theta, t_pk, dt_turn, False)


_F64, _BOOL = np.dtype(float), np.dtype(bool)


def _moved(arr: np.ndarray, a: int, b: int, n: int) -> np.ndarray:
    """A new array (``arr``'s dtype and trailing shape) holding ``arr[a:b]`` at its start, with room
    for ``n`` more rows and for as many again as it holds (a whole record in one block: no more)."""
    m = b - a
    out = np.empty((max(len(arr), 2 * m + n), *arr.shape[1:]), arr.dtype)
    out[:m] = arr[a:b]
    return out


def _as_array(a, dtype: np.dtype) -> np.ndarray:
    """``np.asarray(a, dtype)``, returning a block's own arrays without a numpy call (each costs
    microseconds when the process wakes up for a block)."""
    if type(a) is np.ndarray and a.dtype is dtype:
        return a
    return np.asarray(a, dtype)


def _in_completion_order(revs: list[Revolution]) -> list[Revolution]:
    revs.sort(key=lambda r: (r.t_end_s, r.channel))
    return revs


#: the strategies by ``SegmenterParams.mode`` (``auto`` picks one from the first block)
STRATEGIES: dict[str, type[SegmentationStrategy]] = {"angle": AngleStrategy, "timing": TimingStrategy}


def make_strategy(
    mode: str, channels: Sequence[tuple[str, int, float]], params: SegmenterParams, wheel: str = "w1"
) -> SegmentationStrategy:
    """The strategy named ``mode`` (``angle`` or ``timing``) for ``channels`` (name, column, mount)."""
    try:
        cls = STRATEGIES[mode]
    except KeyError:
        raise EstimationError(f"segmentation mode {mode!r}: expected auto, angle or timing") from None
    return cls(channels, params, wheel)


class RevolutionSegmenter:
    """Incremental segmenter of the channels of one wheel.

    Feed it blocks with :meth:`process` (or :meth:`process_block` for a
    :class:`~itire.records.SampleBlock`); each call returns the revolutions completed so
    far (all channels, in time order of completion). :meth:`flush` ends the stream. It holds
    the :class:`SampleBuffer` (trimmed to what pending revolutions need, at most
    ``params.max_buffer_s``) and a :class:`SegmentationStrategy` that cuts it: the one of
    ``params.mode`` (:func:`make_strategy`), or with ``auto`` the angle strategy when the first
    block carries the angle reference, else the timing one.

    Parameters
    ----------
    channels : names of the columns of the blocks.
    layout : gives each channel's mounting angle (rad).
    params : detector settings.
    wheel : label copied into the revolutions.
    select : the channels to segment (default: all).
    """

    #: angle mode: a block that closes no window waits outside the buffer (:meth:`_defer`); the
    #: cut is the same either way (False: every block written at once, as before)
    defer_quiet = True

    def __init__(
        self,
        channels: Sequence[str],
        layout: SensorLayout = DEFAULT_LAYOUT,
        params: SegmenterParams | None = None,
        wheel: str = "w1",
        select: Sequence[str] | None = None,
    ) -> None:
        self.channels = tuple(channels)
        self.params = params or SegmenterParams()
        self.wheel = wheel
        names = self.channels if select is None else tuple(select)
        self._selected = []
        for name in names:
            try:
                mount = layout.mount_angle(name)
            except KeyError:
                mount = 0.0
            self._selected.append((name, self.channels.index(name), mount))
        self.strategy: SegmentationStrategy | None = None
        if self.params.mode != "auto":
            self.strategy = make_strategy(self.params.mode, self._selected, self.params, wheel)
        self.buffer = SampleBuffer(len(self.channels))
        self.blocks_without_angle = 0  # angle mode: blocks that came without the angle (skipped)
        # angle mode: quiet blocks not yet in the buffer (see _defer), and what is known of the
        # held + deferred samples: both non-decreasing, the first time, the last two (psi, t)
        self._deferred: list[tuple[np.ndarray, np.ndarray, np.ndarray, _AngleBlock]] = []
        self._n_deferred = 0
        self._mono = True
        self._t_start = math.nan
        self._end: tuple[float, float, float, float] | None = None  # (psi_prev, psi, t_prev, t)

    @property
    def mode(self) -> str | None:
        """``"angle"`` or ``"timing"`` once known."""
        return None if self.strategy is None else self.strategy.name

    @property
    def buffered(self) -> int:
        """Samples held now (in :attr:`buffer` or in blocks not yet written into it)."""
        return len(self.buffer) + self._n_deferred

    @property
    def samples_outside(self) -> int:
        """Angle mode: samples that fell in no window (a window closed on its last sample's
        predicted successor, which then landed short of its end: :func:`close_margin`)."""
        return 0 if self.strategy is None else self.strategy.samples_outside

    # ------------------------------------------------------------------ input
    def process_block(self, block: SampleBlock) -> list[Revolution]:
        return self.process(block.time_s, block.strain_ue, block.angle_rad, block.saturated, block.gap_before)

    def process(
        self,
        time_s: np.ndarray,
        strain_ue: np.ndarray,
        angle_rad: np.ndarray | None = None,
        saturated: np.ndarray | None = None,
        gap_before: bool = False,
    ) -> list[Revolution]:
        """Append samples ``(N,)`` times and ``(N, C)`` strain; return completed revolutions.

        The arrays may be kept as they are until a later call (a quiet block, see
        :attr:`defer_quiet`): do not modify them afterwards."""
        time_s = _as_array(time_s, _F64)
        shape = (len(time_s), len(self.channels))
        strain_ue = _as_array(strain_ue, _F64)
        if strain_ue.shape != shape:
            strain_ue = strain_ue.reshape(shape)
        if self.strategy is None:
            mode = "angle" if angle_rad is not None else "timing"
            self.strategy = make_strategy(mode, self._selected, self.params, self.wheel)
        strategy, buf = self.strategy, self.buffer
        if strategy.needs_angle and angle_rad is None:
            # a live block without the angle (e.g. just after a node restart): like a gap, the
            # buffered revolutions are closed and the block is not segmented (counted)
            self.blocks_without_angle += 1
            self._write_deferred()
            closed = self._close_before_gap() if len(buf) else []
            self._drop_buffer()
            return closed
        sat = np.zeros(strain_ue.shape, bool) if saturated is None else _as_array(saturated, _BOOL)
        closed: list[Revolution] = []
        if gap_before and (len(buf) or self._deferred):
            self._write_deferred()
            closed = self._close_before_gap()
            self._drop_buffer()
        if isinstance(strategy, AngleStrategy):
            blk = strategy.prepare(time_s, angle_rad)
            if self.defer_quiet and not gap_before and self._defer(blk):
                self._deferred.append((time_s, strain_ue, sat, blk))
                self._n_deferred += blk.n
                self._held(blk)
                return []
            self._write_deferred()
            strategy.write(blk)
            self._held(blk)
        else:
            strategy.append(time_s, angle_rad)
        buf.append(time_s, strain_ue, sat)
        return closed + self._emit(final=False)

    def flush(self) -> list[Revolution]:
        """End of stream: emit what the buffered data still complete."""
        self._write_deferred()
        return self._emit(final=True)

    # ------------------------------------------------------------------ internals
    def _close_before_gap(self) -> list[Revolution]:
        return self.strategy.close_before_gap(self.buffer)

    def _drop_buffer(self) -> None:
        buf = self.buffer
        n = len(buf)
        buf.drop(n)
        self.strategy.dropped(n)
        self.strategy.reset(buf)
        self._mono, self._t_start, self._end = True, math.nan, None

    def _held(self, blk: _AngleBlock) -> None:
        """A block joined the held samples (buffer or deferred): the monotony, start and end."""
        end = self._end
        if end is None:
            self._mono, self._t_start = blk.mono, blk.t_first
        else:
            self._mono = self._mono and blk.mono and blk.psi_first >= end[1] and blk.t_first >= end[3]
        if blk.n >= 2:
            self._end = (blk.psi_prev, blk.psi_last, blk.t_prev, blk.t_last)
        else:
            self._end = (end[1] if end else math.nan, blk.psi_last, end[3] if end else math.nan, blk.t_last)

    def _defer(self, blk: _AngleBlock) -> bool:
        """A block that closes no window can wait outside the buffer (angle mode, most blocks).

        Written into the buffer later (:meth:`_write_deferred`, with the one trim the blocks
        in between would have made), it gives the same cuts: only while the held samples and the
        block are non-decreasing in angle and time (the searches then find the same samples
        whatever the buffer holds before them, and the trims in between would have dropped only
        samples no window needs, up to the last one's keep point), while every channel's window
        is pending and cannot close on the block's last samples (the test :meth:`emit` makes
        first), and while the held samples span at most ``max_buffer_s`` (so the trims in between
        would not have abandoned anything)."""
        end = self._end
        if end is None or not (self._mono and blk.mono):
            return False
        if blk.psi_first < end[1] or blk.t_first < end[3] or len(self.buffer) + self._n_deferred < 2:
            return False
        if not blk.t_last - self._t_start <= self.params.max_buffer_s:
            return False
        if blk.n >= 2:
            prev, t_prev = blk.psi_prev, blk.t_prev
        else:
            prev, t_prev = end[1], end[3]
        return self.strategy.all_wait(blk.psi_last, prev, blk.t_last, t_prev)

    def _write_deferred(self) -> None:
        """Write the deferred blocks into the buffer and make the trim their processing would have
        made (see :meth:`_defer`)."""
        if not self._deferred:
            return
        strategy, buf, held = self.strategy, self.buffer, self._deferred
        for time_s, strain_ue, sat, blk in held:
            strategy.write(blk)
            buf.append(time_s, strain_ue, sat)
        self._deferred = []
        self._n_deferred = 0
        self._trim()

    def _emit(self, final: bool) -> list[Revolution]:
        if self.strategy is None or len(self.buffer) < 3:
            return []
        out = _in_completion_order(self.strategy.emit(self.buffer, final))
        self._trim()
        return out

    def _trim(self) -> None:
        buf, strategy = self.buffer, self.strategy
        n = len(buf)
        keep_from = max(0, min(n, strategy.keep_from(buf)))
        span = self.params.max_buffer_s
        if n and buf.t[-1] - buf.t[keep_from] > span:
            # a revolution longer than max_buffer_s (standstill, no periodic signal): abandon the
            # pending ones and keep the newest half of the buffer (bounded memory)
            keep_from = int(np.searchsorted(buf.t, buf.t[-1] - 0.5 * span, "left"))
            strategy.abandon(buf, keep_from)
        if keep_from > 0:
            buf.drop(keep_from)
            strategy.dropped(keep_from)
            if len(buf):
                self._t_start = float(buf.t[0])
            else:
                self._mono, self._t_start, self._end = True, math.nan, None


def _angle_model(t_prev: float, t0: float, t1: float) -> tuple[float, float]:
    """``theta(u) = c1 u + c2 u^2`` (u = t - t0) through the peaks: -2 pi at ``t_prev``, 0 at
    ``t0``, 2 pi at ``t1`` (constant acceleration); linear when ``t_prev`` is unknown."""
    ub = t1 - t0
    ua = t_prev - t0
    if not math.isfinite(t_prev) or not (0.5 * ub < -ua < 1.5 * ub):
        return TWO_PI / ub, 0.0
    det = ua * ub * ub - ub * ua * ua
    c1 = (-TWO_PI * ub * ub - TWO_PI * ua * ua) / det
    c2 = (TWO_PI * ua + TWO_PI * ub) / det
    return float(c1), float(c2)


def _angle_time(c1: float, c2: float, theta: float) -> float:
    """The ``u`` at which ``c1 u + c2 u^2 = theta`` (the root near ``theta / c1``)."""
    disc = c1 * c1 + 4.0 * c2 * theta
    if c2 == 0.0 or disc <= 0:
        return theta / c1
    return 2.0 * theta / (c1 + math.sqrt(disc))


def _early_lengths(lo: int, n_init: int) -> list[int]:
    """Window lengths (samples) of the early period estimates: from two of the shortest
    plausible periods, growing by 1/32, up to ``n_init``."""
    out = []
    L = max(16, 2 * lo + 8)
    while L < n_init:
        out.append(L)
        L = int(math.ceil(L * 1.03125))
    return out


def _peak_half_width(x: np.ndarray, period: float) -> int:
    """Half-width (samples) for smoothing the search and fitting the peak parabola.

    A sinusoid-like strain (the printed model: mostly n = 1) has a broad maximum: a wide
    fit (T/8) averages the noise; a sharp bending peak gets a narrow one (T/60).
    """
    m = int(min(len(x), 4 * period))
    n_per = max(1, int(m // period))
    m = int(n_per * period)
    seg = x[:m] - np.mean(x[:m])
    ph = 2 * np.pi * np.arange(m) / period
    a, b = 2 * np.mean(seg * np.cos(ph)), 2 * np.mean(seg * np.sin(ph))
    rms = float(np.sqrt(np.mean(seg * seg)))
    share = math.hypot(a, b) / math.sqrt(2.0) / rms if rms > 0 else 0.0
    return max(1, int(round(period / (8 if share > 0.8 else 60))))


def _cross(t: np.ndarray, theta: np.ndarray, i: int, level: float) -> float:
    """Time at which ``theta`` (increasing) crosses ``level`` between samples i-1 and i."""
    if i <= 0:
        return float(t[0])
    if i >= len(t):
        return float(t[-1])
    th0, th1 = float(theta[i - 1]), float(theta[i])  # Python floats: numpy's scalar arithmetic is
    t0 = float(t[i - 1])  # slower, with the same IEEE results
    f = (level - th0) / (th1 - th0) if th1 != th0 else 0.0
    return t0 + f * (float(t[i]) - t0)


def segment_record(
    record: StrainRecord,
    channels: Sequence[str] | None = None,
    layout: SensorLayout = DEFAULT_LAYOUT,
    params: SegmenterParams | None = None,
    wheel: str = "w1",
    saturated: np.ndarray | None = None,
) -> dict[str, list[Revolution]]:
    """Cut a whole record into revolutions, per channel (pure; built on the segmenter).

    Parameters
    ----------
    record : the strain record (its ``angle_rad``, when present, is used in ``auto`` mode).
    channels : channels to segment (default: all).
    saturated : (N, C) bool, samples at the ADC rails: a revolution holding any of them is
        flagged ``saturated`` (as the live path does from the DAQ's counts).

    Returns
    -------
    ``{channel: [Revolution, ...]}`` in time order.
    """
    seg = RevolutionSegmenter(record.channels, layout, params, wheel, select=channels)
    if seg.mode == "angle" and record.angle_rad is None:
        where = record.source or "record"
        raise EstimationError(f"{where}: angle segmentation needs the angle reference (angle_rad)")
    revs = seg.process(record.time_s, record.strain_ue, record.angle_rad, saturated)
    revs += seg.flush()
    out: dict[str, list[Revolution]] = {c: [] for c in (channels or record.channels)}
    for r in revs:
        out[r.channel].append(r)
    for v in out.values():
        v.sort(key=lambda r: r.t_peak_s)
    return out
