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
import time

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


def test_receive_pace_is_the_batch_interval_only_where_the_bus_holds_a_batch():
    from itire.daq.reader import PACE_BYTES_PER_FRAME, PACE_MAX_FRAMES_PER_S, receive_pace

    need = int(0.025 * PACE_MAX_FRAMES_PER_S * PACE_BYTES_PER_FRAME)
    assert receive_pace(0.025, None, has_socket=False) == 0.025  # the bus's own queue (virtual, pcan, ...)
    assert receive_pace(0.025, need, has_socket=True) == 0.025
    assert receive_pace(0.025, need - 1, has_socket=True) == 0.005  # a small kernel buffer: 5 ms turns
    assert receive_pace(0.025, 212_992, has_socket=True) == 0.005  # the kernel's default buffer
    assert receive_pace(0.025, None, has_socket=True) == 0.005  # a socket whose buffer is unknown
    assert receive_pace(0.01, 0, has_socket=True) == 0.0025  # at most a quarter of the interval
    assert receive_pace(0.0, None, has_socket=False) == 0.0


def test_a_paced_worker_processes_the_receive_threads_chunk_at_once():
    """With the receive thread pacing the batches (its turn the batch interval), the worker wakes on
    its chunk: a chunk put is processed long before the worker's own batch interval (5 s here) would
    have come round; on a reader given a short receive turn, the worker waits for its interval."""
    for pace, prompt in ((5.0, True), (0.005, False)):
        rx = can.Bus(interface="virtual", channel=channel())
        try:
            reader = Reader(rx, make_config(batch_interval_s=5.0), recv_timeout=0.01)
            reader.pace_s = pace
            reader._apply_filters(rx)  # what start() does: the pace in use for this bus
            assert reader._pace == pace
            probe = ProbeQueue()
            reader.frames = probe
            done = threading.Event()
            process = reader.processor.process_columns

            def process_columns(*a, _process=process, _done=done, **k):
                out = _process(*a, **k)
                _done.set()
                return out

            reader.processor.process_columns = process_columns
            reader._worker.start()
            msgs, _ = strain_frames(30)
            if prompt:
                assert probe.waiting.wait(5), "the paced worker never waited for a chunk"
            probe.put(msgs)
            assert done.wait(2.0) is prompt
            reader._stop.set()
            reader._worker.join(10)
            assert not reader._worker.is_alive()
            reader.check()
        finally:
            rx.shutdown()


def test_a_reader_on_a_bus_without_a_socket_takes_a_turn_per_batch():
    rx = can.Bus(interface="virtual", channel=channel())
    try:
        with Reader(rx, make_config(batch_interval_s=0.025), recv_timeout=0.01) as reader:
            assert reader._pace == 0.025
    finally:
        rx.shutdown()


def test_the_chunks_of_one_receive_turn_are_handed_over_together():
    """A turn that drains more than a chunk's frames from the bus hands its chunks to the worker
    once the bus is drained (one batch for the worker), not each as it fills."""
    from can.interfaces.virtual import VirtualBus

    log: list[str] = []

    class LoggedBus(VirtualBus):  # python-can's virtual bus, its recv calls logged
        def recv(self, timeout=None):
            msg = super().recv(timeout)
            log.append("frame" if msg is not None else "none")
            return msg

    class LoggedQueue(ProbeQueue):
        def put(self, chunk) -> None:
            log.append(f"put {len(chunk)}")
            super().put(chunk)

    ch = channel()
    tx = can.Bus(interface="virtual", channel=ch)
    rx = LoggedBus(channel=ch)
    try:
        reader = Reader(rx, make_config(batch_interval_s=0.5), recv_timeout=0.01)
        reader.chunk_frames = 10
        reader.frames = LoggedQueue()
        msgs, _ = strain_frames(12)  # 36 frames: four chunks of one turn
        for m in msgs:
            tx.send(m)
        with reader:
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and reader._got_frames < len(msgs):
                time.sleep(0.01)
        assert reader._got_frames == len(msgs)
        first_put = next(i for i, e in enumerate(log) if e.startswith("put"))
        assert log[:first_put].count("frame") == len(msgs), log
        assert [e for e in log if e.startswith("put")] == ["put 10", "put 10", "put 10", "put 6"]
    finally:
        tx.shutdown()
        rx.shutdown()


def test_a_receive_turn_stays_well_inside_the_silence_timeout():
    """Frames waiting in the bus are not seen by the silence check: a batch interval longer than a
    quarter of ``silence_timeout_s`` gets shorter receive turns (and the worker its own timer)."""
    rx = can.Bus(interface="virtual", channel=channel())
    try:
        reader = Reader(rx, make_config(batch_interval_s=2.0, silence_timeout_s=1.0), recv_timeout=0.01)
        reader._apply_filters(rx)
        assert reader._pace == 0.25 < reader.settings.batch_interval_s
    finally:
        rx.shutdown()


class StallingBus(can.BusABC):
    """A virtual bus whose receive thread can be stalled: after :meth:`stall`, the next ``recv``
    blocks ``seconds`` (or until :meth:`release`) while the sender's frames pile up in the bus,
    as when the receive thread is starved of CPU (user-mode Linux's one CPU under load)."""

    def __init__(self, channel, **kw):
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.stall_s = 0.0
        self.stalled = threading.Event()  # the receive thread is inside a stall
        self._release = threading.Event()
        super().__init__(channel=channel, **kw)

    def stall(self, seconds: float) -> None:
        self._release.clear()
        self.stalled.clear()
        self.stall_s = seconds

    def release(self) -> None:
        self._release.set()

    def _recv_internal(self, timeout):
        if self.stall_s:
            seconds, self.stall_s = self.stall_s, 0.0
            self.stalled.set()
            self._release.wait(seconds)  # the injected stall itself, not a wait for a result
        msg = self.inner.recv(timeout)
        return msg, False

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def shutdown(self):
        self.inner.shutdown()
        super().shutdown()


def _until(cond, seconds: float = 10.0) -> bool:
    deadline = time.monotonic() + seconds
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)  # polling a condition, with a deadline
    return True


class Stalled:
    """A reader on a :class:`StallingBus` with ``silence_timeout_s = timeout``, a sender, the
    events and blocks it emits, and two runs of 300 samples of one node (``a`` then ``b``)."""

    def __init__(self, timeout: float, frames=None) -> None:
        self.timeout = timeout
        ch = channel()
        self.tx = can.Bus(interface="virtual", channel=ch)
        self.rx = StallingBus(ch)
        self.events: list = []
        self.blocks: list = []
        self.reader = Reader(self.rx, make_config(silence_timeout_s=timeout), on_block=self.blocks.append,
                             on_event=self.events.append, recv_timeout=0.01)  # fmt: skip
        self.a, _ = strain_frames(300)
        self.b, _ = strain_frames(300, counter0=300, seed=3, t0=1000.3)
        if frames is not None:  # the chunk queue between the reader's threads, before they start
            self.reader.frames = frames

    def send(self, msgs) -> None:
        for m in msgs:
            self.tx.send(m)

    def silent(self) -> list:
        return [e for e in self.events if e.kind == "silent"]

    def finish(self) -> dict:
        self.rx.release()
        self.reader.stop()
        self.reader.check()
        return self.reader.counters()

    def __enter__(self) -> Stalled:
        self.reader.start()
        return self

    def __exit__(self, *exc) -> None:
        self.rx.release()
        if self.reader.running:
            self.reader.stop()
        self.tx.shutdown()
        self.rx.shutdown()


def _all_samples_whole(c: dict) -> bool:
    return c["w1.samples"] == 600 and c.get("w1.incomplete_samples", 0) == 0 and c.get("w1.gaps", 0) == 0


def test_a_stalled_receive_thread_does_not_make_a_node_look_silent():
    """The receive thread stalls 1.5x ``silence_timeout_s`` while the node goes on sending: the
    frames wait in the bus, nothing is judged silent and no sample is lost (before: a ``silent``
    event, the node's pending samples flushed as incomplete, and a gap when the rest arrived).
    A node that really stops is still reported while the receive thread is stalled, within twice
    the timeout."""
    with Stalled(0.3) as t:
        t.send(t.a)
        assert _until(lambda: t.reader._got_frames == len(t.a)), "the first frames never reached the worker"
        t.rx.stall(1.5 * t.timeout)
        assert t.rx.stalled.wait(5)
        t.send(t.b)  # sent while the receive thread is stalled: they wait in the bus
        assert _until(lambda: t.reader._got_frames == len(t.a) + len(t.b)), (
            "the rest never reached the worker"
        )
        assert t.silent() == []
        # now the node stops and the receive thread stalls for good: the silence is still reported
        t.rx.stall(10.0)
        assert t.rx.stalled.wait(5)
        t0 = time.monotonic()
        assert _until(lambda: bool(t.silent()), 5.0), "a silent node not reported"
        assert time.monotonic() - t0 < 2 * t.timeout + 0.5
        c = t.finish()
    assert _all_samples_whole(c)
    assert sum(blk.time_s.shape[0] for blk in t.blocks) == 600


def test_a_process_starved_of_cpu_for_seconds_does_not_make_a_node_look_silent():
    """Both DAQ threads stall for 3.5 timeouts at once (the whole process starved of CPU, as on
    user-mode Linux's one CPU under load, where frames waited 2-10 s in the socket) while the
    node goes on sending: the worker, late itself, judges on what it has seen, so nothing is
    silent and no sample is lost (a stall of the receive thread alone is judged by the clock
    after one timeout: the test above)."""
    probe = ProbeQueue()
    get = probe.get
    worker_stall = {"s": 0.0}
    worker_stalled = threading.Event()
    release = threading.Event()  # set at the end only: the stall ends by its timeout

    def stalling_get(timeout=None):
        if worker_stall["s"]:  # the worker idle, waiting for a chunk: starved there
            seconds, worker_stall["s"] = worker_stall["s"], 0.0
            worker_stalled.set()
            release.wait(seconds)  # the injected stall itself, not a wait for a result
        return get(timeout=timeout)

    probe.get = stalling_get
    with Stalled(0.2, frames=probe) as t:
        t.send(t.a)
        assert _until(lambda: t.reader._got_frames == len(t.a))
        # the worker wakes first, to an empty queue (the receive thread a half timeout later)
        t.rx.stall(4 * t.timeout)
        worker_stall["s"] = 3.5 * t.timeout
        assert t.rx.stalled.wait(5) and worker_stalled.wait(5)
        t.send(t.b)  # sent while both threads are stalled: they wait in the bus
        assert _until(lambda: t.reader._got_frames == len(t.a) + len(t.b)), (
            "the rest never reached the worker"
        )
        c = t.finish()
        release.set()
    assert t.silent() == []
    assert _all_samples_whole(c)
