"""Read-only commands open read-only and never migrate: SQLite ``mode=ro``/``immutable``, a
read-only transaction on PostgreSQL, and a database on read-only media."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
from sqlalchemy import insert, text
from sqlalchemy.exc import DBAPIError

from itire.records import Estimate
from itire.storage import models as m
from itire.storage.api import store_offline_run
from itire.storage.db import (
    DatabaseUnavailable,
    create_db_engine,
    current_revision,
    head_revision,
    open_database,
    upgrade,
    upgrade_database,
)

REPO = Path(__file__).resolve().parents[1]


def fingerprint(path: Path) -> tuple[str, int]:
    return hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns


def revision_of(path: Path) -> str:
    import sqlite3

    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return con.execute("SELECT version_num FROM alembic_version").fetchone()[0]
    finally:
        con.close()


def itire(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "itire", *args], capture_output=True, text=True, cwd=REPO,
                          timeout=120)  # fmt: skip


def populated(path: Path) -> Path:
    ests = [Estimate(i, "fused", i * 0.1, i * 0.1 + 0.1, 3000.0, 10.0, 14.0, "frtm", wheel="w1")
            for i in range(20)]  # fmt: skip
    store_offline_run(path, "run.csv", ests)
    return path


def test_older_schema_is_refused_clearly_and_left_untouched(tmp_path):
    path = tmp_path / "old.db"
    engine = create_db_engine(path)
    upgrade(engine, "0001")
    engine.dispose()
    before = fingerprint(path)
    with pytest.raises(DatabaseUnavailable, match="schema revision 0001 is older .* never upgrade"):
        open_database(path, create=False)
    r = itire("query", "sessions", "--db", str(path))
    assert r.returncode == 2 and "older than this itire" in r.stderr and "Traceback" not in r.stderr
    assert fingerprint(path) == before and revision_of(path) == "0001"  # not migrated, not written
    upgrade_database(path)  # the explicit way (as any writing command does)
    assert revision_of(path) == head_revision()
    open_database(path, create=False).dispose()


def test_newer_schema_is_refused(tmp_path):
    path = populated(tmp_path / "new.db")
    import sqlite3

    con = sqlite3.connect(path)
    con.execute("UPDATE alembic_version SET version_num = '9999'")
    con.commit()
    con.close()
    before = fingerprint(path)
    with pytest.raises(DatabaseUnavailable, match="schema revision '9999' is unknown .* newer version"):
        open_database(path, create=False)
    assert fingerprint(path) == before


def test_readers_never_write_the_file(tmp_path):
    path = populated(tmp_path / "ro.db")
    before = fingerprint(path)
    r = itire("query", "sessions", "--db", str(path))
    assert r.returncode == 0, r.stderr
    r = itire("query", "revolutions", "--db", str(path), "--session", "1")
    assert r.returncode == 0, r.stderr
    engine = open_database(path, create=False)
    try:
        with pytest.raises(DBAPIError, match="readonly|read-only|query_only"), engine.begin() as conn:
            row = {"started_s": 0, "time_origin_s": 0, "source_kind": "file", "source": "x", "status": "open",
                   "software_version": "x"}  # fmt: skip
            conn.execute(insert(m.Session).values(**row))
    finally:
        engine.dispose()
    assert fingerprint(path) == before and revision_of(path) == head_revision()


@pytest.mark.skipif(os.geteuid() != 0, reason="a read-only bind mount needs root")
def test_database_on_read_only_media(tmp_path):
    """The car's SD card mounted read-only: a read-only bind mount (chmod does not stop root)."""
    src = tmp_path / "card"
    src.mkdir()
    populated(src / "itire.db")
    before = fingerprint(src / "itire.db")
    mnt = tmp_path / "ro"
    mnt.mkdir()
    r = subprocess.run(["mount", "--bind", "-o", "ro", str(src), str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.fail(f"cannot bind-mount read-only as root: {r.stderr.strip()}")
    try:
        subprocess.run(["mount", "-o", "remount,ro,bind", str(mnt)], check=True, capture_output=True)
        with pytest.raises(OSError):
            (mnt / "probe").write_text("x")  # really read-only, even for root
        r = itire("query", "sessions", "--db", str(mnt / "itire.db"))
        assert r.returncode == 0, r.stderr
        assert "run.csv" in r.stdout
        engine = open_database(mnt / "itire.db", create=False)
        with engine.connect() as conn:
            assert conn.execute(text("SELECT COUNT(*) FROM revolutions")).scalar_one() == 20
        assert current_revision(engine) == head_revision()
        engine.dispose()
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)
    assert fingerprint(src / "itire.db") == before


@pytest.mark.postgres
def test_postgres_reader_is_a_read_only_transaction(pg_database_url):
    store_offline_run(pg_database_url, "run.csv", [])
    engine = open_database(pg_database_url, create=False)
    try:
        with engine.connect() as conn:
            assert conn.execute(text("SHOW transaction_read_only")).scalar_one() == "on"
        with pytest.raises(DBAPIError) as info, engine.begin() as conn:
            conn.execute(text("DELETE FROM sessions"))
        assert getattr(info.value.orig, "sqlstate", None) == "25006"  # read_only_sql_transaction
    finally:
        engine.dispose()
