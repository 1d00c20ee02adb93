"""The reader on python-can's in-process ``virtual`` bus: fault injection, each fault counted and reported.

Every test sends a known frame sequence, then ``Reader.stop()`` drains what the bus holds
and flushes (deterministic, no sleeps); waits for asynchronous conditions use Events.
"""

from __future__ import annotations

import importlib.util
import itertools
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from itire.config import config_from_dict
from itire.daq.bridge import BridgeParams, counts_from_strain, strain_from_counts
from itire.daq.codec import default_contract
from itire.daq.reader import Reader
from itire.daq.replay import read_capture
from itire.errors import DaqError

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"
C = default_contract()
BRIDGE = BridgeParams()
_chan = itertools.count()


def make_config(**daq):
    d = yaml.safe_load(EXAMPLE.read_text())
    d["daq"].update(daq)
    return config_from_dict(d, source="test", base_dir=EXAMPLE.parent)


def channel() -> str:
    return f"test-daq-{next(_chan)}"


def inject_faults(rng, frames: list, count: int, kinds: int, lo: int, margin: int) -> list:
    """``frames`` (a new list) with ``count`` seeded faults at positions ``lo``..len-``margin``:
    kind 0 a lost frame, 1 a duplicate, 2 a swap within the reordering window, 3 one frame late
    by a few frames, 4 (with ``kinds`` = 5) a lost run of 40 frames, a gap."""
    frames = list(frames)
    for _ in range(count):
        kind = int(rng.integers(0, kinds))
        i = int(rng.integers(lo, len(frames) - margin))
        if kind == 0:
            del frames[i]  # a lost frame
        elif kind == 1:
            frames.insert(i, frames[i])  # a duplicate
        elif kind == 2:
            frames[i], frames[i + 1] = frames[i + 1], frames[i]  # a swap within the window
        elif kind == 3:
            frames.insert(i + 5, frames.pop(i))  # one frame late by a few frames
        else:
            del frames[i : i + 40]  # a lost run of samples: a gap
    return frames


def strain_frames(n=3000, counter0=0, node=0, seed=0, t0=1000.0):
    """Frames of n samples (r1, r2, r3 per sample + an angle frame every 10): list of can.Message."""
    rng = np.random.default_rng(seed)
    strain = rng.normal(0.0, 1500.0, (n, 9))
    counts = counts_from_strain(strain, BRIDGE)
    ids, data = C.encode_strain(counts, counter0, node)
    msgs = [
        can.Message(
            timestamp=t0 + (i // 3) * 1e-3, arbitration_id=int(a), data=bytes(b), is_extended_id=False
        )
        for i, (a, b) in enumerate(zip(ids, data, strict=True))
    ]
    return msgs, counts


class Run:
    """A reader on a virtual channel and a sender on the same channel."""

    def __init__(self, cfg=None, bus=None, factory=None, **kw):
        self.cfg = cfg or make_config()
        self.ch = channel()
        self.tx = can.Bus(interface="virtual", channel=self.ch)
        self.rx = (
            bus if bus is not None or factory is not None else can.Bus(interface="virtual", channel=self.ch)
        )
        self.blocks = []
        self.events = []
        self.event_hook = None
        self.reader = Reader(self.rx, self.cfg, bus_factory=factory, on_block=self.blocks.append,
                             on_event=self._on_event, recv_timeout=0.01, **kw)  # fmt: skip

    def _on_event(self, e):
        self.events.append(e)
        if self.event_hook is not None:
            self.event_hook(e)

    def __enter__(self):
        self.reader.start()
        return self

    def send(self, msgs):
        for m in msgs:
            self.tx.send(m)

    def finish(self):
        self.reader.stop()
        self.reader.check()
        self.tx.shutdown()
        if self.rx is not None:
            self.rx.shutdown()
        return self.reader.counters()

    def __exit__(self, *exc):
        if self.reader.running:
            self.reader.stop()
        self.tx.shutdown()

    def strain(self):
        return np.concatenate([b.strain_ue for b in self.blocks])

    def kinds(self):
        return [e.kind for e in self.events]


def expected(counts):
    return strain_from_counts(counts, BRIDGE)


def test_clean_stream_exact():
    msgs, counts = strain_frames(3000)
    with Run() as r:
        r.send(msgs)
        c = r.finish()
    assert c["w1.samples"] == 3000 and c["w1.frames"] == 9000
    assert c.get("w1.gaps", 0) == 0 and c.get("w1.duplicates", 0) == 0 and c["queue_dropped"] == 0
    np.testing.assert_array_equal(r.strain(), expected(counts))
    t = np.concatenate([b.time_s for b in r.blocks])
    assert np.all(np.diff(t) > 0)
    assert not any(b.gap_before for b in r.blocks)
    assert r.reader.exception is None


def test_dropped_frames_make_gaps_never_filled():
    msgs, counts = strain_frames(3000)
    drop = {500 * 3 + 1} | set(range(1000 * 3, 1010 * 3))  # r2 of sample 500; samples 1000..1009 whole
    with Run() as r:
        r.send([m for i, m in enumerate(msgs) if i not in drop])
        c = r.finish()
    assert c["w1.gaps"] == 2 and c["w1.missing_samples"] == 11
    assert c["w1.samples"] == 2989
    gaps = [e for e in r.events if e.kind == "gap"]
    assert [g.count for g in gaps] == [1, 10]
    assert gaps[0].time_s == pytest.approx(r.blocks[0].time_s[0] + 501e-3)  # counter time, not arrival
    starts = [b.counter0 for b in r.blocks if b.gap_before]
    assert starts == [501, 1010]
    keep = np.setdiff1d(np.arange(3000), [500, *range(1000, 1010)])
    np.testing.assert_array_equal(r.strain(), expected(counts[keep]))
    assert all(b.time_s.shape[0] == b.strain_ue.shape[0] for b in r.blocks)


def test_duplicates_counted_and_dropped():
    msgs, counts = strain_frames(2000)
    dup_at = [30, 31, 900, 5000]
    out = []
    for i, m in enumerate(msgs):
        out.append(m)
        if i in dup_at:
            out.append(m)
    out.append(msgs[10])  # a duplicate long after its sample was emitted
    with Run() as r:
        r.send(out)
        c = r.finish()
    assert c["w1.duplicates"] == 5 and c.get("w1.gaps", 0) == 0 and c["w1.samples"] == 2000
    np.testing.assert_array_equal(r.strain(), expected(counts))


def test_reordered_within_window_recovered_and_counted():
    msgs, counts = strain_frames(2000)
    out = list(msgs)
    for i in (300, 3000, 4500):  # swap two adjacent samples' r1 frames / move a frame 5 samples later
        out[i], out[i + 3] = out[i + 3], out[i]
    m = out.pop(600)
    out.insert(615, m)
    with Run() as r:
        r.send(out)
        c = r.finish()
    assert (
        c["w1.out_of_order"] == 4
    )  # each swap: one frame below a counter already seen; the moved frame: one
    assert c.get("w1.gaps", 0) == 0 and c["w1.samples"] == 2000
    np.testing.assert_array_equal(r.strain(), expected(counts))


def test_frame_later_than_window_is_late_and_gap():
    msgs, counts = strain_frames(1000)
    out = list(msgs)
    m = out.pop(100 * 3)  # r1 of sample 100, delivered 200 samples later (window 32)
    out.insert(300 * 3, m)
    with Run() as r:
        r.send(out)
        c = r.finish()
    assert c["w1.late"] == 1 and c["w1.gaps"] == 1 and c["w1.missing_samples"] == 1


def test_corrupted_dlc_is_malformed():
    msgs, counts = strain_frames(1000)
    bad = msgs[400 * 3 + 2]
    msgs[400 * 3 + 2] = can.Message(timestamp=bad.timestamp, arbitration_id=bad.arbitration_id,
                                    data=bytes(bad.data[:6]), is_extended_id=False)  # fmt: skip
    msgs.insert(10, can.Message(arbitration_id=0x104, data=b"\x01", is_extended_id=False))  # short status
    with Run() as r:
        r.send(msgs)
        c = r.finish()
    assert c["malformed"] == 2
    assert c["w1.gaps"] == 1 and c["w1.missing_samples"] == 1
    assert "malformed" in r.kinds()
    assert r.reader.running is False and r.reader.exception is None


def test_counter_wrap_is_continuous():
    msgs, counts = strain_frames(3000, counter0=64000)
    with Run() as r:
        r.send(msgs)
        c = r.finish()
    assert c.get("w1.gaps", 0) == 0 and c["w1.samples"] == 3000
    b0 = r.blocks[0].counter0
    assert b0 == 64000
    assert sum(b.time_s.shape[0] for b in r.blocks) == 3000
    assert r.blocks[-1].counter0 + r.blocks[-1].time_s.shape[0] == 64000 + 3000  # unwrapped past 65535
    np.testing.assert_array_equal(r.strain(), expected(counts))


def test_node_restart_detected():
    a, ca = strain_frames(1000, counter0=30000)
    b, cb = strain_frames(1000, counter0=0, seed=1, t0=1002.0)
    with Run() as r:
        r.send(a + b)
        c = r.finish()
    assert c["w1.node_restarts"] == 1 and c["w1.samples"] == 2000
    assert "node_restart" in r.kinds()
    after = [blk for blk in r.blocks if blk.counter0 == 0]
    assert after and after[0].gap_before
    np.testing.assert_array_equal(r.strain(), expected(np.concatenate([ca, cb])))


def test_silent_node_reported_then_resumed():
    cfg = make_config(silence_timeout_s=0.2)
    a, ca = strain_frames(500)
    b, cb = strain_frames(500, counter0=500, seed=3)
    all_out = threading.Event()
    with Run(cfg) as r:
        got = r.blocks.append

        def on_block(blk):
            got(blk)
            if sum(x.time_s.shape[0] for x in r.blocks) >= 500:
                all_out.set()

        r.reader.on_block = on_block
        r.send(a)
        # the last reorder-window of samples is only released by the silence flush
        assert all_out.wait(10.0), "pending samples not flushed at silence"
        assert "silent" in r.kinds()
        r.send(b)
        c = r.finish()
    assert c["silent"] >= 1 and "resumed" in r.kinds()
    assert c.get("w1.gaps", 0) == 0 and c["w1.samples"] == 1000  # counters continuous: nothing lost


def test_error_frames_and_bus_off_counted():
    msgs, counts = strain_frames(600)
    err = can.Message(arbitration_id=0x40, is_error_frame=True, dlc=8, data=bytes(8))  # CAN_ERR_BUSOFF
    err2 = can.Message(arbitration_id=0x04, is_error_frame=True, dlc=8, data=bytes(8))
    ch = channel()
    # like SocketCAN (CAN_RAW_ERR_FILTER), FlakyBus passes error frames whatever the ID filters;
    # python-can's generic software filter of the plain virtual bus would drop them
    with Run(bus=FlakyBus(ch)) as r:
        r.tx.shutdown()
        r.tx = can.Bus(interface="virtual", channel=ch)
        r.send(msgs[:300] + [err, err2] + msgs[300:])
        c = r.finish()
    assert c["error_frames"] == 2 and c["bus_off"] == 1
    assert "bus_off" in r.kinds() and c["w1.samples"] == 600


class FlakyBus(can.BusABC):
    """Wraps a virtual bus; ``recv`` raises ``fail_with`` on the calls listed in ``fail_on``."""

    def __init__(self, channel, fail_on=(), fail_with=None, **kw):
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.calls = 0
        self.fail_on = set(fail_on)
        self.fail_with = fail_with if fail_with is not None else can.CanOperationError("bus error")
        super().__init__(channel=channel, **kw)

    def _recv_internal(self, timeout):
        self.calls += 1
        if self.calls in self.fail_on:
            raise self.fail_with
        msg = self.inner.recv(timeout)
        return msg, bool(msg is not None and msg.is_error_frame)

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def test_bus_raising_then_recovering_same_bus():
    cfg = make_config(reconnect_initial_s=0.001, reconnect_max_s=0.004)
    ch = channel()
    flaky = FlakyBus(ch, fail_on={5, 6, 7})
    msgs, counts = strain_frames(1000)
    tx = can.Bus(interface="virtual", channel=ch)
    blocks, events = [], []
    three = threading.Event()

    def on_event(e):
        events.append(e)
        if [x.kind for x in events].count("bus_error") == 3:
            three.set()

    reader = Reader(flaky, cfg, on_block=blocks.append, on_event=on_event, recv_timeout=0.01).start()
    assert three.wait(10.0)  # the bus failed three times (each recorded) ...
    assert reader.running  # ... and the reader keeps going
    for m in msgs:
        tx.send(m)
    reader.stop()
    reader.check()
    c = reader.counters()
    tx.shutdown()
    flaky.shutdown()
    assert c["bus_errors"] == 3 and [e.kind for e in events].count("bus_error") == 3
    assert c["w1.samples"] == 1000 and c.get("w1.gaps", 0) == 0  # the frames waited in the bus queue


def test_vanished_interface_reconnects_through_factory():
    """recv raises OSError (ENETDOWN-like); the factory's first attempt fails, the second works."""
    cfg = make_config(reconnect_initial_s=0.001, reconnect_max_s=0.002)
    ch = channel()
    made = []
    reconnected = threading.Event()

    def factory():
        made.append(1)
        if len(made) == 1:
            return FlakyBus(ch, fail_on={3}, fail_with=OSError(100, "Network is down"))
        if len(made) == 2:
            raise can.CanInterfaceNotImplementedError("interface gone")
        return FlakyBus(ch)

    tx = can.Bus(interface="virtual", channel=ch)
    blocks, events = [], []

    def on_event(e):
        events.append(e)
        if e.kind == "reconnect":
            reconnected.set()

    reader = Reader(None, cfg, bus_factory=factory, on_block=blocks.append, on_event=on_event,
                    recv_timeout=0.01).start()  # fmt: skip
    assert reconnected.wait(10.0)
    a, ca = strain_frames(500)
    for m in a:
        tx.send(m)
    reader.stop()
    reader.check()
    tx.shutdown()
    kinds = [e.kind for e in events]
    assert kinds.count("bus_error") == 1 and "reconnect_failed" in kinds and "reconnect" in kinds
    assert reader.counters()["reconnects"] == 1 and len(made) == 3
    assert reader.counters()["w1.samples"] == 500


def test_fuzzed_frames_never_crash():
    rng = np.random.default_rng(42)
    msgs, counts = strain_frames(300)
    junk = []
    for _ in range(3000):
        n = int(rng.choice([0, 1, 5, 7, 8, 8, 8, 12, 64]))
        junk.append(can.Message(arbitration_id=int(rng.integers(0x0FF, 0x130)), data=rng.bytes(n),
                                is_extended_id=False, is_fd=n > 8))  # fmt: skip
    mixed = list(msgs)
    for j in junk:
        mixed.insert(int(rng.integers(0, len(mixed))), j)
    with Run() as r:
        r.send(mixed)
        c = r.finish()  # check() inside: no exception in either thread
    assert c["w1.frames"] >= 900
    assert c.get("unknown_ids", 0) + c.get("malformed", 0) > 0
    assert c["frames_received"] == len(mixed)  # the virtual bus: no filter, everything counted


def test_other_node_ignored_and_counted():
    a, ca = strain_frames(300, node=0)
    b, cb = strain_frames(300, node=5, seed=2)
    unknown = can.Message(arbitration_id=0x10F, data=bytes(8), is_extended_id=False)  # in node 0's block
    with Run() as r:
        r.send(a + b + [unknown])
        c = r.finish()
    # the virtual bus filters in software: no filter is set, the decode path counts node 5 itself
    assert c["frames_received"] == 1801 and c["other_nodes"] == 900
    assert c["unknown_ids"] == 1 and c["w1.samples"] == 300


def test_error_frames_on_the_plain_virtual_bus_are_counted():
    """Issue 10 item 11: python-can's software filter dropped them before anyone counted them."""
    msgs, counts = strain_frames(600)
    err = can.Message(arbitration_id=0x40, is_error_frame=True, dlc=8, data=bytes(8))  # CAN_ERR_BUSOFF
    err2 = can.Message(arbitration_id=0x04, is_error_frame=True, dlc=8, data=bytes(8))
    with Run() as r:
        assert r.reader.bus.filters is None
        r.send(msgs[:300] + [err, err2] + msgs[300:])
        c = r.finish()
    assert c["error_frames"] == 2 and c["bus_off"] == 1 and c["w1.samples"] == 600


def test_filters_set_where_the_bus_filters_in_hardware():
    class KernelFiltered(FlakyBus):
        def _apply_filters(self, filters):
            self.applied = filters

    ch = channel()
    bus = KernelFiltered(ch)
    with Run(bus=bus) as r:
        c = r.finish()
    assert [f["can_id"] for f in bus.applied] == [0x100] and c["frames_received"] == 0


def test_worker_exception_surfaced():
    msgs, counts = strain_frames(200)

    def boom(block):
        raise RuntimeError("consumer broke")

    ch = channel()
    tx, rx = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    reader = Reader(rx, make_config(), on_block=boom, recv_timeout=0.01).start()
    for m in msgs:
        tx.send(m)
    assert reader.failed.wait(10.0)
    with pytest.raises(DaqError, match="consumer broke"):
        reader.check()
    reader.stop()
    tx.shutdown()
    rx.shutdown()


def test_queue_output_and_saturation_flag():
    msgs, counts = strain_frames(100)
    ids, data = C.encode_strain(np.full((1, 9), 32767), 100, 0)  # all channels at the rail
    sat = [can.Message(timestamp=1000.1, arbitration_id=int(i), data=bytes(d), is_extended_id=False)
           for i, d in zip(ids, data, strict=True)]  # fmt: skip
    ch = channel()
    tx, rx = can.Bus(interface="virtual", channel=ch), can.Bus(interface="virtual", channel=ch)
    reader = Reader(rx, make_config(), recv_timeout=0.01).start()
    for m in msgs + sat:
        tx.send(m)
    reader.stop()
    blocks = []
    while not reader.blocks.empty():
        blocks.append(reader.blocks.get_nowait())
    sat_mask = np.concatenate([b.saturated for b in blocks])
    assert sat_mask.shape == (101, 9) and sat_mask[-1].all() and not sat_mask[:-1].any()
    assert reader.counters()["w1.saturated_samples"] == 1
    tx.shutdown()
    rx.shutdown()


def test_recording_replays_to_the_same_samples(tmp_path):
    for fmt in ("blf", "log"):
        cfg = make_config(recording={"path": str(tmp_path / f"rec.{fmt}")})
        msgs, counts = strain_frames(1000)
        with Run(cfg) as r:
            r.send(msgs)
            r.finish()
        recs = read_capture(tmp_path / f"rec.{fmt}", cfg)
        np.testing.assert_array_equal(recs["w1"].strain_ue, r.strain())
        np.testing.assert_allclose(recs["w1"].time_s, np.concatenate([b.time_s for b in r.blocks]), atol=2e-6)


def test_startup_zero():
    d = yaml.safe_load(EXAMPLE.read_text())
    d["wheels"][0]["zero"] = {"mode": "startup", "samples": 100}
    cfg = config_from_dict(d, source="t", base_dir=EXAMPLE.parent)
    rng = np.random.default_rng(5)
    strain = 250.0 + rng.normal(0, 1, (400, 9))
    counts = counts_from_strain(strain, BRIDGE)
    ids, data = C.encode_strain(counts, 0, 0)
    msgs = [can.Message(timestamp=i // 3 * 1e-3, arbitration_id=int(a), data=bytes(b), is_extended_id=False)
            for i, (a, b) in enumerate(zip(ids, data, strict=True))]  # fmt: skip
    with Run(cfg) as r:
        r.send(msgs)
        r.finish()
    s = r.strain()
    assert s.shape == (400, 9)
    np.testing.assert_allclose(np.median(s[:100], axis=0), 0.0, atol=1e-9)
    assert "zero" in r.kinds()


def test_rotating_recording_replays_in_order(tmp_path):
    from itire.daq.replay import replay_capture, rotated_files

    cfg = make_config(recording={"path": str(tmp_path / "rec.log"), "max_bytes": 50_000})
    msgs, counts = strain_frames(3000)
    with Run(cfg) as r:
        r.send(msgs)
        r.finish()
    files = rotated_files(tmp_path / "rec.log")
    assert len(files) >= 4 and files[-1] == tmp_path / "rec.log"
    assert all(f.stat().st_size <= 50_000 + 200 for f in files)
    rep = replay_capture(files, cfg)
    assert rep.counters["w1.samples"] == 3000 and rep.counters.get("w1.gaps", 0) == 0
    np.testing.assert_array_equal(rep.record("w1").strain_ue, expected(counts))


def test_fd_frames_live():
    rng = np.random.default_rng(9)
    counts = counts_from_strain(rng.normal(0, 1500, (300, 9)), BRIDGE)
    ids, data = C.encode_fd(counts, 65500, 0, angle_rad=np.linspace(-3, 3, 300), index_count=np.zeros(300))
    msgs = [can.Message(arbitration_id=int(i), data=bytes(d), is_fd=True, is_extended_id=False)
            for i, d in zip(ids, data, strict=True)]  # fmt: skip
    with Run() as r:
        r.send(msgs)
        c = r.finish()
    assert c["w1.samples"] == 300 and c.get("w1.gaps", 0) == 0 and c.get("malformed", 0) == 0
    np.testing.assert_array_equal(r.strain(), expected(counts))
    ang = np.concatenate([b.angle_rad for b in r.blocks])
    assert np.abs(ang - np.linspace(-3, 3, 300)).max() < 1e-3


def test_status_frames_lost_heartbeats_excitation_and_state():
    sids, sdata = C.encode_status(0, np.array([0, 1, 2, 5, 6]), state=1, excitation_v=2.5)
    bids, bdata = C.encode_status(0, np.array([7, 8]), state=2, sat_flags=0b101, excitation_v=2.2)
    ids, data = np.concatenate([sids, bids]), np.concatenate([sdata, bdata])
    msgs = [can.Message(arbitration_id=int(i), data=bytes(d), is_extended_id=False)
            for i, d in zip(ids, data, strict=True)]  # fmt: skip
    with Run() as r:
        r.send(msgs)
        c = r.finish()
    assert c["w1.status_frames"] == 7 and c["w1.status_lost"] == 2
    ev = {e.kind: e for e in r.events}
    assert ev["node_state"].detail == "FAULT"
    assert ev["node_saturation"].count == 2
    assert ev["excitation"].detail.startswith("2.200 V")


def test_decoded_for_node():
    ids, data = C.encode_strain(np.ones((2, 9), int), 7, 4)
    d = C.decode_batch(ids, data, np.full(6, 8)).for_node(4)
    assert d["counter"].tolist() == [7, 7, 7, 8, 8, 8] and d["counts"].shape == (6, 3)


def test_frames_stamped_by_another_clock_do_not_look_silent():
    """A bus that keeps the sender's timestamps (here 1000 s, far in the past): silence is judged
    by the host clock of arrival, so a node that keeps sending is never reported silent."""
    cfg = make_config(silence_timeout_s=0.2)
    ch = channel()
    tx = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    rx = can.Bus(interface="virtual", channel=ch)
    events = []
    reader = Reader(rx, cfg, on_event=events.append, recv_timeout=0.01).start()
    msgs, counts = strain_frames(300, t0=1000.0)
    for m in msgs:
        tx.send(m)
    reader.stop()
    reader.check()
    assert reader.counters()["w1.samples"] == 300
    assert "silent" not in [e.kind for e in events]
    tx.shutdown()
    rx.shutdown()


def test_garbage_status_frames_are_rate_limited_per_cause_and_no_count_is_lost():
    """Issue 10 item 11: random status payloads changed NODE_STATE/SAT_FLAGS on every frame, one
    event (and one log line) per frame. Now at most 5 per cause and second pass, the rest are
    merged into one event per second whose count carries theirs."""
    from itire.daq.assembler import FrameProcessor

    rng = np.random.default_rng(5)
    n = 2000
    frames = [(100.0 + i * 1e-3, 0x104, 8, rng.bytes(8), False) for i in range(n)]  # 2 s of garbage
    cfg = make_config()

    def run(burst):
        proc = FrameProcessor(cfg.wheels, C)
        proc.events.burst = burst
        for i in range(0, n, 250):
            proc.process(frames[i : i + 250])
        proc.flush()
        return list(proc.events)

    raw, limited = run(None), run(5)
    for kind in ("node_state", "node_saturation"):
        a = [e for e in raw if e.kind == kind]
        b = [e for e in limited if e.kind == kind]
        assert len(a) > 50, kind  # the garbage really raised one per frame or so
        assert len(b) <= 2 * (5 + 1) + 1, kind  # two seconds: 5 + one merged event each
        assert sum(e.count for e in b) == sum(e.count for e in a), kind


_UDP_SCRIPT = """
import can
from can.interfaces.udp_multicast import UdpMulticastBus
from itire.daq.reader import enlarge_receive_buffer
bus = can.Bus(interface="udp_multicast", channel=UdpMulticastBus.DEFAULT_GROUP_IPv4)
try:
    print(enlarge_receive_buffer(bus, 4 << 20))
finally:
    bus.shutdown()
"""


@pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("unshare") is None or importlib.util.find_spec("msgpack") is None,
    reason="needs root and unshare(1) for a private network namespace, and msgpack (the test extra)",
)
def test_the_receive_buffer_of_a_udp_multicast_bus_is_enlarged():
    """python-can 4.6 keeps a udp_multicast bus's socket as ``_multicast._socket``: a lookup of a
    public ``socket`` there found nothing and left the kernel's default (~208 KB). Run in a
    private network namespace holding only ``lo`` with the multicast route."""
    setup = "ip link set lo up && ip link set lo multicast on && ip route add 224.0.0.0/4 dev lo"
    out = subprocess.run(
        ["unshare", "--net", "--", "sh", "-c", f'{setup} && exec "$0" -c "$1"', sys.executable, _UDP_SCRIPT],
        capture_output=True, text=True, timeout=60, check=True,
    )  # fmt: skip
    assert int(out.stdout.strip()) >= 4 << 20  # the kernel reports twice what SO_RCVBUFFORCE asked
