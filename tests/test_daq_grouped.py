"""The grouped decode of classical batches (``Contract.group_classical``) gives what ``decode_batch`` gives.

``FrameProcessor.process_arrays`` takes a batch of classical frames through one table lookup per
frame (group code, expected length), one stable sort of the codes and one gather of the payloads;
CAN FD batches keep ``Contract.decode_batch``. On the same batches, with garbage among the frames
(IDs below, inside and above the nodes' range, 29-bit IDs, wrong lengths, FD IDs with 8-byte
payloads, nodes not configured, random payloads), both must give the same rows, counters and
events, and the same SampleBlocks end to end.
"""

from __future__ import annotations

import numpy as np
import pytest

from itire.config import config_from_dict
from itire.daq.assembler import FrameProcessor
from itire.daq.codec import Contract, default_contract, pack_payloads
from tests.test_daq_batch import EXAMPLE, config, run, same, stream

C = default_contract()


def garbage(rng, n: int, t0: float, t1: float) -> list[tuple]:
    """n frames of every sort the decode must sort out (time, id, length, payload, False)."""
    base, stride = C.base_id, C.node_stride
    out = []
    for _ in range(n):
        pick = int(rng.integers(0, 6))
        if pick == 0:  # any offset of any node, known or not
            i = base + stride * int(rng.integers(0, C.max_nodes)) + int(rng.integers(0, stride))
        elif pick == 1:
            i = int(rng.integers(0, base))  # below the range
        elif pick == 2:
            i = base + stride * C.max_nodes + int(rng.integers(0, 0x7FF - base - stride * C.max_nodes))
        elif pick == 3:
            i = int(rng.integers(0x800, 0x1FFFFFFF))  # a 29-bit ID
        elif pick == 4:
            i = C.node_ids(int(rng.integers(0, 3)))["fd"]  # an FD ID with a classical payload
        else:
            i = C.node_ids(int(rng.integers(6, 16)))[("r1", "angle", "status")[int(rng.integers(0, 3))]]
        length = 8 if rng.random() < 0.6 else int(rng.integers(0, 9))
        payload = bytes(rng.integers(0, 256, length, dtype=np.uint8))
        out.append((float(rng.uniform(t0, t1)), i, length, payload, False))
    return out


def processor():
    cfg = config_from_dict(config(), source="test", base_dir=EXAMPLE.parent)
    return FrameProcessor(cfg.wheels, cfg.contract(), cfg.daq.reorder_window)


def columns(frames):
    data, lengths = pack_payloads([f[3] for f in frames], None)
    ts = np.array([f[0] for f in frames])
    ids = np.array([f[1] for f in frames], np.int64)
    return ts, ids, data, lengths


@pytest.mark.parametrize("seed", range(6))
def test_rows_equal_decode_batch(seed):
    rng = np.random.default_rng(seed)
    frames = stream(seed, False, seed % 2 == 1)[: 1000 + 200 * seed]
    frames += garbage(rng, 40 + 10 * seed, frames[0][0], frames[-1][0])
    order = rng.permutation(len(frames)) if seed % 3 == 0 else np.arange(len(frames))
    frames = [frames[k] for k in order.tolist()]
    ts, ids, data, lengths = columns(frames)
    assert data.shape[1] == 8
    g = C.group_classical(ids, data, lengths)
    assert g is not None
    pg, pd = processor(), processor()
    rows_g = pg._rows_grouped(ts, ids, data, lengths, g)
    rows_d = pd._rows_decoded(ts, ids, data, lengths)
    for xg, xd in zip(rows_g[:2], rows_d[:2], strict=True):  # strain rows, angle rows
        for a, b in zip(xg, xd, strict=True):
            assert a.shape == b.shape and np.array_equal(a, b)
    assert rows_g[2:] == rows_d[2:]  # frames per node, status rows
    assert sum(rows_g[2]) > 100 and sum(rows_g[3]) > 5 and {0, 1, 5} <= rows_g[4].keys()
    assert pg.counters() == pd.counters()
    assert pg.counters()["unknown_ids"] > 0 and pg.counters()["malformed"] > 0
    assert [(e.kind, e.count, e.time_s, e.detail) for e in pg.events] == [
        (e.kind, e.count, e.time_s, e.detail) for e in pd.events
    ]


def test_fd_batches_keep_decode_batch():
    frames = stream(0, True, False)[:200]
    ts, ids, data, lengths = columns(frames)
    assert data.shape[1] == 64 and C.group_classical(ids, data, lengths) is None


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("faults", [False, True])
def test_blocks_equal_with_decode_batch(seed, faults, monkeypatch):
    rng = np.random.default_rng(100 + seed)
    frames = stream(seed, False, faults)
    frames = sorted(frames + garbage(rng, 300, frames[0][0], frames[-1][0]), key=lambda f: f[0])
    cuts = np.unique(np.concatenate([[0, len(frames)], rng.integers(1, len(frames), 60)])).tolist()
    taken = {"grouped": 0}
    orig = FrameProcessor._rows_grouped

    def spy(self, *a):
        taken["grouped"] += 1
        return orig(self, *a)

    monkeypatch.setattr(FrameProcessor, "_rows_grouped", spy)
    grouped = run(frames, cuts, True, True)
    assert taken["grouped"] == len(cuts) - 1  # every batch took the grouped decode
    monkeypatch.setattr(Contract, "group_classical", lambda self, ids, data, lengths: None)
    same(grouped, run(frames, cuts, True, True))
    assert taken["grouped"] == len(cuts) - 1
    assert grouped[1]["unknown_ids"] > 0 and grouped[1]["malformed"] > 0
