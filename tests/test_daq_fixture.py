"""A small recorded capture (tests/data/daq_node0_faults.log, candump format): 300 samples of
simulated node 0 starting at counter 65400 (the counter wraps inside), with faults injected:
sample 100's r2 frame and samples 200..204 dropped, one frame duplicated (sample 50, r1) and one
short (5-byte) r2 frame added after sample 150. Replayed offline (can.LogReader) and live
(can.MessageSync onto a virtual bus -> Reader): the same counters and the same strain.
"""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np

from itire.config import load_config
from itire.daq.reader import Reader
from itire.daq.replay import replay_capture

HERE = Path(__file__).resolve().parent
CAPTURE = HERE / "data" / "daq_node0_faults.log"
EXAMPLE = HERE.parent / "examples" / "itire.yaml"


def _check(counters):
    assert counters["w1.samples"] == 294
    assert counters["w1.gaps"] == 2 and counters["w1.missing_samples"] == 6
    assert counters["w1.duplicates"] == 1 and counters["malformed"] == 1
    assert counters.get("w1.node_restarts", 0) == 0  # the wrap at sample 136 is not a restart


def test_fixture_offline():
    rep = replay_capture(CAPTURE, load_config(EXAMPLE))
    _check(rep.counters)
    blocks = rep.blocks["w1"]
    assert [b.counter0 for b in blocks if b.gap_before] == [65400 + 101, 65400 + 205]
    gaps = [e for e in rep.events if e.kind == "gap"]
    assert [g.count for g in gaps] == [1, 5]
    assert abs(gaps[0].time_s - (blocks[0].time_s[0] + 0.101)) < 1e-9  # counter time, not arrival time
    rec = rep.record("w1")
    assert rec.time_s[0] == 1_700_000_000.0 and np.all(np.diff(rec.time_s) > 0)


def test_fixture_replayed_live_with_message_sync():
    cfg = load_config(EXAMPLE)
    offline = replay_capture(CAPTURE, cfg).record("w1")
    tx = can.Bus(interface="virtual", channel="test-fixture-sync")
    rx = can.Bus(interface="virtual", channel="test-fixture-sync")
    blocks = []
    reader = Reader(rx, cfg, on_block=blocks.append, recv_timeout=0.01).start()
    with can.LogReader(CAPTURE) as log:
        for msg in can.MessageSync(log, timestamps=True):  # paced like the recording (0.3 s)
            tx.send(msg)
    reader.stop()
    reader.check()
    _check(reader.counters())
    np.testing.assert_array_equal(np.concatenate([b.strain_ue for b in blocks]), offline.strain_ue)
    tx.shutdown()
    rx.shutdown()
