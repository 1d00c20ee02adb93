"""The lateral estimate (Fy, Mz, slip angle and their 1-sigma) stored, queried and synced.

Both write paths (the writer's positional fast path and the offline import's dicts), both
databases (``db_url``), the migration from revision 5 (older rows keep their values, the new
columns are NULL, the covering summary index carries ``fy_n``), ``query revolutions`` and
``itire sync``.
"""

from __future__ import annotations

import csv
import io
import math

import pytest
from sqlalchemy import inspect, select, text

from itire.records import Estimate
from itire.storage import models as m
from itire.storage.api import (
    REVOLUTION_INSERT_COLUMNS,
    estimate_row,
    estimate_tuple,
    start_session,
    store_offline_run,
)
from itire.storage.db import create_db_engine, current_revision, head_revision, open_database, upgrade
from itire.storage.query import list_revolutions
from itire.storage.sync import sync
from itire.storage.writer import StorageWriter

LATERAL = ("fy_n", "fy_sd_n", "mz_nm", "mz_sd_nm", "slip_angle_rad", "slip_angle_sd_rad")


def _lateral(k: int) -> list[float]:
    """Distinct values per revolution, negative Fy and Mz included (a right-hand corner)."""
    sign = -1.0 if k % 2 else 1.0
    fy, mz = sign * (800.0 + 10 * k), -sign * (20.0 + k)
    return [fy, 12.0 + k, mz, 1.5 + 0.1 * k, sign * 0.05, 0.004 + 1e-4 * k]


def _est(k: int, channel: str = "r1.circ", **kw) -> Estimate:
    base = dict(zip(LATERAL, _lateral(k), strict=True))
    base.update(kw)
    return Estimate(k, channel, 0.1 * k, 0.1 * k + 0.1, 1000.0 + k, 50.0 - k, 14.0, "frtm-fit", **base)


def test_row_and_tuple_agree_on_the_lateral_columns_and_map_nan_to_null():
    e = _est(3, mz_nm=math.nan, slip_angle_sd_rad=math.inf)
    row = estimate_row(e, 7, 2)
    tup = estimate_tuple(e, 7, 2)
    assert tup == tuple(row[c] for c in REVOLUTION_INSERT_COLUMNS)
    assert set(LATERAL) <= set(REVOLUTION_INSERT_COLUMNS)
    assert [row[c] for c in LATERAL] == [-830.0, 15.0, None, pytest.approx(1.8), -0.05, None]
    assert all(estimate_row(Estimate(0, "fused", 0, 1, 1, 1, 1, "m"), 1)[c] is None for c in LATERAL)


def test_writer_and_offline_import_store_and_query_the_lateral_columns(db_url, tmp_path):
    engine = open_database(db_url)
    try:
        sid = start_session(engine, source="vcan0", source_kind="live")
        with StorageWriter(engine, sid, batch_size=4, flush_interval_s=60.0) as w:
            for k in range(10):
                w.submit(_est(k))
            assert w.flush(timeout=30.0)
        rows = list_revolutions(engine, session=sid)
        assert len(rows) == 10
        for r in rows:
            assert [r[c] for c in LATERAL] == pytest.approx(_lateral(r["revolution"]))
        src = tmp_path / "run.csv"
        src.write_text("time_s\n")
        ests = [_est(k, "fused") for k in range(4)] + [_est(9, "fused", fy_n=math.nan)]
        sid2 = store_offline_run(engine, src, ests)
        fused = list_revolutions(engine, session=sid2, channel="fused")
        assert [r["fy_n"] for r in fused[:4]] == pytest.approx([800.0, -810.0, 820.0, -830.0])
        assert fused[4]["fy_n"] is None and fused[4]["mz_nm"] == pytest.approx(29.0)
        assert [r["mz_sd_nm"] for r in fused] == pytest.approx([1.5 + 0.1 * k for k in (0, 1, 2, 3, 9)])
    finally:
        engine.dispose()


def test_upgrade_from_revision_5_keeps_rows_adds_null_columns_and_indexes_fy(db_url):
    engine = create_db_engine(db_url)
    try:
        upgrade(engine, "0005")
        with engine.begin() as conn:
            sid = conn.execute(
                text(
                    "INSERT INTO sessions (uuid, started_s, time_origin_s, source_kind, source, status,"
                    " software_version)"
                    " VALUES ('u-1', 1.7e9, 0, 'file', 'run.csv', 'closed', '0.1') RETURNING id"
                )
            ).scalar_one()
            conn.execute(
                text(
                    "INSERT INTO revolutions (session_id, wheel, channel, revolution, method, t_start_s,"
                    " t_end_s, fz_n, fx_n, fz_sd_n, flags)"
                    " VALUES (:s, 'w1', 'fused', :r, 'frtm', :t0, :t1, :fz, 1.0, 4.0, 0)"
                ),
                [{"s": sid, "r": r, "t0": 0.1 * r, "t1": 0.1 * r + 0.1, "fz": 3000.0 + r} for r in range(20)],
            )
        upgrade(engine, "head")
        assert current_revision(engine) == head_revision()
        rows = list_revolutions(engine, session=sid)
        assert [r["fz_n"] for r in rows] == [3000.0 + r for r in range(20)]
        assert all(r["fz_sd_n"] == 4.0 for r in rows)
        assert all(r[c] is None for r in rows for c in LATERAL)
        idx = {i["name"]: i["column_names"] for i in inspect(engine).get_indexes("revolutions")}
        assert "fy_n" in idx["ix_revolutions_summary"]
    finally:
        engine.dispose()


def test_downgrade_to_revision_5_drops_the_columns_and_keeps_rows(db_url):
    from alembic import command

    from itire.storage.db import alembic_config

    engine = open_database(db_url)
    try:
        store_offline_run(engine, "run.csv", [_est(k, "fused") for k in range(3)])
        cfg = alembic_config(engine)
        with engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "0005")
        cols = {c["name"] for c in inspect(engine).get_columns("revolutions")}
        assert cols.isdisjoint(LATERAL) and {"fz_n", "fz_sd_n"} <= cols
        idx = {i["name"]: i["column_names"] for i in inspect(engine).get_indexes("revolutions")}
        assert "fy_n" not in idx["ix_revolutions_summary"]
        with engine.connect() as conn:
            assert conn.execute(text("SELECT count(*) FROM revolutions")).scalar_one() == 3
    finally:
        engine.dispose()


def test_query_revolutions_prints_the_lateral_columns(tmp_path, capsys):
    from itire.cli import main

    db = tmp_path / "q.db"
    sid = store_offline_run(f"sqlite:///{db}", "run.csv", [_est(k) for k in range(3)])
    assert main(["query", "revolutions", "--db", str(db), "--session", str(sid), "--format", "csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [float(r["fy_n"]) for r in rows] == [800.0, -810.0, 820.0]
    assert [float(r["slip_angle_rad"]) for r in rows] == [0.05, -0.05, 0.05]
    assert [float(r["mz_nm"]) for r in rows] == [-20.0, 21.0, -22.0]


def test_sync_carries_the_lateral_columns(tmp_path, db_url):
    car = open_database(tmp_path / "car.db")
    target = open_database(db_url)
    try:
        store_offline_run(car, "run.csv", [_est(k, "fused") for k in range(6)])
        assert sync(car, target).copied == 1
        cols = [m.RevolutionRow.__table__.c[c] for c in ("revolution", *LATERAL)]
        with target.connect() as conn:
            got = sorted(tuple(r) for r in conn.execute(select(*cols)))
        assert [list(r[1:]) for r in got] == [pytest.approx(_lateral(k)) for k in range(6)]
    finally:
        car.dispose()
        target.dispose()
