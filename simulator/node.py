"""The simulator as an itire sensor node: a SimulationResult as CAN frames, on a bus or in a log.

Frames (the contract of ``daq/itire.dbc``, encoded with :mod:`itire.daq.codec`):

* per sample instant ``j`` (time ``record.time_s[j]``, counter ``(counter0 + j) mod 65536``):
  one ``ITIRE_STRAIN_R<k>`` frame per rosette of the layout (classical), or one
  ``ITIRE_STRAIN_FD`` frame per three instants (``fd=True``);
* an ``ITIRE_ANGLE`` frame every ``sample_rate / angle_hz`` samples (classical only; the FD
  frame carries the angle), with the angle quantised consistently with ``INDEX_COUNT`` so
  that ``2 pi INDEX_COUNT + ANGLE`` is the unwrapped angle;
* an ``ITIRE_STATUS`` frame every ``sample_rate / status_hz`` samples: state RUN, the
  channels saturated since the previous status frame, excitation, 25 degC, a heartbeat.

Counts: the result's ADC counts when the measurement chain is on; for an ideal record the
strain goes through the scenario's bridge (:func:`itire.daq.bridge.counts_from_strain`), so the
DAQ's decoded strain differs from the ideal strain by the 16-bit quantisation (~0.35 ue/LSB,
error <= half an LSB plus the bridge inverse's rounding, ~0.18 ue).
"""

from __future__ import annotations

import errno
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from itire.daq.bridge import counts_from_strain
from itire.daq.codec import ANGLE_LSB_RAD, Contract, default_contract
from itire.fileio import atomic_path

LOG_SUFFIXES = (".blf", ".asc", ".log", ".mf4")


@dataclass(frozen=True, slots=True)
class FrameSet:
    """Frames in send order: ``t`` (M,) s, ``ids`` (M,), ``data`` (M, W) uint8, ``dlc`` (M,)."""

    t: np.ndarray
    ids: np.ndarray
    data: np.ndarray
    dlc: np.ndarray

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def messages(self, t0: float = 0.0):
        """``can.Message`` objects (timestamps ``t0 + t``)."""
        import can

        for t, i, d, n in zip(self.t.tolist(), self.ids.tolist(), self.data, self.dlc.tolist(), strict=True):
            yield can.Message(timestamp=t0 + t, arbitration_id=i, data=bytes(d[:n]), is_extended_id=False,
                              is_fd=n > 8, bitrate_switch=n > 8)  # fmt: skip


def angle_frames_data(angle_rad: np.ndarray, time_s: np.ndarray):
    """Quantised ``(angle_rad wrapped, index_count, omega)`` per sample from the wrapped reference angle."""
    th = np.unwrap(np.asarray(angle_rad, dtype=float))
    raw = np.rint(th / ANGLE_LSB_RAD).astype(np.int64)
    index = (raw + 32768) // 65536
    ang = (raw - index * 65536) * ANGLE_LSB_RAD
    omega = np.gradient(th, time_s) if th.shape[0] > 1 else np.zeros_like(th)
    return ang, index, omega


def node_counts(result, contract: Contract | None = None, bridge=None) -> tuple[np.ndarray, tuple[int, ...]]:
    """(N, 9) int counts in the contract's column order, and the rosette indices present."""
    contract = contract or default_contract()
    rec = result.record
    counts = result.counts
    if counts is None:
        b = bridge or result.scenario.measurement.bridge
        counts = counts_from_strain(rec.strain_ue, b)
    layout = result.scenario.layout
    names = [r.name for r in layout.rosettes]
    if len(names) > 3:
        raise ValueError(f"the node carries at most 3 rosettes, the layout has {len(names)}")
    out = np.zeros((counts.shape[0], 9), dtype=np.int64)
    for j, ch in enumerate(rec.channels):
        ros, grid = ch.split(".", 1)
        k = names.index(ros)
        out[:, contract.strain_signals.index(f"ITIRE_STRAIN_R{k + 1}.{grid.upper()}")] = counts[:, j]
    return out, tuple(range(len(names)))


def node_frames(
    result,
    node: int = 0,
    fd: bool = False,
    angle_hz: float = 100.0,
    status_hz: float = 10.0,
    counter0: int = 0,
    contract: Contract | None = None,
    bridge=None,
) -> FrameSet:
    """All frames of a simulated node for a SimulationResult, in send order."""
    contract = contract or default_contract()
    rec = result.record
    fs = result.scenario.sample_rate_hz
    counts, rosettes = node_counts(result, contract, bridge)
    n = counts.shape[0]
    t = np.asarray(rec.time_s, dtype=float)
    width = 64 if fd else 8
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # (sort key, ids, data, dlc)

    def add(key, ids, data):
        pad = np.zeros((data.shape[0], width), np.uint8)
        pad[:, : data.shape[1]] = data
        parts.append((key, ids, pad, np.full(ids.shape[0], data.shape[1])))

    if rec.angle_rad is not None:
        ang, index, omega = angle_frames_data(rec.angle_rad, t)
    else:
        ang = index = omega = None
    if fd:
        ids, data = contract.encode_fd(counts, counter0, node, angle_rad=ang, index_count=index)
        first = np.arange(ids.shape[0]) * 3
        add((first + 2) * 4.0 + 0.5, ids, data)  # sent once its third instant is sampled
    else:
        ids, data = contract.encode_strain(counts, counter0, node)
        ros = np.tile(np.arange(3), n)
        keep = np.isin(ros, rosettes)
        j = np.repeat(np.arange(n), 3)
        add((j * 4.0 + ros)[keep], ids[keep], data[keep])
        if ang is not None and angle_hz > 0:
            step = max(1, int(round(fs / angle_hz)))
            sel = np.arange(0, n, step)
            ids, data = contract.encode_angle(counter0 + sel, ang[sel], index[sel], omega[sel], node)
            add(sel * 4.0 + 3.0, ids, data)
    if status_hz > 0:
        step = max(1, int(round(fs / status_hz)))
        sel = np.arange(step - 1, n, step)
        sat = np.zeros(sel.shape[0], dtype=np.int64)
        if result.saturated is not None:
            s9 = np.zeros((n, 9), bool)
            names = [r.name for r in result.scenario.layout.rosettes]
            for jj, ch in enumerate(rec.channels):
                ros_name, grid = ch.split(".", 1)
                s9[:, 3 * names.index(ros_name) + ("circ", "diag", "lat").index(grid)] = result.saturated[
                    :, jj
                ]
            csum = np.concatenate([[np.zeros(9, np.int64)], np.cumsum(s9, axis=0)])
            edges = np.concatenate([[0], sel + 1])
            any_sat = (csum[edges[1:]] - csum[edges[:-1]]) > 0
            sat = (any_sat * (1 << np.arange(9))).sum(axis=1)
        m = result.scenario.measurement
        ids, data = contract.encode_status(node, np.arange(sel.shape[0]), 1, sat, m.bridge.excitation_v, 25.0)
        add(sel * 4.0 + 3.5, ids, data)
    key = np.concatenate([p[0] for p in parts])
    order = np.argsort(key, kind="stable")
    sample = np.minimum(np.floor(key[order] / 4.0).astype(np.int64), n - 1)
    return FrameSet(
        t=t[sample],
        ids=np.concatenate([p[1] for p in parts])[order],
        data=np.concatenate([p[2] for p in parts])[order],
        dlc=np.concatenate([p[3] for p in parts])[order],
    )


def write_log(frames: FrameSet, path: str | Path, t0: float = 0.0) -> None:
    """Write frames to a CAN log (``.blf/.asc/.log/.mf4`` by suffix) atomically (temp file + rename)."""
    import can

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in LOG_SUFFIXES:
        raise ValueError(f"{path}: not a CAN log suffix ({', '.join(LOG_SUFFIXES)})")
    with atomic_path(path) as tmp:
        writer = can.Logger(tmp)
        try:
            for msg in frames.messages(t0):
                writer.on_message_received(msg)
        finally:
            writer.stop()


@dataclass
class PublishStats:
    frames: int = 0
    retries: int = 0
    seconds: float = 0.0
    late_max_s: float = 0.0
    dropped: int = 0  # frames not sent because the interface was down


def publish(
    bus,
    frames: FrameSet,
    paced: bool = True,
    speed: float = 1.0,
    stop: threading.Event | None = None,
    retry_initial_s: float = 0.0005,
    retry_max_s: float = 0.05,
    max_retry_s: float = 10.0,
    start: int = 0,
) -> PublishStats:
    """Send frames on a ``can.BusABC`` paced to their timestamps (``speed`` x real time) or unpaced.

    A full transmit queue (``can.CanOperationError`` / ENOBUFS "No buffer space available")
    is retried with exponential backoff (``retry_initial_s`` doubling to ``retry_max_s``); a
    frame that cannot be sent for ``max_retry_s`` raises. Message timestamps are the host
    time of sending.
    """
    import can

    stats = PublishStats()
    t_start = time.perf_counter()
    t_first = float(frames.t[start]) if len(frames) > start else 0.0
    data = frames.data
    ts, ids, dlcs = frames.t.tolist(), frames.ids.tolist(), frames.dlc.tolist()
    send = bus.send
    Message = can.Message
    for i in range(start, len(ids)):
        if stop is not None and stop.is_set():
            break
        if paced:
            due = t_start + (ts[i] - t_first) / speed
            ahead = due - time.perf_counter()
            if ahead > 0.0005:
                time.sleep(ahead)
            else:
                stats.late_max_s = max(stats.late_max_s, -ahead)
        n = dlcs[i]
        msg = Message(arbitration_id=ids[i], data=data[i, :n].tobytes(), is_extended_id=False,
                      is_fd=n > 8, bitrate_switch=n > 8)  # fmt: skip
        delay = retry_initial_s
        waited = 0.0
        while True:
            try:
                send(msg)
                break
            except can.CanOperationError as exc:
                if _is_link_down(exc):  # the bus is gone: this frame is lost (as on a real node)
                    stats.dropped += 1
                    break
                if not _is_buffer_full(exc):
                    raise
                if waited >= max_retry_s:
                    raise
                stats.retries += 1
                time.sleep(delay)
                waited += delay
                delay = min(2 * delay, retry_max_s)
        stats.frames += 1
    stats.seconds = time.perf_counter() - t_start
    return stats


def _is_link_down(exc: Exception) -> bool:
    code = getattr(exc, "error_code", None)
    if code in (errno.ENETDOWN, errno.ENODEV, errno.ENXIO):
        return True
    text = str(exc)
    return "Network is down" in text or "No such device" in text


def _is_buffer_full(exc: Exception) -> bool:
    code = getattr(exc, "error_code", None)
    if code == errno.ENOBUFS:
        return True
    text = str(exc)
    return (
        "No buffer space" in text
        or "ENOBUFS" in text
        or "Errno 105" in text
        or "Transmit buffer full" in text
    )


def run_seconds(frames: FrameSet) -> float:
    return float(frames.t[-1] - frames.t[0]) if len(frames) else 0.0
