"""The assembler's clean-stream fast path gives exactly what the general path gives.

``WheelAssembler.clean_path`` switches :meth:`WheelAssembler._feed_clean` on (the default) or
off; the same frames, cut into the same random batches, with faults sprinkled in (lost frames,
duplicates, swaps, a node restart, one rosette's frame late), must give identical SampleBlocks,
counters and events both ways.
"""

from __future__ import annotations

import numpy as np
import pytest

from itire.daq.assembler import FrameProcessor, WheelAssembler
from tests.test_daq_reader import inject_faults, make_config, strain_frames


def stream(seed: int, faults: bool):
    rng = np.random.default_rng(seed)
    msgs, _ = strain_frames(1500, counter0=int(rng.integers(0, 65536)), seed=seed)
    frames = [(m.timestamp, m.arbitration_id, m.dlc, bytes(m.data), False) for m in msgs]
    return inject_faults(rng, frames, 6, kinds=4, lo=10, margin=10) if faults else frames


def run(frames, cuts, clean: bool, batch: bool = False):
    cfg = make_config(reorder_window=8)
    proc = FrameProcessor(cfg.wheels, cfg.contract(), cfg.daq.reorder_window)
    proc.batch_path = batch  # the batch across wheels: tests/test_daq_batch.py
    for asm in proc.assemblers.values():
        asm.clean_path = clean
    blocks = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        blocks += proc.process(frames[a:b])
    blocks += proc.flush()
    return blocks, proc.counters(), [(e.kind, e.count, e.time_s) for e in proc.events]


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("faults", [False, True])
def test_fast_path_equals_general_path(seed, faults):
    frames = stream(seed, faults)
    rng = np.random.default_rng(100 + seed)
    cuts = np.unique(np.concatenate([[0, len(frames)], rng.integers(1, len(frames), 40)])).tolist()
    fast, c_fast, ev_fast = run(frames, cuts, True)
    slow, c_slow, ev_slow = run(frames, cuts, False)
    assert c_fast == c_slow and ev_fast == ev_slow
    assert len(fast) == len(slow) >= 1
    for f, s in zip(fast, slow, strict=True):
        assert f.counter0 == s.counter0 and f.gap_before == s.gap_before
        assert np.array_equal(f.time_s, s.time_s) and np.array_equal(f.strain_ue, s.strain_ue)
        assert np.array_equal(f.saturated, s.saturated)
        assert (f.angle_rad is None) == (s.angle_rad is None)
        if f.angle_rad is not None:
            assert np.array_equal(f.angle_rad, s.angle_rad)
    if not faults:  # a clean stream is all there, and took the fast path
        assert c_fast["w1.samples"] == 1500 and c_fast.get("w1.gaps", 0) == 0


def test_fast_path_is_taken_on_a_clean_stream(monkeypatch):
    calls = []
    orig = WheelAssembler._feed_clean

    def spy(self, *a):
        out = orig(self, *a)
        calls.append(out is not None)
        return out

    monkeypatch.setattr(WheelAssembler, "_feed_clean", spy)
    frames = stream(0, False)
    run(frames, list(range(0, len(frames), 75)) + [len(frames)], True)
    assert len(calls) > 50 and sum(calls) >= len(calls) - 2  # all but the first chunk(s)
