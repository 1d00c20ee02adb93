"""The reader's worker loop: every chunk it takes from the queue is processed before the silence check.

The worker sleeps until its batch is due, takes every chunk waiting and processes them; when none is
waiting it blocks for the next one. A chunk taken by that idle wait must be decoded in the same turn
of the loop, before the silence check: otherwise a worker that was starved of CPU for longer than
``daq.silence_timeout_s`` (one slow CPU, as in user-mode Linux) judges the node silent on frames it
already holds, flushes the node's pending samples as incomplete and then finds their last frames
late (seen inside UML on vcan0 with python-can's ``recv``: 2 incomplete samples, 1 missing).
"""

from __future__ import annotations

import queue
import threading

import can

from itire.daq.reader import Reader
from tests.test_daq_reader import channel, make_config, strain_frames


class ProbeQueue:
    """The reader's chunk queue, telling the test when the worker blocks for the next chunk."""

    def __init__(self) -> None:
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.waiting = threading.Event()

    def get(self, timeout=None):
        self.waiting.set()
        return self.q.get(timeout=timeout)

    def get_nowait(self):
        return self.q.get_nowait()

    def empty(self) -> bool:
        return self.q.empty()

    def put(self, chunk) -> None:
        self.q.put(chunk)

    def qsize(self) -> int:
        return self.q.qsize()


def test_a_chunk_taken_while_idle_is_processed_before_the_silence_check():
    rx = can.Bus(interface="virtual", channel=channel())
    try:
        # a silence check after every turn of the loop (the node is often silent: the order counts)
        reader = Reader(rx, make_config(batch_interval_s=0.005, silence_timeout_s=1e-4), recv_timeout=0.01)
        probe = ProbeQueue()
        reader.frames = probe
        proc = reader.processor
        seen = {"processed": 0, "checks": 0}
        early = []
        process, check = proc.process_columns, proc.check_silence

        def process_columns(ts, *a, **k):
            seen["processed"] += ts.shape[0]
            return process(ts, *a, **k)

        def check_silence(now, timeout):
            seen["checks"] += 1
            if reader._got_frames != seen["processed"]:  # frames taken, not yet decoded
                early.append((reader._got_frames, seen["processed"]))
            return check(now, timeout)

        proc.process_columns, proc.check_silence = process_columns, check_silence
        msgs, _ = strain_frames(300)
        chunks = [msgs[k : k + 45] for k in range(0, len(msgs), 45)]
        reader._worker.start()  # the worker alone: the test is its receive thread
        for c in chunks:
            assert probe.waiting.wait(5), "the worker never waited for a chunk"
            probe.waiting.clear()
            probe.put(c)
        assert probe.waiting.wait(5)  # idle again: everything put was taken
        reader._stop.set()
        reader._worker.join(5)
        reader.check()
        assert not reader._worker.is_alive()
        assert early == []
        assert seen["processed"] == len(msgs) and seen["checks"] >= len(chunks)
    finally:
        rx.shutdown()
