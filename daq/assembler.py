"""Frames -> SampleBlocks: the decode path shared by live acquisition and replay (no python-can here).

:class:`FrameProcessor` takes batches of raw frames ``(timestamp, arbitration_id, dlc, data,
is_error_frame)``, decodes them with :mod:`itire.daq.codec` (vectorised) and routes each node's rows
to its wheel's :class:`WheelAssembler`, which

* unwraps the 16-bit sample counter (relative to the highest counter seen; batches are
  processed in chunks far shorter than the 32768-sample ambiguity);
* drops and counts duplicates (the same rosette frame of the same sample twice), counts
  out-of-order frames (a counter below one already seen for the same rosette; still used
  when it arrives within the reorder window) and late frames (arriving after their sample
  was declared missing);
* holds samples for ``reorder_window`` samples, then finalises them: a sample with every
  expected rosette frame is emitted, an incomplete one is *missing* (never filled);
* splits the output at every missing run: a :class:`~itire.records.SampleBlock` never spans a
  gap and the one after a gap has ``gap_before=True``; each gap is a ``"gap"`` event with its
  missing-sample count;
* judges every counter jump with the host's arrival time (strain and angle frames together,
  in arrival order): a frame more than the reorder window away from the stream is held until
  ``confirm_frames`` frames agree with it or with the stream. A lone frame is a *stray*
  (``"stray"`` event; dropped, or handled as late/duplicate when it lies behind), never the new
  reference. A confirmed jump is a forward gap when the counter advance matches the elapsed
  arrival time times the sample rate (the counter may not run ahead of the arrival time by more
  than ``time_slack_s``; several counter wraps are resolved this way too; when they disagree by
  more than 20 ms the time anchor restarts after the gap), otherwise a node restart
  (``"node_restart"``: everything pending is flushed, the counter and time references and the
  angle points restart at the new frame, and nothing after it is lost). A stream whose arrival
  time jumps ``stall_slack_s`` further than its counter (a node that froze and resumed) is a
  ``"node_stall"``: the time anchor restarts and the next block has ``gap_before``;
* converts counts to microstrain (:mod:`itire.daq.conversion`), flags saturated samples;
* times samples from the counter: ``t = t_anchor + (u - u_anchor) / fs``, the anchor from
  the host timestamps by a robust low-quantile fit (host timestamps jitter ~1 ms and are
  late, never early), tracked slowly and by at most a quarter sample per batch so times stay
  strictly increasing;
* extrapolates the angle reference to each sample from the last angle point at or before it
  (``OMEGA`` of the angle frame, or the slope between the last two points for FD frames).

Nothing a frame contains raises: unknown IDs, wrong DLCs, error frames are only counted.
"""

from __future__ import annotations

import bisect
import itertools
import math
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from itire.daq.clock import WallClockSteps
from itire.daq.codec import Contract, pack_payloads
from itire.daq.conversion import Conversion, measure_zero
from itire.records import DaqEvent, SampleBlock

TWO_PI = 2.0 * math.pi
CAN_ERR_BUSOFF = 0x40  # SocketCAN error class bit in an error frame's ID
STRAIN, ANGLE = 0, 1  # Frames.kind


@dataclass(frozen=True, slots=True)
class Frames:
    """One node's counter-carrying frames in arrival order (strain and angle rows interleaved).

    ``kind`` (n,) STRAIN or ANGLE; ``counter`` (n,) uint16; ``ts`` (n,) host arrival time, s;
    strain rows: ``rosette`` (n,) 0..2, ``counts`` (n, 3) int16; angle rows: ``angle_rad`` (n,)
    rad, ``index_count`` (n,) revolutions (uint16), ``omega`` (n,) rad/s (NaN: unknown). The
    fields of the other kind hold zeros.
    """

    kind: np.ndarray
    counter: np.ndarray
    ts: np.ndarray
    rosette: np.ndarray
    counts: np.ndarray
    angle_rad: np.ndarray
    index_count: np.ndarray
    omega: np.ndarray

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    def take(self, sel) -> Frames:
        return Frames(*(getattr(self, f)[sel] for f in self.__slots__))

    @classmethod
    def concat(cls, parts: Sequence[Frames]) -> Frames:
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.__slots__))

    @classmethod
    def build(cls, s_order, s_rosette, s_counter, s_counts, s_ts, a_order=None, a_counter=None,
              a_angle=None, a_index=None, a_omega=None, a_ts=None) -> Frames:  # fmt: skip
        """Strain rows and angle rows, each with its arrival rank (``*_order``), merged in arrival order."""
        ns = s_counter.shape[0]
        na = 0 if a_counter is None else a_counter.shape[0]
        n = ns + na
        kind = np.zeros(n, np.int8)
        kind[ns:] = ANGLE
        counter = np.zeros(n, np.uint16)
        ts = np.zeros(n, np.float64)
        rosette = np.zeros(n, np.int64)
        counts = np.zeros((n, 3), np.int16)
        angle = np.zeros(n, np.float64)
        index = np.zeros(n, np.uint16)
        omega = np.zeros(n, np.float64)
        counter[:ns], ts[:ns], rosette[:ns], counts[:ns] = s_counter, s_ts, s_rosette, s_counts
        order = np.asarray(s_order)
        if na:
            counter[ns:], ts[ns:], angle[ns:] = a_counter, a_ts, a_angle
            index[ns:], omega[ns:] = a_index, a_omega
            order = np.concatenate([order, np.asarray(a_order)])
        fr = cls(kind, counter, ts, rosette, counts, angle, index, omega)
        if na and ns:
            fr = fr.take(np.argsort(order, kind="stable"))
        return fr


#: event kinds a stream of garbage frames can raise once per frame: rate-limited per wheel and kind
LIMITED_KINDS = frozenset(
    {"node_state", "node_saturation", "excitation", "excitation_ok", "status_lost", "stray", "malformed",
     "error_frame", "bus_off", "duplicate", "late", "out_of_order", "saturated"}
)  # fmt: skip


class EventLog(deque):
    """A bounded deque of DaqEvents that counts every event and calls ``listener`` on append.

    Rate limit per cause: of the :data:`LIMITED_KINDS`, at most ``burst`` events per wheel and
    kind pass in ``interval_s`` (event time); the rest are held back and summed into one event
    of that kind when the interval is over (or at :meth:`release`), whose ``count`` is the sum of
    their counts and whose ``detail`` says how many were merged. So garbage status frames give a
    few lines a second, not one per frame, and no count is lost. ``burst=None``: no limit.
    """

    def __init__(self, maxlen: int = 100_000, burst: int | None = 5, interval_s: float = 1.0) -> None:
        super().__init__(maxlen=maxlen)
        self.total = 0
        self.listener = None
        self.burst = burst
        self.interval_s = float(interval_s)
        self.suppressed = 0  # events merged into summaries
        self._windows: dict[tuple, list] = {}  # (wheel, kind) -> [t0, passed, held events, held count]

    def append(self, event: DaqEvent) -> None:
        if self.burst is not None and event.kind in LIMITED_KINDS:
            key = (event.wheel, event.kind)
            w = self._windows.get(key)
            if w is None or event.time_s - w[0] >= self.interval_s or event.time_s < w[0]:
                if w is not None:
                    self._summary(key, w, event.time_s)
                w = self._windows[key] = [event.time_s, 0, 0, 0]
            if w[1] >= self.burst:
                w[2] += 1
                w[3] += event.count
                self.suppressed += 1
                return
            w[1] += 1
        self._add(event)

    def _add(self, event: DaqEvent) -> None:
        super().append(event)
        self.total += 1
        if self.listener is not None:
            self.listener(event)

    def _summary(self, key: tuple, w: list, t: float) -> None:
        if w[2]:
            wheel, kind = key
            detail = f"{w[2]} further {kind} events in {self.interval_s:g} s merged (rate limit)"
            self._add(DaqEvent(float(t), kind, wheel, int(w[3]), detail))
            w[2] = w[3] = 0

    def release(self, t: float | None = None) -> None:
        """Emit the summaries still held back (end of stream)."""
        for key, w in list(self._windows.items()):
            self._summary(key, w, w[0] + self.interval_s if t is None else t)
        self._windows.clear()


#: the ufuncs' reductions called directly (``ndarray.sum``/``any``/``min``/``max`` go through a
#: Python wrapper each: a microsecond per call on the arrays of tens of elements of a batch)
_sum, _any, _min, _max = np.add.reduce, np.logical_or.reduce, np.minimum.reduce, np.maximum.reduce


def _rep(values: list, counts: list) -> np.ndarray:
    """``np.repeat(values, counts)`` of Python lists through the array's own method (``np.repeat``
    of a list takes a Python detour through ``asarray``)."""
    return np.array(values).repeat(counts)


def _low_quantile(x: np.ndarray, q: float = 0.1) -> float:
    """The ``q`` quantile (lower order statistic) of ``x``: robust to late timestamps, cheap."""
    k = int(q * (x.shape[0] - 1))
    return float(np.partition(x, k)[k])


def _unwrap(raw: np.ndarray, ref: int) -> np.ndarray:
    """16-bit values -> int64 nearest to ``ref`` (each within [ref - 32768, ref + 32767])."""
    d = (raw.astype(np.int64) - (ref & 0xFFFF) + 32768) % 65536 - 32768
    return ref + d


def _unwrap_list(raw: list[int], ref: int) -> list[int]:
    """:func:`_unwrap` of Python ints (a few values a wheel and batch: no numpy call)."""
    m = (ref & 0xFFFF) - 32768
    return [ref + (c - m) % 65536 - 32768 for c in raw]


def _ranges(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """``concatenate([arange(s, s + n) for s, n in zip(starts, lengths)])`` in three numpy calls
    (int64; empty ranges allowed)."""
    total = int(_sum(lengths))
    if total == 0:
        return np.zeros(0, np.int64)
    offsets = lengths.cumsum() - lengths
    return (np.asarray(starts, np.int64) - offsets).repeat(lengths) + np.arange(total, dtype=np.int64)


def _contiguous(cands: list[tuple], lo: int, hi: int, n: int) -> bool:
    """Whether the slices ``(c[lo], c[hi])`` of ``cands`` tile ``0..n`` in order."""
    return (
        cands[0][lo] == 0
        and cands[-1][hi] == n
        and all(b[lo] == a[hi] for a, b in zip(cands[:-1], cands[1:], strict=True))
    )


class _NodePlan(NamedTuple):
    """One wheel's share of a batch, computed for all wheels at once by
    :meth:`FrameProcessor._batch` and taken by :meth:`WheelAssembler._commit_batch`.

    ``n`` strain frames continuing the stream at key index ``start`` (``u * 3 + rosette``);
    ``t_max`` the newest arrival time, s; ``pending`` the new ``(p_u, p_k, p_c, p_t)``;
    ``angles`` the angle points after the batch ``(a_u, a_th, a_om, a_index, a_nan)`` (None:
    unchanged); ``emit`` the final samples (None: none) ``(cu, cu0, times, counts, strain,
    saturated, angle, t_anchor, u_anchor)``: counters (m,) (the first, ``cu0``, as a Python int),
    times (m,) s, counts (m, 9) int16, microstrain (m, 9) before the zero, saturated (m, 9) bool
    (None: to be computed), angle (m,) rad or None, and the time anchor after them.
    """

    n: int
    start: int
    t_max: float
    pending: tuple
    angles: tuple | None
    emit: tuple | None


@dataclass(frozen=True, slots=True)
class WheelSpec:
    """What the assembler needs of a wheel (built from :class:`itire.config.WheelConfig`)."""

    name: str
    node: int
    sample_rate_hz: float
    channels: tuple[str, ...]
    columns: tuple[int, ...]  # channel j -> column of the node's 9-column count array
    conversion: Conversion
    zero_mode: str = "none"
    zero_samples: int = 500

    @classmethod
    def from_config(cls, w, contract: Contract) -> WheelSpec:
        cols = tuple(contract.strain_signals.index(s) for s in w.signals)
        conv = Conversion(
            tuple(w.bridges), np.asarray(w.zero_ue if w.zero_mode == "config" else [0.0] * len(cols))
        )
        return cls(w.name, w.node, w.sample_rate_hz, w.channels, cols, conv, w.zero_mode, w.zero_samples)

    @property
    def rosettes(self) -> tuple[int, ...]:
        return tuple(sorted({c // 3 for c in self.columns}))


class WheelAssembler:
    """Per-wheel sample assembly (see the module docstring). Stateful; one per node."""

    CHUNK = 8192  # rows per internal step (<< 32768 samples of counter ambiguity)
    #: take :meth:`_feed_clean` for clean chunks (tests compare with it switched off)
    clean_path = True

    def __init__(
        self, spec: WheelSpec, reorder_window: int = 32, events=None, stats=None, time_slack_s: float = 0.25,
        confirm_frames: int = 8, stall_slack_s: float = 1.0,
    ) -> None:  # fmt: skip
        self.spec = spec
        self.window = int(reorder_window)
        #: largest disagreement, s, between a counter jump and the arrival time that is still a gap
        self.time_slack_s = float(time_slack_s)
        #: arrival-time jump, s, beyond the counter's that is a stall (host latency jitter under load)
        self.stall_slack_s = float(stall_slack_s)
        #: a confirmed gap whose counter advance and arrival time disagree by more (s) re-anchors time
        self.reanchor_s = 0.02
        #: frames that must agree with a jumped counter before it is believed (else: a stray frame)
        self.confirm_frames = int(confirm_frames)
        self.period = 1.0 / spec.sample_rate_hz
        self.expected = np.array(spec.rosettes, dtype=np.int64)
        self.n_expected = len(spec.rosettes)
        self.events: list[DaqEvent] = events if events is not None else []
        self.stats: Counter = stats if stats is not None else Counter()
        self._zero_pending: list[tuple] | None = [] if spec.zero_mode == "startup" else None
        self._conv = spec.conversion
        self._columns = np.asarray(spec.columns)
        self._all_columns = tuple(spec.columns) == tuple(range(9))
        b = spec.conversion.bridges
        self._rails = (b[0].count_min, b[0].count_max) if spec.conversion.same_bridge and b else None
        self._held: Frames | None = None  # frames after an unconfirmed jump (decided by later frames)
        self._zero_seen, self._zero_any = None, False  # the zero last tested by _commit_batch
        #: _batch_first's answer after _commit_batch (None: ask again; every other path clears it)
        self._batch_next: int | None = None
        self.t_last: float | None = None  # arrival time of the newest accepted frame
        self._reset_state(initial=True)

    # ------------------------------------------------------------------ state
    def _reset_state(self, initial: bool = False) -> None:
        self._batch_next = None
        self.high: int | None = None
        self.last_emitted: int | None = None
        self._recent_parts: list[np.ndarray] = []  # recently emitted counters (dup vs late), lazily joined
        self._recent_n = 0
        self.ros_max = {int(k): None for k in self.expected}
        self.p_u = np.zeros(0, np.int64)
        self.p_k = np.zeros(0, np.int64)
        self.p_c = np.zeros((0, 3), np.int16)
        self.p_t = np.zeros(0, np.float64)
        self.t_anchor: float | None = None
        self.u_anchor = 0
        self.a_u = np.zeros(0, np.int64)  # angle points: unwrapped counter, unwrapped angle, omega
        self.a_th = np.zeros(0, np.float64)
        self.a_om = np.zeros(0, np.float64)
        self.a_nan = False  # some a_om is NaN (FD frames carry no OMEGA)
        self.a_index: int | None = None
        self.last_key = -(1 << 62)  # highest u * 8 + rosette accepted (the in-order fast path)
        self.p_clean = True  # pending keys strictly increasing (the finalising fast path)
        self.gap_next = not initial

    def _event(self, t: float, kind: str, count: int = 1, detail: str = "") -> None:
        self.events.append(DaqEvent(float(t), kind, self.spec.name, int(count), detail))

    RECENT = 4096  # emitted counters remembered (a late frame's sample: duplicate or late)

    def _recent_add(self, cu: np.ndarray) -> None:
        """Remember emitted counters ``cu`` (joined only when :attr:`recent` is read: no copy per batch)."""
        parts = self._recent_parts
        parts.append(cu)
        self._recent_n += cu.shape[0]
        while self._recent_n - parts[0].shape[0] >= self.RECENT:
            self._recent_n -= parts.pop(0).shape[0]

    @property
    def recent(self) -> np.ndarray:
        """The last :attr:`RECENT` emitted counters (int64, in emission order)."""
        parts = self._recent_parts
        if not parts:
            return np.zeros(0, np.int64)
        if len(parts) > 1 or self._recent_n > self.RECENT:
            joined = np.concatenate(parts)[-self.RECENT :]
            parts[:] = [joined]
            self._recent_n = joined.shape[0]
        return parts[0]

    # ------------------------------------------------------------------ input
    def feed(
        self, rosette: np.ndarray, counter: np.ndarray, counts: np.ndarray, ts: np.ndarray
    ) -> list[SampleBlock]:
        """Feed rosette frames in arrival order.

        rosette (n,) 0..2, counter (n,) uint16, counts (n, 3) int16, ts (n,) host time, s.
        """
        n = counter.shape[0]
        fr = Frames.build(np.arange(n), np.asarray(rosette, np.int64), counter, counts, ts)
        return self.feed_frames(fr)

    def feed_angle(
        self, counter: np.ndarray, angle_rad: np.ndarray, index_count: np.ndarray, omega: np.ndarray,
        ts: np.ndarray | None = None,
    ) -> list[SampleBlock]:  # fmt: skip
        """Angle points in arrival order.

        counter uint16, angle rad in [-pi, pi), index_count uint16 revolutions, omega rad/s (NaN:
        unknown), ts host arrival time, s (default: the newest arrival time seen).
        """
        n = counter.shape[0]
        if ts is None:
            ts = np.full(n, self.t_last if self.t_last is not None else 0.0)
        e = np.zeros(0, np.int64)
        return self.feed_frames(Frames.build(e, e, e.astype(np.uint16), np.zeros((0, 3), np.int16),
                                             np.zeros(0), np.arange(n), counter, angle_rad, index_count,
                                             omega, ts))  # fmt: skip

    def feed_frames(self, fr: Frames) -> list[SampleBlock]:
        """Feed one node's strain and angle frames in arrival order (see the module docstring)."""
        self._batch_next = None
        if self._held is not None:
            fr = Frames.concat([self._held, fr])
            self._held = None
        out: list[SampleBlock] = []
        while len(fr):
            j, stall = self._first_off_track(fr)
            if j is None:
                out += self._feed_on_track(fr)
                break
            if j:
                out += self._feed_on_track(fr.take(slice(0, j)))
                fr = fr.take(slice(j, None))
            if stall:
                out += self._stall(fr)
                out += self._feed_on_track(fr.take(slice(0, 1)))
                fr = fr.take(slice(1, None))
                continue
            verdict, advance = self._judge(fr)
            if verdict == "undecided":
                self._held = fr
                break
            if verdict == "stray":
                out += self._stray(fr.take(slice(0, 1)))
                fr = fr.take(slice(1, None))
            elif verdict == "restart":
                out += self._restart(fr)
            else:  # a forward gap (or a stall with lost samples): accept the jump
                if verdict == "stall":
                    out += self._stall(fr)
                elif verdict == "gap_reanchor":  # what is pending keeps the old anchor's times
                    out += self._finalise(self.high)
                    self.t_anchor = None
                self.high = self.high + advance
                out += self._feed_on_track(fr.take(slice(0, 1)))
                fr = fr.take(slice(1, None))
        return out

    # ------------------------------------------------------------------ jump arbitration
    def _first_off_track(self, fr: Frames) -> tuple[int | None, bool]:
        """Index of the first frame off the stream (a counter jump beyond the reorder window, or
        an arrival-time jump beyond ``stall_slack_s`` the counter does not follow), and whether it
        is such a stall."""
        if self.high is None:
            self.high = int(fr.counter[0])
        if self.t_last is None:
            self.t_last = float(fr.ts[0])
        u = _unwrap(fr.counter, self.high)
        rh = np.maximum.accumulate(np.concatenate([[self.high], u]))[:-1]
        off = (u > rh + self.window) | (u < rh - self.window)
        if float(fr.ts.max()) - self.t_last <= self.stall_slack_s:  # no frame can be a stall
            if not off.any():
                return None, False
            return int(np.argmax(off)), False
        t_prev = np.maximum.accumulate(np.concatenate([[self.t_last], fr.ts]))[:-1]
        fs = self.spec.sample_rate_hz
        stall = (fr.ts - t_prev) * fs - np.maximum(u - rh, 0) > self.stall_slack_s * fs
        bad = off | stall
        if not bad.any():
            return None, False
        j = int(np.argmax(bad))
        return j, bool(stall[j] and not off[j])

    def _slack(self) -> float:
        return self.time_slack_s * self.spec.sample_rate_hz

    def _judge(self, fr: Frames) -> tuple[str, int]:
        """Frame 0 of ``fr`` jumped off the stream: ``("stray"|"restart"|"gap"|"stall", advance)``
        once later frames decide, ``("undecided", 0)`` when they do not yet."""
        h = self.high
        c = int(fr.counter[0])  # the candidate stream, unwrapped around its own first counter
        agree = 1
        w = self.window
        limit = 4 * self.confirm_frames
        for i in range(1, min(len(fr), limit)):
            if agree >= self.confirm_frames:
                break
            raw = int(fr.counter[i])
            uo = int(_unwrap(np.array([raw]), h)[0])
            if h - w <= uo <= h + w:
                return "stray", 0
            uc = int(_unwrap(np.array([raw]), c)[0])
            if c - w <= uc <= c + w:
                agree += 1
                c = max(c, uc)
                if agree >= self.confirm_frames:
                    break
        if agree < self.confirm_frames:
            return ("undecided", 0) if len(fr) < limit else ("stray", 0)
        return self._arbitrate(fr)

    def _arbitrate(self, fr: Frames) -> tuple[str, int]:
        """A confirmed jump of frame 0: a gap when the counter advance matches the arrival time."""
        fs = self.spec.sample_rate_hz
        d = (int(fr.counter[0]) - self.high) % 65536  # forward distance, 0..65535
        e = max(0.0, float(fr.ts[0]) - (self.t_last if self.t_last is not None else float(fr.ts[0]))) * fs
        m = max(0, round((e - d) / 65536))  # whole counter wraps the elapsed time allows
        advance = d + 65536 * m
        if d <= 32767 or m > 0:  # forward (backward jumps are never gaps)
            if advance - e <= self._slack():
                if e - advance > self.stall_slack_s * fs:
                    return "stall", advance
                if abs(e - advance) > self.reanchor_s * fs:  # a gap, but the clocks disagree: re-anchor
                    return "gap_reanchor", advance
                return "gap", advance
        return "restart", 0

    def _stray(self, fr: Frames) -> list[SampleBlock]:
        """A lone frame off the stream: one behind it is late or a duplicate (the usual path
        decides); one ahead is dropped and counted."""
        u = int(_unwrap(fr.counter, self.high)[0])
        if u < self.high:
            return self._feed_on_track(fr)
        self.stats["stray_frames"] += 1
        self._event(fr.ts[0], "stray", 1, f"counter {int(fr.counter[0])} while the stream is at "
                    f"{self.high & 0xFFFF}: dropped")  # fmt: skip
        return []

    def _restart(self, fr: Frames) -> list[SampleBlock]:
        """The node restarted at frame 0 of ``fr``: flush, then restart every reference there."""
        out = self.flush()
        lag = float(fr.ts[0]) - (self.t_last if self.t_last is not None else float(fr.ts[0]))
        self._event(fr.ts[0], "node_restart", 1, f"counter {int(fr.counter[0])} after {self.high & 0xFFFF}, "
                    f"{lag:.3f} s after the previous frame")  # fmt: skip
        self.stats["node_restarts"] += 1
        self._reset_state()
        self.t_last = float(fr.ts[0])
        return out

    def _stall(self, fr: Frames) -> list[SampleBlock]:
        """Arrival time jumped further than the counter (the node froze): flush, re-anchor time."""
        out = self.flush()
        lag = float(fr.ts[0]) - self.t_last
        self._event(fr.ts[0], "node_stall", 1, f"{lag:.3f} s without a frame, the counter moved on by "
                    f"{(int(fr.counter[0]) - self.high) % 65536}: time re-anchored")  # fmt: skip
        self.stats["node_stalls"] += 1
        self.t_anchor = None
        self.gap_next = True
        self.t_last = float(fr.ts[0])
        return out

    def _feed_on_track(self, fr: Frames) -> list[SampleBlock]:
        """Frames on the stream: angle points first (sorted by counter anyway), then strain rows."""
        if not len(fr):
            return []
        self.t_last = max(self.t_last, float(fr.ts.max())) if self.t_last is not None else float(fr.ts.max())
        a = fr.kind == ANGLE
        rosette, counter, counts, ts = fr.rosette, fr.counter, fr.counts, fr.ts
        if a.any():
            self._angle_points(fr.counter[a], fr.angle_rad[a], fr.index_count[a], fr.omega[a])
            if a.all():
                return []
            sel = ~a  # only the strain rows' fields (the common path: no Frames copy)
            rosette, counter, counts, ts = rosette[sel], counter[sel], counts[sel], ts[sel]
        out: list[SampleBlock] = []
        keep = np.isin(rosette, self.expected) if self.n_expected < 3 else np.ones(rosette.shape[0], bool)
        if not keep.all():
            self.stats["unused_frames"] += int((~keep).sum())
            rosette, counter, counts, ts = rosette[keep], counter[keep], counts[keep], ts[keep]
        if self.clean_path and 0 < rosette.shape[0] <= self.CHUNK:
            fast = self._feed_clean(rosette.astype(np.int64), counter, counts, ts)
            if fast is not None:
                return fast
        for i in range(0, rosette.shape[0], self.CHUNK):
            sl = slice(i, i + self.CHUNK)
            out += self._feed_chunk(rosette[sl].astype(np.int64), counter[sl], counts[sl], ts[sl])
        return out

    def _feed_clean(self, k, raw, counts, ts) -> list[SampleBlock] | None:
        """The common case in one pass: every rosette's frame of consecutive samples, in order,
        continuing what is pending (itself whole consecutive samples so far). Gives what
        :meth:`_feed_chunk` gives for such frames; None (nothing changed) for anything else."""
        lk = self.last_key
        if self.n_expected != 3 or not self.p_clean or lk < 0 or (lk & 7) > 2 or self.high != lk >> 3:
            return None
        n = k.shape[0]
        start = (lk >> 3) * 3 + (lk & 7) + 1  # index u * 3 + rosette of the next frame
        u = _unwrap(raw, self.high)
        idx = u * 3 + k
        if int(idx[0]) != start or int(idx[-1]) != start + n - 1 or (n > 1 and not (np.diff(idx) == 1).all()):
            return None
        npend = self.p_u.shape[0]
        first = start - npend  # index of the first pending frame when pending is consecutive
        if first % 3:
            return None
        if npend and (int(self.p_u[0]) * 3 + int(self.p_k[0]) != first
                      or int(self.p_u[-1]) * 3 + int(self.p_k[-1]) != start - 1):  # fmt: skip
            return None  # strictly increasing keys, so these two ends make pending consecutive
        last = start + n - 1
        self.stats["frames"] += n
        for r in self.ros_max:
            i_r = last - (last - r) % 3  # this chunk's last frame of rosette r
            if i_r >= start:
                self.ros_max[r] = i_r // 3
        self.last_key = (last // 3) * 8 + last % 3
        self.high = last // 3
        p_u = np.concatenate([self.p_u, u]) if npend else u
        p_k = np.concatenate([self.p_k, k]) if npend else k
        p_c = np.concatenate([self.p_c, counts]) if npend else counts
        p_t = np.concatenate([self.p_t, ts]) if npend else ts
        m = self.high - self.window - first // 3 + 1  # samples now final (all complete)
        if m <= 0:
            self.p_u, self.p_k, self.p_c, self.p_t = p_u, p_k, p_c, p_t
            return []
        f = 3 * m
        counts9 = p_c[:f].reshape(m, 9)
        t_host = p_t[:f].reshape(m, 3).min(axis=1)
        cu = first // 3 + np.arange(m, dtype=np.int64)
        self.p_u, self.p_k, self.p_c, self.p_t = p_u[f:], p_k[f:], p_c[f:], p_t[f:]
        return self._emit(cu, counts9, t_host, consecutive=True)

    def _feed_chunk(self, k, raw, counts, ts) -> list[SampleBlock]:
        n = k.shape[0]
        if n == 0:
            return []
        self.stats["frames"] += n
        if self.high is None:
            self.high = int(raw[0])
        u = _unwrap(raw, self.high)
        # late: the sample was already final when the frame arrived (its counter is at least the
        # reorder window below the highest counter seen before it, or at/below the last emitted one);
        # decided per frame, so the outcome does not depend on how frames were batched
        before = np.maximum.accumulate(np.concatenate([[self.high], u]))[:-1]
        late = u <= before - self.window
        if self.last_emitted is not None:
            late |= u <= self.last_emitted
        keys = u * 8 + k
        if late.any():
            p_keys = self.p_u * 8 + self.p_k
            dup = late & (np.isin(u, self.recent) | np.isin(keys, p_keys) | np.isin(keys, keys[~late]))
            nd, nl = int(dup.sum()), int((late & ~dup).sum())
            if nd:
                self.stats["duplicates"] += nd
                self._event(ts[late][0], "duplicate", nd)
            if nl:
                self.stats["late"] += nl
                self._event(ts[late & ~dup][0], "late", nl, "frame arrived after its sample was final")
            ok = ~late
            k, u, counts, ts, keys = k[ok], u[ok], counts[ok], ts[ok], keys[ok]
        # fast path: every rosette's counters strictly increasing and above what was seen -> no
        # duplicate and nothing out of order is possible (the common case)
        # fast path: keys strictly increasing past the highest accepted one -> every rosette's counters
        # increase past what was seen: no duplicate, nothing out of order (the common case)
        fast = bool(keys.size) and int(keys[0]) > self.last_key and bool((keys[1:] > keys[:-1]).all())
        in_order = fast
        if not in_order:  # the test per rosette
            in_order = True
            for r, prev in self.ros_max.items():
                ur = u[k == r]
                if ur.size and (
                    (prev is not None and ur[0] <= prev) or (ur.size > 1 and (np.diff(ur) <= 0).any())
                ):
                    in_order = False
                    break
        if in_order:
            for r in self.ros_max:
                ur = u[k == r]
                if ur.size:
                    self.ros_max[r] = int(ur[-1])
        else:
            # duplicates among pending + this chunk
            if u.size:
                all_keys = np.concatenate([self.p_u * 8 + self.p_k, keys])
                _, first = np.unique(all_keys, return_index=True)
                kept = np.zeros(all_keys.shape[0], bool)
                kept[first] = True
                new_dup = ~kept[self.p_u.shape[0] :]
                nd = int(new_dup.sum())
                if nd:
                    self.stats["duplicates"] += nd
                    self._event(ts[new_dup][0], "duplicate", nd)
                    ok = ~new_dup
                    k, u, counts, ts = k[ok], u[ok], counts[ok], ts[ok]
            # out of order (per rosette, against the highest counter seen for that rosette)
            n_ooo = 0
            for r in self.ros_max:
                sel = k == r
                if not sel.any():
                    continue
                ur = u[sel]
                prev = self.ros_max[r]
                start = ur[0] if prev is None else prev
                runmax = np.maximum.accumulate(np.concatenate([[start], ur]))[:-1]
                n_ooo += int((ur < runmax).sum())
                self.ros_max[r] = int(max(start, ur.max()))
            if n_ooo:
                self.stats["out_of_order"] += n_ooo
                self._event(ts[0], "out_of_order", n_ooo)
        if u.size:
            self.p_u = np.concatenate([self.p_u, u])
            self.p_k = np.concatenate([self.p_k, k])
            self.p_c = np.concatenate([self.p_c, counts.astype(np.int16, copy=False)])
            self.p_t = np.concatenate([self.p_t, ts])
            self.high = max(self.high, int(u.max()))
            self.last_key = max(self.last_key, int(keys[-1]) if fast else int((u * 8 + k).max()))
            self.p_clean = self.p_clean and fast
        return self._finalise(self.high - self.window)

    def _angle_points(
        self, counter: np.ndarray, angle_rad: np.ndarray, index_count: np.ndarray, omega: np.ndarray
    ) -> None:
        if counter.shape[0] == 0:
            return
        if self.high is None:
            self.high = int(counter[0])
        ua = _unwrap(counter, self.high)
        iref = self.a_index if self.a_index is not None else int(index_count[0])
        ui = _unwrap(index_count, iref)
        self.a_index = int(ui[-1])
        th = TWO_PI * ui + angle_rad
        om = omega.astype(np.float64)
        self.a_nan = self.a_nan or bool(np.isnan(om).any())
        u_all = np.concatenate([self.a_u, ua])
        th_all = np.concatenate([self.a_th, th])
        om_all = np.concatenate([self.a_om, om])
        if (self.a_u.size and ua[0] < self.a_u[-1]) or (ua.size > 1 and (ua[1:] < ua[:-1]).any()):
            order = np.argsort(u_all, kind="stable")
            u_all, th_all, om_all = u_all[order], th_all[order], om_all[order]
        keep = max(0, u_all.shape[0] - 100_000)  # bounded even if no strain frame ever comes
        self.a_u, self.a_th, self.a_om = u_all[keep:], th_all[keep:], om_all[keep:]
        if keep:
            self.a_nan = bool(np.isnan(self.a_om).any())

    # ------------------------------------------------------------------ the batch across nodes
    def _batch_first(self) -> int | None:
        """Whether this wheel's next frames may take :meth:`FrameProcessor._batch` (the clean
        state of :meth:`_feed_clean`, pending consecutive whole samples): the key index
        ``u * 3 + rosette`` of the first pending frame, or None (the per-node path)."""
        nxt = self._batch_next
        if nxt is not None:  # right after _commit_batch: the state it left is clean by construction
            return nxt if self.clean_path else None
        lk = self.last_key
        if not (self.clean_path and self.p_clean and self._held is None and self.n_expected == 3
                and self.high is not None and self.t_last is not None and lk >= 0 and (lk & 7) <= 2
                and self.high == lk >> 3 and self._zero_pending is None and self._all_columns
                and self._conv.table is not None and self._rails is not None):  # fmt: skip
            return None
        start = self.high * 3 + (lk & 7) + 1
        npend = self.p_u.shape[0]
        first = start - npend
        if first % 3:
            return None
        if npend and (int(self.p_u[0]) * 3 + int(self.p_k[0]) != first
                      or int(self.p_u[-1]) * 3 + int(self.p_k[-1]) != start - 1):  # fmt: skip
            return None
        return first

    def _commit_batch(self, plan: _NodePlan) -> tuple | None:
        """Take this wheel's share of a batch computed by :meth:`FrameProcessor._batch`: the same
        state, counters and events :meth:`feed_frames` gives for those frames; returns the one
        block's fields for :meth:`_block` (None: no sample final yet)."""
        self.t_last = max(self.t_last, plan.t_max)
        if plan.angles is not None:
            self.a_u, self.a_th, self.a_om, self.a_index, self.a_nan = plan.angles
        n, start = plan.n, plan.start
        last = start + n - 1
        stats = self.stats
        stats["frames"] += n
        for r in self.ros_max:
            i_r = last - (last - r) % 3
            if i_r >= start:
                self.ros_max[r] = i_r // 3
        self.last_key = (last // 3) * 8 + last % 3
        self.high = last // 3
        self.p_u, self.p_k, self.p_c, self.p_t = plan.pending
        self._batch_next = start + n - self.p_u.shape[0]  # the first pending frame (whole samples)
        if plan.emit is None:
            return None
        cu, cu0, times, counts, strain, sat, angle, self.t_anchor, self.u_anchor = plan.emit
        m = cu.shape[0]
        prev = self.last_emitted
        step = 1 if prev is None else cu0 - prev
        self.last_emitted = cu0 + m - 1  # consecutive
        self._recent_add(cu)
        stats["samples"] += m
        gap = step > 1 or self.gap_next
        if step > 1:
            missing = step - 1
            stats["missing_samples"] += missing
            stats["gaps"] += 1
            self._event(times[0], "gap", missing, f"counter {cu0 - missing}..{cu0 - 1} missing")
        self.gap_next = False
        if sat is None:
            sat = self._conv.saturated(counts)
            nsat = int(sat.any(axis=1).sum())
            if nsat:
                stats["saturated_samples"] += nsat
                self._event(times[0], "saturated", nsat)
        zero = self._conv.zero_ue
        if zero is not self._zero_seen:  # the zero changes rarely (start-up): test it once
            self._zero_seen, self._zero_any = zero, bool(zero.any())
        if self._zero_any:
            strain = strain - zero
        return cu0, times, strain, sat, angle, gap

    def _block(self, fields: tuple, pressure_pa: float, temperature_c: float) -> SampleBlock:
        """A SampleBlock of :meth:`_commit_batch`'s fields."""
        cu0, times, strain, sat, angle, gap = fields
        return SampleBlock(self.spec.name, self.spec.channels, cu0, times, strain, sat, angle, gap,
                           pressure_pa, temperature_c)  # fmt: skip

    # ------------------------------------------------------------------ output
    def flush(self) -> list[SampleBlock]:
        """Finalise everything pending (end of stream, silence, reset). Frames held after an
        unconfirmed jump are decided with what there is (a jump at least two frames agree with is
        believed)."""
        self._batch_next = None
        if self._held is not None:
            out: list[SampleBlock] = []
            saved, self.confirm_frames = self.confirm_frames, 2
            try:
                while self._held is not None:
                    held, self._held = self._held, None
                    out += self.feed_frames(held)
                    if self._held is not None:  # no second frame agrees: not believed
                        held, self._held = self._held, None
                        out += self._stray(held.take(slice(0, 1)))
                        out += self.feed_frames(held.take(slice(1, None)))
            finally:
                self.confirm_frames = saved
            return out + self.flush()
        if self.high is None:
            return self._release_zero(force=True)
        return self._finalise(self.high) + self._release_zero(force=True)

    def _finalise(self, limit: int) -> list[SampleBlock]:
        if self.p_u.size == 0:
            self.p_clean = True
            return []
        if self.p_clean:
            out = self._finalise_clean(limit)
            if out is not None:
                return out
        final = self.p_u <= limit
        if not final.any():
            return []
        fu, fk, fc, ft = self.p_u[final], self.p_k[final], self.p_c[final], self.p_t[final]
        rest = ~final
        self.p_u, self.p_k, self.p_c, self.p_t = (
            self.p_u[rest],
            self.p_k[rest],
            self.p_c[rest],
            self.p_t[rest],
        )
        # dense over the counter range (pending holds no duplicates): no sort needed
        base = int(fu.min())
        idx = fu - base
        span = int(idx.max()) + 1
        cnt = np.bincount(idx, minlength=span)
        present = cnt > 0
        complete = cnt == self.n_expected
        n_incomplete = int((present & ~complete).sum())
        if n_incomplete:
            self.stats["incomplete_samples"] += n_incomplete
            self.stats["incomplete_frames"] += int(cnt[present & ~complete].sum())
        if not complete.any():
            return []
        dense = np.zeros((span, 9), np.int16)
        for g in range(3):
            dense[idx, fk * 3 + g] = fc[:, g]
        t_dense = np.full(span, np.inf)
        np.minimum.at(t_dense, idx, ft)
        sel = np.flatnonzero(complete)
        cu = sel + base
        counts9 = dense[sel]
        t_host = t_dense[sel]
        return self._emit(cu, counts9, t_host)

    def _finalise_clean(self, limit: int) -> list[SampleBlock] | None:
        """:meth:`_finalise` when pending is sorted (strictly increasing keys): the final part is a
        prefix; when it holds every expected rosette of consecutive samples (the common case) it
        is reshaped into samples, no dense scatter. None: not that case (the general path)."""
        j = int(np.searchsorted(self.p_u, limit, side="right"))
        if j == 0:
            return []
        ne = self.n_expected
        m = j // ne
        if j % ne or m == 0:
            return None
        base = int(self.p_u[0])
        fk = self.p_k[:j].reshape(m, ne)
        fu = self.p_u[:j].reshape(m, ne)
        if (fk != self.expected).any() or int(fu[-1, 0]) - base != m - 1 or (fu != fu[:, :1]).any():
            return None
        cu = fu[:, 0].copy()
        if ne == 3:
            counts9 = self.p_c[:j].reshape(m, 9)
        else:
            counts9 = np.zeros((m, 9), np.int16)
            c = self.p_c[:j].reshape(m, ne, 3)
            for i, r in enumerate(self.expected.tolist()):
                counts9[:, 3 * r : 3 * r + 3] = c[:, i]
        t_host = self.p_t[:j].reshape(m, ne).min(axis=1)
        self.p_u, self.p_k, self.p_c, self.p_t = self.p_u[j:], self.p_k[j:], self.p_c[j:], self.p_t[j:]
        return self._emit(cu, counts9, t_host, consecutive=True)

    def _emit(
        self, cu: np.ndarray, counts9: np.ndarray, t_host: np.ndarray, consecutive: bool = False
    ) -> list[SampleBlock]:
        times = self._times(cu, t_host)
        angle = self._angles(cu)
        prev = self.last_emitted
        if consecutive:  # cu[i + 1] = cu[i] + 1: only a step from the last emitted sample
            steps = [1 if prev is None else int(cu[0]) - prev]
            breaks = []
        else:
            steps = np.diff(np.concatenate([[cu[0] - 1 if prev is None else prev], cu]))
            breaks = np.flatnonzero(steps > 1)
        self.last_emitted = int(cu[-1])
        self._recent_add(cu)
        self.stats["samples"] += int(cu.shape[0])
        bounds = list(breaks) + [cu.shape[0]]
        if not bounds or bounds[0] != 0:
            bounds = [0] + bounds
        blocks = []
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            gap = bool(steps[a] > 1) or (a == 0 and self.gap_next)
            if steps[a] > 1:
                missing = int(steps[a] - 1)
                self.stats["missing_samples"] += missing
                self.stats["gaps"] += 1
                self._event(
                    times[a], "gap", missing, f"counter {int(cu[a] - missing)}..{int(cu[a] - 1)} missing"
                )
            self.gap_next = False
            blocks.append((int(cu[a]), times[a:b], counts9[a:b], None if angle is None else angle[a:b], gap))
        return self._convert(blocks)

    def _convert(self, raw_blocks: list[tuple]) -> list[SampleBlock]:
        if self._zero_pending is not None:
            self._zero_pending.extend(raw_blocks)
            return self._release_zero(force=False)
        return [self._to_block(*rb) for rb in raw_blocks]

    def _release_zero(self, force: bool) -> list[SampleBlock]:
        held = self._zero_pending
        if held is None or not held:
            return []
        n = sum(rb[2].shape[0] for rb in held)
        if n < self.spec.zero_samples and not force:
            return []
        cols = np.asarray(self.spec.columns)
        allc = np.concatenate([rb[2][:, cols] for rb in held])[: self.spec.zero_samples]
        zero = measure_zero(self._conv.strain_ue(allc))
        self._conv = self._conv.with_zero(self._conv.zero_ue + zero)
        text = ", ".join(f"{c}={z:.2f}" for c, z in zip(self.spec.channels, zero, strict=True))
        self._event(held[0][1][0], "zero", int(allc.shape[0]), "zero measured at start-up: " + text)
        self._zero_pending = None
        return [self._to_block(*rb) for rb in held]

    def _to_block(self, counter0, times, counts9, angle, gap) -> SampleBlock:
        c = counts9 if self._all_columns else counts9[:, self._columns]
        if self._rails is not None and self._rails[0] < int(c.min()) and int(c.max()) < self._rails[1]:
            sat, nsat = np.zeros(c.shape, bool), 0  # no count at a rail (the common case: two reductions)
        else:
            sat = self._conv.saturated(c)
            nsat = int(sat.any(axis=1).sum())
        if nsat:
            self.stats["saturated_samples"] += nsat
            self._event(times[0], "saturated", nsat)
        return SampleBlock(
            wheel=self.spec.name,
            channels=self.spec.channels,
            counter0=counter0,
            time_s=times,
            strain_ue=self._conv.strain_ue(c),
            saturated=sat,
            angle_rad=angle,
            gap_before=gap,
        )

    def _times(self, cu: np.ndarray, t_host: np.ndarray) -> np.ndarray:
        resid = t_host - (cu - (self.u_anchor if self.t_anchor is not None else cu[0])) * self.period
        if self.t_anchor is None:
            self.u_anchor = int(cu[0])
            self.t_anchor = _low_quantile(t_host - (cu - self.u_anchor) * self.period)
        else:
            target = _low_quantile(resid)
            q = 0.25 * self.period
            step = min(q, max(-q, 0.05 * (target - self.t_anchor)))
            self.t_anchor += step
        return self.t_anchor + (cu - self.u_anchor) * self.period

    def _angles(self, cu: np.ndarray) -> np.ndarray | None:
        if self.a_u.size == 0:
            return None
        i = np.searchsorted(self.a_u, cu, side="right") - 1
        last = int(i[-1])  # cu is increasing: the point of the last sample
        np.maximum(i, 0, out=i)
        om = self.a_om
        if self.a_nan:  # FD frames: slope from the previous point (the next for the first)
            du = np.diff(self.a_u) * self.period
            with np.errstate(divide="ignore", invalid="ignore"):
                slope = np.diff(self.a_th) / du
            back = np.concatenate([[slope[0] if slope.size else 0.0], slope])
            om = np.where(np.isnan(om), back, om)
            om = np.where(np.isfinite(om), om, 0.0)
        th = self.a_th[i] + om[i] * (cu - self.a_u[i]) * self.period
        # forget points no later sample needs (keep two before the last sample for the FD slope)
        drop = max(0, last - 1)
        if drop:
            self.a_u, self.a_th, self.a_om = self.a_u[drop:], self.a_th[drop:], self.a_om[drop:]
        return (th + math.pi) % TWO_PI - math.pi


class FrameProcessor:
    """Raw frame batches -> SampleBlocks for every configured wheel (live and replay share this).

    Parameters
    ----------
    wheels : the wheels (``itire.config.WheelConfig``) to decode.
    contract : the frame layouts (:class:`itire.daq.codec.Contract`).
    reorder_window : samples a frame may lag.
    """

    def __init__(self, wheels: Sequence, contract: Contract, reorder_window: int = 32) -> None:
        self.contract = contract
        self.events = EventLog()
        self.stats: Counter = Counter()
        self.wheel_stats: dict[str, Counter] = {}
        self.assemblers: dict[int, WheelAssembler] = {}
        for w in wheels:
            st = Counter()
            self.wheel_stats[w.name] = st
            spec = WheelSpec.from_config(w, contract)
            self.assemblers[w.node] = WheelAssembler(spec, reorder_window, events=self.events, stats=st)
        self.last_seen: dict[int, float] = {}
        self.silent: set[int] = set()
        self._node_state: dict[int, int] = {}
        self._sat_flags: dict[int, int] = {}
        self._heartbeat: dict[int, int] = {}
        self.excitation_tolerance = 0.02  # relative deviation of the node's excitation that is an event
        self._excitation = {w.node: float(w.bridges[0].excitation_v) for w in wheels if w.bridges}
        self._excitation_bad: set[int] = set()
        # live pressure (itire.daq.pressure) and the status frame's temperature, stamped on each block
        from itire.daq.pressure import PressureDecoder

        self.pressure = PressureDecoder([(w.name, getattr(w, "pressure", None)) for w in wheels])
        self.temperature_c: dict[str, float] = {}
        self.wallclock = WallClockSteps()  # live: steps of the host's wall clock removed

    def filters(self) -> list[dict]:
        """python-can filters passing each configured node's ID block."""
        mask = (0x7FF & ~(self.contract.node_stride - 1)) & 0x7FF
        return [
            {
                "can_id": self.contract.base_id + self.contract.node_stride * n,
                "can_mask": mask,
                "extended": False,
            }
            for n in self.assemblers
        ] + self.pressure.filters()

    def _event(self, t, kind, wheel=None, count=1, detail=""):
        self.events.append(DaqEvent(float(t), kind, wheel, int(count), detail))

    def host_now(self, wall: float, mono: float) -> float:
        """Live: the host time of a clock read (``time.time()``, ``time.monotonic()``) on the DAQ's
        time base, with steps of the wall clock removed (:mod:`itire.daq.clock`; a step is a
        ``clock_step`` event)."""
        step = self.wallclock.observe(wall, mono)
        now = wall - self.wallclock.correction
        if step is not None:
            self.stats["clock_steps"] += 1
            self._event(now, "clock_step", None, 1, f"host wall clock stepped {step:+.3f} s; time base kept")
        return now

    def process(
        self, frames: Sequence[tuple], now: float | None = None, mono: float | None = None
    ) -> list[SampleBlock]:
        """Decode a batch of ``(timestamp, arbitration_id, dlc, data, is_error_frame)`` tuples.

        ``now``: the host clock of :meth:`check_silence` (live, from :meth:`host_now`); a node's
        last-seen time is then ``now`` rather than its frames' timestamps (which may come from
        another clock). ``mono``: the monotonic time of the batch (live): the timestamps are then
        put on the time base :meth:`host_now` keeps across wall-clock steps.
        """
        if not frames:
            return []
        ts, ids, _dlc, payloads, err = zip(*frames, strict=True)
        data, lengths = pack_payloads(list(payloads), None)
        return self.process_columns(
            np.asarray(ts, dtype=np.float64), np.asarray(ids, dtype=np.int64), data, lengths,
            np.asarray(err, dtype=bool), now, mono,
        )  # fmt: skip

    def process_columns(
        self, ts: np.ndarray, ids: np.ndarray, data: np.ndarray, lengths: np.ndarray, err: np.ndarray | None,
        now: float | None = None, mono: float | None = None,
    ) -> list[SampleBlock]:  # fmt: skip
        """As :meth:`process` for a batch already in columns: ``ts`` (M,) s, ``ids`` (M,) int64
        arbitration IDs (error frames: their error class), ``data`` (M, W) uint8 zero padded,
        ``lengths`` (M,) payload bytes, ``err`` (M,) bool error frames (None: none)."""
        if ts.shape[0] == 0:
            return []
        if mono is not None:
            ts = self.wallclock.correct(ts, mono)
        if err is not None and _any(err):
            n_err = int(err.sum())
            self.stats["error_frames"] += n_err
            busoff = err & ((ids & CAN_ERR_BUSOFF) != 0)
            self._event(ts[err][0], "error_frame", None, n_err)
            if busoff.any():
                self.stats["bus_off"] += int(busoff.sum())
                self._event(ts[busoff][0], "bus_off", None, int(busoff.sum()))
            ok = ~err
            ts, ids, data, lengths = ts[ok], ids[ok], data[ok], lengths[ok]
        if ids.size == 0:
            return []
        return self.process_arrays(ts, ids, data, lengths, now)

    def process_arrays(
        self, ts: np.ndarray, ids: np.ndarray, data: np.ndarray, lengths: np.ndarray, now: float | None = None
    ) -> list[SampleBlock]:
        """As :meth:`process` for frames already in arrays (no error frames)."""
        g = self.contract.group_classical(ids, data, lengths)
        if g is None:  # CAN FD frames: the general decode
            strain, angles, s_cnt, a_cnt, status = self._rows_decoded(ts, ids, data, lengths)
        else:
            strain, angles, s_cnt, a_cnt, status = self._rows_grouped(ts, ids, data, lengths, g)
        out: list[SampleBlock] = []
        n_rows = ts.shape[0]
        s_end, a_end = list(itertools.accumulate(s_cnt)), list(itertools.accumulate(a_cnt))
        bounds = {
            k: (s_end[k] - sc, s_end[k], a_end[k] - ac, a_end[k])
            for k, (sc, ac) in enumerate(zip(s_cnt, a_cnt, strict=True))
            if sc or ac
        }
        st_nodes = status.keys()
        plans: dict[int, _NodePlan] = {}
        if self.batch_path:
            cands = []
            for node, b in bounds.items():
                asm = self.assemblers.get(node)
                first = asm._batch_first() if asm is not None else None
                if first is not None:
                    cands.append((node, asm, *b, first))
            if len(cands) >= self.batch_min_wheels:
                plans = self._batch(strain, angles, cands, n_rows)
        for node in sorted(set(bounds) | st_nodes):
            asm = self.assemblers.get(node)
            b = bounds.get(node)
            if asm is None:
                # other nodes' frames (an FD frame counts as its strain rows and its angle row)
                self.stats["other_nodes"] += 0 if b is None else b[1] - b[0] + b[3] - b[2]
                continue
            name = asm.spec.name
            plan = plans.get(node)
            fr = None
            if b is not None and plan is None:
                s_sl, a_sl = slice(b[0], b[1]), slice(b[2], b[3])
                fr = Frames.build(*(x[s_sl] for x in strain), *(x[a_sl] for x in angles))
            st = status.get(node)
            t_last = plan.t_max if plan is not None else float(_max(fr.ts)) if fr is not None else -math.inf
            if st is not None:
                t_last = max(t_last, max(r[2] for r in st))
            if node in self.silent:
                self.silent.discard(node)
                self._event(t_last, "resumed", name)
            seen = t_last if now is None else now
            self.last_seen[node] = max(self.last_seen.get(node, seen), seen)
            if plan is not None:
                fields = asm._commit_batch(plan)
                blocks = []
            else:
                blocks = asm.feed_frames(fr) if fr is not None else []
            if st is not None:
                self._status(node, name, *zip(*st, strict=True))
                self.temperature_c[name] = st[-1][5]
            if plan is not None:
                if fields is not None:
                    p = self.pressure.pressure_pa(name, t_last)
                    out.append(asm._block(fields, p, self.temperature_c.get(name, math.nan)))
            else:
                out += self._stamp(name, blocks, t_last)
        return out

    def _malformed(self, ts: np.ndarray, ids: np.ndarray, rows: np.ndarray) -> None:
        """Count the malformed frames ``rows`` (arrival order) and raise their event."""
        n_bad = rows.shape[0]
        self.stats["malformed"] += n_bad
        bad_ids = sorted({int(i) for i in ids[rows[:16]]})
        self._event(ts[rows[0]], "malformed", None, n_bad, "ids " + ",".join(f"0x{i:X}" for i in bad_ids))

    def _unknown(self, ts, ids, data, lengths, rows: np.ndarray) -> None:
        """Frames of IDs not in the contract (arrival order): the pressure sensors', else counted."""
        n_unknown = rows.shape[0]
        if self.pressure.frame_ids:
            self.pressure.feed(ts[rows], ids[rows], data[rows], lengths[rows])
            n_unknown -= int(_sum(np.isin(ids[rows], self.pressure.frame_ids)))
        if n_unknown:
            self.stats["unknown_ids"] += n_unknown

    def _rows_grouped(self, ts, ids, data, lengths, g) -> tuple:
        """A classical batch grouped by :meth:`Contract.group_classical` -> the rows of
        :meth:`process_arrays`: strain rows ``(row, rosette, counter, counts, ts)`` and angle rows
        ``(row, counter, angle_rad, index_count, omega, ts)``, each grouped by node in arrival
        order, the frames per node of each (lists), status rows ``{node: [row, ...]}``. Every array
        a slice of one sorted copy: no per-kind mask or gather."""
        c = self.contract
        mx = c.max_nodes
        cnt = g.count.tolist()
        ends = list(itertools.accumulate(cnt))
        # the end of the strain, angle and status groups, of the unknown IDs and the malformed frames
        ns, a1, st1 = ends[mx - 1], ends[2 * mx - 1], ends[3 * mx - 1]
        u0, u1, m1 = ends[4 * mx - 1], ends[4 * mx], ends[4 * mx + 1]
        order, words = g.order, g.words
        if u1 > u0:
            self._unknown(ts, ids, data, lengths, order[u0:u1])
        if m1 > u1:
            self._malformed(ts, ids, order[u1:m1])
        ts_o = ts[order]
        s_row = order[:ns]
        s_ctr, s_counts = c.strain_rows(words[:ns])
        strain = (s_row, c.rosettes_of(ids[s_row]), s_ctr, s_counts, ts_o[:ns])
        arec = words[ns:a1].view(c.angle_dtype)
        angles = (order[ns:a1], arec["COUNTER"], arec["ANGLE"].astype(np.float64) * c.angle_scale,
                  arec["INDEX_COUNT"], arec["OMEGA"].astype(np.float64) * c.omega_scale,
                  ts_o[ns:a1])  # fmt: skip
        status: dict[int, list] = {}
        if st1 > a1:
            strec = words[a1:st1].view(c.status_dtype)
            cols = (strec["NODE_STATE"], strec["SAT_FLAGS"], ts_o[a1:st1], strec["HEARTBEAT"],
                    strec["EXCITATION"].astype(np.float64) * c.excitation_scale,
                    strec["TEMPERATURE"].astype(np.float64))  # fmt: skip
            rows = zip(*(x.tolist() for x in cols), strict=True)
            for node in range(mx):
                k = cnt[2 * mx + node]
                if k:
                    status[node] = [list(next(rows)) for _ in range(k)]
        return strain, angles, cnt[:mx], cnt[mx : 2 * mx], status

    def _rows_decoded(self, ts, ids, data, lengths) -> tuple:
        """:meth:`_rows_grouped`'s rows from :meth:`Contract.decode_batch` (any batch, CAN FD frames too)."""
        d = self.contract.decode_batch(ids, data, lengths)
        if _any(d.unknown):
            self._unknown(ts, ids, data, lengths, d.unknown.nonzero()[0])
        if _any(d.malformed):
            self._malformed(ts, ids, d.malformed.nonzero()[0])
        # strain rows and angle rows, each grouped by node in arrival order (a stable sort each; each
        # node a slice); a node's Frames (both merged in arrival order) only where it is needed
        n_rows = ts.shape[0]
        so = (d.s_node * n_rows + d.s_index).argsort(kind="stable")
        s_row = d.s_index[so]
        strain = (s_row, d.s_rosette[so], d.s_counter[so], d.s_counts[so], ts[s_row])
        s_cnt = np.bincount(d.s_node, minlength=self.contract.max_nodes)
        if d.a_node.shape[0]:
            ao = (d.a_node * n_rows + d.a_index).argsort(kind="stable")
            a_row = d.a_index[ao]
            angles = (a_row, d.a_counter[ao], d.a_angle_rad[ao], d.a_index_count[ao], d.a_omega[ao],
                      ts[a_row])  # fmt: skip
            a_cnt = np.bincount(d.a_node, minlength=self.contract.max_nodes)
        else:
            angles = (d.a_index, d.a_counter, d.a_angle_rad, d.a_index_count, d.a_omega, d.a_index * 0.0)
            a_cnt = np.zeros_like(s_cnt)
        # status frames (10/s per node): their bookkeeping in plain Python, one tolist() per column
        status: dict[int, list] = {}
        if d.st_node.size:
            cols = (d.st_state, d.st_sat_flags, ts[d.st_index], d.st_heartbeat, d.st_excitation_v,
                    d.st_temperature_c)  # fmt: skip
            for node, *row in zip(d.st_node.tolist(), *(c.tolist() for c in cols), strict=True):
                status.setdefault(node, []).append(row)
        return strain, angles, s_cnt.tolist(), a_cnt.tolist(), status

    #: decode every clean wheel of a batch with one set of numpy calls (:meth:`_batch`); False: each
    #: wheel on its own (:meth:`WheelAssembler.feed_frames`; the tests compare both)
    batch_path = True
    #: fewest clean wheels for the batch: one wheel alone is cheaper on its own (``feed_frames``'s
    #: one-pass clean path: 228 vs 380 us per 23-frame batch here; two wheels already gain)
    batch_min_wheels = 2

    def _batch(self, strain: tuple, angles: tuple, cands: list[tuple], n_rows: int) -> dict[int, _NodePlan]:
        """The wheels of ``cands`` with one set of numpy calls for all of them.

        ``strain`` ``(row, rosette, counter, counts, ts)`` and ``angles`` ``(row, counter,
        angle_rad, index_count, omega, ts)``: the batch's strain and angle rows, each grouped by
        node in arrival order (``row``: the frame's place in the batch); ``cands`` ``(node,
        assembler, s_lo, s_hi, a_lo, a_hi, first)``: the node's slices of both, its assembler in
        the clean state (``first``: :meth:`WheelAssembler._batch_first`); ``n_rows`` the batch's frames.

        For all wheels at once: the off-stream and stall tests of :meth:`WheelAssembler.feed_frames`
        (the arrival order of strain and angle rows from their rows), the in-order test of
        :meth:`WheelAssembler._feed_clean`, the angle points, the final samples, their times and
        angles, the conversion and the saturation test. A wheel whose frames are anything but the
        clean continuation of its stream is left out (it takes ``feed_frames``); for the others,
        :meth:`WheelAssembler._commit_batch` gives exactly what ``feed_frames`` gives. Returns
        ``{node: plan}``. Per wheel only Python scalars and slices are left.
        """
        nc = len(cands)
        asms = [c[1] for c in cands]
        rng = range(nc)
        # per wheel: Python numbers and lists (a numpy call on a 4-element array costs ~10-20 us
        # after the worker's sleep, as much as on the batch's 300 rows); numpy only along the rows
        ns = [c[3] - c[2] for c in cands]
        na = [c[5] - c[4] for c in cands]
        # every wheel has strain frames, not too many (else the others without it)
        if min(ns) == 0 or max(ns) > WheelAssembler.CHUNK:
            good = [c for c, k in zip(cands, ns, strict=True) if 0 < k <= WheelAssembler.CHUNK]
            return self._batch(strain, angles, good, n_rows) if len(good) >= self.batch_min_wheels else {}
        s_row, s_k, s_ctr, s_c, s_t = strain
        a_row, a_ctr, a_ang, a_ic, a_om, a_t = angles
        if not _contiguous(cands, 2, 3, s_row.shape[0]):
            take = _ranges(np.array([c[2] for c in cands], np.int64), np.array(ns, np.int64))
            s_row, s_k, s_ctr, s_c, s_t = (x[take] for x in strain)
        if not _contiguous(cands, 4, 5, a_row.shape[0]):
            take = _ranges(np.array([c[4] for c in cands], np.int64), np.array(na, np.int64))
            a_row, a_ctr, a_ang, a_ic, a_om, a_t = (x[take] for x in angles)
        s_lo = list(itertools.accumulate(ns, initial=0))  # wheel i's strain rows: s_lo[i]:s_lo[i + 1]
        a_lo = list(itertools.accumulate(na, initial=0))  # and its angle rows
        high = [a.high for a in asms]
        win = [a.window for a in asms]
        start = [h * 3 + (a.last_key & 7) + 1 for h, a in zip(high, asms, strict=True)]
        first = [c[6] for c in cands]
        bad: set[int] = set()
        # strain frames: every rosette of consecutive samples continuing the stream (_feed_clean):
        # wheel i's j-th frame is key index start_i + j, i.e. counter (start_i + j) // 3 (mod 2**16)
        # and rosette (start_i + j) % 3; when it is, its unwrapped counter is that quotient
        idx = _rep([st - lo for st, lo in zip(start, s_lo, strict=False)], ns)
        idx += np.arange(s_lo[-1])
        s_u, k_exp = np.divmod(idx, 3)
        off_s = s_ctr != (s_u & 0xFFFF)
        off_s |= s_k != k_exp
        if _any(off_s):
            bad.update(bisect.bisect_right(s_lo, r) - 1 for r in off_s.nonzero()[0].tolist())
        # arrival time: a jump that might be a stall (_first_off_track) takes the per-wheel path
        t_max = np.maximum.reduceat(s_t, s_lo[:-1]).tolist()
        has_a = [i for i in rng if na[i]]
        if has_a:
            for i, t in zip(has_a, np.maximum.reduceat(a_t, [a_lo[i] for i in has_a]).tolist(), strict=True):
                t_max[i] = max(t_max[i], t)
        bad.update(i for i in rng if t_max[i] - asms[i].t_last > asms[i].stall_slack_s)
        # angle points (a few a wheel: Python): in counter order (else _angle_points sorts), none off
        # the stream: with the strain rows consecutive, a wheel's rows are all within the reorder
        # window of the running highest counter when each angle point is within it of the strain
        # row before it (or of ``high``) and the strain row after it is not more than the window below it
        ua: list[int] = []
        n_old = [a.a_u.shape[0] for a in asms]
        if has_a:
            ctr = a_ctr.tolist()
            for i in rng:
                ua += _unwrap_list(ctr[a_lo[i] : a_lo[i + 1]], high[i])
            exact = []  # wheels whose points are not all within [last strain row - window, high + window]
            for i in has_a:
                u_i = ua[a_lo[i] : a_lo[i + 1]]
                if any(b < a for a, b in zip(u_i[:-1], u_i[1:], strict=True)):
                    bad.add(i)
                u_last = (start[i] + ns[i] - 1) // 3  # the wheel's last strain row
                if max(u_i) > high[i] + win[i] or min(u_i) < u_last - win[i]:
                    exact.append(i)
                if n_old[i] and int(asms[i].a_u[-1]) > u_i[0]:
                    bad.add(i)
            for i in exact:  # the exact test: against the strain rows before and after each point
                j0, j1, w = s_lo[i], s_lo[i + 1], win[i]
                u_s = s_u[j0:j1]
                pos = s_row[j0:j1].searchsorted(a_row[a_lo[i] : a_lo[i + 1]], side="right").tolist()
                for p, u in zip(pos, ua[a_lo[i] : a_lo[i + 1]], strict=True):
                    before = int(u_s[p - 1]) if p > 0 else high[i]
                    after = int(u_s[p]) if p < j1 - j0 else u
                    if u > before + w or u < before - w or after < u - w:
                        bad.add(i)
        bad.update(i for i in rng if n_old[i] + na[i] > 100_000)
        if bad:
            good = [c for i, c in enumerate(cands) if i not in bad]
            return self._batch(strain, angles, good, n_rows) if len(good) >= self.batch_min_wheels else {}

        # the final samples of every wheel: the first 3 m frames of pending + new
        m = [max((st + k - 1) // 3 - w - f // 3 + 1, 0)
             for st, k, w, f in zip(start, ns, win, first, strict=True)]  # fmt: skip
        npend = [st - f for st, f in zip(start, first, strict=True)]
        emits = [i for i in rng if m[i]]
        nm = sum(m)
        e_lo = list(itertools.accumulate(m, initial=0))
        periods = [a.period for a in asms]
        p0 = periods[0]
        one_rate = all(p == p0 for p in periods)
        if nm:
            parts_c, parts_t = [], []
            for i in emits:
                a, e_p, j0 = asms[i], min(3 * m[i], npend[i]), s_lo[i]
                if e_p:
                    parts_c.append(a.p_c[:e_p])
                    parts_t.append(a.p_t[:e_p])
                if 3 * m[i] > e_p:
                    parts_c.append(s_c[j0 : j0 + 3 * m[i] - e_p])
                    parts_t.append(s_t[j0 : j0 + 3 * m[i] - e_p])
            counts9 = np.concatenate(parts_c).reshape(nm, 9)
            t_host = _min(np.concatenate(parts_t).reshape(nm, 3), 1)
            # times (_times): each wheel's anchor from the low quantile of its samples' residuals
            u0 = [f // 3 for f in first]  # each wheel's first final sample; consecutive from it
            cu = _rep([u - e for u, e in zip(u0, e_lo, strict=False)], m)
            cu += np.arange(nm)
            per = p0 if one_rate else _rep(periods, m)  # one sample rate: a scalar
            anchored = [a.t_anchor is not None for a in asms]
            uref = [a.u_anchor if an else u for a, an, u in zip(asms, anchored, u0, strict=True)]
            rel_t = (cu - _rep(uref, m)) * per  # each sample's time after its wheel's anchor
            x = (t_host - rel_t).tolist()
            t_anc = [0.0] * nc
            u_anc = uref
            for i in emits:
                a, mi = asms[i], m[i]
                qv = sorted(x[e_lo[i] : e_lo[i] + mi])[int(0.1 * (mi - 1))]
                if anchored[i]:
                    q = 0.25 * a.period
                    t_anc[i] = a.t_anchor + min(q, max(-q, 0.05 * (qv - a.t_anchor)))
                else:
                    t_anc[i] = qv
            times = _rep(t_anc, m) + rel_t  # u_anc is uref
            # conversion: one gather when the wheels share the table; saturation: two reductions
            tables = {id(asms[i]._conv.table): asms[i]._conv.table for i in emits}
            if len(tables) == 1:
                strain = next(iter(tables.values()))[counts9.view(np.uint16)]
            else:
                strain = np.empty(counts9.shape)
                for i in emits:
                    sl = slice(e_lo[i], e_lo[i + 1])
                    strain[sl] = asms[i]._conv.table[counts9[sl].view(np.uint16)]
            r_lo = max(asms[i]._rails[0] for i in emits)
            r_hi = min(asms[i]._rails[1] for i in emits)
            no_rail = r_lo < int(_min(counts9, None)) and int(_max(counts9, None)) < r_hi
            sat = np.zeros(counts9.shape, bool) if no_rail else None
        # angle points after the batch, every wheel's in one array (its old points, then its new)
        npts = [o + k for o, k in zip(n_old, na, strict=True)]
        p_lo = list(itertools.accumulate(npts, initial=0))
        ptot = p_lo[-1]
        angle = None
        a_index = [a.a_index for a in asms]
        a_nan = [a.a_nan for a in asms]
        if ptot:
            ic, ang, om_new = a_ic.tolist(), a_ang.tolist(), a_om.tolist()
            u_l, th_l, om_l = [], [], []
            for i, a in enumerate(asms):
                k0, k1 = a_lo[i], a_lo[i + 1]
                if n_old[i]:
                    u_l += a.a_u.tolist()
                    th_l += a.a_th.tolist()
                    om_l += a.a_om.tolist()
                if k1 > k0:
                    ir = a_index[i] if a_index[i] is not None else ic[k0]
                    ui = _unwrap_list(ic[k0:k1], ir)
                    a_index[i] = ui[-1]
                    u_l += ua[k0:k1]
                    th_l += [TWO_PI * u + t for u, t in zip(ui, ang[k0:k1], strict=True)]
                    o = om_new[k0:k1]
                    om_l += o
                    a_nan[i] = a_nan[i] or any(v != v for v in o)  # FD frames carry no OMEGA (NaN)
            u_all = np.array(u_l, np.int64)
            th_all = np.array(th_l, np.float64)
            om_all = np.array(om_l, np.float64)
            if nm and any(npts[i] for i in emits):  # _angles: from the last point at or before each sample
                # a wheel's samples are consecutive and its points sorted: the point of each sample
                # (the last at or before it, else the first) in runs, from the points' counters
                g_pt, g_len = [], []
                drop = {}
                for i in emits:
                    c0, c1, k0, k1 = u0[i], u0[i] + m[i] - 1, p_lo[i], p_lo[i + 1]
                    if k1 == k0:  # no point: its angle is not used (any point will do)
                        g_pt.append(0)
                        g_len.append(m[i])
                        continue
                    lo = c0
                    for k in range(k0, k1):
                        hi = c1 if k == k1 - 1 else min(u_l[k + 1] - 1, c1)
                        if hi >= lo:
                            g_pt.append(k)
                            g_len.append(hi - lo + 1)
                            lo = hi + 1
                    # the last sample's point (-1: before the first); the points before the one
                    # before it are no longer needed
                    drop[i] = max(bisect.bisect_right(u_l, c1, k0, k1) - k0 - 2, 0)
                gi = _rep(g_pt, g_len)
                om = om_all
                if any(a_nan):  # FD frames: slope from the previous point (the next for a wheel's first)
                    per_pt = _rep(periods, npts)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        slope = np.diff(th_all) / (np.diff(u_all) * per_pt[1:])
                    back_s = np.empty(ptot)
                    back_s[1:] = slope
                    back_s[[p_lo[i] for i in rng if npts[i]]] = 0.0
                    two = [p_lo[i] for i in rng if npts[i] >= 2]
                    back_s[two] = slope[two]
                    nan_pt = _rep(a_nan, npts)
                    om = np.where(nan_pt & np.isnan(om), back_s, om)
                    om = np.where(nan_pt & ~np.isfinite(om), 0.0, om)
                th = th_all[gi] + om[gi] * (cu - u_all[gi]) * per
                angle = (th + math.pi) % TWO_PI - math.pi
        # every wheel's share (Python per wheel: slices and scalars)
        plans: dict[int, _NodePlan] = {}
        for i, (node, a) in enumerate(zip((c[0] for c in cands), asms, strict=True)):
            mi, npi, j0, j1 = m[i], npend[i], s_lo[i], s_lo[i + 1]
            if 3 * mi >= npi:
                j = j0 + 3 * mi - npi
                pending = (s_u[j:j1], s_k[j:j1], s_c[j:j1], s_t[j:j1])
            else:
                j = 3 * mi
                olds, news = (a.p_u, a.p_k, a.p_c, a.p_t), (s_u, s_k, s_c, s_t)
                pending = tuple(np.concatenate([p[j:], q[j0:j1]]) for p, q in zip(olds, news, strict=True))
            angles = emit = None
            if npts[i] and (na[i] or mi):
                k0 = p_lo[i] + (drop[i] if mi and angle is not None else 0)
                k1 = p_lo[i + 1]
                angles = (u_all[k0:k1], th_all[k0:k1], om_all[k0:k1], a_index[i], bool(a_nan[i]))
            if mi:
                sl = slice(e_lo[i], e_lo[i + 1])
                ang = angle[sl] if angle is not None and npts[i] else None
                emit = (cu[sl], u0[i], times[sl], counts9[sl], strain[sl], None if sat is None else sat[sl],
                        ang, float(t_anc[i]), int(u_anc[i]))  # fmt: skip
            plans[node] = _NodePlan(ns[i], start[i], t_max[i], pending, angles, emit)
        return plans

    def _stamp(self, name: str, blocks: list[SampleBlock], now: float) -> list[SampleBlock]:
        """The wheel's latest pressure and temperature on its blocks (NaN when there are none)."""
        if not blocks:
            return blocks
        p = self.pressure.pressure_pa(name, now)
        t = self.temperature_c.get(name, math.nan)
        return [
            SampleBlock(wheel=b.wheel, channels=b.channels, counter0=b.counter0, time_s=b.time_s,
                        strain_ue=b.strain_ue, saturated=b.saturated, angle_rad=b.angle_rad,
                        gap_before=b.gap_before, pressure_pa=p, temperature_c=t)
            for b in blocks
        ]  # fmt: skip

    def _status(self, node, name, state, sat, ts, heartbeat, excitation, temperature=None) -> None:
        """One node's status frames of a batch (sequences in arrival order, Python numbers)."""
        st = self.wheel_stats[name]
        st["status_frames"] += len(state)
        # lost status frames: jumps of the 16-bit heartbeat counter; a step "back" (> half the
        # range: 54 min of status frames at 10 Hz) is a node restart
        prev = self._heartbeat.get(node)
        seq = heartbeat if prev is None else (prev, *heartbeat)
        lost = 0
        for a, b in zip(seq[:-1], seq[1:], strict=True):
            step = (b - a) % 65536
            if 0 < step <= 32768:
                lost += step - 1
        if lost:
            st["status_lost"] += lost
            self._event(ts[0], "status_lost", name, lost, "heartbeat counter jumped")
        self._heartbeat[node] = heartbeat[-1]
        # excitation against the configured bridge excitation (the conversion assumes it)
        want = self._excitation.get(node)
        if want:
            limit = self.excitation_tolerance * want
            off = [i for i, e in enumerate(excitation) if abs(e - want) > limit]
            was = node in self._excitation_bad
            if off and not was:
                i = off[0]
                self._excitation_bad.add(node)
                self._event(ts[i], "excitation", name, 1, f"{excitation[i]:.3f} V, configured {want:.3f} V")
            elif not off and was:
                self._excitation_bad.discard(node)
                self._event(ts[-1], "excitation_ok", name, 1, f"{excitation[-1]:.3f} V")
        for s, f, t in zip(state, sat, ts, strict=True):
            if self._node_state.get(node) != s:
                if s != 1 or node in self._node_state:
                    self._event(
                        t,
                        "node_state",
                        name,
                        1,
                        {0: "INIT", 1: "RUN", 2: "FAULT", 3: "SHUNT_CAL"}.get(s, str(s)),
                    )
                self._node_state[node] = s
            if f and f != self._sat_flags.get(node):
                self._event(t, "node_saturation", name, bin(f).count("1"), f"SAT_FLAGS 0x{f:03X}")
            self._sat_flags[node] = f

    def check_silence(self, now: float, timeout: float) -> list[SampleBlock]:
        """Flag nodes silent for ``timeout`` s (host time ``now``) and flush their pending samples."""
        out: list[SampleBlock] = []
        for node, asm in self.assemblers.items():
            last = self.last_seen.get(node)
            if node in self.silent:
                continue
            if last is None:
                last = self.last_seen.setdefault(node, now)
            if now - last > timeout:
                self.silent.add(node)
                self.stats["silent"] += 1
                self._event(now, "silent", asm.spec.name, 1, f"no frame for {now - last:.2f} s")
                out += asm.flush()
        return out

    def flush(self) -> list[SampleBlock]:
        out: list[SampleBlock] = []
        for asm in self.assemblers.values():
            out += asm.flush()
        self.events.release()
        return out

    def counters(self) -> dict[str, int]:
        """All counters: global ones and ``<wheel>.<name>`` per wheel."""
        c = dict(self.stats)
        for w, st in self.wheel_stats.items():
            c.update({f"{w}.{k}": v for k, v in st.items()})
        return c
