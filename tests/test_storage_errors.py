"""Database errors are classified by the driver's codes (sqlite_errorcode, sqlstate, errno), not text."""

from __future__ import annotations

import errno
import sqlite3

import pytest
from sqlalchemy import create_engine, text
from sqlalchemy.exc import DBAPIError, IntegrityError, OperationalError

from itire.storage.db import error_code, is_retryable


def sqlite_error(sql_setup: list[str], sql: str, tmp_path) -> DBAPIError:
    engine = create_engine(f"sqlite:///{tmp_path / 'e.db'}")
    with engine.begin() as conn:
        for s in sql_setup:
            conn.execute(text(s))
    try:
        with engine.begin() as conn:
            conn.execute(text(sql))
    except DBAPIError as exc:
        return exc
    finally:
        engine.dispose()
    raise AssertionError("no error")


def test_sqlite_constraint_is_permanent_and_locked_is_retryable(tmp_path):
    exc = sqlite_error(["CREATE TABLE t (x UNIQUE)", "INSERT INTO t VALUES (1)"], "INSERT INTO t VALUES (1)",
                       tmp_path)  # fmt: skip
    assert isinstance(exc, IntegrityError) and not is_retryable(exc)
    assert error_code(exc) == "SQLITE_CONSTRAINT_UNIQUE"
    path = tmp_path / "l.db"
    locker = sqlite3.connect(path, isolation_level=None)
    locker.execute("CREATE TABLE t (x)")
    locker.execute("BEGIN EXCLUSIVE")
    engine = create_engine(f"sqlite:///{path}", connect_args={"timeout": 0})
    try:
        with pytest.raises(OperationalError) as info, engine.begin() as conn:
            conn.execute(text("INSERT INTO t VALUES (1)"))
    finally:
        locker.execute("COMMIT")
        locker.close()
        engine.dispose()
    assert is_retryable(info.value) and error_code(info.value) == "SQLITE_BUSY"


def test_message_text_does_not_decide():
    # a permanent code whose message mentions "locked" and "full" stays permanent
    e = sqlite3.IntegrityError("database is locked, disk is full")
    e.sqlite_errorcode, e.sqlite_errorname = 19, "SQLITE_CONSTRAINT"
    assert not is_retryable(IntegrityError("INSERT", {}, e))
    # an OSError ENOSPC under a driver error is retried, whatever its text
    cause = OSError(errno.ENOSPC, "whatever")
    wrapped = DBAPIError("INSERT", {}, RuntimeError("x"))
    wrapped.orig.__cause__ = cause
    assert is_retryable(wrapped) and error_code(wrapped) == "ENOSPC"


def test_psycopg_sqlstate_classes():
    psycopg = pytest.importorskip("psycopg")
    assert is_retryable(DBAPIError("x", {}, psycopg.errors.DiskFull("no space")))  # 53100
    assert is_retryable(DBAPIError("x", {}, psycopg.errors.AdminShutdown("bye")))  # 57P01
    assert is_retryable(DBAPIError("x", {}, psycopg.OperationalError("server closed")))  # no sqlstate
    assert not is_retryable(DBAPIError("x", {}, psycopg.errors.UniqueViolation("dup")))  # 23505
    assert not is_retryable(DBAPIError("x", {}, psycopg.errors.StringDataRightTruncation("long")))  # 22001
    assert error_code(DBAPIError("x", {}, psycopg.errors.DiskFull("no space"))) == "sqlstate 53100"
