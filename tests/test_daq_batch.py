"""The batch across wheels (``FrameProcessor._batch``) gives exactly what each wheel on its own gives.

``FrameProcessor.batch_path`` decodes every clean wheel of a batch with one set of numpy calls;
switched off, each wheel takes ``WheelAssembler.feed_frames`` (with or without its own clean
fast path). The same frames of several wheels (strain, angle and status frames, or CAN FD
frames; jittered arrival times; one wheel with a configured zero, one with another bridge, one
measuring its zero at start-up; saturated counts), cut into the same random batches, with faults
in some wheels (lost, duplicated, swapped and late frames, a lost run of samples, a stray
counter, a node restart, a counter wrap), must give identical SampleBlocks, counters and events
all three ways.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from itire.config import config_from_dict
from itire.daq.assembler import FrameProcessor, WheelAssembler
from itire.daq.codec import default_contract
from tests.test_daq_reader import EXAMPLE, inject_faults

C = default_contract()
NODES = (0, 1, 5)


def config():
    d = yaml.safe_load(EXAMPLE.read_text())
    base = d["wheels"][0]
    zero = {"mode": "config", "values_ue": {"r1.circ": 12.5, "r3.lat": -3.0}}
    w2 = {**base, "name": "w2", "node": 1, "zero": zero}
    w3 = {**base, "name": "w3", "node": 5, "bridge": {**base["bridge"], "gauge_factor": 2.05}}
    d["wheels"] = [{**base, "name": "w1", "node": 0}, w2, w3]
    d["daq"]["reorder_window"] = 8
    return d


def node_stream(rng, node: int, n: int, fd: bool, counter0: int, t0: float):
    """(arrival time, id, payload) of one node's n samples in send order."""
    counts = np.clip(np.rint(rng.normal(0, 3000, (n, 9))), -32768, 32767).astype(np.int64)
    counts[rng.integers(0, n, 5), rng.integers(0, 9, 5)] = 32767  # a few saturated samples
    j = np.arange(n)
    angle = (0.05 * j + 0.3 * node) % (2 * math.pi) - math.pi
    index = (0.05 * j + 0.3 * node) // (2 * math.pi)
    out = []
    if fd:
        ids, data = C.encode_fd(counts, counter0, node, angle_rad=angle, index_count=index)
        send = j[::3][: ids.shape[0]] + 2  # an FD frame leaves with its last instant
        out += [(s, int(i), bytes(b)) for s, i, b in zip(send.tolist(), ids, data, strict=True)]
    else:
        ids, data = C.encode_strain(counts, counter0, node)
        out += [(k // 3, int(i), bytes(b)) for k, (i, b) in enumerate(zip(ids, data, strict=True))]
        sel = j[j % 10 == 0]
        aids, adata = C.encode_angle(counter0 + sel, angle[sel], index[sel], np.full(sel.size, 50.0), node)
        out += [(int(s), int(i), bytes(b)) for s, i, b in zip(sel, aids, adata, strict=True)]
    hb = np.arange(n // 100)
    sids, sdata = C.encode_status(node, hb, excitation_v=2.5)
    out += [(int(100 * h + 50), int(i), bytes(b)) for h, i, b in zip(hb, sids, sdata, strict=True)]
    out.sort(key=lambda f: f[0])  # stable: a sample's frames keep their order
    # late by an exponential host latency, in order (one interface keeps a node's frames in order)
    t = np.maximum.accumulate(t0 + 1e-3 * np.array([f[0] for f in out]) + rng.exponential(3e-4, len(out)))
    return [(float(a), i, b) for a, (_, i, b) in zip(t, out, strict=True)]


def faulty(rng, frames, restart: bool):
    frames = inject_faults(rng, frames, 8, kinds=5, lo=20, margin=60)
    t, i, b = frames[len(frames) // 3]
    stray = bytes([(b[0] + 99) % 256, (b[1] + 50) % 256]) + b[2:]
    frames.insert(len(frames) // 3 + 1, (t, i, stray))  # one frame with a far counter
    # the frames arrive in this (faulty) order: arrival times stay increasing
    frames = [(t, i, b) for t, (_, i, b) in zip(sorted(f[0] for f in frames), frames, strict=True)]
    if restart:  # the node restarts at counter 5 two thirds in
        k = 2 * len(frames) // 3
        t_r = frames[k][0]
        again = node_stream(rng, 0, 300, False, 5, t_r + 0.01)
        frames = frames[:k] + again
    return frames


def stream(seed: int, fd: bool, faults: bool):
    rng = np.random.default_rng(seed)
    per_node = []
    for k, node in enumerate(NODES):
        counter0 = 65300 if k == 1 else int(rng.integers(0, 60000))  # w2's counter wraps
        f = node_stream(rng, node, 1200, fd, counter0, 1000.0)
        if faults and k != 2:  # w3 stays clean
            f = faulty(rng, f, restart=(k == 0 and not fd))
        per_node.append(f)
    frames = sorted((f for p in per_node for f in p), key=lambda f: f[0])
    return [(t, i, len(b), b, False) for t, i, b in frames]


def run(frames, cuts, batch: bool, clean: bool, zero_mode: str = "none", window: int = 8):
    d = config()
    d["daq"]["reorder_window"] = window
    d["wheels"][0]["zero"] = {"mode": zero_mode, "samples": 200}
    cfg = config_from_dict(d, source="test", base_dir=EXAMPLE.parent)
    proc = FrameProcessor(cfg.wheels, cfg.contract(), cfg.daq.reorder_window)
    proc.batch_path = batch
    proc.batch_min_wheels = 1  # the batch also when a single wheel is clean (the default waits for two)
    for asm in proc.assemblers.values():
        asm.clean_path = clean
    blocks = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        blocks += proc.process(frames[a:b])
    blocks += proc.flush()
    return blocks, proc.counters(), [(e.kind, e.wheel, e.count, e.time_s, e.detail) for e in proc.events]


def same(x, y):
    bx, cx, ex = x
    by, cy, ey = y
    assert cx == cy
    assert ex == ey
    assert len(bx) == len(by) >= 3
    for f, s in zip(bx, by, strict=True):
        assert (f.wheel, f.counter0, f.gap_before) == (s.wheel, s.counter0, s.gap_before)
        assert np.array_equal(f.time_s, s.time_s) and np.array_equal(f.strain_ue, s.strain_ue)
        assert np.array_equal(f.saturated, s.saturated)
        assert (f.angle_rad is None) == (s.angle_rad is None)
        if f.angle_rad is not None:
            assert np.array_equal(f.angle_rad, s.angle_rad)
        env = [f.pressure_pa, f.temperature_c], [s.pressure_pa, s.temperature_c]
        assert np.array_equal(*env, equal_nan=True)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("fd", [False, True])
@pytest.mark.parametrize("faults", [False, True])
def test_batch_equals_each_wheel_alone(seed, fd, faults):
    frames = stream(seed, fd, faults)
    rng = np.random.default_rng(200 + seed)
    cuts = np.unique(np.concatenate([[0, len(frames)], rng.integers(1, len(frames), 60)])).tolist()
    zero = "startup" if seed % 2 else "none"
    batched = run(frames, cuts, True, True, zero)
    same(batched, run(frames, cuts, False, True, zero))
    same(batched, run(frames, cuts, False, False, zero))
    c = batched[1]
    assert c["w1.saturated_samples"] > 0 and c["w1.status_frames"] > 0
    if not faults:
        assert all(c[f"{w}.samples"] >= 1200 - (3 if fd else 0) for w in ("w1", "w2", "w3"))
        assert not any(v for k, v in c.items() if k.endswith((".gaps", ".duplicates", ".late")))
    else:
        assert c["w1.gaps"] > 0 and c["w1.duplicates"] > 0 and c["w2.out_of_order"] > 0
        # the far counter: a stray classical frame; an FD frame's 10 rows agree with each other: a restart
        assert c["w2.stray_frames"] >= 1 if not fd else c["w2.node_restarts"] >= 1


def test_batch_is_taken(monkeypatch):
    """On a clean stream nearly every wheel's share of a batch takes the batch, not feed_frames."""
    calls = {"batch": 0, "alone": 0}
    orig_commit, orig_feed = WheelAssembler._commit_batch, WheelAssembler.feed_frames

    def commit(self, plan):
        calls["batch"] += 1
        return orig_commit(self, plan)

    def feed(self, fr):
        calls["alone"] += 1
        return orig_feed(self, fr)

    monkeypatch.setattr(WheelAssembler, "_commit_batch", commit)
    monkeypatch.setattr(WheelAssembler, "feed_frames", feed)
    frames = stream(0, False, False)
    run(frames, list(range(0, len(frames), 200)) + [len(frames)], True, True)
    assert calls["batch"] > 40 and calls["alone"] <= 6  # the first batch per wheel (and a last stray one)


def test_one_clean_wheel_takes_its_own_path(monkeypatch):
    """By default the batch waits for two clean wheels: one alone is cheaper on its own path."""
    calls = {"batch": 0}
    orig = FrameProcessor._batch

    def spy(self, *a):
        calls["batch"] += 1
        return orig(self, *a)

    monkeypatch.setattr(FrameProcessor, "_batch", spy)
    frames = [f for f in stream(0, False, False) if (f[1] - 0x100) // 16 == 0]  # node 0 only
    cfg = config_from_dict(config(), source="test", base_dir=EXAMPLE.parent)
    proc = FrameProcessor(cfg.wheels, cfg.contract(), cfg.daq.reorder_window)
    for a in range(0, len(frames), 200):
        proc.process(frames[a : a + 200])
    assert calls["batch"] == 0 and proc.counters()["w1.samples"] > 1000
    both = [f for f in stream(0, False, False) if (f[1] - 0x100) // 16 in (0, 1)]
    for a in range(0, len(both), 200):
        proc.process(both[a : a + 200])
    assert calls["batch"] > 10


@pytest.mark.parametrize("seed", range(3))
def test_batch_equals_each_wheel_alone_with_angle_frames_moved(seed):
    """Angle frames early, late, swapped and behind the previous batch's points (within and beyond
    the reorder window): the batch's angle tests send such a wheel its own way, with the same result."""
    rng = np.random.default_rng(300 + seed)
    frames = stream(seed, False, False)
    angle_ids = {C.node_ids(n)["angle"] for n in NODES[:2]}
    where = [k for k, f in enumerate(frames) if f[1] in angle_ids]
    moved = list(frames)
    for k in rng.choice(where, 40, replace=False).tolist():
        f = frames[k]
        moved.remove(f)
        to = min(len(moved), max(0, k + int(rng.choice([-1, 1]) * rng.integers(5, 400))))
        moved.insert(to, f)
    times = sorted(f[0] for f in frames)  # the arrival times stay increasing
    moved = [(t, *f[1:]) for t, f in zip(times, moved, strict=True)]
    cuts = np.unique(np.concatenate([[0, len(moved)], rng.integers(1, len(moved), 80)])).tolist()
    batched = run(moved, cuts, True, True)
    same(batched, run(moved, cuts, False, True))
    same(batched, run(moved, cuts, False, False))


@pytest.mark.parametrize("behind", [False, True])
def test_angle_points_swapped_within_a_wide_reorder_window(behind):
    """With a reorder window wider than the angle frames' spacing (24 samples against 10), two of
    a wheel's angle points can swap without leaving the window: the batch's order tests (within the
    batch, and against the previous batch's last point when a cut falls between the two) must send
    that wheel its own way, with the same result as the wheel alone."""
    frames = stream(7, False, False)
    aid = C.node_ids(0)["angle"]
    where = [k for k, f in enumerate(frames) if f[1] == aid]
    moved = list(frames)
    cuts = {0, len(frames)}
    for j in range(5, len(where) - 1, 12):  # pairs of consecutive angle points, 10 samples apart
        a, b = where[j], where[j + 1]
        moved[a], moved[b] = moved[b], moved[a]
        cuts.add((a + b) // 2 if behind else a - 3)  # the pair split over two batches, or in one
    times = [f[0] for f in frames]  # the arrival times stay increasing
    moved = [(t, *f[1:]) for t, f in zip(times, moved, strict=True)]
    cuts = sorted(cuts | set(range(0, len(moved), 97)))
    batched = run(moved, cuts, True, True, window=24)
    same(batched, run(moved, cuts, False, True, window=24))
    same(batched, run(moved, cuts, False, False, window=24))
