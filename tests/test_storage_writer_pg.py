"""The writer against a PostgreSQL server that goes away and comes back (through a loopback proxy)."""

from __future__ import annotations

import socket
import threading

import pytest
from sqlalchemy import func, select
from sqlalchemy.engine import make_url

from itire.records import Alert, Estimate
from itire.storage import models as m
from itire.storage.api import start_session
from itire.storage.db import open_database
from itire.storage.writer import StorageWriter

pytestmark = pytest.mark.postgres
WAIT = 30.0


class Proxy:
    """A TCP forwarder on 127.0.0.1 that can be cut (refuses and drops connections) and restored."""

    def __init__(self, host: str, port: int) -> None:
        self.target = (host, port)
        self.port = 0
        self.conns: list[socket.socket] = []
        self.lock = threading.Lock()
        self._listen()

    def _listen(self) -> None:
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", self.port))
        self.port = self.sock.getsockname()[1]
        self.sock.listen(16)
        threading.Thread(target=self._accept, args=(self.sock,), daemon=True).start()

    def _accept(self, lsock: socket.socket) -> None:
        while True:
            try:
                c, _ = lsock.accept()
            except OSError:
                return
            u = socket.create_connection(self.target)
            with self.lock:
                self.conns += [c, u]
            for a, b in ((c, u), (u, c)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(a: socket.socket, b: socket.socket) -> None:
        try:
            while data := a.recv(65536):
                b.sendall(data)
        except OSError:
            pass
        for s in (a, b):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)  # wakes the blocked accept() (close alone does not)
        except OSError:
            pass
        self.sock.close()
        with self.lock:
            conns, self.conns = self.conns, []
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def restore(self) -> None:
        self._listen()


def est(i: int) -> Estimate:
    return Estimate(i, "fused", i * 0.1, i * 0.1 + 0.1, 3000.0, 10.0, 14.0, "frtm", wheel="w1")


def test_server_unavailable_then_back(pg_database_url):
    url = make_url(pg_database_url)
    proxy = Proxy(url.host or "127.0.0.1", url.port or 5432)
    proxied = url.set(host="127.0.0.1", port=proxy.port).render_as_string(hide_password=False)
    engine = open_database(proxied)
    sid = start_session(engine, source="test")
    alerts: list[Alert] = []
    raised, cleared = threading.Event(), threading.Event()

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
        retry_max_s=0.1,
    ).start()
    try:
        w.submit_many(est(i) for i in range(300))
        assert w.flush(timeout=WAIT)
        proxy.cut()
        w.submit_many(est(i) for i in range(300, 1300))  # acquisition goes on
        assert raised.wait(WAIT), "no storage alert while the server is unreachable"
        assert w.status().failing and w.status().committed_revolutions == 300
        proxy.restore()
        assert w.flush(timeout=WAIT)
        assert cleared.wait(WAIT)
    finally:
        if proxy.sock.fileno() == -1:
            proxy.restore()
        assert w.stop(timeout=WAIT)
    with engine.connect() as conn:
        revs = list(conn.execute(select(m.RevolutionRow.revolution).order_by(m.RevolutionRow.id)).scalars())
        batches = conn.execute(select(func.sum(m.WriteBatch.revolutions))).scalar_one()
    assert revs == list(range(1300)) and batches == 1300  # nothing lost, nothing twice, in order
    assert [a.state for a in alerts] == ["open", "cleared"]
    engine.dispose()
    proxy.cut()
