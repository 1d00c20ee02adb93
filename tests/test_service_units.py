"""Unit tests of the service's parts: sd_notify, watchdog interval, fusion, Kalman step, settings,
status file, and the in-process pipeline on a ``virtual`` bus (loads vs truth, alerts, queue drops)."""

from __future__ import annotations

import math
import os
import socket
import tempfile
import threading
import time
from dataclasses import replace

import can
import pytest

from itire.config import config_from_dict
from itire.errors import ConfigError
from itire.records import FLAG_SMOOTHED, Estimate, SampleBlock
from itire.service import LoggerService, ServiceOptions, parse_storage_settings
from itire.service.estimation import parse_estimator_settings
from itire.service.notify import Notifier, watchdog_interval
from itire.service.status import read_status, write_status


# --------------------------------------------------------------------------- sd_notify
@pytest.fixture
def dgram():
    d = tempfile.mkdtemp(prefix="itu", dir="/tmp")
    path = os.path.join(d, "n")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(5.0)
    yield path, s
    s.close()
    os.unlink(path)
    os.rmdir(d)


def test_notifier_sends_ready_watchdog_status_stopping(dgram):
    path, s = dgram
    n = Notifier(environ={"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready("up") and n.watchdog() and n.status("fine") and n.stopping()
    got = [s.recv(1024).decode() for _ in range(4)]
    assert got == ["READY=1\nSTATUS=up", "WATCHDOG=1", "STATUS=fine", "STOPPING=1"]
    n.close()


def test_notifier_abstract_namespace():
    name = f"itire-test-{os.getpid()}-{time.monotonic_ns()}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind("\0" + name)
    s.settimeout(5.0)
    try:
        assert Notifier(environ={"NOTIFY_SOCKET": "@" + name}).watchdog()
        assert s.recv(64) == b"WATCHDOG=1"
    finally:
        s.close()


def test_notifier_without_socket_is_a_noop_and_a_full_receiver_never_blocks(dgram):
    assert not Notifier(environ={}).ready()
    path, _s = dgram  # nobody reads: the queue fills after net.unix.max_dgram_qlen datagrams
    n = Notifier(environ={"NOTIFY_SOCKET": path})
    results = [n.watchdog() for _ in range(2000)]  # would hang if sendto blocked
    assert results[0] and not all(results) and n.errors > 0


def test_watchdog_interval():
    assert watchdog_interval({}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "3000000"}) == 1.5
    assert watchdog_interval({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": str(os.getpid())}) == 1.5
    assert watchdog_interval({"WATCHDOG_USEC": "3000000", "WATCHDOG_PID": "1"}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "junk"}) is None
    assert watchdog_interval({"WATCHDOG_USEC": "0"}) is None


def _est(ch: str, fz: float, fx: float = 10.0, flags: int = 0) -> Estimate:
    return Estimate(3, ch, 1.0, 1.5, fz, fx, 4.0, "frtm-fit", 0.15, 0.07, 2.0, flags, "w1", 1.25)


# --------------------------------------------------------------------------- settings and status
@pytest.mark.parametrize(
    ("raw", "where"),
    [
        ({"method": "magic"}, "estimator.method"),
        ({"channels": []}, "estimator.channels"),
        ({"smoothing": {"q_fz_n": -1}}, "estimator.smoothing.q_fz_n"),
        ({"fusion": {"kk": 1}}, "estimator.fusion.kk"),
        ({"fusion": {"exclude_poor_fit": 1}}, "estimator.fusion.exclude_poor_fit"),
        ({"fusion": {"k": True}}, "estimator.fusion.k"),
        ({"colour": 1}, "estimator.colour"),
    ],
)
def test_estimator_settings_errors_name_the_key(raw, where):
    with pytest.raises(ConfigError, match=where.replace(".", r"\.")):
        parse_estimator_settings(raw, "x.yaml")


def test_storage_settings():
    s = parse_storage_settings({"database": "logs/a.db", "batch_size": 10}, "x.yaml", base_dir=None)
    assert s.database == "logs/a.db" and s.batch_size == 10
    with pytest.raises(ConfigError, match=r"storage\.flush_interval_s"):
        parse_storage_settings({"flush_interval_s": 0}, "x.yaml")


def test_status_file_is_replaced_atomically(tmp_path):
    p = tmp_path / "status.json"
    write_status(p, {"a": 1.0, "b": math.nan})
    assert read_status(p) == {"a": 1.0, "b": None}
    write_status(p, {"a": 2})
    assert read_status(p) == {"a": 2}
    assert [f.name for f in tmp_path.iterdir()] == ["status.json"]  # no temp file left
    assert read_status(tmp_path / "none.json") is None


# --------------------------------------------------------------------------- the pipeline in process
SCENARIO = {
    "name": "unit",
    "sample_rate_hz": 1000.0,
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
    "segments": [
        {"revolutions": 6, "fz_n": 500.0, "speed_kmh": 20.0, "slip_ratio": 0.0},
        {"revolutions": 6, "fz_n": 900.0, "speed_kmh": 20.0, "slip_ratio": 0.02},
        {"revolutions": 6, "fz_n": 500.0, "speed_kmh": 20.0, "slip_ratio": 0.0},
    ],
}


def _config(tmp_path, channel: str, wheels: int = 1, **extra):
    data = {
        "bus": {"interface": "virtual", "channel": channel},
        "wheels": [{"name": f"w{i + 1}", "node": i} for i in range(wheels)],
        "storage": {"database": str(tmp_path / "t.db"), "flush_interval_s": 0.05},
        "alerts": {
            "overload": {"raise": 800.0, "clear": 700.0, "min_revolutions": 2, "clear_revolutions": 2}
        },
        **extra,
    }
    return config_from_dict(data, source="unit.yaml", base_dir=tmp_path)


def _run_sim(tmp_path, config, plans, speed=8.0, **opts):
    from itire.service.sim import SimulatedNodes

    kwargs = config.bus.bus_kwargs()
    sim = SimulatedNodes(can.Bus(**kwargs), plans, speed=speed)
    svc = LoggerService(
        config,
        bus_factory=lambda: can.Bus(**kwargs),
        options=ServiceOptions(status_path=tmp_path / "status.json", **opts),
    )
    svc.start()
    sim.start()

    def until() -> bool:  # stop once the drive was sent (the stop flushes everything received)
        sim.check()
        return sim.done.is_set()

    try:
        code = svc.run(until=until)
    finally:
        sim.stop()
        sim.bus.shutdown()
    return svc, sim, code


def test_pipeline_two_wheels_loads_match_truth_and_overload_alert_raised_and_cleared(tmp_path):
    from sqlalchemy import create_engine, text

    from itire.service.sim import NodePlan
    from itire.simulator.scenario import scenario_from_dict

    sc = scenario_from_dict(SCENARIO, "unit")
    light = scenario_from_dict(
        {**SCENARIO, "segments": [{**s, "fz_n": 450.0} for s in SCENARIO["segments"]]}, "l"
    )
    config = _config(tmp_path, "unit-two", wheels=2)
    svc, sim, code = _run_sim(tmp_path, config, [NodePlan("w1", sc, 0, 1), NodePlan("w2", light, 1, 2)])
    assert code == 0
    eng = create_engine(f"sqlite:///{tmp_path / 't.db'}")
    with eng.connect() as c:
        sql = (
            "SELECT wheel, revolution, fz_n, fx_n, fz_smooth_n, flags FROM revolutions "
            "WHERE channel IN ('fused', 'smoothed') ORDER BY wheel, revolution, channel"
        )
        rows = c.execute(text(sql)).all()
        alerts = c.execute(text("SELECT rule, wheel, state, count FROM alerts WHERE session_id = 1")).all()
        sess = c.execute(text("SELECT status FROM sessions")).scalar_one()
    eng.dispose()
    assert sess == "closed"
    for wheel, res in sim.results.items():
        truth = {t.revolution: t for t in res.truth}
        fused = [r for r in rows if r.wheel == wheel and not r.flags & FLAG_SMOOTHED]
        smooth = [r for r in rows if r.wheel == wheel and r.flags & FLAG_SMOOTHED]
        assert [r.revolution for r in fused] == sorted(truth)
        assert len(smooth) == len(fused) and all(r.fz_smooth_n is not None for r in smooth)
        for r in fused:
            t = truth[r.revolution]
            assert abs(r.fz_n - t.fz_n) < 0.02 * t.fz_n
            assert abs(r.fx_n - t.fx_n) < 15.0
    assert [(a.rule, a.wheel, a.state) for a in alerts] == [("overload", "w1", "cleared")]
    assert alerts[0].count >= 4
    assert svc.alerts_raised == 1 and svc.alerts_cleared == 1
    doc = read_status(tmp_path / "status.json")
    assert doc["state"] == "stopped" and doc["wheels"]["w2"]["revolutions"] == 18


def test_a_dropped_block_marks_the_next_one_as_after_a_gap(tmp_path):
    import numpy as np

    config = _config(tmp_path, "unit-drop")
    svc = LoggerService(config, bus_factory=lambda: None, options=ServiceOptions(estimation_queue=1))
    ch = config.wheels[0].channels
    blk = SampleBlock("w1", ch, 0, np.arange(3.0), np.zeros((3, len(ch))), np.zeros((3, len(ch)), bool))
    svc._on_block(blk)  # fills the queue
    svc._on_block(replace(blk, counter0=3))  # dropped
    assert svc.blocks_dropped == 1
    first = svc._queue.get_nowait()
    assert not first.gap_before
    svc._on_block(replace(blk, counter0=6))
    after = svc._queue.get_nowait()
    assert after.counter0 == 6 and after.gap_before  # the segmenter will not join across the hole


@pytest.fixture
def restore_signal_handlers():
    import signal

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    yield
    for sig, h in saved.items():
        signal.signal(sig, h)


def test_the_signal_handler_takes_no_lock_the_main_thread_may_hold(tmp_path, restore_signal_handlers):
    """The handler runs in the main thread between bytecodes, possibly inside ``Event.wait`` while
    the thread holds the stop event's internal lock. Here another thread holds that lock and the
    handler is called in a third one: a handler that calls ``Event.set`` (or logs) blocks on it."""
    import signal

    svc = LoggerService(_config(tmp_path, "unit-sig"), bus_factory=lambda: None)
    svc.install_signal_handlers()
    handler = signal.getsignal(signal.SIGTERM)
    lock = svc.stop_event._cond  # what Event.wait holds around its waiting
    with lock:
        t = threading.Thread(target=handler, args=(signal.SIGTERM, None), daemon=True)
        t.start()
        t.join(2.0)
        returned = not t.is_alive()
    t.join(5.0)
    assert returned, "the signal handler blocked on the stop event's lock"
    assert svc.signals == [signal.SIGTERM] and not svc.stop_event.is_set()
    assert svc._signalled() and svc.stop_event.is_set()  # the main loop logs it and stops


def test_a_real_sigterm_stops_the_main_loop_within_a_tick(tmp_path, restore_signal_handlers, caplog):
    import logging
    import signal

    svc = LoggerService(_config(tmp_path, "unit-sig2"), bus_factory=lambda: None,
                        options=ServiceOptions(status_path=tmp_path / "s.json", tick_s=0.05))  # fmt: skip
    svc.install_signal_handlers()
    svc.stop = lambda: 0  # nothing was started: only the loop's reaction is under test
    threading.Timer(0.2, os.kill, (os.getpid(), signal.SIGTERM)).start()
    t0 = time.monotonic()
    with caplog.at_level(logging.INFO, logger="itire.service"):
        assert svc.run(until=lambda: time.monotonic() - t0 > 20.0) == 0
    assert time.monotonic() - t0 < 10.0 and svc.stop_event.is_set()
    assert any("event=signal signal=SIGTERM" in r.getMessage() for r in caplog.records)


def test_service_rejects_more_than_four_wheels(tmp_path):
    with pytest.raises(ConfigError, match="1 to 4 wheels"):
        LoggerService(_config(tmp_path, "x", wheels=5), bus_factory=lambda: None)


def test_in_process_watchdog_pings_while_healthy(tmp_path, dgram, monkeypatch):
    from itire.service.sim import NodePlan
    from itire.simulator.scenario import scenario_from_dict

    path, s = dgram
    got: list[str] = []

    def read() -> None:
        while True:
            try:
                got.append(s.recv(1024).decode())
            except TimeoutError:  # a slow start (spawning the estimator under load) is no end
                if "END" in got:
                    return
            except OSError:
                return

    t = threading.Thread(target=read, daemon=True)
    t.start()
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.setenv("WATCHDOG_USEC", "100000")
    sc = scenario_from_dict({**SCENARIO, "segments": SCENARIO["segments"][:1]}, "u")
    svc, _, code = _run_sim(tmp_path, _config(tmp_path, "unit-wd"), [NodePlan("w1", sc, 0)], speed=1.0)
    assert code == 0
    assert svc.watchdog_pings >= 3  # 1.5 s of drive, a ping every 0.05 s
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as w:
        w.sendto(b"END", path)
    deadline = time.monotonic() + 10
    while "END" not in got and time.monotonic() < deadline:
        t.join(0.05)
    assert (
        got[0].startswith("READY=1") and "WATCHDOG=1" in got and any(m.startswith("STOPPING=1") for m in got)
    )
    assert got.index("WATCHDOG=1") > 0


def test_silent_node_is_not_cleared_by_a_revolution_older_than_the_silence(tmp_path):
    """The DAQ flushes a silent node's last samples after reporting it: that revolution is old news."""
    from itire.health import AlertEngine
    from itire.records import DaqEvent
    from itire.service import alert_config_for

    eng = AlertEngine(alert_config_for(_config(tmp_path, "x")))
    raised = eng.process_event(DaqEvent(10.0, "silent", "w1", 1, "no frame for 1.0 s"))
    assert [(a.rule, a.state) for a in raised] == [("silent_node", "open")]  # the DAQ's name is understood
    old = replace(_est("r1.circ", 500.0), t_peak_s=9.5, t_start_s=9.3, t_end_s=9.7)
    assert not [a for a in eng.process_revolution([old]) if a.rule == "silent_node"]
    new = replace(old, revolution=4, t_peak_s=11.0, t_start_s=10.8, t_end_s=11.2)
    assert [(a.rule, a.state) for a in eng.process_revolution([new]) if a.rule == "silent_node"] == [
        ("silent_node", "cleared")
    ]
