"""Latency of the live path: a revolution's rows are committed when it is estimated, not after the
writer's flush interval (``StorageWriter.wake``, called by the service after each revolution)."""

from __future__ import annotations

import threading
import time

import can

from itire.config import config_from_dict
from itire.records import Estimate
from itire.service import LoggerService, ServiceOptions
from itire.storage.api import start_session
from itire.storage.db import open_database
from itire.storage.writer import StorageWriter

WAIT = 30.0  # generous timeouts for events (never a sleep)

SCENARIO = {
    "name": "latency",
    "sample_rate_hz": 1000.0,
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
    "segments": [{"revolutions": 12, "fz_n": 600.0, "speed_kmh": 20.0, "slip_ratio": 0.0}],
}


def _est(i: int) -> Estimate:
    return Estimate(i, "fused", i * 0.1, i * 0.1 + 0.1, 600.0, 0.0, 5.0, "frtm-fit", wheel="w1")


def test_wake_commits_buffered_rows_without_waiting_for_the_flush_interval(tmp_path):
    engine = open_database(str(tmp_path / "w.db"))
    sid = start_session(engine, source="test")
    committed = threading.Event()
    # a flush interval far longer than the wait below: only wake() can get the rows written in time
    w = StorageWriter(engine, sid, batch_size=1000, flush_interval_s=600.0,
                      on_commit=lambda seq, n: committed.set())  # fmt: skip
    w.start()
    try:
        w.submit_many(_est(i) for i in range(3))
        w.wake()
        assert committed.wait(WAIT)
        assert w.status().committed_revolutions == 3
        w.wake()  # nothing buffered: no empty batch, no error
        assert w.flush(timeout=WAIT)
        assert w.status().committed_batches == 1
    finally:
        assert w.stop(WAIT)
        engine.dispose()


def test_service_commits_each_revolution_while_running(tmp_path):
    from itire.service.sim import NodePlan, SimulatedNodes
    from itire.simulator.scenario import scenario_from_dict

    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": "itire-test-latency"},
            "wheels": [{"name": "w1", "node": 0}],
            # the longest flush interval allowed: without the wake-up no row is committed before the stop
            "storage": {"database": str(tmp_path / "t.db"), "flush_interval_s": 60.0},
            "estimator": {"workers": 0},
        },
        source="latency.yaml",
        base_dir=tmp_path,
    )
    kwargs = cfg.bus.bus_kwargs()
    plan = NodePlan("w1", scenario_from_dict(SCENARIO, "lat"), 0)
    sim = SimulatedNodes(can.Bus(**kwargs), [plan], speed=4.0)
    opts = ServiceOptions(status_path=tmp_path / "status.json", tick_s=0.02)
    svc = LoggerService(cfg, bus_factory=lambda: can.Bus(**kwargs), options=opts)
    svc.start()
    while_running = threading.Event()

    def on_commit(seq: int, n: int) -> None:
        if not svc._stopping and svc.writer.status().committed_revolutions > 0:
            while_running.set()

    svc.writer.on_commit = on_commit
    sim.start()
    deadline = time.monotonic() + WAIT

    def until() -> bool:
        sim.check()
        return (sim.done.is_set() and while_running.is_set()) or time.monotonic() > deadline

    try:
        code = svc.run(until=until)
    finally:
        sim.stop()
        sim.bus.shutdown()
    assert code == 0
    assert svc.results > 0
    assert while_running.is_set(), "no revolution was committed while the service ran"
