"""Schema, migrations and database opening, on SQLite and PostgreSQL."""

from __future__ import annotations

import sqlite3

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import insert, inspect, select, text

from itire.storage import models as m
from itire.storage.db import (
    DatabaseUnavailable,
    create_db_engine,
    current_revision,
    head_revision,
    open_database,
    upgrade,
)


def test_head_schema_matches_models(db_url):
    engine = open_database(db_url)
    try:
        assert current_revision(engine) == head_revision()
        with engine.connect() as conn:
            diff = compare_metadata(MigrationContext.configure(conn), m.Base.metadata)
        assert diff == []
    finally:
        engine.dispose()


def test_upgrade_from_first_revision_keeps_rows(db_url):
    engine = create_db_engine(db_url)
    try:
        upgrade(engine, "0001")
        assert current_revision(engine) == "0001"
        with engine.connect() as conn:
            cols = {c["name"] for c in inspect(conn).get_columns("revolutions")}
            assert "fz_smooth_n" not in cols
            assert "raw_strain" not in inspect(conn).get_table_names()
        # rows written with revision-1 SQL (no smoothed columns)
        with engine.begin() as conn:
            sid = conn.execute(
                text(
                    "INSERT INTO sessions (started_s, time_origin_s, source_kind, source, status,"
                    " software_version, tire_id) VALUES (1.7e9, 0, 'file', 'run.csv', 'closed', '0.1', 'T1')"
                    " RETURNING id"
                )
            ).scalar_one()
            conn.execute(
                text(
                    "INSERT INTO revolutions (session_id, wheel, channel, revolution, method, t_start_s,"
                    " t_end_s, t_peak_s, fz_n, fx_n, speed_mps, flags)"
                    " VALUES (:s, 'w1', 'fused', :r, 'frtm', :t0, :t1, :tp, :fz, :fx, 10.0, 0)"
                ),
                [
                    {
                        "s": sid,
                        "r": r,
                        "t0": r * 0.1,
                        "t1": r * 0.1 + 0.1,
                        "tp": r * 0.1 + 0.05,
                        "fz": 3000.0 + r,
                        "fx": -100.0 + r,
                    }
                    for r in range(50)
                ],
            )
            conn.execute(
                text(
                    "INSERT INTO alerts (session_id, rule, wheel, severity, state, first_seen_s, last_seen_s,"
                    " count, value, message) VALUES (:s, 'overload', 'w1', 'warning', 'open', 1, 2, 3, 7000,"
                    " 'x')"
                ),
                {"s": sid},
            )
        upgrade(engine, "head")
        assert current_revision(engine) == head_revision() != "0001"
        with engine.connect() as conn:
            rows = conn.execute(
                select(m.RevolutionRow.revolution, m.RevolutionRow.fz_n, m.RevolutionRow.fz_smooth_n)
                .where(m.RevolutionRow.session_id == sid)
                .order_by(m.RevolutionRow.revolution)
            ).all()
            assert [r.revolution for r in rows] == list(range(50))
            assert [r.fz_n for r in rows] == [3000.0 + r for r in range(50)]
            assert all(r.fz_smooth_n is None for r in rows)
            assert conn.execute(select(m.AlertRow.count)).scalar_one() == 3
            assert conn.execute(select(m.Session.tire_id)).scalar_one() == "T1"
        # the new revision's table works
        with engine.begin() as conn:
            conn.execute(
                insert(m.RawStrain),
                [
                    {
                        "session_id": sid,
                        "wheel": "w1",
                        "channel": "r1.circ",
                        "revolution": 0,
                        "t_start_s": 0.0,
                        "sample_rate_hz": 1000.0,
                        "n_samples": 2,
                        "strain_f32": b"\0" * 8,
                    }
                ],
            )
    finally:
        engine.dispose()


def test_open_database_is_idempotent(db_url):
    open_database(db_url).dispose()
    engine = open_database(db_url)
    assert current_revision(engine) == head_revision()
    engine.dispose()


def test_sqlite_pragmas(tmp_path):
    engine = open_database(tmp_path / "a.db")
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA synchronous").scalar() == 1  # NORMAL
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() > 0
    engine.dispose()


def test_unreachable_postgres_is_one_line_input_error():
    # a loopback port nobody listens on
    with pytest.raises(DatabaseUnavailable, match=r"cannot connect") as info:
        open_database("postgresql+psycopg://nobody@127.0.0.1:1/none")
    assert "\n" not in str(info.value)
    assert info.value.exit_code == 2


def test_bad_url_and_missing_file(tmp_path):
    with pytest.raises(DatabaseUnavailable, match="not a usable database URL"):
        open_database("nosuchdriver://x/y")
    with pytest.raises(DatabaseUnavailable, match="no such database file"):
        open_database(tmp_path / "missing.db", create=False)
    with pytest.raises(DatabaseUnavailable, match="does not exist"):
        open_database(tmp_path / "nodir" / "x.db")
    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.close()
    with pytest.raises(DatabaseUnavailable, match="not an itire database"):
        open_database(other, create=False)
