"""Uncertainty, noise, misfit, pressure and temperature of a revolution: stored and queried.

Both write paths (the writer's positional fast path, the offline import's dicts), both
databases, and the migration from revision 3 (older rows keep their values, the new columns
are NULL).
"""

from __future__ import annotations

import math

import pytest
from sqlalchemy import text

from itire.records import FLAG_SMOOTHED, Estimate
from itire.storage.api import (
    REVOLUTION_INSERT_COLUMNS,
    estimate_row,
    estimate_tuple,
    start_session,
    store_offline_run,
)
from itire.storage.db import create_db_engine, current_revision, head_revision, open_database, upgrade
from itire.storage.query import list_revolutions
from itire.storage.writer import StorageWriter

NEW = ("fz_sd_n", "fx_sd_n", "noise_ue", "misfit", "pressure_pa", "temperature_c")


def _est(k: int, channel: str = "r1.circ", **kw) -> Estimate:
    base = dict(
        fz_sd_n=5.0 + k, fx_sd_n=2.0 + 0.5 * k, noise_ue=1.5, misfit=1.0 + 0.01 * k,
        pressure_pa=1.0e5 + 100.0 * k, temperature_c=20.0 + k,
    )  # fmt: skip
    base.update(kw)
    return Estimate(k, channel, 0.1 * k, 0.1 * k + 0.1, 3000.0 + k, 50.0 - k, 14.0, "frtm-fit", **base)


def test_row_and_tuple_agree_and_map_nan_to_null():
    e = _est(3, noise_ue=math.nan, temperature_c=math.inf)
    row = estimate_row(e, 7, 2)
    tup = estimate_tuple(e, 7, 2)
    assert tup == tuple(row[c] for c in REVOLUTION_INSERT_COLUMNS)
    got = (row["fz_sd_n"], row["pressure_pa"], row["noise_ue"], row["temperature_c"])
    assert got == (8.0, 1.003e5, None, None)


def test_writer_and_offline_import_store_and_query_the_new_columns(db_url, tmp_path):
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
            k = r["revolution"]
            assert [r[c] for c in NEW] == pytest.approx(
                [5.0 + k, 2.0 + 0.5 * k, 1.5, 1.0 + 0.01 * k, 1.0e5 + 100.0 * k, 20.0 + k]
            )
        src = tmp_path / "run.csv"
        src.write_text("time_s\n")
        ests = [_est(k) for k in range(5)] + [
            _est(k, "fused", flags=FLAG_SMOOTHED, pressure_pa=math.nan) for k in range(5)
        ]
        sid2 = store_offline_run(engine, src, ests)
        fused = list_revolutions(engine, session=sid2, channel="fused")
        assert [r["fz_sd_n"] for r in fused] == pytest.approx([5.0 + k for k in range(5)])
        assert all(r["pressure_pa"] is None for r in fused)
        assert all(r["fz_smooth_n"] == r["fz_n"] for r in fused)
    finally:
        engine.dispose()


def test_upgrade_from_revision_3_keeps_rows_and_adds_null_columns(db_url):
    engine = create_db_engine(db_url)
    try:
        upgrade(engine, "0003")
        with engine.begin() as conn:
            sid = conn.execute(
                text(
                    "INSERT INTO sessions (started_s, time_origin_s, source_kind, source, status,"
                    " software_version) VALUES (1.7e9, 0, 'file', 'run.csv', 'closed', '0.1') RETURNING id"
                )
            ).scalar_one()
            conn.execute(
                text(
                    "INSERT INTO revolutions (session_id, wheel, channel, revolution, method, t_start_s,"
                    " t_end_s, fz_n, fx_n, flags)"
                    " VALUES (:s, 'w1', 'fused', :r, 'frtm', :t0, :t1, :fz, 1.0, 0)"
                ),
                [{"s": sid, "r": r, "t0": 0.1 * r, "t1": 0.1 * r + 0.1, "fz": 3000.0 + r} for r in range(20)],
            )
        upgrade(engine, "head")
        assert current_revision(engine) == head_revision()  # upgraded past 0004 (the columns)
        rows = list_revolutions(engine, session=sid)
        assert [r["fz_n"] for r in rows] == [3000.0 + r for r in range(20)]
        assert all(r[c] is None for r in rows for c in NEW)
    finally:
        engine.dispose()


def test_query_revolutions_prints_the_new_columns(tmp_path, capsys):
    import csv
    import io

    from itire.cli import main

    db = tmp_path / "q.db"
    sid = store_offline_run(f"sqlite:///{db}", "run.csv", [_est(k) for k in range(3)])
    assert main(["query", "revolutions", "--db", str(db), "--session", str(sid), "--format", "csv"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [float(r["fz_sd_n"]) for r in rows] == [5.0, 6.0, 7.0]
    assert [float(r["temperature_c"]) for r in rows] == [20.0, 21.0, 22.0]
