"""Property tests of the assembler: whatever is dropped, duplicated, reordered or how frames are
batched, a sample is emitted at most once, only with its own data, never filled, and the
counters reconcile."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from itire.daq.assembler import WheelAssembler, WheelSpec
from itire.daq.bridge import BridgeParams, strain_from_counts
from itire.daq.conversion import Conversion

BRIDGE = BridgeParams()
SPEC = WheelSpec("w1", 0, 1000.0, tuple(f"r{k}.{g}" for k in (1, 2, 3) for g in ("circ", "diag", "lat")),
                 tuple(range(9)), Conversion.uniform(BRIDGE, 9))  # fmt: skip
WINDOW = 16


@settings(max_examples=80, deadline=None)
@given(
    n=st.integers(20, 400),
    counter0=st.integers(0, 65535),
    p_drop=st.sampled_from([0.0, 0.01, 0.1]),
    p_dup=st.sampled_from([0.0, 0.02, 0.2]),
    shuffle=st.integers(0, WINDOW // 2),
    batch=st.integers(1, 500),
    seed=st.integers(0, 2**32 - 1),
)
def test_assembler_invariants(n, counter0, p_drop, p_dup, shuffle, batch, seed):
    rng = np.random.default_rng(seed)
    counts = rng.integers(-30000, 30000, (n, 9))
    u = np.repeat(np.arange(n), 3)
    k = np.tile(np.arange(3), n)
    order = np.arange(3 * n, dtype=float)
    if shuffle:  # local reordering: each frame moves by at most `shuffle` samples
        order += rng.uniform(0, 3 * shuffle, 3 * n)
    idx = np.argsort(order, kind="stable")
    keep = rng.random(idx.size) >= p_drop
    idx = idx[keep]
    dup = rng.random(idx.size) < p_dup
    idx = np.insert(idx, np.flatnonzero(dup) + 1, idx[dup])  # a duplicate right after the original
    asm = WheelAssembler(SPEC, reorder_window=WINDOW)
    blocks = []
    for i in range(0, idx.size, batch):
        j = idx[i : i + batch]
        c3 = np.stack([counts[u[j], 3 * k[j] + g] for g in range(3)], axis=1)
        raw = ((counter0 + u[j]) % 65536).astype(np.uint16)
        blocks += asm.feed(k[j], raw, c3, 1.0 + u[j] * 1e-3)
    blocks += asm.flush()
    emitted = (
        np.concatenate([b.counter0 + np.arange(b.time_s.shape[0]) for b in blocks]) if blocks else np.zeros(0)
    )
    # at most once, in order
    assert np.all(np.diff(emitted) > 0)
    # the assembler numbers samples on its own unwrapped counter (it starts at the first counter
    # it sees, which reordering may put after a wrap): relative to counter0 modulo the wrap
    rel = ((emitted - counter0) % 65536).astype(int)
    # only samples whose three frames were all sent (never filled)
    sent = np.zeros((n, 3), bool)
    sent[u[idx], k[idx]] = True
    assert sent[rel].all()
    # with its own data
    if blocks:
        got = np.concatenate([b.strain_ue for b in blocks])
        np.testing.assert_array_equal(got, strain_from_counts(counts[rel], BRIDGE))
    # a block never spans a gap; gap_before marks exactly the jumps
    for a, b in zip(blocks[:-1], blocks[1:], strict=False):
        jump = b.counter0 - (a.counter0 + a.time_s.shape[0])
        assert jump >= 0 and b.gap_before == (jump > 0)
    st_ = asm.stats
    assert st_["samples"] == rel.size
    if rel.size:
        assert st_["missing_samples"] == (rel[-1] - rel[0] + 1) - rel.size
    # nothing lost, nothing reordered beyond the window: everything complete comes out
    if p_drop == 0.0:
        assert rel.size == n and st_.get("gaps", 0) == 0
    assert st_.get("duplicates", 0) == int(dup.sum())
