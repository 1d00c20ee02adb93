"""The logger as a real process: SIGTERM, SIGKILL and a dead worker (``itire run --simulate``).

Each test starts ``python -m itire run`` in a child process that owns both the simulated sensor
node and the service on one python-can ``virtual`` bus (deterministic: no network, no timing
races between processes), with ``NOTIFY_SOCKET`` pointing at a datagram socket bound here.
Everything is awaited by polling observable state (sd_notify messages, the status file, the
process) against deadlines; nothing sleeps to wait.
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
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DEADLINE_S = 60.0

SCENARIO = """
name: svc-test
sample_rate_hz: 1000.0
strain_model: bending
measurement: {ideal: false, noise_ue_rms: 2.0, offset_ue: 20.0}
segments:
  - {revolutions: 8, fz_n: 500.0, speed_kmh: 20.0, slip_ratio: 0.0}
  - {revolutions: 8, fz_n: 650.0, speed_kmh: 20.0, slip_ratio: 0.03}
"""

CONFIG = """
bus: {interface: virtual, channel: svc-test}
wheels:
  - {name: w1, node: 0}
daq: {silence_timeout_s: 5.0}
storage: {flush_interval_s: 0.05, batch_size: 50}
"""


class NotifySocket:
    """A bound AF_UNIX datagram socket collecting sd_notify messages (read by a thread, as systemd would)."""

    def __init__(self) -> None:
        self.dir = tempfile.mkdtemp(prefix="itn", dir="/tmp")
        self.path = os.path.join(self.dir, "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.sock.recv(4096).decode()
            except TimeoutError:
                continue
            except OSError:
                return
            with self._cond:
                self.messages.append(msg)
                self._cond.notify_all()

    def wait_for(self, predicate, deadline: float) -> bool:
        """Wait until ``predicate(messages)`` is true or the deadline passes."""
        with self._cond:
            while not predicate(self.messages):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.2))
            return True

    def drain(self) -> None:
        """Wait until the reader has taken everything queued so far (a marker datagram, FIFO)."""
        marker = f"X-TEST-MARK={time.monotonic_ns()}"
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.sendto(marker.encode(), self.path)
        assert self.wait_for(lambda m: marker in m, time.monotonic() + 10.0)
        with self._cond:
            self.messages.remove(marker)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()
        os.unlink(self.path)
        os.rmdir(self.dir)


@pytest.fixture
def notify():
    n = NotifySocket()
    yield n
    n.close()


@pytest.fixture
def setup(tmp_path):
    (tmp_path / "scenario.yaml").write_text(SCENARIO)
    (tmp_path / "itire.yaml").write_text(CONFIG)
    return tmp_path


def start(tmp: Path, notify: NotifySocket, *extra: str, env: dict | None = None, speed: float = 3.0):
    e = {k: v for k, v in os.environ.items() if k not in ("WATCHDOG_USEC", "WATCHDOG_PID", "ITIRE_FAULT")}
    e.update(NOTIFY_SOCKET=notify.path, PYTHONUNBUFFERED="1", **(env or {}))
    cmd = [sys.executable, "-m", "itire", "run", "--config", str(tmp / "itire.yaml"),
           "--db", str(tmp / "t.db"), "--status", str(tmp / "status.json"),
           "--simulate", str(tmp / "scenario.yaml"), "--speed", str(speed), *extra]  # fmt: skip
    return subprocess.Popen(cmd, cwd=tmp, env=e, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def status(tmp: Path) -> dict | None:
    try:
        return json.loads((tmp / "status.json").read_text())
    except (OSError, ValueError):
        return None


def wait_status(tmp: Path, proc, predicate, deadline: float) -> dict:
    """Poll the status file (written every second by the service) until ``predicate(doc)``."""
    while time.monotonic() < deadline:
        doc = status(tmp)
        if doc is not None and predicate(doc):
            return doc
        if proc.poll() is not None:
            raise AssertionError(f"itire run exited early ({proc.returncode}):\n{proc.stdout.read()}")
        time.sleep(0.05)  # polling interval of an observable file, not a wait for an event
    raise AssertionError(f"status never matched; last: {status(tmp)}")


def finish(proc, timeout: float = 30.0) -> tuple[int, str]:
    out, _ = proc.communicate(timeout=timeout)
    return proc.returncode, out


def query(db: Path, sql: str, *args):
    con = sqlite3.connect(db)
    try:
        return con.execute(sql, args).fetchall()
    finally:
        con.close()


def ready(msgs: list[str]) -> bool:
    return any("READY=1" in m for m in msgs)


def wait_ready(proc, notify: NotifySocket) -> None:
    if not notify.wait_for(lambda m: ready(m) or proc.poll() is not None, time.monotonic() + DEADLINE_S):
        proc.kill()
    if not ready(notify.messages):
        out, _ = proc.communicate(timeout=10)
        raise AssertionError(f"no READY=1 (rc {proc.returncode}): {notify.messages}\n{out}")


def test_sigterm_after_the_drive_stores_every_revolution(setup, notify):
    proc = start(setup, notify)
    try:
        wait_ready(proc, notify)
        # the simulated drive has 16 revolutions of r1; wait until every frame was received
        # (3 rosette frames per sample, 16 revolutions at 20 km/h: the status counts them)
        from itire.simulator.generate import simulate
        from itire.simulator.node import node_frames
        from itire.simulator.scenario import load_scenario

        result = simulate(load_scenario(setup / "scenario.yaml"), seed=0)
        n_frames = len(node_frames(result))
        wait_status(setup, proc, lambda d: d["counters"].get("frames_received", 0) >= n_frames,
                    time.monotonic() + DEADLINE_S)  # fmt: skip
        proc.send_signal(signal.SIGTERM)
        rc, out = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0, out
    assert "event=signal signal=SIGTERM" in out and "event=stopped" in out
    notify.drain()
    assert any("STOPPING=1" in m for m in notify.messages)
    db = setup / "t.db"
    assert query(db, "SELECT id, status FROM sessions") == [(1, "closed")]
    fused = query(db, "SELECT revolution, fz_n FROM revolutions WHERE channel='fused' ORDER BY revolution")
    truth = {t.revolution: t.fz_n for t in result.truth}
    # every complete revolution of the drive, including the last one (completed only by the flush on stop)
    assert [r for r, _ in fused] == sorted(truth)
    for r, fz in fused:
        assert abs(fz - truth[r]) < 0.03 * truth[r], (r, fz, truth[r])
    # per rosette: every revolution whose window lies inside the data (r1/r2's last window ends
    # at the drive's last sample, which the simulator stops just short of; r3 is mounted ahead)
    per = {ch: [r for (r,) in query(db, "SELECT revolution FROM revolutions WHERE channel=? ORDER BY 1", ch)]
           for ch in ("r1.circ", "r2.circ", "r3.circ")}  # fmt: skip
    assert per["r1.circ"] == per["r2.circ"] == list(range(16)), per
    assert per["r3.circ"] == list(range(1, 16)), per
    final = status(setup)
    assert final["state"] == "stopped"
    n_rows = query(db, "SELECT COUNT(*) FROM revolutions")[0][0]
    assert final["writer"]["committed_revolutions"] == n_rows
    assert final["writer"]["dropped"] == 0 and final["counters"]["blocks_dropped"] == 0


def test_sigterm_mid_stream_closes_the_session_without_holes(setup, notify):
    proc = start(setup, notify, speed=1.0)
    try:
        wait_ready(proc, notify)
        wait_status(
            setup, proc, lambda d: d["wheels"]["w1"]["revolutions"] >= 3, time.monotonic() + DEADLINE_S
        )
        proc.send_signal(signal.SIGINT if os.environ.get("ITIRE_TEST_SIGINT") else signal.SIGTERM)
        rc, out = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0, out
    db = setup / "t.db"
    assert query(db, "SELECT status FROM sessions") == [("closed",)]
    fused = [r for (r,) in query(db, "SELECT revolution FROM revolutions WHERE channel='fused' ORDER BY 1")]
    assert len(fused) >= 3
    assert fused == list(range(fused[0], fused[-1] + 1))  # no revolution lost on the way out
    final = status(setup)
    assert final["counters"]["revolutions"] == len(fused)  # every estimated revolution was stored
    assert final["counters"]["revolutions"] < 16  # really stopped mid-drive


@pytest.mark.slow
def test_sigkill_leaves_a_consistent_database_and_the_next_start_opens_a_new_session(setup, notify):
    proc = start(setup, notify, speed=1.0)
    try:
        wait_ready(proc, notify)
        wait_status(setup, proc, lambda d: d["writer"].get("committed_revolutions", 0) >= 8,
                    time.monotonic() + DEADLINE_S)  # fmt: skip
        proc.send_signal(signal.SIGKILL)
        rc, _ = finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == -signal.SIGKILL
    db = setup / "t.db"
    assert query(db, "PRAGMA integrity_check") == [("ok",)]
    assert query(db, "SELECT id, status FROM sessions") == [(1, "open")]
    # whole batches only: each committed batch holds exactly the rows it announced
    batches = query(db, "SELECT seq, revolutions FROM write_batches WHERE session_id=1 ORDER BY seq")
    assert batches
    for seq, n in batches:
        assert query(db, "SELECT COUNT(*) FROM revolutions WHERE session_id=1 AND batch=?", seq)[0][0] == n
    assert query(db, "SELECT COUNT(*) FROM revolutions WHERE batch IS NULL")[0][0] == 0

    notify.messages.clear()
    proc = start(setup, notify, "--until-done", speed=4.0)
    try:
        wait_ready(proc, notify)
        rc, out = finish(proc, timeout=DEADLINE_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0, out
    assert "event=stale_sessions_aborted sessions=1" in out
    sessions = query(db, "SELECT id, status, ended_s IS NOT NULL FROM sessions ORDER BY id")
    assert sessions == [(1, "aborted", 1), (2, "closed", 1)]
    assert query(db, "SELECT COUNT(*) FROM revolutions WHERE session_id=2 AND channel='fused'")[0][0] == 16


def test_dead_worker_stops_the_watchdog_pings_and_exits_nonzero(setup, notify):
    env = {"WATCHDOG_USEC": "200000", "ITIRE_FAULT": "worker-crash@1.0"}
    proc = start(setup, notify, env=env, speed=1.0)
    try:
        wait_ready(proc, notify)
        rc, out = finish(proc, timeout=DEADLINE_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    notify.drain()
    msgs = notify.messages
    assert rc == 1, out
    assert "event=thread_failed thread=itire-estimation" in out and "event=failed" in out
    i_ready = next(i for i, m in enumerate(msgs) if "READY=1" in m)
    i_failed = next(i for i, m in enumerate(msgs) if "STATUS=failed" in m)
    pings = [i for i, m in enumerate(msgs) if m == "WATCHDOG=1"]
    # pinged while healthy (every 0.1 s for ~1 s), never again after the failure was noticed
    assert len([i for i in pings if i_ready < i < i_failed]) >= 3, msgs
    assert not [i for i in pings if i > i_failed], msgs
    assert query(setup / "t.db", "SELECT status FROM sessions") == [("aborted",)]


def test_killed_estimator_process_is_noticed(setup, notify):
    """The FRTM fits run in a child process: if it dies, the service stops pinging and exits 1."""
    proc = start(setup, notify, env={"WATCHDOG_USEC": "200000"}, speed=1.0)
    try:
        wait_ready(proc, notify)
        wait_status(
            setup, proc, lambda d: d["wheels"]["w1"]["revolutions"] >= 2, time.monotonic() + DEADLINE_S
        )
        kids = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        est = [k for k in kids if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]
        assert len(est) == 1, kids  # the estimator process (beside multiprocessing's resource tracker)
        os.kill(int(est[0]), signal.SIGKILL)
        rc, out = finish(proc, timeout=DEADLINE_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    notify.drain()
    assert rc == 1, out
    assert "estimator process died" in out and "event=failed" in out
    i_failed = next(i for i, m in enumerate(notify.messages) if "STATUS=failed" in m)
    assert "WATCHDOG=1" not in notify.messages[i_failed:]
    assert query(setup / "t.db", "SELECT status FROM sessions") == [("aborted",)]
