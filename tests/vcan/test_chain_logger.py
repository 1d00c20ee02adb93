"""The whole chain on real SocketCAN (vcan0, inside user-mode Linux), as processes:

``itire simulate --bus socketcan:vcan0`` (the sensor node) -> vcan0 -> ``itire run`` (the logger,
with its estimator process) -> rows in the database; then SIGTERM and a closed session.

UML is one slow CPU, so the node sends two rosettes (r1, r3 at 123.75 deg) at 500 Hz: 1000 strain
+ 50 angle + 5 status = 1055 frames/s, paced. The logger's readiness comes over sd_notify
(``NOTIFY_SOCKET`` bound by this test), its progress from its status file.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[2]
RATE_HZ = 500.0
REVOLUTIONS = 20


def _files(tmp_path: Path, channel: str) -> tuple[Path, Path]:
    rosettes = [{"name": "r1", "mount_angle_deg": 0.0}, {"name": "r3", "mount_angle_deg": 123.75}]
    sc = {
        "name": "vcan-chain",
        "sample_rate_hz": RATE_HZ,
        "layout": rosettes,
        "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 20.0},
        "segments": [
            {"revolutions": REVOLUTIONS // 2, "fz_n": 500.0, "speed_kmh": 10.0, "slip_ratio": 0.0},
            {"revolutions": REVOLUTIONS // 2, "fz_n": 700.0, "speed_kmh": 10.0, "slip_ratio": 0.03},
        ],
    }
    cfg = {
        "bus": {"interface": "socketcan", "channel": channel},
        "wheels": [{"name": "w1", "node": 0, "sample_rate_hz": RATE_HZ, "rosettes": rosettes}],
        "daq": {"silence_timeout_s": 10.0},
        "storage": {"flush_interval_s": 0.1},
    }
    (tmp_path / "scenario.yaml").write_text(yaml.safe_dump(sc))
    (tmp_path / "itire.yaml").write_text(yaml.safe_dump(cfg))
    return tmp_path / "scenario.yaml", tmp_path / "itire.yaml"


def _status(p: Path) -> dict | None:
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def _poll(fn, deadline: float, what: str):
    while time.monotonic() < deadline:
        v = fn()
        if v:
            return v
        time.sleep(0.1)  # polling observable state (a file) against a deadline
    raise AssertionError(f"timed out waiting for {what}")


def test_simulator_to_vcan0_to_logger_to_database(vcan_channel, tmp_path):
    from itire.simulator.generate import simulate
    from itire.simulator.node import node_frames
    from itire.simulator.scenario import load_scenario

    scenario, config = _files(tmp_path, vcan_channel)
    result = simulate(load_scenario(scenario), seed=0)
    n_frames = len(node_frames(result))
    d = tempfile.mkdtemp(prefix="itc", dir="/tmp")
    sock_path = os.path.join(d, "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(sock_path)
    env = {**os.environ, "NOTIFY_SOCKET": sock_path, "PYTHONUNBUFFERED": "1"}
    db, status = tmp_path / "chain.db", tmp_path / "status.json"
    logger = subprocess.Popen(
        [sys.executable, "-m", "itire", "run", "--config", str(config), "--db", str(db),
         "--status", str(status)],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    node = None
    try:
        deadline = time.monotonic() + 240
        msgs: list[str] = []
        while not any("READY=1" in m for m in msgs):
            assert logger.poll() is None, logger.stdout.read()
            sock.settimeout(max(0.1, deadline - time.monotonic()))
            try:
                msgs.append(sock.recv(4096).decode())
            except TimeoutError:
                raise AssertionError(f"no READY=1 from the logger: {msgs}") from None
        node = subprocess.Popen(
            [sys.executable, "-m", "itire", "simulate", "--scenario", str(scenario), "--bus",
             f"socketcan:{vcan_channel}", "--no-progress"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        out, _ = node.communicate(timeout=240)
        assert node.returncode == 0, out
        _poll(lambda: (_status(status) or {}).get("counters", {}).get("frames_received", 0) >= n_frames,
              time.monotonic() + 120, f"{n_frames} frames received by the logger")  # fmt: skip
        logger.send_signal(signal.SIGTERM)
        log, _ = logger.communicate(timeout=120)
    finally:
        for p in (node, logger):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
        sock.close()
        os.unlink(sock_path)
        os.rmdir(d)
    assert logger.returncode == 0, log
    final = _status(status)
    assert final["state"] == "stopped"
    c = final["counters"]
    assert (
        c["frames_received"] == n_frames and c["queue_dropped"] == 0 and c.get("w1.missing_samples", 0) == 0
    )
    con = sqlite3.connect(db)
    try:
        assert con.execute("SELECT id, status, source FROM sessions").fetchall() == [
            (1, "closed", f"socketcan:{vcan_channel}")
        ]
        fused = con.execute(
            "SELECT revolution, fz_n, fx_n FROM revolutions WHERE channel='fused' ORDER BY revolution"
        ).fetchall()
    finally:
        con.close()
    truth = {t.revolution: t for t in result.truth}
    assert [r for r, _, _ in fused] == sorted(truth)  # every revolution of the drive, none lost on vcan0
    for r, fz, fx in fused:
        assert abs(fz - truth[r].fz_n) < 0.03 * truth[r].fz_n, (r, fz, truth[r].fz_n)
        assert abs(fx - truth[r].fx_n) < 20.0, (r, fx, truth[r].fx_n)
