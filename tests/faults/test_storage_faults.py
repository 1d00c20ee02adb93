"""The fault campaign, storage and process half: the writer and the logger against a database
that loses a COMMIT reply, vanishes, fills up or restarts, and a process that is signalled,
killed or has its wall clock stepped.

Each test proves the campaign's promise for its fault -- nothing received and estimated before
the fault is lost except what the fault itself destroyed; the logger keeps running or exits
non-zero for systemd; it stops within the unit's ``TimeoutStopSec`` -- and records its row
(``campaign.row``) with the figures it measured.
"""

from __future__ import annotations

import socket
import sqlite3
import threading
import time

import pytest
from sqlalchemy import create_engine, func, select
from sqlalchemy.engine import make_url

from itire.records import Estimate
from itire.storage import models as m
from itire.storage.api import start_session
from itire.storage.db import open_database
from itire.storage.writer import StorageWriter

WAIT = 30.0  # deadlines for events (never a sleep)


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

