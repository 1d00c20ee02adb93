"""``itire monitor`` in a pseudo-terminal: it redraws the per-wheel loads and the open alerts live."""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time

from itire.cli.monitor import render
from itire.service.status import write_status


def _doc(fz: float, alerts: bool, t: float | None = None) -> dict:
    al = [
        {
            "rule": "overload",
            "wheel": "front-left",
            "severity": "critical",
            "value": fz,
            "count": 3,
            "first_seen_s": 1.0,
            "last_seen_s": 2.0,
            "message": f"overload on front-left: Fz {fz:.0f} N > 800 N",
        }
    ]
    return {
        "version": 1, "time": time.time() if t is None else t, "pid": 1, "state": "running", "session": 7,
        "uptime_s": 12.0, "source": "virtual:demo", "database": "x.db",
        "counters": {"frames_received": 36000, "revolutions": 40, "queue_dropped": 0, "blocks_dropped": 0},
        "writer": {"committed_revolutions": 200, "buffered": 0, "failing": False},
        "wheels": {
            "front-left": {"frames": 36000, "frames_per_s": 3000.0, "gaps": 0, "revolutions": 40,
                           "revolutions_per_s": 4.1,
                           "last": {"revolution": 39, "fz_n": fz, "fx_n": 12.0, "speed_mps": 5.0,
                                    "fz_smooth_n": fz - 1, "fx_smooth_n": 11.0},
                           "alerts": al if alerts else []},
        },
        "alerts": al if alerts else [],
        "message": "",
    }  # fmt: skip


def test_render_shows_loads_alerts_and_staleness(tmp_path):
    text = render(_doc(950.0, True), tmp_path / "s.json", time.time(), 5.0, colour=False)
    assert "front-left" in text and " 950 " in text and "overload" in text and "18.0" in text  # km/h
    assert "open alerts: 1" in text and "STALE" not in text
    old = render(_doc(500.0, False, t=time.time() - 60), tmp_path / "s.json", time.time(), 5.0, colour=False)
    assert "STALE" in old and "open alerts: 0" in old
    assert "no status yet" in render(None, tmp_path / "s.json", time.time(), 5.0, colour=False)


def _read_until(fd: int, needle: bytes, deadline: float, buf: bytearray) -> bool:
    while needle not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        r, _, _ = select.select([fd], [], [], left)
        if r:
            try:
                chunk = os.read(fd, 65536)
            except OSError:
                return needle in buf
            if not chunk:
                return needle in buf
            buf += chunk
    return True


def test_monitor_in_a_pty_follows_the_status_file(tmp_path):
    status = tmp_path / "status.json"
    write_status(status, _doc(512.0, False))
    master, slave = os.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "itire", "monitor", "--status", str(status), "--interval", "0.1",
         "--count", "600"],
        stdin=slave, stdout=slave, stderr=slave, close_fds=True,
    )  # fmt: skip
    os.close(slave)
    buf = bytearray()
    try:
        deadline = time.monotonic() + 30
        assert _read_until(master, b"front-left", deadline, buf), bytes(buf)
        assert b"\x1b[H\x1b[2J" in buf  # a terminal: redrawn in place
        assert _read_until(master, b"open alerts: 0", deadline, buf) and b" 512 " in buf
        # the service raises an alert: the monitor shows it on a later frame
        write_status(status, _doc(951.0, True))
        assert _read_until(master, b"overload on front-left: Fz 951 N", deadline, buf), bytes(buf[-2000:])
        assert b"\x1b[31m" in buf  # critical in red
        write_status(status, _doc(600.0, False))  # cleared: a later frame shows no alert
        after = bytearray()
        assert _read_until(master, b"open alerts: 0", deadline, after), bytes(after[-500:])
        assert b" 600 " in after
    finally:
        proc.terminate()
        proc.wait(10)
        os.close(master)
