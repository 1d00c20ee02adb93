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
import os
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


def _sqlite_pragmas(busy_timeout_ms: int, readonly: bool = False):
    def on_connect(dbapi_conn, _record) -> None:
        cur = dbapi_conn.cursor()
        if readonly:
            cur.execute("PRAGMA query_only=ON")
        else:
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cur.close()

    return on_connect


def _pg_readonly(dbapi_conn, _record) -> None:
    """Every transaction of this PostgreSQL session is read-only (the server refuses writes)."""
    autocommit = dbapi_conn.autocommit
    dbapi_conn.autocommit = True
    try:
        with dbapi_conn.cursor() as cur:
            cur.execute("SET SESSION CHARACTERISTICS AS TRANSACTION READ ONLY")
    finally:
        dbapi_conn.autocommit = autocommit


def _sqlite_creator(path: str, *, readonly: bool = False, immutable: bool = False):
    """Connections that never create the file (``mode=rw``/``mode=ro``): a database file deleted
    while in use is not silently replaced by an empty one (see :class:`SqliteFileGuard`)."""
    from urllib.parse import quote

    mode = "ro" if readonly else "rw"
    uri = f"file:{quote(path)}?mode={mode}" + ("&immutable=1" if immutable else "")

    def creator():
        return sqlite3.connect(uri, uri=True, check_same_thread=False)

    return creator


def create_db_engine(
    target: str | Path,
    *,
    busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS,
    readonly: bool = False,
    immutable: bool = False,
) -> Engine:
    """An engine for ``target`` (no connection yet; a missing SQLite file is created empty unless
    ``readonly``).

    ``readonly``: SQLite connections open with ``mode=ro`` (``immutable=1`` too with
    ``immutable``: media that cannot change, nothing is locked or written, not even ``-shm``);
    PostgreSQL sessions are ``default_transaction_read_only``. Writable SQLite connections use
    ``mode=rw``: they never create the file (a file deleted while in use is noticed, not
    replaced by an empty one).

    Raises
    ------
    DatabaseUnavailable
        When the URL is malformed or names a driver that is not installed.
    """
    url = database_url(target)
    try:
        parsed = make_url(url)
        if parsed.get_backend_name() == "sqlite":
            path = parsed.database
            if path in (None, "", ":memory:") or path.startswith("file:") or parsed.query:
                engine = create_engine(url, connect_args={"check_same_thread": False})
            else:
                if not readonly and not Path(path).exists() and Path(path).parent.is_dir():
                    sqlite3.connect(path).close()  # the one place a database file is created
                creator = _sqlite_creator(path, readonly=readonly, immutable=immutable)
                engine = create_engine(url, creator=creator)
            event.listen(engine, "connect", _sqlite_pragmas(busy_timeout_ms, readonly=readonly))
        elif parsed.get_backend_name() == "postgresql":
            engine = create_engine(url, connect_args={"connect_timeout": 5}, pool_pre_ping=True)
            if readonly:
                event.listen(engine, "connect", _pg_readonly)
        else:
            engine = create_engine(url)
    except (ArgumentError, NoSuchModuleError, ImportError) as exc:
        raise DatabaseUnavailable(f"{_redact(url)}: not a usable database URL ({exc})") from None
    return engine


def _first_line(exc: BaseException) -> str:
    orig = getattr(exc, "orig", None) or exc
    lines = [ln.strip() for ln in str(orig).strip().splitlines() if ln.strip()]
    return lines[0] if lines else type(orig).__name__


def _readonly_media(path: Path) -> bool:
    """Whether ``path``'s directory cannot be written (a read-only mount, or no write permission):
    SQLite must then open the file ``immutable`` (it cannot create the ``-shm`` file)."""
    try:
        if os.statvfs(path.parent).f_flag & os.ST_RDONLY:
            return True
    except OSError:
        pass
    return not os.access(path.parent, os.W_OK)


def open_database(
    target: str | Path,
    *,
    create: bool = True,
    busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS,
) -> Engine:
    """Connect to ``target``; with ``create`` (the default) create it or bring its schema to head.

    Parameters
    ----------
    target : a SQLite file path or a SQLAlchemy URL.
    create : create (or upgrade) the schema. When False (queries, reports: every reader), the
        database is opened **read-only** and never migrated: SQLite with ``mode=ro`` (and
        ``immutable=1`` on read-only media or in a directory this process cannot write),
        PostgreSQL with read-only transactions. It must exist and carry this itire's schema
        revision; an older revision is refused with a message saying how to upgrade it (any
        writing command, e.g. ``itire run`` or ``itire estimate --db``, or
        :func:`upgrade_database`), a newer one as written by a newer itire.

    Raises
    ------
    DatabaseUnavailable
        One line naming the database when it cannot be connected to, is missing (``create``
        False) or is not an itire database of this schema revision.
    """
    url = database_url(target)
    parsed = make_url(url)
    immutable = False
    if parsed.get_backend_name() == "sqlite" and parsed.database not in (None, "", ":memory:"):
        path = Path(parsed.database)
        if not create and not path.exists():
            raise DatabaseUnavailable(f"{path}: no such database file")
        if create and not path.parent.is_dir():
            raise DatabaseUnavailable(f"{path}: directory {path.parent} does not exist")
        if not create and _readonly_media(path):
            immutable = True
            wal = path.with_name(path.name + "-wal")
            if wal.exists() and wal.stat().st_size > 0:
                log.warning("%s: on read-only media its -wal file is not read: the last transactions"
                            " may be missing (close the logger cleanly before unmounting)", path)  # fmt: skip
    engine = create_db_engine(url, busy_timeout_ms=busy_timeout_ms, readonly=not create, immutable=immutable)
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
        _check_revision(engine, url)
    return engine


def upgrade_database(target: str | Path) -> str:
    """Bring an existing database's schema to this itire's head (migrations only add); returns the head."""
    engine = open_database(target, create=True)
    try:
        return current_revision(engine) or head_revision()
    finally:
        engine.dispose()


def _check_revision(engine: Engine, url: str) -> None:
    """A read-only open: the schema must be at this itire's head; never migrated here."""
    from alembic.script import ScriptDirectory

    rev = current_revision(engine)
    script = ScriptDirectory.from_config(alembic_config())
    head = script.get_current_head()
    if rev == head:
        return
    known = {r.revision for r in script.walk_revisions()}
    engine.dispose()
    if rev not in known:
        raise DatabaseUnavailable(
            f"{_redact(url)}: schema revision {rev!r} is unknown to this itire (head {head}):"
            " written by a newer version? Read it with that version."
        )
    raise DatabaseUnavailable(
        f"{_redact(url)}: schema revision {rev} is older than this itire's ({head}); read-only"
        " commands never upgrade a database: upgrade it with a writing command on it (itire run,"
        " itire estimate --db) or itire.storage.db.upgrade_database(), or read it with the itire"
        " that wrote it"
    )


# --------------------------------------------------------------------------- file identity
class DatabaseFileLost(StorageError):
    """The SQLite file was replaced by another file while in use: the writer stops (exit 1)."""


class DatabaseFileMissing(StorageError):
    """The SQLite file vanished and could not be recreated yet (retried, like a full disk)."""


class SqliteFileGuard:
    """Notices a SQLite database file deleted or renamed while the logger writes to it.

    Design: SQLite connections keep using the open file (inode) whatever happens to its name,
    so a deleted file goes on taking commits that vanish with the process, and a renamed one
    goes on filling the file under its new name while the configured path stays empty. The
    guard keeps one extra read connection on the file it opened (so that inode and its WAL
    stay readable) and compares ``(st_dev, st_ino)`` of the path with it before every batch
    (one ``stat``):

    * same file: nothing to do;
    * no file at the path (deleted or renamed): the database is rebuilt at the path from the
      still-open file with ``VACUUM INTO`` (a consistent copy including every committed
      transaction, WAL included; written to a temporary name, then ``link``-ed into place, so
      never over a file that appeared meanwhile), the pool is disposed (its connections still
      point at the old file), stale ``-wal``/``-shm`` of the old file are removed, and writing
      goes on into the rebuilt file: nothing is lost, a ``storage`` alert says what happened.
      When the copy cannot be made (disk full, directory gone) :class:`DatabaseFileMissing`
      is raised and retried like any storage failure (the rows stay buffered);
    * another file at the path (replaced by someone): writing into either would mix
      sessions, so :class:`DatabaseFileLost` is raised, the writer thread fails and the
      service exits 1 for systemd (the rows buffered in memory are reported as lost).

    Writable connections are opened with ``mode=rw`` (:func:`create_db_engine`), so a new
    connection never creates an empty file at the path before the guard looks.
    """

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self.path = Path(engine.url.database)
        self._keeper: sqlite3.Connection | None = None
        self.ident: tuple[int, int] | None = None
        self.rebuilt = 0
        self._open_keeper()

    @classmethod
    def for_engine(cls, engine: Engine) -> SqliteFileGuard | None:
        """A guard for a writable engine on a SQLite file, None for anything else."""
        url = engine.url
        if url.get_backend_name() != "sqlite" or url.database in (None, "", ":memory:"):
            return None
        if str(url.database).startswith("file:") or not Path(url.database).exists():
            return None
        return cls(engine)

    def _open_keeper(self) -> None:
        from urllib.parse import quote

        st = os.stat(self.path)
        uri = f"file:{quote(str(self.path))}?mode=ro"
        self._keeper = sqlite3.connect(uri, uri=True, check_same_thread=False)
        self._keeper.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()  # open it now
        self.ident = (st.st_dev, st.st_ino)

    def _where_now(self) -> str:
        """Where the open file is now ("deleted", or its new name), from /proc/self/fd (Linux)."""
        try:
            for fd in os.listdir("/proc/self/fd"):
                link = f"/proc/self/fd/{fd}"
                try:
                    st = os.stat(link)
                except OSError:
                    continue
                if (st.st_dev, st.st_ino) == self.ident:
                    target = os.readlink(link)
                    gone = st.st_nlink == 0 or target.endswith(" (deleted)")
                    return "deleted" if gone else f"renamed to {target}"
        except OSError:
            pass
        return "deleted or renamed"

    def check(self) -> str | None:
        """None when the file at the path is the one in use; else a description of the rebuild."""
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            st = None
        if st is not None and (st.st_dev, st.st_ino) == self.ident:
            return None
        where = self._where_now()
        if st is not None:
            raise DatabaseFileLost(
                f"{self.path}: the database file was replaced by another file while in use (the one in"
                f" use was {where}); stopping rather than mixing sessions"
            )
        tmp = self.path.with_name(f".{self.path.name}.rebuild-{os.getpid()}")
        try:
            tmp.unlink(missing_ok=True)
            assert self._keeper is not None
            self._keeper.execute("VACUUM INTO ?", (str(tmp),))
        except (sqlite3.Error, OSError) as exc:
            tmp.unlink(missing_ok=True)
            raise DatabaseFileMissing(
                f"{self.path}: the database file was {where} while in use and cannot be rebuilt yet: {exc}"
            ) from exc
        self.engine.dispose()  # pooled connections point at the old file
        self._keeper.close()
        self._keeper = None
        for suffix in ("-wal", "-shm"):  # the old file's: never to be applied to the rebuilt one
            self.path.with_name(self.path.name + suffix).unlink(missing_ok=True)
        try:
            os.link(tmp, self.path)
        except FileExistsError:
            tmp.unlink(missing_ok=True)
            raise DatabaseFileLost(f"{self.path}: another file appeared during the rebuild") from None
        tmp.unlink()
        self._open_keeper()
        self.rebuilt += 1
        msg = f"database file {self.path} was {where} while in use: rebuilt from the open file, nothing lost"
        log.warning("storage: %s", msg)
        return msg

    def close(self) -> None:
        if self._keeper is not None:
            self._keeper.close()
            self._keeper = None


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
