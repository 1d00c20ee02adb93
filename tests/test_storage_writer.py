"""The batching writer: complete flush, bounded buffer, locked / full database, kill mid-batch."""

from __future__ import annotations

import errno
import os
import signal
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from builders import storage_estimate as est
from sqlalchemy import event, func, select

from itire.records import FLAG_OUTLIER, FLAG_SATURATED, Alert, DaqEvent
from itire.storage import models as m
from itire.storage.api import start_session
from itire.storage.db import open_database
from itire.storage.writer import FlagUpdate, RawStrainItem, StorageWriter

WAIT = 30.0  # generous timeouts for events (never a sleep)


def count(engine, table) -> int:
    with engine.connect() as conn:
        return conn.execute(select(func.count()).select_from(table)).scalar_one()


def batches_complete(engine, sid: int) -> tuple[int, int]:
    """(number of committed batches, revolutions) after checking every batch is whole."""
    with engine.connect() as conn:
        declared = dict(
            conn.execute(
                select(m.WriteBatch.seq, m.WriteBatch.revolutions).where(m.WriteBatch.session_id == sid)
            ).all()
        )
        found = dict(
            conn.execute(
                select(m.RevolutionRow.batch, func.count())
                .where(m.RevolutionRow.session_id == sid)
                .group_by(m.RevolutionRow.batch)
            ).all()
        )
    found = {k: v for k, v in found.items()}
    assert {k: v for k, v in declared.items() if v} == found
    return len(declared), sum(found.values())


def test_writer_stores_everything_and_flushes_tail(db_url):
    engine = open_database(db_url)
    sid = start_session(engine, source="test", wheels=["w1", "w2"])
    commits: list[tuple[int, int]] = []
    # a long flush interval: the tail below the batch size is only written by stop()
    w = StorageWriter(
        engine, sid, batch_size=1000, flush_interval_s=60.0, on_commit=lambda s, n: commits.append((s, n))
    )
    w.start()
    n = 5321
    for i in range(n):
        assert w.submit(est(i, wheel="w1" if i % 2 else "w2"))
    w.submit(DaqEvent(time_s=1.0, kind="gap", wheel="w1", count=3, detail="3 frames"))
    w.submit(Alert("overload", "w1", "warning", "open", 1.0, 1.0, 1, 7000.0, "Fz 7000 N > 6000 N"))
    w.submit(Alert("overload", "w1", "warning", "open", 1.0, 2.0, 5, 7100.0, "Fz 7100 N > 6000 N"))
    w.submit(Alert("overload", "w1", "warning", "cleared", 1.0, 3.0, 6, 7100.0, "cleared"))
    w.submit(RawStrainItem("w1", "r1.circ", 0, 0.0, 1000.0, np.arange(100, dtype=np.float64)))
    assert w.stop()
    st = w.status()
    assert st.committed_revolutions == n and st.dropped == 0 and not st.alive
    assert count(engine, m.RevolutionRow) == n
    assert batches_complete(engine, sid) == (len(commits), n)
    assert [s for s, _ in commits] == list(range(len(commits)))
    with engine.connect() as conn:
        rows = conn.execute(
            select(m.RevolutionRow).where(m.RevolutionRow.revolution == 55, m.RevolutionRow.wheel == "w1")
        ).all()
        assert len(rows) == 1
        assert rows[0].fz_n == 3055.0 and rows[0].residual_ue is None and rows[0].flags == FLAG_SATURATED
        assert rows[0].t_peak_s == pytest.approx(5.55)
        ev = conn.execute(select(m.DaqEventRow)).one()
        assert (ev.kind, ev.wheel, ev.count) == ("gap", "w1", 3)
        al = conn.execute(select(m.AlertRow)).all()
        assert len(al) == 1  # one alert, updated then cleared
        assert (al[0].state, al[0].count, al[0].first_seen_s, al[0].cleared_s) == ("cleared", 6, 1.0, 3.0)
        blob = conn.execute(select(m.RawStrain.strain_f32, m.RawStrain.n_samples)).one()
        assert blob.n_samples == 100
        np.testing.assert_array_equal(np.frombuffer(blob.strain_f32, dtype="<f4"), np.arange(100))
    engine.dispose()


def test_flush_waits_for_commit(db_url):
    engine = open_database(db_url)
    sid = start_session(engine, source="test")
    with StorageWriter(engine, sid, batch_size=100, flush_interval_s=60.0) as w:
        w.submit_many(est(i) for i in range(250))
        assert w.flush(timeout=WAIT)
        assert count(engine, m.RevolutionRow) == 250
        w.submit(est(250))
        assert w.flush(timeout=WAIT)
        assert count(engine, m.RevolutionRow) == 251
    engine.dispose()


def test_flag_update_sets_the_flags_of_a_stored_row_only(db_url):
    """A FlagUpdate changes exactly the named row, in the same batch as its insert or a later one;
    one for a row that was never stored changes nothing."""
    engine = open_database(db_url)
    sid = start_session(engine, source="test", wheels=["w1", "w2"])
    other = start_session(engine, source="test", wheels=["w1"])
    with StorageWriter(engine, other, batch_size=100, flush_interval_s=60.0) as w0:
        w0.submit(est(3, channel="r1.circ"))
    with StorageWriter(engine, sid, batch_size=100, flush_interval_s=60.0) as w:
        for ch in ("r1.circ", "r2.circ", "r3.circ"):
            w.submit(est(3, channel=ch))
            w.submit(est(3, wheel="w2", channel=ch))
        w.submit(FlagUpdate("w1", "r2.circ", 3, FLAG_OUTLIER))  # same batch as the insert
        assert w.flush(timeout=WAIT)
        w.submit(FlagUpdate("w2", "r3.circ", 3, FLAG_OUTLIER | FLAG_SATURATED))  # a later batch
        w.submit(FlagUpdate("w1", "r1.circ", 99, FLAG_OUTLIER))  # no such row
        assert w.flush(timeout=WAIT)
        assert w.status().rejected == 0
    with engine.connect() as conn:
        rows = conn.execute(
            select(m.RevolutionRow.session_id, m.RevolutionRow.wheel, m.RevolutionRow.channel,
                   m.RevolutionRow.revolution, m.RevolutionRow.flags)
        ).all()  # fmt: skip
    flags = {(r.session_id, r.wheel, r.channel, r.revolution): r.flags for r in rows}
    assert len(flags) == 7
    changed = {k: v for k, v in flags.items() if v != 0}
    assert changed == {
        (sid, "w1", "r2.circ", 3): FLAG_OUTLIER,
        (sid, "w2", "r3.circ", 3): FLAG_OUTLIER | FLAG_SATURATED,
    }
    engine.dispose()


def test_bound_drops_oldest_or_refuses(tmp_path):
    engine = open_database(tmp_path / "a.db")
    sid = start_session(engine, source="test")
    w = StorageWriter(engine, sid, capacity=100, batch_size=50)  # not started: nothing drains
    for i in range(250):
        assert w.submit(est(i))
    assert w.status().dropped == 150 and w.status().buffered == 100
    w.start()
    assert w.stop()
    with engine.connect() as conn:
        revs = conn.execute(select(m.RevolutionRow.revolution).order_by(m.RevolutionRow.revolution)).scalars()
        assert list(revs) == list(range(150, 250))  # the newest kept

    w = StorageWriter(engine, sid, capacity=100, batch_size=50, overflow="refuse")
    accepted = [w.submit(est(1000 + i)) for i in range(130)]
    assert accepted == [True] * 100 + [False] * 30
    assert w.status().refused == 30
    w.start()
    assert w.stop()
    assert count(engine, m.RevolutionRow) == 200
    engine.dispose()


def test_locked_database_buffers_retries_and_loses_nothing(tmp_path):
    path = tmp_path / "locked.db"
    engine = open_database(path, busy_timeout_ms=20)
    sid = start_session(engine, source="test")
    alerts: list[Alert] = []
    raised = threading.Event()
    cleared = threading.Event()

    def on_alert(a: Alert) -> None:
        alerts.append(a)
        (raised if a.state == "open" else cleared).set()

    w = StorageWriter(
        engine,
        sid,
        batch_size=100,
        flush_interval_s=0.01,
        on_alert=on_alert,
        retry_initial_s=0.01,
        retry_max_s=0.05,
    )
    w.start()
    locker = sqlite3.connect(path, isolation_level=None)
    locker.execute("PRAGMA busy_timeout=0")
    locker.execute("BEGIN EXCLUSIVE")
    try:
        w.submit_many(est(i) for i in range(300))
        assert raised.wait(WAIT), "no storage alert while the database is locked"
        # acquisition goes on while the database is locked: submit never blocks
        w.submit_many(est(i) for i in range(300, 1000))
        st = w.status()
        assert st.failing and st.retries >= 1 and "locked" in (st.last_error or "")
        assert st.committed_revolutions == 0
    finally:
        locker.execute("COMMIT")
        locker.close()
    assert w.flush(timeout=WAIT)
    assert cleared.wait(WAIT)
    assert w.stop()
    assert count(engine, m.RevolutionRow) == 1000
    assert batches_complete(engine, sid)[1] == 1000
    assert [a.state for a in alerts] == ["open", "cleared"]
    assert alerts[0].rule == "storage" and alerts[0].severity == "critical"
    with engine.connect() as conn:
        row = conn.execute(select(m.AlertRow).where(m.AlertRow.rule == "storage")).one()
        assert row.state == "cleared" and row.count >= 1
        assert conn.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
    engine.dispose()


def _full_disk_run(engine, sid, make_full, make_room) -> list[Alert]:
    alerts: list[Alert] = []
    raised = threading.Event()
    cleared = threading.Event()

    def on_alert(a: Alert) -> None:
        alerts.append(a)
        (raised if a.state == "open" else cleared).set()

    w = StorageWriter(
        engine,
        sid,
        capacity=3000,
        batch_size=500,
        flush_interval_s=0.01,
        on_alert=on_alert,
        retry_initial_s=0.01,
        retry_max_s=0.05,
    )
    w.start()
    w.submit_many(est(i) for i in range(500))
    assert w.flush(timeout=WAIT)  # fits
    make_full()
    w.submit_many(est(i) for i in range(500, 6000))  # more than capacity: the oldest unwritten are dropped
    assert raised.wait(WAIT), "no storage alert on a full disk"
    st = w.status()
    assert st.failing and "full" in (st.last_error or "")
    assert st.buffered <= 3000 and st.dropped >= 6000 - 500 - 3000 - 500
    make_room()
    assert cleared.wait(WAIT)
    assert w.stop()
    st = w.status()
    n = count(engine, m.RevolutionRow)
    assert n == 6000 - st.dropped
    assert batches_complete(engine, sid)[1] == n
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA integrity_check").scalar() == "ok"
        revs = list(conn.execute(select(m.RevolutionRow.revolution).order_by(m.RevolutionRow.id)).scalars())
    assert revs[:500] == list(range(500))
    assert revs[-1] == 5999 and revs == sorted(revs)  # the newest are kept, in order
    assert [a.state for a in alerts] == ["open", "cleared"]
    return alerts


def test_disk_full_max_page_count(tmp_path):
    """SQLite's max_page_count makes writes fail with 'database or disk is full'."""
    engine = open_database(tmp_path / "full.db")
    sid = start_session(engine, source="test")
    limit = [1_000_000_000]

    @event.listens_for(engine, "checkout")
    def _limit(dbapi_conn, _rec, _proxy):
        dbapi_conn.execute(f"PRAGMA max_page_count={limit[0]}")

    def make_full():
        with engine.connect() as conn:
            limit[0] = conn.exec_driver_sql("PRAGMA page_count").scalar() + 2

    def make_room():
        limit[0] = 1_000_000_000

    _full_disk_run(engine, sid, make_full, make_room)
    engine.dispose()


@pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")
def test_disk_full_tiny_filesystem(tmp_path):
    """A real ENOSPC: the database on a 4 MiB tmpfs, filled up with a ballast file."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True, text=True
    )
    if r.returncode != 0:
        pytest.fail(f"cannot mount a tmpfs as root: {r.stderr.strip()}")
    try:
        engine = open_database(mnt / "full.db")
        sid = start_session(engine, source="test")
        ballast = mnt / "ballast"
        ballast.touch()

        def make_full():
            fd = os.open(ballast, os.O_WRONLY | os.O_APPEND)
            try:
                while True:
                    os.write(fd, b"\0" * 4096)
            except OSError as exc:
                assert exc.errno == errno.ENOSPC
            finally:
                os.close(fd)

        def make_room():
            ballast.unlink()

        _full_disk_run(engine, sid, make_full, make_room)
        engine.dispose()
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


CHILD = r"""
import sys
from itire.records import Estimate
from itire.storage.db import open_database
from itire.storage.writer import StorageWriter
engine = open_database(sys.argv[1])
sid = int(sys.argv[2])
def on_commit(seq, n):
    print(seq, n, flush=True)
w = StorageWriter(engine, sid, batch_size=int(sys.argv[3]), flush_interval_s=0.0, on_commit=on_commit).start()
i = 0
while True:
    w.submit(Estimate(i, "fused", i * 0.1, i * 0.1 + 0.1, 3000.0, 10.0, 14.0, "frtm", wheel="w1"))
    i += 1
    if i % 5000 == 0:
        w.flush()
"""


@pytest.mark.parametrize("batch_size", [997, 20000])
def test_kill_mid_batch_leaves_database_intact(tmp_path, batch_size):
    path = tmp_path / "kill.db"
    engine = open_database(path)
    sid = start_session(engine, source="test")
    engine.dispose()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), str(sid), str(batch_size)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        seen = 0
        seen_rows = 0
        for line in proc.stdout:
            seen += 1
            seen_rows += int(line.split()[1])
            if seen >= 6:  # several batches committed, the next one is being written now
                break
        assert seen >= 6, proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
        proc.wait(WAIT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    engine = open_database(path)
    nb, nrev = batches_complete(engine, sid)
    assert nb >= 6 and nrev >= seen_rows  # batches whole; at least the ones reported committed
    with engine.connect() as conn:
        seqs = list(conn.execute(select(m.WriteBatch.seq).order_by(m.WriteBatch.seq)).scalars())
        revs = list(conn.execute(select(m.RevolutionRow.revolution).order_by(m.RevolutionRow.id)).scalars())
    assert seqs == list(range(len(seqs)))  # no committed batch missing
    assert revs == list(range(len(revs)))  # a prefix of what was submitted, nothing torn
    # and the database takes new writes after the crash, continuing the sequence
    w = StorageWriter(engine, sid).start()
    w.submit(est(10**6))
    assert w.stop()
    assert batches_complete(engine, sid) == (nb + 1, nrev + 1)
    engine.dispose()
