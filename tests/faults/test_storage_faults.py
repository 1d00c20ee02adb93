"""The fault campaign, storage and process half: the writer and the logger against a database
that loses a COMMIT reply, vanishes, fills up or restarts, and a process that is signalled,
killed or has its wall clock stepped.

Each test proves the campaign's promise for its fault -- nothing received and estimated before
the fault is lost except what the fault itself destroyed; the logger keeps running or exits
non-zero for systemd; it stops within the unit's ``TimeoutStopSec`` -- and records its row
(``campaign.row``) with the figures it measured.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import create_engine, func, select
from sqlalchemy.engine import make_url

from itire.records import Estimate
from itire.storage import models as m
from itire.storage.api import start_session
from itire.storage.db import open_database
from itire.storage.writer import StorageWriter

WAIT = 30.0  # deadlines for events (never a sleep)
REPO = Path(__file__).resolve().parents[2]


def est(i: int) -> Estimate:
    return Estimate(i, "fused", i * 0.1, i * 0.1 + 0.1, 3000.0 + i, 10.0, 14.0, "frtm", wheel="w1")


def stored(engine, sid: int) -> tuple[list[int], int, list[int]]:
    """(revolutions in id order, sum of write_batches.revolutions, batch numbers) of session ``sid``."""
    with engine.connect() as conn:
        rev = m.RevolutionRow
        q = select(rev.revolution).where(rev.session_id == sid).order_by(rev.id)
        revs = list(conn.execute(q).scalars())
        declared = conn.execute(
            select(func.coalesce(func.sum(m.WriteBatch.revolutions), 0)).where(m.WriteBatch.session_id == sid)
        ).scalar_one()
        wb = m.WriteBatch
        seqs = list(conn.execute(select(wb.seq).where(wb.session_id == sid).order_by(wb.seq)).scalars())
    return revs, int(declared), seqs


def _drive_lost_commits(engine, sid, lose_commit, n_rows=200, batch=10):
    """Submit ``n_rows`` in batches of ``batch`` (each flushed), ``lose_commit()`` arming the loss of
    the next COMMIT reply at rows 30 and 110; returns (writer, seconds from each loss to the next commit)."""
    w = StorageWriter(engine, sid, batch_size=batch, flush_interval_s=0.01, retry_initial_s=0.01,
                      retry_max_s=0.1).start()  # fmt: skip
    recover: list[float] = []
    try:
        for start in range(0, n_rows, batch):
            if start in (30, 110):
                t_fault = lose_commit()
                w.submit_many(est(i) for i in range(start, start + batch))
                assert w.flush(timeout=WAIT)
                recover.append(time.monotonic() - t_fault[0])
            else:
                w.submit_many(est(i) for i in range(start, start + batch))
                assert w.flush(timeout=WAIT)
    finally:
        assert w.stop(timeout=WAIT)
    return w, recover


class LossyCommit(sqlite3.Connection):
    """A SQLite connection whose armed COMMIT succeeds and then reports an I/O error (the reply lost)."""

    armed = threading.Event()
    t_fault: list[float] = []

    def commit(self) -> None:
        super().commit()
        if LossyCommit.armed.is_set():
            LossyCommit.armed.clear()
            LossyCommit.t_fault[:] = [time.monotonic()]
            exc = sqlite3.OperationalError("disk I/O error (injected after the COMMIT went through)")
            exc.sqlite_errorcode, exc.sqlite_errorname = 10, "SQLITE_IOERR"
            raise exc


def test_lost_commit_reply_sqlite(tmp_path, campaign):
    path = tmp_path / "lossy.db"
    open_database(path).dispose()  # the schema
    engine = create_engine(
        "sqlite://",
        creator=lambda: sqlite3.connect(path, factory=LossyCommit, check_same_thread=False),
    )
    sid = start_session(engine, source="test")

    def lose():
        LossyCommit.armed.set()
        return LossyCommit.t_fault

    w, recover = _drive_lost_commits(engine, sid, lose)
    revs, declared, seqs = stored(engine, sid)
    engine.dispose()
    assert not LossyCommit.armed.is_set()  # both losses happened
    assert revs == list(range(200)) and declared == 200  # every row once, in order
    # the retried batch kept its number, the next ones took fresh ones (+ the storage alert's own batches)
    assert seqs == list(range(len(seqs))) and len(seqs) >= 20
    st = w.status()
    assert st.rejected == 0 and st.committed_revolutions == 200 and w.recovered_commits == 2
    campaign.row(
        "lost COMMIT reply (SQLite, I/O error after the commit)",
        f"retried, found the batch committed ({w.recovered_commits} times), kept numbering",
        f"nothing ({len(revs)} of 200 rows stored, {len(revs) - len(set(revs))} doubled,"
        f" {st.rejected} rejected)",
        max(recover),
    )


class CommitCutProxy:
    """A loopback TCP proxy to PostgreSQL that, when armed, lets the next ``COMMIT`` through to the
    server and then cuts the connection instead of passing the server's reply back."""

    def __init__(self, host: str, port: int) -> None:
        self.target = (host, port)
        self.armed = threading.Event()
        self.t_fault: list[float] = []
        self.cuts = 0
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.sock.listen(16)
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                c, _ = self.sock.accept()
            except OSError:
                return
            u = socket.create_connection(self.target)
            state = {"cut": False}
            threading.Thread(target=self._up, args=(c, u, state), daemon=True).start()
            threading.Thread(target=self._down, args=(u, c, state), daemon=True).start()

    def _up(self, c, u, state) -> None:  # client -> server
        try:
            while data := c.recv(65536):
                if self.armed.is_set() and b"Q\x00\x00\x00\x0bCOMMIT\x00" in data:
                    self.armed.clear()
                    state["cut"] = True  # the reply to this COMMIT never reaches the client
                u.sendall(data)
        except OSError:
            pass
        self._close(c, u)

    def _down(self, u, c, state) -> None:  # server -> client
        try:
            while data := u.recv(65536):
                if state["cut"]:
                    self.cuts += 1
                    self.t_fault[:] = [time.monotonic()]
                    break  # the server answered: it committed; the client never hears it
                c.sendall(data)
        except OSError:
            pass
        self._close(c, u)

    @staticmethod
    def _close(*socks) -> None:
        for s in socks:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def close(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


@pytest.mark.postgres
def test_lost_commit_reply_postgres(pg_database_url, campaign):
    url = make_url(pg_database_url)
    proxy = CommitCutProxy(url.host or "127.0.0.1", url.port or 5432)
    try:
        proxied = url.set(host="127.0.0.1", port=proxy.port)
        engine = open_database(proxied.render_as_string(hide_password=False))
        sid = start_session(engine, source="test")

        def lose():
            proxy.armed.set()
            return proxy.t_fault

        w, recover = _drive_lost_commits(engine, sid, lose)
        revs, declared, seqs = stored(engine, sid)
        engine.dispose()
    finally:
        proxy.close()
    assert proxy.cuts == 2
    assert revs == list(range(200)) and declared == 200
    assert seqs == list(range(len(seqs))) and len(seqs) >= 20
    st = w.status()
    assert st.rejected == 0 and st.committed_revolutions == 200 and w.recovered_commits == 2
    campaign.row(
        "lost COMMIT reply (PostgreSQL, proxy cuts the connection after COMMIT)",
        f"retried, found the batch committed ({w.recovered_commits} times), kept numbering",
        f"nothing ({len(revs)} of 200 rows stored, {len(revs) - len(set(revs))} doubled,"
        f" {st.rejected} rejected)",
        max(recover),
    )


# --------------------------------------------------------------------------- the logger as a process
TIMEOUT_STOP_S = 45.0  # systemd/itire-logger.service TimeoutStopSec
DEADLINE_S = 60.0

DRIVE = """
name: fault-drive
sample_rate_hz: 1000.0
strain_model: bending
measurement: {ideal: false, noise_ue_rms: 2.0, offset_ue: 20.0}
segments:
  - {revolutions: %d, fz_n: 500.0, speed_kmh: 20.0, slip_ratio: 0.0}
"""

CONFIG = """
bus: {interface: virtual, channel: %s}
wheels:
  - {name: w1, node: 0}
daq: {silence_timeout_s: 5.0}
storage: {flush_interval_s: 0.05, batch_size: 50}
"""


class Logger:
    """``python -m itire run --simulate`` in a child process; its stdout collected by a thread."""

    def __init__(self, tmp: Path, db: str, *extra: str, revolutions: int = 24, speed: float = 1.0,
                 env: dict | None = None, status: Path | None = None,
                 channel: str | None = None) -> None:  # fmt: skip
        self.channel = channel or f"fault-{os.getpid()}-{time.monotonic_ns()}"  # the session's source
        (tmp / "drive.yaml").write_text(DRIVE % revolutions)
        (tmp / "itire.yaml").write_text(CONFIG % self.channel)
        self.status_path = status or tmp / "status.json"
        e = {k: v for k, v in os.environ.items()
             if k not in ("WATCHDOG_USEC", "WATCHDOG_PID", "ITIRE_FAULT", "NOTIFY_SOCKET")}  # fmt: skip
        e.update(PYTHONUNBUFFERED="1", **(env or {}))
        cmd = [sys.executable, "-m", "itire", "run", "--config", str(tmp / "itire.yaml"), "--db", db,
               "--status", str(self.status_path), "--simulate", str(tmp / "drive.yaml"),
               "--speed", str(speed), *extra]  # fmt: skip
        self.lines: list[tuple[float, str]] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(cmd, cwd=tmp, env=e, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)  # fmt: skip
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    @property
    def output(self) -> str:
        with self._cond:
            return "\n".join(ln for _, ln in self.lines)

    def wait_line(self, pattern: str, deadline_s: float = DEADLINE_S) -> float:
        """The monotonic time the first line matching ``pattern`` was read (waits for it)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + deadline_s
        with self._cond:
            while True:
                for t, ln in self.lines:
                    if rx.search(ln):
                        return t
                if self.proc.poll() is not None and not self._reader.is_alive():
                    rc = self.proc.returncode
                    raise AssertionError(f"no line /{pattern}/; exited {rc}:\n{self.output}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"no line /{pattern}/ within {deadline_s} s:\n{self.output}")
                self._cond.wait(min(left, 0.2))

    def status(self) -> dict | None:
        try:
            return json.loads(self.status_path.read_text())
        except (OSError, ValueError):
            return None

    def wait_status(self, predicate, deadline_s: float = DEADLINE_S) -> dict:
        deadline = time.monotonic() + deadline_s
        while time.monotonic() < deadline:
            doc = self.status()
            if doc is not None and predicate(doc):
                return doc
            if self.proc.poll() is not None:
                raise AssertionError(f"itire run exited early ({self.proc.returncode}):\n{self.output}")
            time.sleep(0.05)  # polling interval of an observable file, not a wait for an event
        raise AssertionError(f"status never matched; last: {self.status()}\n{self.output}")

    def signal(self, sig: int) -> float:
        t = time.monotonic()
        self.proc.send_signal(sig)
        return t

    def finish(self, timeout: float = TIMEOUT_STOP_S) -> int:
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"itire run did not exit within {timeout} s:\n{self.output}") from None
        self._reader.join(5)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def rows(db: Path, sql: str, *args):
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return con.execute(sql, args).fetchall()
    finally:
        con.close()


def fused_revolutions(db: Path, session: int = 1) -> list[int]:
    q = "SELECT revolution FROM revolutions WHERE session_id=? AND channel='fused' ORDER BY revolution"
    return [r for (r,) in rows(db, q, session)]


def whole_batches(db: Path, session: int) -> bool:
    for seq, n in rows(db, "SELECT seq, revolutions FROM write_batches WHERE session_id=?", session):
        q = "SELECT COUNT(*) FROM revolutions WHERE session_id=? AND batch=?"
        if rows(db, q, session, seq)[0][0] != n:
            return False
    return True


@pytest.fixture
def logger_factory():
    started: list[Logger] = []

    def make(*args, **kw) -> Logger:
        lg = Logger(*args, **kw)
        started.append(lg)
        return lg

    yield make
    for lg in started:
        lg.kill()


def _file_gone_mid_drive(tmp_path, logger_factory, campaign, how: str):
    db = tmp_path / "t.db"
    lg = logger_factory(tmp_path, str(db), "--until-done", revolutions=24, speed=1.0)
    lg.wait_status(lambda d: d["writer"].get("committed_revolutions", 0) >= 12)
    t_fault = time.monotonic()
    if how == "deleted":
        db.unlink()
    else:
        db.rename(tmp_path / "moved.db")
    t_rebuilt = lg.wait_line(r"rebuilt from the open file")
    rc = lg.finish(DEADLINE_S)
    assert rc == 0, lg.output
    assert db.exists() and rows(db, "PRAGMA integrity_check") == [("ok",)]
    assert rows(db, "SELECT id, status FROM sessions") == [(1, "closed")]
    fused = fused_revolutions(db)
    final = json.loads(lg.status_path.read_text())
    assert fused == list(range(24)), fused  # every revolution of the drive, before and after the fault
    assert final["counters"]["revolutions"] == len(fused)
    n_rows = rows(db, "SELECT COUNT(*) FROM revolutions")[0][0]
    assert final["writer"]["committed_revolutions"] == n_rows and whole_batches(db, 1)
    msgs = [m for (m,) in rows(db, "SELECT message FROM alerts WHERE rule='storage'")]
    assert msgs and how in msgs[0], msgs
    campaign.row(
        f"SQLite file {how} mid-drive",
        "noticed at the next batch (inode changed), rebuilt the file from the open connection "
        "(VACUUM INTO), storage alert, went on; exit 0",
        f"nothing ({len(fused)} of 24 revolutions, {n_rows} rows in the rebuilt file)",
        t_rebuilt - t_fault,
    )


def test_sqlite_file_deleted_mid_drive(tmp_path, logger_factory, campaign):
    _file_gone_mid_drive(tmp_path, logger_factory, campaign, "deleted")


def test_sqlite_file_renamed_mid_drive(tmp_path, logger_factory, campaign):
    _file_gone_mid_drive(tmp_path, logger_factory, campaign, "renamed")


# --------------------------------------------------------------------------- full disk
@pytest.fixture
def tiny_fs(tmp_path):
    """A 2 MiB tmpfs (root only): real ENOSPC for the database and the status file."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    cmd = ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(f"this machine refuses a tmpfs mount as root: {r.stderr.strip()}")
    yield mnt
    subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(directory: Path) -> Path:
    """Fill the filesystem of ``directory`` up to ENOSPC with a ballast file."""
    import errno

    ballast = directory / "ballast"
    fd = os.open(ballast, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        while True:
            os.write(fd, b"\0" * 4096)
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
    finally:
        os.close(fd)
    return ballast


def test_disk_full_then_freed(tmp_path, tiny_fs, logger_factory, campaign):
    db = tiny_fs / "t.db"
    lg = logger_factory(tmp_path, str(db), "--until-done", revolutions=30, speed=1.0,
                        status=tiny_fs / "status.json")  # fmt: skip
    lg.wait_status(lambda d: d["writer"].get("committed_revolutions", 0) >= 6)
    ballast = fill(tiny_fs)
    lg.wait_line(r"write failed, buffering and retrying.*SQLITE_FULL")
    lg.wait_line(r"event=status_write_failed .*ENOSPC|event=status_write_failed .*No space")
    assert lg.proc.poll() is None  # still running, disk full
    t_freed = time.monotonic()
    ballast.unlink()
    t_rec = lg.wait_line(r"database writes recovered")
    rc = lg.finish(DEADLINE_S)
    assert rc == 0, lg.output
    fused = fused_revolutions(db)
    final = json.loads(lg.status_path.read_text())
    assert fused == list(range(30)) and final["counters"]["revolutions"] == 30, (fused, lg.output)
    assert rows(db, "SELECT status FROM sessions") == [("closed",)] and whole_batches(db, 1)
    assert final["writer"]["dropped"] == 0
    campaign.row(
        "disk full (2 MiB tmpfs: database and status file), then freed",
        "storage alert, rows buffered and retried, status file skipped (logged once); went on; exit 0",
        f"nothing ({len(fused)} of 30 revolutions stored)",
        t_rec - t_freed,
    )


def test_disk_full_until_the_stop(tmp_path, tiny_fs, logger_factory, campaign):
    """The disk stays full through SIGTERM: a bounded stop, exit 1, the next start aborts the session."""
    db = tiny_fs / "t.db"
    env = {"ITIRE_STOP_TIMEOUT_S": "8"}
    lg = logger_factory(tmp_path, str(db), revolutions=60, speed=1.0, env=env,
                        status=tiny_fs / "status.json")  # fmt: skip
    doc = lg.wait_status(lambda d: d["writer"].get("committed_revolutions", 0) >= 6)
    ballast = fill(tiny_fs)
    lg.wait_line(r"write failed, buffering and retrying")
    t_sig = lg.signal(signal.SIGTERM)
    rc = lg.finish(TIMEOUT_STOP_S)
    stop_s = time.monotonic() - t_sig
    assert rc == 1, lg.output  # not everything could be stored: systemd sees a failure
    assert stop_s < TIMEOUT_STOP_S and "event=stopped" in lg.output
    n_est = int(re.findall(r"event=stopped .*revolutions=(\d+)", lg.output)[-1])
    ballast.unlink()
    committed = fused_revolutions(db)
    # what was committed before the fault stays
    assert len(committed) >= doc["wheels"]["w1"]["revolutions"] - 1
    assert committed == list(range(len(committed)))
    lg2 = logger_factory(tmp_path, str(db), "--until-done", revolutions=3, speed=2.0, channel=lg.channel)
    assert lg2.finish(DEADLINE_S) == 0, lg2.output
    assert rows(db, "SELECT id, status FROM sessions ORDER BY id") == [(1, "aborted"), (2, "closed")]
    campaign.row(
        "disk full through SIGTERM (never freed)",
        f"bounded stop ({stop_s:.1f} s with ITIRE_STOP_TIMEOUT_S=8), exit 1;"
        " the next start marked the session aborted",
        f"the {n_est - len(committed)} of {n_est} revolutions estimated while the disk was full",
        None,
    )


# --------------------------------------------------------------------------- signals
def children(pid: int) -> list[int]:
    try:
        return [int(k) for k in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def estimator_child(pid: int) -> int | None:
    for k in children(pid):
        try:
            if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes():
                return k
        except OSError:
            continue
    return None


def _check_closed_and_complete(db: Path, lg: Logger) -> list[int]:
    assert rows(db, "SELECT id, status FROM sessions") == [(1, "closed")], lg.output
    fused = fused_revolutions(db)
    final = json.loads(lg.status_path.read_text())
    assert final["state"] == "stopped"
    assert final["counters"]["revolutions"] == len(fused)  # every estimated revolution was stored
    assert fused == list(range(len(fused)))  # no hole
    assert whole_batches(db, 1)
    return fused


def test_sigterm_during_start(tmp_path, logger_factory, campaign):
    db = tmp_path / "t.db"
    lg = logger_factory(tmp_path, str(db), revolutions=10)
    deadline = time.monotonic() + DEADLINE_S
    while estimator_child(lg.proc.pid) is None:  # start() is spawning the estimator: before READY
        assert time.monotonic() < deadline and lg.proc.poll() is None, lg.output
        time.sleep(0.01)  # polling /proc for the child, not waiting for an event
    assert "event=ready" not in lg.output
    t_sig = lg.signal(signal.SIGTERM)
    rc = lg.finish()
    stop_s = time.monotonic() - t_sig
    assert rc == 0, lg.output
    fused = _check_closed_and_complete(db, lg)
    assert stop_s < TIMEOUT_STOP_S
    campaign.row("SIGTERM during start (estimator spawning, before READY)",
                 f"finished the start, stopped at once, session closed; exit 0 in {stop_s:.1f} s",
                 f"nothing ({len(fused)} revolutions estimated and stored)", None)  # fmt: skip


def test_sigterm_mid_drive(tmp_path, logger_factory, campaign):
    db = tmp_path / "t.db"
    lg = logger_factory(tmp_path, str(db), revolutions=30)
    lg.wait_status(lambda d: d["wheels"]["w1"]["revolutions"] >= 6)
    t_sig = lg.signal(signal.SIGTERM)
    rc = lg.finish()
    stop_s = time.monotonic() - t_sig
    assert rc == 0, lg.output
    fused = _check_closed_and_complete(db, lg)
    assert 6 <= len(fused) < 30 and stop_s < TIMEOUT_STOP_S
    campaign.row("SIGTERM mid-drive", f"flushed and closed the session; exit 0 in {stop_s:.1f} s",
                 f"nothing ({len(fused)} of {len(fused)} estimated revolutions stored)", None)  # fmt: skip


def test_sigterm_again_during_the_stop_flush(tmp_path, logger_factory, campaign):
    db = tmp_path / "t.db"
    lg = logger_factory(tmp_path, str(db), revolutions=30)
    lg.wait_status(lambda d: d["wheels"]["w1"]["revolutions"] >= 6)
    t_sig = lg.signal(signal.SIGTERM)
    lg.wait_line(r"event=stopping")
    lg.signal(signal.SIGTERM)  # systemd (or an impatient user) again while the stop flushes
    lg.signal(signal.SIGINT)
    rc = lg.finish()
    stop_s = time.monotonic() - t_sig
    assert rc == 0, lg.output
    fused = _check_closed_and_complete(db, lg)
    assert stop_s < TIMEOUT_STOP_S
    campaign.row("SIGTERM + SIGINT again during the stop flush", f"kept flushing, session closed; exit 0 in"
                 f" {stop_s:.1f} s", f"nothing ({len(fused)} of {len(fused)} estimated revolutions stored)",
                 None)  # fmt: skip


@pytest.mark.slow
def test_sigkill_mid_batch_then_restart(tmp_path, logger_factory, campaign):
    db = tmp_path / "t.db"
    lg = logger_factory(tmp_path, str(db), revolutions=30)
    lg.wait_status(lambda d: d["writer"].get("committed_revolutions", 0) >= 8)
    lg.signal(signal.SIGKILL)
    assert lg.finish() == -signal.SIGKILL
    assert rows(db, "PRAGMA integrity_check") == [("ok",)]
    assert whole_batches(db, 1)  # whole batches only
    kept = fused_revolutions(db)
    assert kept == list(range(len(kept)))
    t0 = time.monotonic()
    lg2 = logger_factory(tmp_path, str(db), "--until-done", revolutions=4, speed=2.0, channel=lg.channel)
    t_ready = lg2.wait_line(r"event=ready")
    assert lg2.finish(DEADLINE_S) == 0, lg2.output
    assert "event=stale_sessions_aborted sessions=1" in lg2.output
    assert rows(db, "SELECT id, status, ended_s IS NOT NULL FROM sessions ORDER BY id") == [
        (1, "aborted", 1), (2, "closed", 1)]  # fmt: skip
    assert fused_revolutions(db, 2) == list(range(4))
    campaign.row("SIGKILL mid-batch, then restart",
                 "database intact, whole batches only; the next start marked the session aborted,"
                 " opened a new one",
                 f"the batch in flight only ({len(kept)} revolutions kept)", t_ready - t0)  # fmt: skip


def test_estimator_child_killed(tmp_path, logger_factory, campaign):
    """Design: the estimator child's death is a failure of the service: it stops pinging the
    watchdog, stores what it has, marks the session aborted and exits 1; systemd restarts it
    (Restart=on-failure) with a fresh child and a new session."""
    db = tmp_path / "t.db"
    lg = logger_factory(tmp_path, str(db), revolutions=40)
    doc = lg.wait_status(lambda d: d["wheels"]["w1"]["revolutions"] >= 4)
    child = estimator_child(lg.proc.pid)
    assert child is not None
    t_kill = time.monotonic()
    os.kill(child, signal.SIGKILL)
    rc = lg.finish()
    exit_s = time.monotonic() - t_kill
    assert rc == 1, lg.output
    assert "estimator process died" in lg.output and "event=failed" in lg.output
    assert rows(db, "SELECT status FROM sessions") == [("aborted",)]
    fused = fused_revolutions(db)
    assert len(fused) >= doc["wheels"]["w1"]["revolutions"] and fused == list(range(len(fused)))
    assert whole_batches(db, 1) and exit_s < TIMEOUT_STOP_S
    campaign.row("estimator child killed (SIGKILL)",
                 f"failure noticed, watchdog pings stopped, session aborted, exit 1 in {exit_s:.1f} s"
                 " (systemd restarts it)",
                 f"only what the child held (in its pipe, unfitted); {len(fused)} revolutions stored",
                 None)  # fmt: skip


@pytest.mark.parametrize("offset", [+3600, -3600])
def test_wall_clock_step_mid_drive(tmp_path, logger_factory, campaign, offset):
    db = tmp_path / "t.db"
    lg = logger_factory(tmp_path, str(db), "--until-done", revolutions=16, speed=1.0,
                        env={"ITIRE_FAULT": f"clock-step@1.5:{offset:+d}"})  # fmt: skip
    t_step = lg.wait_line(r"event=fault_injected fault=clock-step")
    rc = lg.finish(DEADLINE_S)
    assert rc == 0, lg.output
    fused = _check_closed_and_complete(db, lg)
    assert fused == list(range(16)), (fused, lg.output)
    events = rows(db, "SELECT kind, COUNT(*) FROM daq_events GROUP BY kind")
    started, ended = rows(db, "SELECT started_s, ended_s FROM sessions")[0]
    assert abs((ended - started) - offset) < 600  # the step shows in the timestamps only
    campaign.row(f"wall clock stepped {offset:+d} s mid-drive (ITIRE_FAULT=clock-step)",
                 "DAQ time base kept (clock_step event, frames and host time corrected), timing on"
                 " the monotonic clock: went on, session closed; exit 0",
                 f"nothing ({len(fused)} of 16 revolutions; DAQ events {dict(events) or 'none'})",
                 None)  # fmt: skip
    _ = t_step


# --------------------------------------------------------------------------- PostgreSQL restarted
def _pgbin() -> Path | None:
    found = sorted(Path("/usr/lib/postgresql").glob("*/bin/pg_ctl"))
    return found[-1].parent if found else None


@pytest.mark.postgres
@pytest.mark.slow
def test_postgres_restarted_mid_drive(pg_url, tmp_path, logger_factory, campaign):
    """A private server (scripts/pg-start), restarted with pg_ctl while the logger drives."""
    import tempfile

    import sqlalchemy as sa

    if _pgbin() is None:
        pytest.fail("ITIRE_TEST_PG_URL is set but no PostgreSQL server binaries are installed")
    top = Path(tempfile.mkdtemp(prefix="itpg", dir="/tmp"))  # short: the server's socket lives there
    top.chmod(0o755)  # the server runs as user postgres
    d = top / "pg"
    # the server inherits the script's output: files, not pipes (a pipe would never reach EOF)
    with open(top / "out", "w+") as out, open(top / "err", "w+") as err:
        pg_start = [str(REPO / "scripts" / "pg-start"), str(d)]
        r = subprocess.run(["bash", *pg_start], stdout=out, stderr=err, timeout=120)
        out.seek(0)
        err.seek(0)
        url, log_text = out.read().strip(), err.read()
    assert r.returncode == 0, log_text
    as_pg = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    try:
        lg = logger_factory(tmp_path, url, "--until-done", revolutions=30, speed=1.0)
        lg.wait_status(lambda doc: doc["writer"].get("committed_revolutions", 0) >= 8)
        t_fault = time.monotonic()
        pg_ctl = str(_pgbin() / "pg_ctl")
        restart = [pg_ctl, "-D", str(d / "data"), "-l", str(d / "server.log"), "-m", "fast", "-w", "-t", "60"]
        subprocess.run([*as_pg, *restart, "restart"], check=True, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=120)  # fmt: skip
        rc = lg.finish(DEADLINE_S)
        assert rc == 0, lg.output
        restarted = "write failed" in lg.output
        t_rec = next((t for t, ln in lg.lines if "database writes recovered" in ln), None)
        engine = sa.create_engine(url)
        with engine.connect() as conn:
            fused = list(conn.execute(sa.text("SELECT revolution FROM revolutions WHERE channel='fused'"
                                              " ORDER BY revolution")).scalars())  # fmt: skip
            status = conn.execute(sa.text("SELECT status FROM sessions")).scalars().all()
            doubled = conn.execute(sa.text("SELECT COUNT(*) - COUNT(DISTINCT (wheel, channel, revolution))"
                                           " FROM revolutions")).scalar_one()  # fmt: skip
        engine.dispose()
    finally:
        subprocess.run(["bash", str(REPO / "scripts" / "pg-stop"), str(d)], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=120)  # fmt: skip
        shutil.rmtree(top, ignore_errors=True)
    assert fused == list(range(30)) and status == ["closed"] and doubled == 0
    campaign.row("PostgreSQL restarted mid-drive (pg_ctl restart -m fast)",
                 ("storage alert, rows buffered, reconnected" if restarted else "reconnected (pre-ping)")
                 + "; exit 0", f"nothing ({len(fused)} of 30 revolutions, {doubled} doubled)",
                 None if t_rec is None else t_rec - t_fault)  # fmt: skip
