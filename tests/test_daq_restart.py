"""Counter jumps judged by the host's arrival time (issue 10, items 4-6).

A sensor node's frames are built with known sampling instants (arrival = sampling instant +
0.2 ms) and decoded by the shared decode path (:class:`FrameProcessor`, live and replay) in
the reader's batch sizes. A node restart at any counter is a ``node_restart`` (never
duplicates, never a 25 s forward gap), nothing after it is lost, sample times stay on the true
sampling instants, the first block after it carries the angle; a lone far frame is a stray,
dropped and counted; a frozen node that resumes re-anchors the time; a gap longer than a whole
counter wrap is still a gap of the right length.
"""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from itire.config import config_from_dict
from itire.daq.assembler import FrameProcessor
from itire.daq.bridge import BridgeParams, counts_from_strain, strain_from_counts
from itire.daq.codec import default_contract
from itire.daq.replay import replay_capture

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"
C = default_contract()
BRIDGE = BridgeParams()
FS = 1000.0
LATENCY = 2e-4  # arrival after the sampling instant, s


def make_config():
    d = yaml.safe_load(EXAMPLE.read_text())
    return config_from_dict(d, source="test", base_dir=EXAMPLE.parent)


def node_segment(n: int, counter0: int, t0: float, seed: int = 0, omega: float = 40.0):
    """Frames ``(ts, id, dlc, data, err)`` of ``n`` samples from ``counter0`` sampled at ``t0 + j/FS``
    (r1, r2, r3 per sample, an angle frame every 10 samples before the sample's strain frames)."""
    rng = np.random.default_rng(seed)
    counts = counts_from_strain(rng.normal(0.0, 1500.0, (n, 9)), BRIDGE)
    s_ids, s_data = C.encode_strain(counts, counter0, 0)
    t = t0 + np.arange(n) / FS
    sel = np.arange(0, n, 10)
    th = omega * (t[sel] - t0)
    idx = np.floor((th + np.pi) / (2 * np.pi)).astype(np.int64)
    a_ids, a_data = C.encode_angle(counter0 + sel, th - 2 * np.pi * idx, idx, np.full(sel.size, omega), 0)
    frames = []
    ai = 0
    for j in range(n):
        if ai < sel.size and sel[ai] == j:
            frames.append((t[j] + LATENCY, int(a_ids[ai]), 8, bytes(a_data[ai]), False))
            ai += 1
        for k in range(3):
            frames.append((t[j] + LATENCY, int(s_ids[3 * j + k]), 8, bytes(s_data[3 * j + k]), False))
    return frames, counts, t


def decode(frames, batch: int = 600):
    proc = FrameProcessor(make_config().wheels, C, reorder_window=32)
    blocks = []
    for i in range(0, len(frames), batch):
        blocks += proc.process(frames[i : i + batch])
    blocks += proc.flush()
    return proc, blocks


def kinds(proc):
    return [e.kind for e in proc.events]


def concat(blocks):
    return np.concatenate([b.time_s for b in blocks]), np.concatenate([b.strain_ue for b in blocks])


def restart_drive(restart_at: int, pause_s: float = 0.05, n1: int = 3000, n2: int = 2000):
    a, ca, ta = node_segment(n1, 0, 100.0)
    b, cb, tb = node_segment(n2, restart_at, ta[-1] + pause_s, seed=1)
    return a + b, (ca, ta), (cb, tb)


@pytest.mark.parametrize("restart_at", [5, 1000, 2055, 30000, 65530])
@pytest.mark.parametrize("batch", [600, 100_000])
def test_node_restart_at_any_counter(restart_at, batch):
    frames, (ca, ta), (cb, tb) = restart_drive(restart_at)
    proc, blocks = decode(frames, batch)
    c = proc.counters()
    assert c["w1.node_restarts"] == 1 and kinds(proc).count("node_restart") == 1
    assert c.get("w1.duplicates", 0) == 0 and c.get("w1.late", 0) == 0 and c.get("w1.gaps", 0) == 0
    assert c["w1.samples"] == ca.shape[0] + cb.shape[0]  # nothing lost on either side
    after = [i for i, b in enumerate(blocks) if b.counter0 == restart_at]
    assert len(after) == 1 and blocks[after[0]].gap_before
    t, s = concat(blocks)
    np.testing.assert_array_equal(s, strain_from_counts(np.concatenate([ca, cb]), BRIDGE))
    # sample times on the true sampling instants on both sides (no 25 s offset)
    assert np.abs(t - np.concatenate([ta, tb])).max() < 1e-3
    assert np.all(np.diff(t) > 0)
    # issue 10 item 4: the first block after the restart has its angle reference
    assert all(b.angle_rad is not None for b in blocks)


def test_node_restart_replayed_from_a_log_behaves_the_same(tmp_path):
    frames, (ca, ta), (cb, tb) = restart_drive(30000)
    path = tmp_path / "restart.blf"
    w = can.Logger(str(path))
    for ts, aid, _dlc, data, _err in frames:
        w.on_message_received(can.Message(timestamp=ts, arbitration_id=aid, data=data, is_extended_id=False))
    w.stop()
    rep = replay_capture(path, make_config())
    assert rep.counters["w1.node_restarts"] == 1 and rep.counters.get("w1.gaps", 0) == 0
    assert rep.counters["w1.samples"] == ca.shape[0] + cb.shape[0]
    t, _ = concat(rep.blocks["w1"])
    true = np.concatenate([ta, tb])
    assert np.abs((t - t[0]) - (true - true[0])).max() < 1e-3  # (BLF keeps times from its start)


@pytest.mark.parametrize("offset", [2000, 40000, -3000])
@pytest.mark.parametrize("batch", [600, 100_000])
def test_one_stray_frame_is_dropped_not_the_new_reference(offset, batch):
    frames, counts, t_true = node_segment(4000, 0, 50.0)
    i = 3 * 1500 + 150  # a frame in the middle of sample ~1500
    ts, aid, dlc, data, err = frames[i]
    stray = bytearray(data)
    stray[0:2] = ((int.from_bytes(data[0:2], "little") + offset) % 65536).to_bytes(2, "little")
    frames.insert(i, (ts, 0x100, dlc, bytes(stray), err))
    proc, blocks = decode(frames, batch)
    c = proc.counters()
    assert c["w1.samples"] == 4000 and c.get("w1.gaps", 0) == 0 and c.get("w1.node_restarts", 0) == 0
    if offset == 2000:  # ahead of the stream (40000 ahead is 25536 behind, mod 65536)
        assert c["w1.stray_frames"] == 1 and "stray" in kinds(proc)
    else:  # behind the stream: an ordinary late frame
        assert c["w1.late"] == 1
    t, s = concat(blocks)
    np.testing.assert_array_equal(s, strain_from_counts(counts, BRIDGE))
    assert np.abs(t - t_true).max() < 1e-3


def test_forward_gap_that_matches_the_arrival_time_is_a_gap():
    a, ca, ta = node_segment(3000, 0, 10.0)
    b, cb, tb = node_segment(2000, 3500, ta[-1] + 0.501, seed=1)  # 500 samples lost in 0.5 s
    proc, blocks = decode(a + b)
    c = proc.counters()
    assert c.get("w1.node_restarts", 0) == 0 and c["w1.gaps"] == 1 and c["w1.missing_samples"] == 500
    t, _ = concat(blocks)
    assert np.abs(t - np.concatenate([ta, tb])).max() < 1e-3


def test_gap_longer_than_a_counter_wrap_keeps_the_time():
    a, ca, ta = node_segment(3000, 0, 10.0)
    lost = 70_000  # 70 s: the 16-bit counter wrapped once in between
    b, cb, tb = node_segment(2000, (3000 + lost) % 65536, ta[-1] + (lost + 1) / FS, seed=1)
    proc, blocks = decode(a + b)
    c = proc.counters()
    assert c.get("w1.node_restarts", 0) == 0 and c["w1.missing_samples"] == lost
    t, _ = concat(blocks)
    assert np.abs(t - np.concatenate([ta, tb])).max() < 1e-3


def test_frozen_node_resuming_reanchors_the_time():
    a, ca, ta = node_segment(3000, 0, 10.0)
    b, cb, tb = node_segment(2000, 3000, ta[-1] + 3.0, seed=1)  # frozen 3 s, counter continues
    proc, blocks = decode(a + b)
    c = proc.counters()
    assert c["w1.node_stalls"] == 1 and c["w1.samples"] == 5000 and c.get("w1.node_restarts", 0) == 0
    assert [b.counter0 for b in blocks if b.gap_before] == [3000]
    t, _ = concat(blocks)
    assert np.abs(t - np.concatenate([ta, tb])).max() < 1e-3


def test_estimation_stage_takes_a_block_without_angle_as_a_gap():
    """Issue 10 item 4, the estimation side: angle segmentation met a block without the angle
    (what a node restart gave) and raised EstimationError in the estimator child."""
    from itire.records import SampleBlock
    from itire.service.estimation import EstimationStage, _dispatch
    from itire.simulator.generate import simulate
    from itire.simulator.scenario import scenario_from_dict

    sc = {"name": "na", "sample_rate_hz": 1000.0, "measurement": {"ideal": False, "noise_ue_rms": 2.0},
          "segments": [{"revolutions": 10, "fz_n": 600.0, "speed_kmh": 20.0, "slip_ratio": 0.0}]}  # fmt: skip
    cfg = config_from_dict(
        {"bus": {"interface": "virtual", "channel": "x"}, "wheels": [{"name": "w1", "node": 0}],
         "estimator": {"segmentation": "angle"}}, source="na.yaml",
    )  # fmt: skip
    rec = simulate(scenario_from_dict(sc, "na"), seed=1).record
    stage = EstimationStage(cfg)
    n = len(rec.time_s)
    hole = (n // 2) // 25 * 25  # this block comes without the angle reference
    outs = []
    for a in range(0, n, 25):
        b = min(n, a + 25)
        ang = None if a == hole else rec.angle_rad[a:b]
        blk = SampleBlock("w1", rec.channels, a, rec.time_s[a:b], rec.strain_ue[a:b],
                          np.zeros((b - a, len(rec.channels)), bool), ang)  # fmt: skip
        outs += _dispatch(stage, "block", blk)
    outs += _dispatch(stage, "flush", None)
    events = [o for k, o in outs if k == "event"]
    assert [e.kind for e in events] == ["no_angle"] and events[0].count == 25
    ests = [s for k, o in outs if k == "result" for s in o.sensors]
    t_hole = rec.time_s[hole]
    before = [e for e in ests if e.t_end_s <= t_hole]
    after = [e for e in ests if e.t_start_s > t_hole]
    assert before and after and all(np.isfinite(e.fz_n) for e in before + after)
    assert not any(e.t_start_s < t_hole < e.t_end_s for e in ests)  # nothing joined across it


def test_restart_landing_where_the_stream_would_be_is_a_gap_with_the_right_times():
    """A restart whose counter lands within 0.25 s ahead of where the stream would be cannot be
    told from a gap: it is taken as one, but the time anchor restarts (the clocks disagree), so
    the sample times stay right and nothing is dropped."""
    a, ca, ta = node_segment(3000, 0, 10.0)
    b, cb, tb = node_segment(2000, 3200, ta[-1] + 0.05, seed=1)  # 200 counts ahead after 50 ms
    proc, blocks = decode(a + b)
    c = proc.counters()
    assert c.get("w1.node_restarts", 0) == 0 and c["w1.gaps"] == 1 and c["w1.samples"] == 5000
    t, s = concat(blocks)
    np.testing.assert_array_equal(s, strain_from_counts(np.concatenate([ca, cb]), BRIDGE))
    assert np.abs(t - np.concatenate([ta, tb])).max() < 1e-3
