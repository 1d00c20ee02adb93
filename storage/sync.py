"""Copy sessions from one itire database to another (the car's SQLite into the team's PostgreSQL).

A session is identified across databases by its ``uuid`` (revision 4), not by its id, which is
local to each database. :func:`sync_session` copies one session with every row that refers to
it: the session row itself and the rows of every table with a foreign key to ``sessions``
(wheels, write batches, revolutions, DAQ events, alerts, recordings, raw strain). The tables and
their columns are taken from the SQLAlchemy models' metadata, so a column added by a later
migration is copied without a change here.

Per source session, against the target:

* **new** (its uuid is not in the target): inserted with all its rows — ``copied``;
* **unchanged**: the source session is not ``open``, and its row and its number of rows in each
  table (write batches by sequence included) equal the target's — nothing is written;
* **changed** (still ``open`` at the last sync, closed since, repaired to ``aborted``...): its
  target rows are replaced by the source's — ``updated``. A live session's stored rows are
  not append-only (alerts are upserted as they clear, the fusion's outlier verdict updates a
  stored row's flags), so a changed session is copied whole rather than from its last batch.

Each session is written in one target transaction: an interrupted sync leaves every session
either complete or absent (or as it was), and running it again completes it without doubling
anything. Source rows are streamed in chunks (``chunk_rows``).
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from sqlalchemy import Engine, Table, delete, func, insert, select, update

from itire.storage import models as m

SESSIONS: Table = m.Session.__table__  # type: ignore[assignment]
DEFAULT_CHUNK_ROWS = 5000


def child_tables() -> tuple[Table, ...]:
    """The tables whose rows belong to a session (a foreign key to ``sessions.id``), in dependency order."""
    return tuple(
        t for t in m.Base.metadata.sorted_tables if any(fk.column.table is SESSIONS for fk in t.foreign_keys)
    )


def _copied_columns(table: Table) -> list[str]:
    return [c.name for c in table.columns if not c.primary_key]


@dataclass(frozen=True, slots=True)
class SessionSync:
    """What :func:`sync_session` did with one session.

    ``action`` is ``"copied"`` (new in the target), ``"updated"`` (replaced) or ``"unchanged"``;
    ``rows`` counts the rows written per table (empty when unchanged).
    """

    uuid: str
    source_id: int
    target_id: int
    action: str
    rows: dict[str, int] = field(default_factory=dict)


@dataclass(slots=True)
class SyncTotals:
    """Counts over a whole sync (see :meth:`add`)."""

    sessions: int = 0
    copied: int = 0
    updated: int = 0
    unchanged: int = 0
    rows: dict[str, int] = field(default_factory=dict)

    def add(self, s: SessionSync) -> None:
        self.sessions += 1
        if s.action == "copied":
            self.copied += 1
        elif s.action == "updated":
            self.updated += 1
        else:
            self.unchanged += 1
        for k, v in s.rows.items():
            self.rows[k] = self.rows.get(k, 0) + v


def source_sessions(source: Engine) -> list[tuple[int, str]]:
    """``(id, uuid)`` of the source's sessions in id order; a session without a uuid gets one.

    Sessions created through :func:`itire.storage.api.start_session` (or migrated by revision
    4) already have one; a row inserted by hand without it is given one here, in the source,
    so that it keeps its identity across syncs.
    """
    with source.begin() as conn:
        missing = conn.execute(select(SESSIONS.c.id).where(SESSIONS.c.uuid.is_(None))).scalars().all()
        for sid in missing:
            conn.execute(update(SESSIONS).where(SESSIONS.c.id == sid).values(uuid=str(uuid.uuid4())))
        rows = conn.execute(select(SESSIONS.c.id, SESSIONS.c.uuid).order_by(SESSIONS.c.id)).all()
    return [(int(i), str(u)) for i, u in rows]


def _session_values(conn, session_id: int) -> dict:
    row = conn.execute(select(SESSIONS).where(SESSIONS.c.id == session_id)).mappings().one()
    return {k: row[k] for k in _copied_columns(SESSIONS)}


def _counts(conn, session_id: int) -> dict[str, int]:
    return {
        t.name: int(
            conn.execute(select(func.count()).select_from(t).where(t.c.session_id == session_id)).scalar_one()
        )
        for t in child_tables()
    }


def _stream(conn, table: Table, session_id: int, target_id: int, chunk_rows: int) -> Iterator[list[dict]]:
    """The session's rows of ``table`` in chunks, as insert parameters for session ``target_id``."""
    names = _copied_columns(table)
    result = conn.execution_options(yield_per=chunk_rows).execute(
        select(*(table.c[n] for n in names))
        .where(table.c.session_id == session_id)
        .order_by(*table.primary_key.columns)
    )
    for part in result.partitions():
        chunk = [dict(zip(names, r, strict=True)) for r in part]
        for d in chunk:
            d["session_id"] = target_id
        yield chunk


def sync_session(
    source: Engine,
    target: Engine,
    source_id: int,
    *,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    after_table: Callable[[str, int], None] | None = None,
) -> SessionSync:
    """Bring the target's copy of source session ``source_id`` up to date (one target transaction).

    Parameters
    ----------
    source, target : engines of two itire databases at the head revision.
    source_id : the session's id in the source.
    chunk_rows : rows fetched and inserted per round trip.
    after_table : called with ``(table name, rows written)`` after each table, inside the
        target transaction (an exception there rolls the whole session back).
    """
    with source.connect() as src:
        values = _session_values(src, source_id)
        key = values["uuid"]
        if key is None:
            raise ValueError(f"source session {source_id} has no uuid (call source_sessions first)")
        src_counts = _counts(src, source_id)
        with target.begin() as dst:
            tid = dst.execute(select(SESSIONS.c.id).where(SESSIONS.c.uuid == key)).scalar()
            if tid is not None:
                if (
                    values["status"] != "open"
                    and _session_values(dst, tid) == values
                    and _counts(dst, tid) == src_counts
                ):
                    return SessionSync(key, source_id, int(tid), "unchanged")
                for t in reversed(child_tables()):
                    dst.execute(delete(t).where(t.c.session_id == tid))
                dst.execute(update(SESSIONS).where(SESSIONS.c.id == tid).values(**values))
                action = "updated"
            else:
                tid = dst.execute(insert(SESSIONS).values(**values).returning(SESSIONS.c.id)).scalar_one()
                action = "copied"
            written: dict[str, int] = {}
            for t in child_tables():
                n = 0
                for chunk in _stream(src, t, source_id, tid, chunk_rows):
                    dst.execute(insert(t), chunk)
                    n += len(chunk)
                written[t.name] = n
                if after_table is not None:
                    after_table(t.name, n)
    return SessionSync(key, source_id, int(tid), action, written)


def sync(
    source: Engine,
    target: Engine,
    *,
    chunk_rows: int = DEFAULT_CHUNK_ROWS,
    on_session: Callable[[SessionSync], None] | None = None,
    after_table: Callable[[str, int], None] | None = None,
) -> SyncTotals:
    """Sync every session of ``source`` into ``target``, oldest first; returns the totals.

    ``on_session`` is called after each session's transaction is committed (progress);
    ``after_table`` as in :func:`sync_session`.
    """
    totals = SyncTotals()
    for sid, _ in source_sessions(source):
        s = sync_session(source, target, sid, chunk_rows=chunk_rows, after_table=after_table)
        totals.add(s)
        if on_session is not None:
            on_session(s)
    return totals
