"""Engines and schema management: SQLite by default, PostgreSQL by URL.

``open_database(target)`` is the one entry point: a bare path is a SQLite file (WAL,
``synchronous=NORMAL``, foreign keys on, a busy timeout); anything with ``://`` is a
SQLAlchemy URL (``postgresql+psycopg://user@host:port/db`` or ``sqlite:///path``).
The schema is created and upgraded with Alembic (:func:`upgrade`), programmatically: the
migration scripts ship inside this package.
"""

from __future__ import annotations

import errno
import logging
import sqlite3
from pathlib import Path

from sqlalchemy import Engine, create_engine, event, inspect
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError, OperationalError

from itire.errors import InputError, StorageError

log = logging.getLogger(__name__)

MIGRATIONS_DIR = Path(__file__).with_name("migrations")
DEFAULT_BUSY_TIMEOUT_MS = 5000


class DatabaseError(StorageError):
    """The database cannot be written or read (at run time). Exit code 1."""


class DatabaseUnavailable(InputError, StorageError):
    """A database named by the user cannot be opened (bad URL, no server, not an itire DB). Exit 2."""


def database_url(target: str | Path) -> str:
    """The SQLAlchemy URL of ``target``: a URL is returned as is, a path becomes ``sqlite:///ABS``."""
    s = str(target)
    if "://" in s:
        return s
    return f"sqlite:///{Path(s).expanduser().resolve()}"


def _redact(url: str) -> str:
    from itire.redact import redact_url

    return redact_url(url)


# --------------------------------------------------------------------------- error classification
#: SQLite primary result codes (https://sqlite.org/rescode.html) after which the same write may
#: succeed later: busy/locked (another writer), out of memory, I/O error, disk full, cannot
#: open, lock protocol, read-only (media remounted), so the batch is kept and retried.
#: BUSY LOCKED NOMEM READONLY IOERR FULL CANTOPEN PROTOCOL
SQLITE_RETRYABLE = frozenset({5, 6, 7, 8, 10, 13, 14, 15})
#: SQLite codes that the same data meets again: TOOBIG CONSTRAINT MISMATCH RANGE
SQLITE_PERMANENT = frozenset({18, 19, 20, 25})
#: PostgreSQL SQLSTATE classes (first two characters) and codes worth a retry: connection
#: exception, transaction rollback (serialization, deadlock), insufficient resources (disk full,
#: out of memory, too many connections), operator intervention (shutdown, cannot connect now,
#: query cancelled), system error (I/O), lock not available, read-only transaction (a standby
#: after a fail-over).
PG_RETRYABLE_CLASSES = frozenset({"08", "40", "53", "57", "58"})
PG_RETRYABLE_CODES = frozenset({"55P03", "25006"})
#: errno values of an OSError under the driver's exception (socket or file) worth a retry.
ERRNO_RETRYABLE = frozenset(
    {errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EROFS, errno.EAGAIN, errno.EINTR, errno.ECONNREFUSED,
     errno.ECONNRESET, errno.ECONNABORTED, errno.ETIMEDOUT, errno.EHOSTUNREACH, errno.ENETUNREACH,
     errno.ENETDOWN, errno.EPIPE, errno.ENOBUFS}
)  # fmt: skip


def _causes(exc: BaseException | None):
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        yield exc
        exc = exc.__cause__ or exc.__context__


def error_code(exc: BaseException) -> str | None:
    """A short name of the database error's code for messages: ``SQLITE_FULL``, ``sqlstate 53100``,
    ``ENOSPC``, or None when the driver gave none."""
    orig = getattr(exc, "orig", None) or exc
    for e in _causes(orig):
        if isinstance(e, sqlite3.Error) and getattr(e, "sqlite_errorname", None):
            return e.sqlite_errorname
        state = getattr(e, "sqlstate", None)
        if isinstance(state, str) and state:
            return f"sqlstate {state}"
        if isinstance(e, OSError) and e.errno:
            return errno.errorcode.get(e.errno, str(e.errno))
    return None


def is_retryable(exc: BaseException) -> bool:
    """Whether a failed database write may succeed if retried later (the data kept meanwhile).

    Decided by the driver's codes, never by the message text: SQLite's ``sqlite_errorcode``
    (its primary code, the low byte), psycopg's ``sqlstate`` (None when the connection was lost
    before the server answered), the ``errno`` of an ``OSError`` in the cause chain, and
    SQLAlchemy's ``connection_invalidated``. Without any code, a DBAPI ``OperationalError`` is
    retried (the database's state, not the data, is at fault) and anything else is not.
    """
    if getattr(exc, "connection_invalidated", False):
        return True
    orig = getattr(exc, "orig", None) or exc
    for e in _causes(orig):
        if isinstance(e, sqlite3.Error):
            code = getattr(e, "sqlite_errorcode", None)
            if code is not None:
                primary = code & 0xFF
                if primary in SQLITE_RETRYABLE:
                    return True
                if primary in SQLITE_PERMANENT:
                    return False
            break
        state = getattr(e, "sqlstate", None)
        if isinstance(state, str) and state:
            return state[:2] in PG_RETRYABLE_CLASSES or state in PG_RETRYABLE_CODES
        if _is_psycopg_error(e):
            # no SQLSTATE: the server never answered (connection refused, lost, timed out)
            return _is_psycopg_operational(e)
        if isinstance(e, OSError) and e.errno is not None:
            return e.errno in ERRNO_RETRYABLE
    from sqlalchemy.exc import OperationalError as SAOperationalError

    return isinstance(exc, SAOperationalError) or isinstance(orig, sqlite3.OperationalError)


def _is_psycopg_error(e: BaseException) -> bool:
    return type(e).__module__.startswith("psycopg")


def _is_psycopg_operational(e: BaseException) -> bool:
    try:
        import psycopg
    except ImportError:  # pragma: no cover
        return False
    return isinstance(e, psycopg.OperationalError | psycopg.InterfaceError)


def _sqlite_pragmas(busy_timeout_ms: int):
    def on_connect(dbapi_conn, _record) -> None:
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cur.close()

    return on_connect


def create_db_engine(target: str | Path, *, busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS) -> Engine:
    """An engine for ``target`` without touching the database (no connection yet).

    Raises
    ------
    DatabaseUnavailable
        When the URL is malformed or names a driver that is not installed.
    """
    url = database_url(target)
    try:
        parsed = make_url(url)
        if parsed.get_backend_name() == "sqlite":
            engine = create_engine(url, connect_args={"check_same_thread": False})
            event.listen(engine, "connect", _sqlite_pragmas(busy_timeout_ms))
        elif parsed.get_backend_name() == "postgresql":
            engine = create_engine(url, connect_args={"connect_timeout": 5}, pool_pre_ping=True)
        else:
            engine = create_engine(url)
    except (ArgumentError, NoSuchModuleError, ImportError) as exc:
        raise DatabaseUnavailable(f"{_redact(url)}: not a usable database URL ({exc})") from None
    return engine


def _first_line(exc: BaseException) -> str:
    orig = getattr(exc, "orig", None) or exc
    lines = [ln.strip() for ln in str(orig).strip().splitlines() if ln.strip()]
    return lines[0] if lines else type(orig).__name__


def open_database(
    target: str | Path, *, create: bool = True, busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS
) -> Engine:
    """Connect to ``target`` and bring its schema to the head revision.

    Parameters
    ----------
    target : a SQLite file path or a SQLAlchemy URL.
    create : create (or upgrade) the schema. When False (queries), the database must exist
        and already carry the itire schema.

    Raises
    ------
    DatabaseUnavailable
        One line naming the database when it cannot be connected to, is missing (``create``
        False) or is not an itire database.
    """
    url = database_url(target)
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite" and parsed.database not in (None, "", ":memory:"):
        path = Path(parsed.database)
        if not create and not path.exists():
            raise DatabaseUnavailable(f"{path}: no such database file")
        if create and not path.parent.is_dir():
            raise DatabaseUnavailable(f"{path}: directory {path.parent} does not exist")
    engine = create_db_engine(url, busy_timeout_ms=busy_timeout_ms)
    try:
        with engine.connect() as conn:
            tables = set(inspect(conn).get_table_names())
    except (OperationalError, DBAPIError) as exc:
        engine.dispose()
        raise DatabaseUnavailable(f"{_redact(url)}: cannot connect: {_first_line(exc)}") from None
    if create:
        try:
            upgrade(engine)
        except (OperationalError, DBAPIError) as exc:
            engine.dispose()
            raise DatabaseUnavailable(
                f"{_redact(url)}: cannot create the schema: {_first_line(exc)}"
            ) from None
    else:
        if "sessions" not in tables or "alembic_version" not in tables:
            engine.dispose()
            raise DatabaseUnavailable(f"{_redact(url)}: not an itire database (no sessions table)")
        _bring_to_head(engine, url)
    return engine


def _bring_to_head(engine: Engine, url: str) -> None:
    """An existing database: upgrade an older schema (migrations only add); refuse a newer one."""
    from alembic.script import ScriptDirectory

    rev = current_revision(engine)
    script = ScriptDirectory.from_config(alembic_config())
    head = script.get_current_head()
    if rev == head:
        return
    known = {r.revision for r in script.walk_revisions()}
    if rev not in known:
        engine.dispose()
        raise DatabaseUnavailable(
            f"{_redact(url)}: schema revision {rev!r} is unknown to this itire (head {head}):"
            " written by a newer version?"
        )
    log.warning("%s: upgrading the schema from revision %s to %s", _redact(url), rev, head)
    try:
        upgrade(engine)
    except (OperationalError, DBAPIError) as exc:
        engine.dispose()
        raise DatabaseUnavailable(
            f"{_redact(url)}: schema revision {rev} needs an upgrade to {head},"
            f" which failed: {_first_line(exc)}"
        ) from None


def alembic_config(engine: Engine | None = None):
    """An Alembic ``Config`` built in code: script location inside this package."""
    from alembic.config import Config

    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    if engine is not None:
        cfg.set_main_option(
            "sqlalchemy.url", engine.url.render_as_string(hide_password=False).replace("%", "%%")
        )
    return cfg


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Run the Alembic migrations on ``engine`` up to ``revision`` (in one transaction)."""
    from alembic import command

    cfg = alembic_config(engine)
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def current_revision(engine: Engine) -> str | None:
    """The database's Alembic revision, None for an empty database."""
    from alembic.runtime.migration import MigrationContext

    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


def head_revision() -> str:
    from alembic.script import ScriptDirectory

    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert head is not None
    return head
