"""The fault campaign's SocketCAN rows (issue 10): bus-off and the interface going down and up,
with the whole logger (:class:`itire.service.LoggerService`, SQLite) reading vcan0 and the
simulated node in its own process (``itire simulate -i socketcan -c vcan0``: python-can's bus
options). Each test prints its campaign row (``CAMPAIGN | fault | did | lost | recover``) with
what it measured; tests/faults has the table of the rows that run on the host.

UML is one slow CPU: one rosette (r1) at 500 Hz, 10 km/h (0.52 s per revolution).
"""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import yaml

from itire.config import config_from_dict
from itire.service import LoggerService, ServiceOptions

REPO = Path(__file__).resolve().parents[2]
RATE_HZ = 500.0
CAN_ERR_FLAG = 0x20000000
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100


def scenario_file(tmp_path: Path, revolutions: int) -> Path:
    sc = {
        "name": "vcan-faults",
        "sample_rate_hz": RATE_HZ,
        "layout": [{"name": "r1", "mount_angle_deg": 0.0}],
        "measurement": {"ideal": False, "noise_ue_rms": 2.0},
        "segments": [{"revolutions": revolutions, "fz_n": 500.0, "speed_kmh": 10.0, "slip_ratio": 0.02}],
    }
    p = tmp_path / "vcan-faults.yaml"
    p.write_text(yaml.safe_dump(sc))
    return p


def logger(channel: str, tmp_path: Path) -> LoggerService:
    d = {
        "bus": {"interface": "socketcan", "channel": channel},
        "wheels": [{"name": "w1", "node": 0, "sample_rate_hz": RATE_HZ, "rosettes": [{"name": "r1"}]}],
        "storage": {"database": str(tmp_path / "v.db"), "flush_interval_s": 0.1},
        "estimator": {"workers": 0},
        "daq": {"reconnect_initial_s": 0.05, "reconnect_max_s": 0.5, "silence_timeout_s": 1.0},
    }
    cfg = config_from_dict(d, source="vcan-faults.yaml", base_dir=tmp_path)
    kw = cfg.bus.bus_kwargs()
    return LoggerService(cfg, bus_factory=lambda: can.Bus(**kw), options=ServiceOptions(tick_s=0.05))


def start_node(scenario: Path, channel: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "itire", "simulate", "--scenario", str(scenario), "-i", "socketcan",
           "-c", channel, "--no-progress"]  # fmt: skip
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stored(tmp_path: Path):
    with sqlite3.connect(tmp_path / "v.db") as c:
        status = c.execute("SELECT status FROM sessions").fetchone()[0]
        revs = c.execute("SELECT t_start_s, t_end_s FROM revolutions WHERE channel = 'r1.circ' "
                         "ORDER BY t_start_s").fetchall()  # fmt: skip
        events = c.execute("SELECT kind, count, time_s FROM daq_events ORDER BY time_s").fetchall()
    return status, revs, events


def drive(svc: LoggerService, proc: subprocess.Popen, during) -> int:
    """Run the logger until the node process ended; ``during(svc)`` runs in a thread meanwhile."""
    th = threading.Thread(target=during, args=(svc,), daemon=True)
    th.start()
    code = svc.run(until=lambda: proc.poll() is not None and not th.is_alive())
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    return code


def wait_for(pred, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)  # polling observable state against a deadline
    return False


def test_bus_off_error_frames_are_counted_and_acquisition_goes_on(vcan_channel, tmp_path):
    scenario = scenario_file(tmp_path, revolutions=10)  # 5.2 s
    svc = logger(vcan_channel, tmp_path)
    svc.start()
    proc = start_node(scenario, vcan_channel)
    box = {}

    def inject(s):
        assert wait_for(lambda: s.reader is not None and s.reader.counters().get("w1.samples", 0) > 500, 120)
        with can.Bus(interface="socketcan", channel=vcan_channel) as tx:
            # SocketCAN error frames: CAN_ERR_FLAG, class in the ID (bus-off, then restarted)
            box["t"] = time.time()
            tx.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8, data=bytes(8)))
            tx.send(can.Message(arbitration_id=CAN_ERR_RESTARTED, is_error_frame=True, dlc=8, data=bytes(8)))
        box["counters"] = s.reader.counters()

    code = drive(svc, proc, inject)
    status, revs, events = stored(tmp_path)
    kinds = [e[0] for e in events]
    c = svc.reader.counters() if svc.reader is not None else box["counters"]
    print(f"\nbus-off: exit {code}, counters {c}, events {kinds}")
    assert code == 0 and status == "closed"
    assert "bus_off" in kinds and "error_frame" in kinds
    assert "gap" not in kinds and "node_restart" not in kinds
    after = [r for r in revs if r[0] > box["t"]]
    assert after, "no revolution after the bus-off"
    print(
        f"CAMPAIGN | bus-off error frame (SocketCAN vcan0) | bus_off + error_frame events, kept reading; "
        f"exit {code} | nothing ({len(revs)} revolutions, no gap) | {after[0][1] - box['t']:.2f} s"
    )


def test_interface_down_and_up(vcan_channel, tmp_path):
    scenario = scenario_file(tmp_path, revolutions=16)  # 8.3 s
    svc = logger(vcan_channel, tmp_path)
    svc.start()
    proc = start_node(scenario, vcan_channel)
    box = {}

    def down_up(s):
        assert wait_for(lambda: s.reader is not None and s.reader.counters().get("w1.samples", 0) > 1000, 120)
        subprocess.run(["ip", "link", "set", vcan_channel, "down"], check=True)
        box["down"] = time.time()
        try:
            assert wait_for(lambda: s.reader.counters().get("bus_errors", 0) >= 1, 30)
        finally:
            subprocess.run(["ip", "link", "set", vcan_channel, "up"], check=True)
            box["up"] = time.time()

    code = drive(svc, proc, down_up)
    status, revs, events = stored(tmp_path)
    kinds = [e[0] for e in events]
    print(f"\ndown/up: exit {code}, events {[(k, n) for k, n, _ in events]}")
    assert code == 0 and status == "closed"
    assert "bus_error" in kinds and "reconnect" in kinds and "gap" in kinds
    assert "node_restart" not in kinds  # the counter went on while the link was down: a gap
    missing = sum(n for k, n, _ in events if k == "gap")
    after = [r for r in revs if r[0] > box["up"]]
    assert after, "no revolution after the interface came back"
    print(
        f"CAMPAIGN | interface down then up (ip link, vcan0) | bus_error, reconnect with backoff, gap; "
        f"exit {code} | {missing} samples while down ({box['up'] - box['down']:.2f} s), {len(revs)} "
        f"revolutions stored | {after[0][1] - box['up']:.2f} s"
    )
