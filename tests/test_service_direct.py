"""The DAQ worker's own send of a batch down the estimator process's pipe
(``LoggerService._on_batch_end``, ``ProcessBackend.try_send_many``): it never blocks on a full
pipe and never writes half a message; when it cannot send, the batch goes through the queue and
the forwarding thread without reordering anything, so the rows, and each wheel's revolutions in
order, are those of the stage in a thread; and a live service stores the same rows either way."""

from __future__ import annotations

import os
import sqlite3
import threading
import time

import can
import numpy as np

from itire.config import config_from_dict
from itire.records import SampleBlock
from itire.service import LoggerService, ServiceOptions
from itire.service.core import _STOP
from itire.service.estimation import (
    _PAGE,
    InlineBackend,
    ProcessBackend,
    _decode_command,
    _enlarge_pipe,
    parse_estimator_settings,
)
from itire.simulator.generate import simulate
from itire.simulator.scenario import scenario_from_dict

WAIT_S = 120.0  # generous deadlines for events (never a sleep to wait for something)
SCENARIO = {
    "name": "direct",
    "sample_rate_hz": 1000.0,
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
    "segments": [{"revolutions": 6, "fz_n": 600.0, "speed_kmh": 20.0, "slip_ratio": 0.02}],
}


def _config(wheels: int, workers: int, channel: str = "itire-test-direct", **extra):
    return config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": channel},
            "wheels": [{"name": f"w{i + 1}", "node": i} for i in range(wheels)],
            "estimator": {"workers": workers},
            **extra,
        },
        source="direct.yaml",
    )


def _batches(wheels: int) -> list[list[SampleBlock]]:
    """Each DAQ batch: every wheel's 25 ms block of the same interval (own seeds)."""
    per = []
    for w in range(wheels):
        rec = simulate(scenario_from_dict(SCENARIO, "direct"), seed=20 + w).record
        n, sat = len(rec.time_s), np.zeros(rec.strain_ue.shape, bool)
        per.append([SampleBlock(f"w{w + 1}", tuple(rec.channels), a, rec.time_s[a:a + 25],
                                rec.strain_ue[a:a + 25], sat[a:a + 25], rec.angle_rad[a:a + 25])
                    for a in range(0, n, 25)])  # fmt: skip
    return [[p[k] for p in per if k < len(p)] for k in range(max(len(p) for p in per))]


class _Collect:
    def __init__(self) -> None:
        self.rows: list[dict] = []
        self.results: dict[str, list[int]] = {}
        self.done = threading.Event()

    def __call__(self, kind: str, obj) -> None:
        if kind == "result":
            self.rows += [e.as_row() for e in obj.rows()]
            self.results.setdefault(obj.wheel, []).append(obj.revolution)
        elif kind == "done":
            self.done.set()

    def sorted_rows(self) -> str:
        return repr(sorted(self.rows, key=lambda r: (r["wheel"], r["revolution"], r["channel"])))


def test_try_send_many_never_blocks_on_a_full_pipe_and_sends_again_once_read():
    cfg = _config(1, 1)
    backend = ProcessBackend(cfg, parse_estimator_settings(cfg.estimator, cfg.source), lambda *a: None)
    # not started: nobody reads the pipe, so it fills up. Non-blocking, so a write that did not
    # fit fails (or is cut short) here instead of hanging the test
    fd = backend._down[0].fileno()
    size = _enlarge_pipe(fd, 64 * 1024)
    backend._slots = [size // _PAGE]
    os.set_blocking(fd, False)
    block = _batches(1)[0][0]
    reader = backend._child_ends[0]  # the child's end: every message whole, in order
    try:
        for _round in range(3):  # the room comes back as the child reads
            sent, deadline = 0, time.monotonic() + WAIT_S
            while backend.try_send_many([("block", block)]):
                sent += 1
                assert time.monotonic() < deadline
            assert sent > 0
            assert not backend.try_send_many([("block", block)])  # still full: nothing half-written
            # it refused while the kernel still had room for such a message (~2.3 kB: one page
            # each, the kernel merges no two of them into a page; counted in bytes, 28 would "fit"
            # the 16 pages of 64 kB and the 17th write would block)
            raw = b"\0" * 2400
            assert os.write(fd, raw) == len(raw)
            for _ in range(sent):
                kind, got = _decode_command(*reader.recv())
                assert kind == "block" and np.array_equal(got.strain_ue, block.strain_ue)
            assert os.read(reader.fileno(), 2 * len(raw)) == raw
            assert not reader.poll(0)
        assert backend.messages_direct == backend.messages_down == 3 * sent
    finally:
        os.set_blocking(fd, True)
        for c in backend._child_ends:
            c.close()
        backend.close()


def test_batches_sent_direct_or_through_the_queue_keep_every_wheel_in_order(tmp_path):
    wheels = 3
    batches = _batches(wheels)
    ref = _Collect()
    inline = InlineBackend(_config(wheels, 0), parse_estimator_settings({}), ref)
    for batch in batches:
        inline.send_many([("block", b) for b in batch])
    inline.send_many([("flush", None)])

    cfg = _config(wheels, 1)
    got = _Collect()
    backend = ProcessBackend(cfg, parse_estimator_settings(cfg.estimator, cfg.source), got)
    calls = {"direct": 0, "refused": 0, "forwarded": 0}
    hold = threading.Event()
    hold.set()
    try_send = backend.try_send_many

    def try_send_many(commands) -> bool:  # every third batch finds the pipe full
        if (calls["direct"] + calls["refused"]) % 3 == 2:
            calls["refused"] += 1
            hold.clear()  # and the forwarding thread is slow with it: the next batches queue behind
            return False
        calls["direct"] += 1
        return try_send(commands)

    backend.try_send_many = try_send_many
    send_many = backend.send_many

    def forwarded(commands) -> None:  # the forwarding thread's sends (the queue's path)
        calls["forwarded"] += 1
        assert hold.wait(WAIT_S)
        send_many(commands)

    backend.send_many = forwarded
    svc = LoggerService(cfg, database=str(tmp_path / "d.db"), bus_factory=lambda: None,
                        options=ServiceOptions(status_path=tmp_path / "s.json"))  # fmt: skip
    backend.start()
    svc.backend, svc._direct = backend, True
    worker = threading.Thread(target=svc._work, name="itire-estimation", daemon=True)
    worker.start()
    try:
        deadline, held = time.monotonic() + WAIT_S, 0
        for k, batch in enumerate(batches):  # this thread is the DAQ worker
            # mostly faster than the forwarding thread (batches queue behind a refused one), at
            # times after the queue has drained (the direct path again): polled, bounded
            while k % 4 == 0 and svc._queued and time.monotonic() < deadline:
                time.sleep(0.001)
            for b in batch:
                svc._on_block(b)
            svc._on_batch_end()
            held = 0 if hold.is_set() else held + 1
            if held >= 2:
                hold.set()
        hold.set()
        svc._queue.put(_STOP)
        worker.join(WAIT_S)
        assert got.done.wait(WAIT_S), "the backend did not answer the flush"
        assert backend.join(WAIT_S)
    finally:
        hold.set()
        backend.close()
    assert svc._worker_exc is None and svc.blocks_dropped == 0 and svc._queued == 0
    # every path taken: sent direct, refused (the pipe full), queued behind a refused batch
    behind = len(batches) - calls["direct"] - calls["refused"]
    assert calls["direct"] > 5 and calls["refused"] > 2 and behind > 5, (calls, behind)
    assert backend.messages_direct == calls["direct"]
    assert sum(len(v) for v in ref.results.values()) >= 3 * wheels
    for w, revs in got.results.items():
        assert revs == sorted(revs), f"{w}: revolutions out of order"
    assert got.results == ref.results
    assert got.sorted_rows() == ref.sorted_rows()


def test_a_dropped_block_marks_only_the_wheel_s_next_block_sent_direct(tmp_path):
    """The queue full while the forwarding thread is behind: a block is dropped; the wheel's next
    block sent direct carries ``gap_before`` (the segmenter joins nothing across the hole), the
    one after it not."""
    cfg = _config(2, 1)
    backend = ProcessBackend(cfg, parse_estimator_settings(cfg.estimator, cfg.source), lambda *a: None)
    sent: list[list[tuple[str, object]]] = []
    refuse = [True]

    def try_send_many(commands) -> bool:
        if refuse[0]:
            return False
        sent.append(commands)
        return True

    backend.try_send_many = try_send_many
    opts = ServiceOptions(status_path=tmp_path / "s.json", estimation_queue=1)
    svc = LoggerService(cfg, database=str(tmp_path / "d.db"), bus_factory=lambda: None, options=opts)
    svc.backend, svc._direct = backend, True
    try:
        b1, b2 = _batches(2)[0]
        svc._on_block(b1)
        svc._on_block(b2)
        svc._on_batch_end()  # refused: b1 queued, b2 dropped (the queue holds 1)
        assert svc.blocks_dropped == 1 and svc._gap_pending == {"w2"} and svc._queued == 1
        svc._queue.get_nowait()  # the forwarding thread sent it
        svc._queued -= 1
        refuse[0] = False
        for _ in range(2):
            svc._on_block(b1)
            svc._on_block(b2)
            svc._on_block(b2)
            svc._on_batch_end()
        gaps = [[(o.wheel, o.gap_before) for k, o in cmds if k == "block"] for cmds in sent]
        assert gaps == [
            [("w1", False), ("w2", True), ("w2", False)],
            [("w1", False), ("w2", False)] + [("w2", False)],
        ]
        assert not svc._gap_pending
    finally:
        for c in backend._child_ends:
            c.close()
        backend.close()


def _live_rows(tmp_path, direct: bool) -> tuple[list[tuple], int, int]:
    from itire.service.sim import NodePlan, SimulatedNodes

    channel = f"itire-test-direct-live-{direct}"
    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": channel},
            "wheels": [{"name": "w1", "node": 0}, {"name": "w2", "node": 1}],
            "storage": {"database": str(tmp_path / f"{direct}.db")},
            "estimator": {"workers": 1},
        },
        source="direct.yaml",
        base_dir=tmp_path,
    )
    kwargs = cfg.bus.bus_kwargs()
    scen = scenario_from_dict(SCENARIO, "direct")
    sim = SimulatedNodes(can.Bus(**kwargs), [NodePlan("w1", scen, 0), NodePlan("w2", scen, 1)], speed=1.0)
    opts = ServiceOptions(status_path=tmp_path / f"{direct}.json", tick_s=0.02, direct_send=direct)
    svc = LoggerService(cfg, bus_factory=lambda: can.Bus(**kwargs), options=opts)
    svc.start()
    deadline = time.monotonic() + WAIT_S

    def until() -> bool:
        sim.check()
        return sim.done.is_set() or time.monotonic() > deadline

    sim.start()
    try:
        code = svc.run(until=until)
    finally:
        sim.stop()
        sim.bus.shutdown()
    assert code == 0 and time.monotonic() < deadline
    with sqlite3.connect(tmp_path / f"{direct}.db") as con:
        rows = con.execute(
            "SELECT wheel, channel, revolution, fz_n, fx_n, fy_n, flags FROM revolutions "
            "ORDER BY wheel, revolution, channel"
        ).fetchall()
    return rows, svc.backend.messages_direct, svc.backend.messages_down


def test_a_live_service_stores_the_same_rows_sent_direct_as_through_the_forwarding_thread(tmp_path):
    direct, n_direct, n_down = _live_rows(tmp_path, True)
    queued, q_direct, q_down = _live_rows(tmp_path, False)
    assert len(direct) >= 2 * 5 * 4  # two wheels, >= 4 whole revolutions of 5 rows each
    assert direct == queued
    print(f"direct {n_direct} of {n_down} messages; forwarding thread {q_direct} of {q_down}")
    assert q_direct == 0 and n_direct > 0.8 * n_down  # the batches went direct (the flush does not)
