"""The batching storage sink: its own thread, a bounded buffer, one executemany per batch.

Producers (the acquisition/estimation loop) call :meth:`StorageWriter.submit` which never
blocks and never touches the database: it appends to a bounded in-memory buffer. When the
bound is hit the oldest item is dropped (``overflow="drop_oldest"``, the default: the newest
data matter most to a running car) or the new one refused (``overflow="refuse"``), and a
counter says how many. The writer thread takes up to ``batch_size`` items, and writes them
in **one transaction**: a ``write_batches`` row (sequence and row counts), one bulk insert
of the revolutions (a DBAPI executemany of positional tuples, about twice the speed of Core
``insert()`` with dicts; ``COPY FROM STDIN`` on PostgreSQL), the flag updates of rows stored
before (:class:`FlagUpdate`), the DAQ events, the alert upserts.
So a batch is committed whole or not at all, and ``write_batches`` says what was committed.

A COMMIT whose reply is lost (the connection drops after the server committed) leaves the
writer in doubt: the next attempt of the same batch first looks up its ``(session, seq)`` row in
``write_batches``. Found with the batch's row counts, the batch is counted as committed (not
written twice) and the next batch takes the next number; found with other counts (a number
taken by someone else), the batch takes a fresh number after the highest one stored. Errors are
classified by the driver's codes (:func:`itire.storage.db.is_retryable`), never by their text.

When the database is locked, unreachable or full, the batch stays in the writer, the
transaction is retried with exponential backoff, producers go on filling the buffer, and a
``storage`` :class:`~itire.records.Alert` is raised through ``on_alert`` (and cleared, and
stored, once a write succeeds again). :meth:`stop` flushes everything that was accepted.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import Engine, bindparam, insert, update
from sqlalchemy.exc import IntegrityError, SQLAlchemyError

from itire.errors import StorageError
from itire.records import Alert, DaqEvent, Estimate
from itire.redact import redact_text
from itire.storage import models as m
from itire.storage.api import REVOLUTION_INSERT_COLUMNS, apply_alert, estimate_tuple, event_row, insert_sql
from itire.storage.db import DatabaseFileMissing, SqliteFileGuard, error_code, is_retryable

log = logging.getLogger(__name__)

_R = m.RevolutionRow.__table__.c
#: executemany statement of :class:`FlagUpdate` items (the (session, wheel, revolution) index finds the row)
_FLAG_UPDATE = (
    update(m.RevolutionRow)
    .where(_R.session_id == bindparam("b_sid"), _R.wheel == bindparam("b_wheel"),
           _R.revolution == bindparam("b_rev"), _R.channel == bindparam("b_channel"))
    .values(flags=bindparam("b_flags"))
)  # fmt: skip

#: the ``write_batches`` columns the writer fills (``id`` is generated)
_BATCH_COLUMNS = ("session_id", "seq", "revolutions", "events", "alerts", "committed_s")

STORAGE_RULE = "storage"
STORAGE_WHEEL = "*"


@dataclass(frozen=True, slots=True)
class RawStrainItem:
    """One revolution's raw strain for the ``raw_strain`` table (float32 BLOB)."""

    wheel: str
    channel: str
    revolution: int
    t_start_s: float
    sample_rate_hz: float
    strain_ue: np.ndarray


@dataclass(frozen=True, slots=True)
class FlagUpdate:
    """New ``flags`` for a revolution row stored earlier in this session (e.g. fusion's
    ``FLAG_OUTLIER`` verdict, known only once every sensor of the revolution is in). Applied
    after the batch's inserts; a row that is not stored (dropped at the bound) is left alone."""

    wheel: str
    channel: str
    revolution: int
    flags: int


@dataclass(frozen=True, slots=True)
class WriterStatus:
    """A snapshot of the writer's counters (items are estimates, events, alerts, raw strain)."""

    buffered: int  # items waiting in the buffer
    pending: int  # items in the batch being written/retried
    committed_batches: int
    committed_revolutions: int
    committed_events: int
    committed_alerts: int
    dropped: int  # oldest items dropped at the bound (drop_oldest)
    refused: int  # new items refused at the bound (refuse)
    rejected: int  # items of batches the database refused for good (not retryable)
    retries: int  # failed write attempts that were retried
    failing: bool  # the last write attempt failed
    last_error: str | None
    alive: bool


class StorageWriter:
    """Batching writer of one session's rows.

    Parameters
    ----------
    engine : SQLAlchemy engine (schema at head, see :func:`itire.storage.db.open_database`).
    session_id : the session the rows belong to.
    capacity : bound of the in-memory buffer, items. At most ``capacity + batch_size`` items
        are held in memory (the buffer plus the batch in flight).
    batch_size : items per transaction.
    flush_interval_s : longest time an item waits before its batch is written.
    overflow : ``"drop_oldest"`` or ``"refuse"`` at the bound.
    on_alert : called (on the writer thread) with the ``storage`` alert's state changes.
    on_commit : called (on the writer thread) with ``(seq, n_items)`` after each commit.
    retry_initial_s, retry_max_s : exponential backoff between failed attempts.
    """

    def __init__(
        self,
        engine: Engine,
        session_id: int,
        *,
        capacity: int = 200_000,
        batch_size: int = 10_000,
        flush_interval_s: float = 0.25,
        overflow: str = "drop_oldest",
        on_alert: Callable[[Alert], None] | None = None,
        on_commit: Callable[[int, int], None] | None = None,
        retry_initial_s: float = 0.05,
        retry_max_s: float = 5.0,
        first_seq: int | None = None,
    ) -> None:
        if overflow not in ("drop_oldest", "refuse"):
            raise ValueError(f"overflow: expected 'drop_oldest' or 'refuse', got {overflow!r}")
        if capacity < 1 or batch_size < 1:
            raise ValueError("capacity and batch_size must be >= 1")
        self.engine = engine
        self.session_id = int(session_id)
        self.capacity = int(capacity)
        self.batch_size = int(batch_size)
        self.flush_interval_s = float(flush_interval_s)
        self.overflow = overflow
        self.on_alert = on_alert
        self.on_commit = on_commit
        self.retry_initial_s = float(retry_initial_s)
        self.retry_max_s = float(retry_max_s)

        self._buf: deque[Any] = deque()
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)  # notified when items are done
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._abort = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._seq = first_seq
        self._guard: SqliteFileGuard | None = None  # a SQLite file deleted/renamed while in use
        self._in_doubt = False  # an attempt of the current batch failed: it may have been committed
        self.recovered_commits = 0  # batches found committed after a lost COMMIT reply
        self._urgent = False  # a flush() is waiting: do not wait for the batch to fill
        # counters (guarded by _lock)
        self._accepted = 0
        self._done = 0  # committed + dropped + rejected
        self._pending = 0
        self._batches = 0
        self._revs = 0
        self._events = 0
        self._alerts = 0
        self._dropped = 0
        self._refused = 0
        self._rejected = 0
        self._retries = 0
        self._failing = False
        self._last_error: str | None = None
        self._own_alerts: list[Alert] = []  # the storage alert, stored with the next batch
        self._episode: dict[str, Any] | None = None

    # ------------------------------------------------------------------ producer side
    def submit(self, item: Estimate | DaqEvent | Alert | RawStrainItem | FlagUpdate) -> bool:
        """Queue one record; never blocks. False when refused at the bound (``overflow="refuse"``)."""
        with self._lock:
            if len(self._buf) >= self.capacity:
                if self.overflow == "refuse":
                    self._refused += 1
                    return False
                self._buf.popleft()
                self._dropped += 1
                self._done += 1
                self._cond.notify_all()
            self._buf.append(item)
            self._accepted += 1
            n = len(self._buf)
        if n >= self.batch_size:
            self._wake.set()
        return True

    def submit_many(self, items: Iterable[Estimate | DaqEvent | Alert | RawStrainItem | FlagUpdate]) -> int:
        """Queue several records; returns how many were accepted."""
        return sum(1 for it in items if self.submit(it))

    def wake(self) -> None:
        """Write what is buffered now, without waiting for the batch to fill; never blocks.

        For a producer whose rows are latency-sensitive (the live service after each revolution);
        a write already in progress finishes first, the buffered items follow in the next batch.
        """
        with self._lock:
            if self._buf:
                self._urgent = True
        self._wake.set()

    # ------------------------------------------------------------------ control
    def start(self) -> StorageWriter:
        if self._thread is not None:
            raise RuntimeError("writer already started")
        if self._seq is None:
            self._seq = self._next_seq()
        try:
            self._guard = SqliteFileGuard.for_engine(self.engine)
        except (OSError, sqlite3.Error) as exc:
            log.warning("storage: cannot watch the database file: %s", exc)
        self._thread = threading.Thread(
            target=self._run, name=f"storage-writer-{self.session_id}", daemon=True
        )
        self._thread.start()
        return self

    def __enter__(self) -> StorageWriter:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until every item accepted so far is committed (or dropped); False on timeout."""
        self.check()
        with self._lock:
            target = self._accepted
            self._urgent = True
        self._wake.set()
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cond:
            while self._done < target:
                if self._error is not None or not (self._thread and self._thread.is_alive()):
                    break
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._wake.set()
                self._cond.wait(remaining if remaining is not None else 0.5)
            ok = self._done >= target
        self.check()
        return ok

    def stop(self, timeout: float | None = 30.0) -> bool:
        """Write everything accepted, then stop the thread. True when nothing was left unwritten.

        If the database stays unavailable for ``timeout`` seconds, the writer gives up and the
        items still held are lost (``status()`` tells how many).
        """
        if self._thread is None:
            return True
        self._stopping.set()
        self._wake.set()
        self._thread.join(timeout)
        if self._thread.is_alive():
            self._abort.set()
            self._wake.set()
            # a write in progress ends with its driver's timeout (busy_timeout, connect_timeout);
            # past that the (daemon) thread is left behind rather than blocking the stop
            self._thread.join(min(5.0, max(1.0, timeout or 0.0)))
        if self._guard is not None:  # the file may have gone after the last batch
            try:
                self._check_file()
            except Exception as exc:
                log.error("storage: %s", exc)
            self._guard.close()
        with self._lock:
            left = len(self._buf) + self._pending
        if left:
            log.error("storage writer stopped with %d items unwritten: %s", left, self._last_error)
        self.check()
        return left == 0

    def check(self) -> None:
        """Re-raise a failure of the writer thread (a bug, not a database condition)."""
        if self._error is not None:
            raise StorageError(f"storage writer thread failed: {self._error!r}") from self._error

    def status(self) -> WriterStatus:
        with self._lock:
            return WriterStatus(
                buffered=len(self._buf),
                pending=self._pending,
                committed_batches=self._batches,
                committed_revolutions=self._revs,
                committed_events=self._events,
                committed_alerts=self._alerts,
                dropped=self._dropped,
                refused=self._refused,
                rejected=self._rejected,
                retries=self._retries,
                failing=self._failing,
                last_error=self._last_error,
                alive=bool(self._thread and self._thread.is_alive()),
            )

    # ------------------------------------------------------------------ writer thread
    def _next_seq(self) -> int:
        from sqlalchemy import func, select

        with self.engine.connect() as conn:
            last = conn.execute(
                select(func.max(m.WriteBatch.seq)).where(m.WriteBatch.session_id == self.session_id)
            ).scalar()
        return 0 if last is None else int(last) + 1

    def _take(self) -> list[Any]:
        with self._lock:
            n = min(self.batch_size, len(self._buf))
            items = [self._buf.popleft() for _ in range(n)]
            self._pending = n
            if not self._buf:
                self._urgent = False
        return items

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # surfaced by check()/flush()/stop()
            log.exception("storage writer thread failed")
            self._error = exc
            with self._cond:
                self._cond.notify_all()

    def _loop(self) -> None:
        batch: list[Any] = []
        delay = self.retry_initial_s
        while True:
            if not batch:
                with self._lock:
                    n = len(self._buf)
                    urgent = self._urgent
                if n == 0 and not self._own_alerts:
                    if self._stopping.is_set():
                        return
                    self._wake.wait(self.flush_interval_s)
                    self._wake.clear()
                    continue
                if n < self.batch_size and not urgent and not self._stopping.is_set():
                    # let a batch fill up to batch_size or for flush_interval_s
                    self._wake.wait(self.flush_interval_s)
                    self._wake.clear()
                batch = self._take()
            try:
                self._write(batch)
            except (SQLAlchemyError, DatabaseFileMissing) as exc:
                if isinstance(exc, DatabaseFileMissing) or is_retryable(exc):
                    self._in_doubt = True
                    self._failed(exc)
                    if self._abort.wait(delay):
                        return
                    delay = min(delay * 2.0, self.retry_max_s)
                    continue
                # refused for good (constraint, bad data): do not block the rest
                self._in_doubt = False
                self._reject(batch, exc)
                batch = []
                continue
            batch = []
            delay = self.retry_initial_s

    def _check_file(self) -> None:
        """The SQLite file still in place (else rebuilt, with a ``storage`` alert): see SqliteFileGuard."""
        assert self._guard is not None
        msg = self._guard.check()
        if msg is None:
            return
        now = time.time()
        alert = Alert(rule=STORAGE_RULE, wheel=STORAGE_WHEEL, severity="critical", state="open",
                      first_seen_s=now, last_seen_s=now, count=1, value=0.0, message=msg)  # fmt: skip
        self._own_alerts.append(alert)  # stored in the rebuilt file with the next batch ...
        self._emit(alert)
        with self._lock:
            self._failing = True  # ... and cleared once that batch is committed
            self._last_error = msg
        st = self.status()
        self._episode = {"first": time.time(), "failures": 1, "dropped0": st.dropped, "refused0": st.refused,
                         "cause": msg}  # fmt: skip

    def _write(self, batch: list[Any]) -> None:
        if self._guard is not None:
            self._check_file()
        sid = self.session_id
        seq = self._seq
        assert seq is not None
        revs: list[tuple] = []
        events: list[dict[str, Any]] = []
        alerts: list[Alert] = []
        raws: list[dict[str, Any]] = []
        flag_updates: list[dict[str, Any]] = []
        for it in batch:
            if isinstance(it, Estimate):
                revs.append(estimate_tuple(it, sid, seq))
            elif isinstance(it, DaqEvent):
                events.append(event_row(it, sid))
            elif isinstance(it, Alert):
                alerts.append(it)
            elif isinstance(it, RawStrainItem):
                data = np.ascontiguousarray(it.strain_ue, dtype="<f4")
                raws.append(
                    {
                        "session_id": sid,
                        "wheel": it.wheel,
                        "channel": it.channel,
                        "revolution": int(it.revolution),
                        "t_start_s": float(it.t_start_s),
                        "sample_rate_hz": float(it.sample_rate_hz),
                        "n_samples": int(data.size),
                        "strain_f32": data.tobytes(),
                    }
                )
            elif isinstance(it, FlagUpdate):
                flag_updates.append(
                    {"b_sid": sid, "b_wheel": it.wheel, "b_channel": it.channel, "b_rev": int(it.revolution),
                     "b_flags": int(it.flags)}
                )  # fmt: skip
            else:
                raise TypeError(f"storage writer: cannot store {type(it).__name__}")
        own = list(self._own_alerts)
        counts = (len(revs), len(events), len(alerts) + len(own))
        if self._in_doubt:  # the last attempt may have committed before its reply was lost
            stored = self._stored_counts(seq)
            if stored == counts:
                log.warning("storage: batch %d was committed by an earlier attempt whose reply was lost", seq)
                self.recovered_commits += 1
                self._committed(batch, seq, revs, events, alerts, own)
                return
            if stored is not None:  # the number is taken by other rows: take a fresh one
                seq = self._seq = self._next_seq()
                revs = [(r[0], seq, *r[2:]) for r in revs]
        try:
            self._insert_batch(seq, counts, revs, flag_updates, events, raws, alerts + own)
        except IntegrityError as exc:
            stored = self._stored_counts(seq)
            if stored is None:
                raise
            if stored == counts:  # ours, committed before (a reply lost without an error seen)
                self.recovered_commits += 1
                self._committed(batch, seq, revs, events, alerts, own)
                return
            log.warning("storage: batch number %d is taken (%s): renumbering", seq, _one_line(exc))
            seq = self._seq = self._next_seq()
            revs = [(r[0], seq, *r[2:]) for r in revs]
            self._insert_batch(seq, counts, revs, flag_updates, events, raws, alerts + own)
        self._committed(batch, seq, revs, events, alerts, own)

    def _stored_counts(self, seq: int) -> tuple[int, int, int] | None:
        """The (revolutions, events, alerts) of the stored ``write_batches`` row ``seq``, None if none."""
        from sqlalchemy import select

        with self.engine.connect() as conn:
            row = conn.execute(
                select(m.WriteBatch.revolutions, m.WriteBatch.events, m.WriteBatch.alerts).where(
                    (m.WriteBatch.session_id == self.session_id) & (m.WriteBatch.seq == seq)
                )
            ).first()
        return None if row is None else (int(row[0]), int(row[1]), int(row[2]))

    def _insert_batch(self, seq, counts, revs, flag_updates, events, raws, alerts) -> None:
        with self.engine.begin() as conn:
            # a positional driver-level INSERT: Core's insert().values() built, keyed and looked up
            # in the compiled cache per batch cost ~4x this statement's own execution
            row = (self.session_id, seq, counts[0], counts[1], counts[2], time.time())
            conn.exec_driver_sql(insert_sql(conn, "write_batches", _BATCH_COLUMNS), row)
            if revs:
                _insert_revolutions(conn, revs)
            if flag_updates:
                conn.execute(_FLAG_UPDATE, flag_updates)
            if events:
                conn.execute(insert(m.DaqEventRow), events)
            if raws:
                conn.execute(insert(m.RawStrain), raws)
            for a in alerts:
                apply_alert(conn, self.session_id, a)

    def _committed(self, batch, seq, revs, events, alerts, own) -> None:
        self._in_doubt = False
        self._seq = seq + 1
        del self._own_alerts[: len(own)]
        was_failing = self._failing
        with self._cond:
            self._batches += 1
            self._revs += len(revs)
            self._events += len(events)
            self._alerts += len(alerts)
            self._done += len(batch)
            self._pending = 0
            self._failing = False
            self._cond.notify_all()
        if was_failing:
            self._recovered()
        if self.on_commit is not None:
            self.on_commit(seq, len(batch))

    # ------------------------------------------------------------------ storage alert
    def _storage_alert(self, state: str, message: str) -> Alert:
        ep = self._episode or {}
        st = self.status()
        return Alert(
            rule=STORAGE_RULE,
            wheel=STORAGE_WHEEL,
            severity="critical",
            state=state,
            first_seen_s=ep.get("first", time.time()),
            last_seen_s=time.time(),
            count=int(ep.get("failures", 0)),
            value=float(st.buffered + st.pending),
            message=message,
            extra={
                "buffered": float(st.buffered + st.pending),
                "dropped": float(st.dropped - ep.get("dropped0", 0)),
                "refused": float(st.refused - ep.get("refused0", 0)),
            },
        )

    def _failed(self, exc: BaseException) -> None:
        msg = _one_line(exc)
        with self._lock:
            self._retries += 1
            self._failing = True
            self._last_error = msg
        first = self._episode is None
        if first:
            st = self.status()
            self._episode = {
                "first": time.time(),
                "failures": 0,
                "dropped0": st.dropped,
                "refused0": st.refused,
                "cause": msg,
            }
        assert self._episode is not None
        self._episode["failures"] += 1
        if first:
            log.warning("storage: write failed, buffering and retrying: %s", msg)
            self._emit(self._storage_alert("open", f"database write failed, buffering and retrying: {msg}"))

    def _recovered(self) -> None:
        cause = (self._episode or {}).get("cause")
        alert = self._storage_alert(
            "cleared",
            f"database writes recovered after {self._episode_failures()} failures"
            + (f" ({cause})" if cause else ""),
        )
        log.warning("storage: %s", alert.message)
        self._episode = None
        self._own_alerts.append(alert)  # stored with the next batch
        self._wake.set()
        self._emit(alert)

    def _episode_failures(self) -> int:
        return int((self._episode or {}).get("failures", 0))

    def _reject(self, batch: list[Any], exc: BaseException) -> None:
        msg = _one_line(exc)
        log.error("storage: batch of %d items refused by the database, dropped: %s", len(batch), msg)
        with self._cond:
            self._rejected += len(batch)
            self._done += len(batch)
            self._pending = 0
            self._last_error = msg
            self._cond.notify_all()
        self._emit(
            Alert(
                rule=STORAGE_RULE,
                wheel=STORAGE_WHEEL,
                severity="critical",
                state="open",
                first_seen_s=time.time(),
                last_seen_s=time.time(),
                count=len(batch),
                value=float(len(batch)),
                message=f"database refused a batch of {len(batch)} items: {msg}",
            )
        )

    def _emit(self, alert: Alert) -> None:
        if self.on_alert is not None:
            try:
                self.on_alert(alert)
            except Exception:  # a broken callback must not stop the storage
                log.exception("storage: on_alert callback failed")


def _insert_revolutions(conn, rows: list[tuple]) -> None:
    """One bulk insert of revolution tuples inside the caller's transaction.

    PostgreSQL (psycopg 3): ``COPY ... FROM STDIN`` (several times executemany's speed);
    elsewhere one DBAPI executemany of positional tuples (~2x Core ``insert()`` with dicts).
    """
    if conn.dialect.name == "postgresql" and conn.dialect.driver == "psycopg":
        cols = ", ".join(REVOLUTION_INSERT_COLUMNS)
        with conn.connection.driver_connection.cursor() as cur:
            with cur.copy(f"COPY revolutions ({cols}) FROM STDIN") as copy:
                for row in rows:
                    copy.write_row(row)
        return
    conn.exec_driver_sql(insert_sql(conn, "revolutions", REVOLUTION_INSERT_COLUMNS), rows)


def _one_line(exc: BaseException) -> str:
    """The error's first line, with its code (``SQLITE_FULL``, ``sqlstate 08006``) and no secret."""
    orig = getattr(exc, "orig", None) or exc
    lines = [ln.strip() for ln in str(orig).splitlines() if ln.strip()]
    text = redact_text(lines[0] if lines else type(orig).__name__)
    code = error_code(exc)
    return f"{text} [{code}]" if code else text
