"""Bulk receive (recvmmsg) from a raw socket: the same columns as python-can's per-frame capture.

SocketCAN itself is tested inside user-mode Linux (tests/vcan); here the datagrams travel over an
AF_UNIX datagram socket pair, built and dissected by python-can's own socketcan helpers
(``build_can_frame``, ``dissect_can_frame``), so the parser is checked against python-can.
"""

from __future__ import annotations

import socket
import time

import can
import numpy as np
import pytest
from can.interfaces.socketcan.socketcan import build_can_frame, dissect_can_frame

from itire.daq import bulk
from itire.daq.assembler import FrameProcessor
from itire.daq.reader import chunk_columns

pytestmark = pytest.mark.skipif(bulk._RECVMMSG is None, reason="recvmmsg needs Linux's libc")


@pytest.fixture
def pair():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    a.settimeout(5.0)  # a full receive queue fails the test instead of hanging it
    yield a, b
    a.close()
    b.close()


def messages(seed=0, n=40):
    """Classical, extended-ID and FD frames of random lengths, and one error frame."""
    rng = np.random.default_rng(seed)

    def payload(size):
        return rng.integers(0, 256, size).astype(np.uint8).tobytes()

    out = []
    for i in range(n):
        kind = i % 4
        if kind == 3:  # FD, lengths up to 64
            size = int(rng.choice([12, 20, 48, 64]))
            m = can.Message(arbitration_id=int(rng.integers(0, 0x800)), is_fd=True, data=payload(size))
        elif kind == 2:  # extended ID
            m = can.Message(
                arbitration_id=int(rng.integers(0, 1 << 29)), data=payload(int(rng.integers(0, 9)))
            )
        else:
            m = can.Message(arbitration_id=int(rng.integers(0, 0x800)), data=payload(int(rng.integers(0, 9))))
        m.is_extended_id = kind == 2
        out.append(m)
    out.append(can.Message(arbitration_id=0x40, is_error_frame=True, is_extended_id=False, data=bytes(8)))
    return out


def test_columns_match_python_cans_dissection(pair):
    a, b = pair
    msgs = messages(n=8)
    raw = [build_can_frame(m) for m in msgs]
    t0 = time.time()
    for r in raw:
        a.send(r)
    t1 = time.time()
    rx = bulk.BulkReceiver(b, max_frames=64)
    chunk = rx.recv(1.0)
    assert chunk is not None and len(chunk) == len(msgs) and rx.calls == 1  # one call for all
    for i, (m, r) in enumerate(zip(msgs, raw, strict=True)):
        can_id, length, _flags, data = dissect_can_frame(r)
        ext = bool(can_id & bulk.CAN_EFF_FLAG)
        assert (
            chunk.ids[i] == (can_id & (bulk.CAN_EFF_MASK if ext else bulk.CAN_SFF_MASK)) == m.arbitration_id
        )
        assert chunk.lengths[i] == length == len(m.data)
        assert bytes(chunk.data[i, :length]) == data[:length] == bytes(m.data)
        assert not chunk.data[i, length:].any()  # zero beyond the payload
        assert chunk.extended[i] == m.is_extended_id and chunk.fd[i] == m.is_fd
        assert chunk.err[i] == m.is_error_frame
    assert chunk.data.shape[1] == 64
    # kernel receive timestamps: within the sending window, in order
    assert np.all(np.diff(chunk.ts) >= 0) and t0 - 0.01 <= chunk.ts[0] and chunk.ts[-1] <= t1 + 0.01
    back = chunk.messages()
    assert [bytes(m.data) for m in back] == [bytes(m.data) for m in msgs]
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in msgs]


def test_at_most_max_frames_per_call_then_none(pair):
    a, b = pair
    for i in range(9):
        a.send(
            build_can_frame(can.Message(arbitration_id=0x100 + i, data=bytes([i] * 8), is_extended_id=False))
        )
    rx = bulk.BulkReceiver(b, max_frames=4)
    sizes = [len(rx.recv(1.0)) for _ in range(3)]
    assert sizes == [4, 4, 1]
    assert rx.recv(0.01) is None  # nothing left: the timeout
    c = rx  # classical frames only: 8 bytes wide
    a.send(build_can_frame(can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False)))
    one = c.recv(1.0)
    assert one.data.shape == (1, 8) and one.ids.tolist() == [0x7FF] and one.lengths.tolist() == [2]


def test_closed_socket_raises_like_python_can(pair):
    a, b = pair
    rx = bulk.BulkReceiver(b)
    b.close()
    with pytest.raises(ValueError):
        rx.recv(0.01)


def test_only_python_cans_socketcan_bus_gets_a_bulk_receiver():
    bus = can.Bus(interface="virtual", channel="test-bulk")
    try:
        assert bulk.bulk_receiver(bus) is None
    finally:
        bus.shutdown()


def test_bulk_chunks_decode_as_the_message_path(pair):
    """Strain frames through the socket pair and the bulk parser give the same SampleBlocks as the
    same frames as python-can Messages (the generic path)."""
    from tests.test_daq_reader import make_config, strain_frames

    a, b = pair
    cfg = make_config()
    msgs, _ = strain_frames(300)
    rx = bulk.BulkReceiver(b, max_frames=128)
    chunks = []
    for i in range(0, len(msgs), 8):  # a Unix socket queues few datagrams: send and receive in turns
        for m in msgs[i : i + 8]:
            a.send(build_can_frame(m))
        while (c := rx.recv(0.0)) is not None:
            chunks.append(c)
    assert sum(len(c) for c in chunks) == len(msgs)
    p_bulk = FrameProcessor(cfg.wheels, cfg.contract(), cfg.daq.reorder_window)
    p_msgs = FrameProcessor(cfg.wheels, cfg.contract(), cfg.daq.reorder_window)
    ts, ids, data, lengths, err = chunk_columns(chunks)
    got = p_bulk.process_columns(ts, ids, data, lengths, err) + p_bulk.flush()
    # the same frames stamped with the kernel's times, as python-can would have stamped them
    for m, t in zip(msgs, ts.tolist(), strict=True):
        m.timestamp = t
    want = p_msgs.process_columns(*chunk_columns([msgs])) + p_msgs.flush()
    assert len(got) == len(want) >= 1
    for g, w in zip(got, want, strict=True):
        assert np.array_equal(g.strain_ue, w.strain_ue) and np.array_equal(g.time_s, w.time_s)
        assert g.counter0 == w.counter0
    assert p_bulk.counters() == p_msgs.counters() and p_bulk.counters()["w1.samples"] == 300
