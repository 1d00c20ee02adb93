"""``itire sync``: sessions copied between databases (SQLite -> SQLite and SQLite -> PostgreSQL).

The target is the ``db_url`` fixture (a fresh SQLite file, or a fresh PostgreSQL database when
``ITIRE_TEST_PG_URL`` is set); the sources are the cars' SQLite files. Completeness is checked by
comparing a dump of every row of every session (all columns but the database-local ids) of the
source with the target's, so a missing, doubled or altered row fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from builders import storage_estimate as est
from sqlalchemy import select, update

from itire.analysis import summary
from itire.cli import main
from itire.health import AlertEngine, parse_alert_config
from itire.records import FLAG_OUTLIER, Alert, DaqEvent
from itire.storage import models as m
from itire.storage.api import end_session, start_session, store_offline_run
from itire.storage.db import open_database
from itire.storage.sync import SESSIONS, child_tables, source_sessions, sync, sync_session
from itire.storage.writer import FlagUpdate, RawStrainItem, StorageWriter
from itire.tire import TireParams


def live_session(engine, *, n: int = 300, tire_id: str = "T1", close: bool = True) -> int:
    """A logger-like session: several writer batches, events, an alert raised and cleared,
    raw strain, a later flag update, a recording."""
    sid = start_session(
        engine,
        source="socketcan:can0",
        config={"alerts": {"overload": {"raise_at": 6000.0}}},
        tire=TireParams(),
        tire_id=tire_id,
        wheels={"w1": {"sensor_id": 0, "channels": ["r1.circ"]}, "w2": {"sensor_id": 1}},
        started_s=1.7e9,
    )
    rng = np.random.default_rng(7)
    with StorageWriter(engine, sid, batch_size=100, flush_interval_s=60.0) as w:
        for i in range(n):
            for wheel in ("w1", "w2"):
                w.submit(est(i, wheel, "r1.circ"))
                w.submit(est(i, wheel))
            if i % 50 == 0:
                w.submit(RawStrainItem("w1", "r1.circ", i, i * 0.1, 1000.0, rng.normal(0, 50, 100)))
        w.submit(DaqEvent(time_s=1.0, kind="gap", wheel="w1", count=3, detail="3 frames"))
        w.submit(Alert("overload", "w1", "warning", "open", 1.0, 1.0, 1, 7000.0, "Fz 7000 N > 6000 N"))
        w.submit(Alert("overload", "w1", "warning", "cleared", 1.0, 3.0, 6, 7100.0, "cleared"))
        w.submit(FlagUpdate("w2", "r1.circ", 3, FLAG_OUTLIER))
    if close:
        end_session(engine, sid, ended_s=1.7e9 + n * 0.1)
    return sid


def offline_session(engine, tmp_path, name: str, *, fz: float = 3000.0, tire_id: str = "T1") -> int:
    src = tmp_path / f"{name}.csv"
    src.write_text("time_s\n")
    e = [est(i, "w1", ch, fz=fz) for i in range(40) for ch in ("r1.circ", "fused")]
    events = [DaqEvent(0.5, "gap", "w1", 4, "4 frames")]
    alerts = AlertEngine(parse_alert_config({})).run(e, events)
    return store_offline_run(engine, src, e, events, tire=TireParams(), tire_id=tire_id, alerts=alerts)


def _norm(v):
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, memoryview):
        return bytes(v)
    return v


def dump(engine) -> dict[str, dict]:
    """Every session's row and its rows per table (database-local ids left out), by uuid."""
    out: dict[str, dict] = {}
    with engine.connect() as conn:
        for srow in conn.execute(select(SESSIONS)).mappings():
            d: dict = {"session": {k: _norm(v) for k, v in srow.items() if k != "id"}}
            for t in child_tables():
                cols = [c for c in t.columns if c.name not in ("id", "session_id")]
                rows = conn.execute(select(*cols).where(t.c.session_id == srow["id"])).all()
                d[t.name] = sorted((tuple(_norm(v) for v in r) for r in rows), key=repr)
            out[srow["uuid"]] = d
    return out


@pytest.fixture
def car(tmp_path):
    """The car's SQLite database with three sessions (one live, two imported files)."""
    engine = open_database(tmp_path / "car.db")
    live_session(engine)
    offline_session(engine, tmp_path, "a")
    offline_session(engine, tmp_path, "b", fz=7000.0)  # overloaded: alerts
    yield engine
    engine.dispose()


def test_sync_twice_nothing_doubled(car, db_url):
    target = open_database(db_url)
    try:
        first = sync(car, target)
        assert (first.sessions, first.copied, first.updated, first.unchanged) == (3, 3, 0, 0)
        src = dump(car)
        assert dump(target) == src
        assert first.rows["revolutions"] == 300 * 4 + 2 * 80
        assert first.rows["raw_strain"] == 6 and first.rows["write_batches"] > 3
        assert sum(len(d["alerts"]) for d in src.values()) > 1  # the overloaded file and the live run
        second = sync(car, target)
        assert (second.sessions, second.copied, second.updated, second.unchanged) == (3, 0, 0, 3)
        assert second.rows == {}
        assert dump(target) == src
    finally:
        target.dispose()


def test_a_new_session_alone_is_copied(car, db_url, tmp_path):
    target = open_database(db_url)
    try:
        sync(car, target)
        sid = offline_session(car, tmp_path, "c")
        done = []
        totals = sync(car, target, on_session=done.append)
        assert (totals.copied, totals.updated, totals.unchanged) == (1, 0, 3)
        assert [(s.source_id, s.action) for s in done if s.action != "unchanged"] == [(sid, "copied")]
        assert totals.rows["revolutions"] == 80
        assert dump(target) == dump(car)
    finally:
        target.dispose()


def test_open_session_is_updated_once_closed(tmp_path, db_url):
    car = open_database(tmp_path / "car.db")
    target = open_database(db_url)
    try:
        sid = live_session(car, n=120, close=False)
        assert sync(car, target).copied == 1
        assert sync(car, target).updated == 1  # still open: re-copied, not trusted as unchanged
        with StorageWriter(car, sid, batch_size=100, flush_interval_s=60.0) as w:
            for i in range(120, 180):
                w.submit(est(i, "w1"))
            w.submit(FlagUpdate("w1", "fused", 2, FLAG_OUTLIER))  # a row copied before changes
        end_session(car, sid, status="aborted", ended_s=1.7e9 + 30)
        totals = sync(car, target)
        assert (totals.copied, totals.updated) == (0, 1)
        assert dump(target) == dump(car)
        assert sync(car, target).unchanged == 1
    finally:
        target.dispose()
        car.dispose()


class Interrupt(Exception):
    pass


def test_interrupted_sync_completes_on_rerun(car, db_url, tmp_path):
    offline_session(car, tmp_path, "c")
    target = open_database(db_url)
    try:
        tables = []
        names = [t.name for t in child_tables()]

        def after_table(name: str, n: int) -> None:
            tables.append(name)
            # stop in the middle of the third session, after its revolutions were inserted
            if len(tables) == 2 * len(child_tables()) + 1 + names.index("revolutions"):
                raise Interrupt

        with pytest.raises(Interrupt):
            sync(car, target, after_table=after_table, chunk_rows=50)
        src = dump(car)
        got = dump(target)
        assert len(got) == 2 and all(got[k] == src[k] for k in got)  # two whole sessions, no third
        totals = sync(car, target, chunk_rows=50)
        assert (totals.copied, totals.unchanged) == (2, 2)
        assert dump(target) == src
    finally:
        target.dispose()


def test_session_without_uuid_gets_one_in_the_source(car, db_url):
    with car.begin() as conn:
        conn.execute(update(SESSIONS).where(SESSIONS.c.id == 2).values(uuid=None))
    ids = source_sessions(car)
    assert [i for i, _ in ids] == [1, 2, 3] and len({u for _, u in ids}) == 3
    assert source_sessions(car) == ids  # stable
    target = open_database(db_url)
    try:
        assert sync_session(car, target, 2).action == "copied"
        assert sync_session(car, target, 2).action == "unchanged"
    finally:
        target.dispose()


def test_compare_across_cars_on_the_server(tmp_path, db_url):
    """Two cars' databases (both numbering their sessions from 1) synced into one: compare sees all."""
    target = open_database(db_url)
    cars = []
    try:
        for k in range(2):
            (tmp_path / f"car{k}").mkdir()
            e = open_database(tmp_path / f"car{k}" / "car.db")
            cars.append(e)
            offline_session(e, tmp_path / f"car{k}", "run", fz=3000.0 + 500 * k, tire_id="T7")
            offline_session(e, tmp_path / f"car{k}", "other", tire_id=f"X{k}")
            sync(e, target)
        rows = summary.compare(target, tire="T7")
        assert len(rows) == 2 and len({r["session"] for r in rows}) == 2
        assert sorted(round(r["fz_mean_n"]) for r in rows) == [3000 + 20, 3500 + 20]
        with target.connect() as conn:
            assert len(conn.execute(select(m.Session.id)).all()) == 4
    finally:
        for e in cars:
            e.dispose()
        target.dispose()


def test_cli_summary_line_and_redaction(car, db_url, capsys, tmp_path):
    to = db_url
    if db_url.startswith("postgresql"):  # the test server trusts local connections: any password
        to = db_url.replace("postgres@", "postgres:s3cret-pw@", 1)
    car_path = car.url.database
    assert main(["sync", "--from", car_path, "--to", to, "--no-progress"]) == 0
    out, err = capsys.readouterr()
    assert "3 sessions (3 copied, 0 updated, 0 unchanged)" in out
    assert f"{300 * 4 + 2 * 80} revolutions" in out
    assert "s3cret-pw" not in out + err
    assert main(["sync", "--from", car_path, "--to", to]) == 0
    out, _ = capsys.readouterr()
    assert "(0 copied, 0 updated, 3 unchanged)" in out and "rows written: 0 revolutions" in out
    assert main(["sync", "--from", car_path, "--to", car_path]) == 2
    assert "same database" in capsys.readouterr().err
    assert main(["sync", "--from", str(tmp_path / "nope.db"), "--to", to]) == 2
    assert "no such database file" in capsys.readouterr().err
