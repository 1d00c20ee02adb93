"""Session life cycle, the offline import and raw strain, on SQLite and PostgreSQL."""

from __future__ import annotations

import numpy as np
import pytest
from sqlalchemy import func, select

from itire.errors import InputError
from itire.health import AlertEngine, parse_alert_config
from itire.records import FLAG_SMOOTHED, Alert, DaqEvent, Estimate
from itire.storage import models as m
from itire.storage.api import (
    add_recording,
    end_session,
    ensure_wheels,
    load_raw_strain,
    start_session,
    store_offline_run,
    store_raw_strain,
)
from itire.storage.db import open_database
from itire.tire import TireParams


def ests(n=20, wheel="w1", fz=3000.0):
    return [
        Estimate(
            i, ch, i * 0.1, i * 0.1 + 0.1, fz + i, 5.0, 14.0, "frtm", wheel=wheel, t_peak_s=i * 0.1 + 0.05
        )
        for i in range(n)
        for ch in ("r1", "fused")
    ]


def test_session_life_cycle(db_url, tmp_path):
    engine = open_database(db_url)
    sid = start_session(
        engine,
        source="socketcan:can0",
        config={"bus": {"bitrate": 1_000_000}, "x": float("nan"), "p": tmp_path},
        tire=TireParams(),
        tire_id="T1",
        wheels={"FL": {"sensor_id": 3, "channels": ["r1.circ", "r2.circ"]}, "FR": {"tire_id": "T2"}},
        started_s=1.7e9,
    )
    ensure_wheels(engine, sid, ["FL", "RL"])
    rec = tmp_path / "run.blf"
    rec.write_bytes(b"x" * 123)
    add_recording(engine, sid, rec)
    end_session(engine, sid, ended_s=1.7e9 + 60)
    with engine.connect() as conn:
        s = conn.execute(select(m.Session).where(m.Session.id == sid)).one()
        assert (s.status, s.source_kind, s.ended_s, s.tire_id) == ("closed", "live", 1.7e9 + 60, "T1")
        assert (
            s.config["bus"]["bitrate"] == 1_000_000
            and s.config["x"] is None
            and s.config["p"] == str(tmp_path)
        )
        assert s.tire_params["R"] == TireParams().R
        wheels = {w.name: w for w in conn.execute(select(m.Wheel).where(m.Wheel.session_id == sid))}
        assert sorted(wheels) == ["FL", "FR", "RL"]
        assert wheels["FL"].sensor_id == "3" and wheels["FL"].channels == {"channels": ["r1.circ", "r2.circ"]}
        assert (wheels["FL"].tire_id, wheels["FR"].tire_id, wheels["RL"].tire_id) == ("T1", "T2", "T1")
        r = conn.execute(select(m.Recording)).one()
        assert (r.format, r.size_bytes) == ("blf", 123)
    with pytest.raises(InputError, match="status"):
        end_session(engine, sid, status="done")
    with pytest.raises(InputError, match="source_kind"):
        start_session(engine, source="x", source_kind="tape")
    engine.dispose()


def test_store_offline_run(db_url, tmp_path):
    src = tmp_path / "run.csv"
    src.write_text("time_s\n")
    e = ests(30, fz=7000.0)  # overloaded all along with the default 6000 N limit
    e.append(Estimate(30, "fused", 3.0, 3.1, 3000.0, 1.0, 14.0, "rts", flags=FLAG_SMOOTHED, wheel="w1"))
    events = [DaqEvent(0.5, "gap", "w1", 4, "4 frames")]
    alerts = AlertEngine(parse_alert_config({})).run(e, events)  # the caller's rules
    sid = store_offline_run(
        db_url, src, e, events, config={"k": 1}, tire=TireParams(), tire_id="T9", alerts=alerts
    )
    engine = open_database(db_url)  # writes more below (a read-only open would refuse)
    with engine.connect() as conn:
        s = conn.execute(select(m.Session).where(m.Session.id == sid)).one()
        assert (s.status, s.source_kind, s.source, s.tire_id) == ("closed", "file", str(src), "T9")
        assert s.ended_s - s.started_s == pytest.approx(3.1)
        assert s.time_origin_s == pytest.approx(src.stat().st_mtime - 3.1)
        assert conn.execute(select(func.count()).select_from(m.RevolutionRow)).scalar_one() == 61
        sm = conn.execute(select(m.RevolutionRow).where(m.RevolutionRow.method == "rts")).one()
        assert (sm.fz_smooth_n, sm.fz_n) == (3000.0, 3000.0)
        assert conn.execute(select(m.DaqEventRow.count)).scalar_one() == 4
        alerts = conn.execute(select(m.AlertRow)).all()
        # the overload alert: raised after 3 revolutions, still open at the end, final count stored
        assert [(a.rule, a.state, a.count) for a in alerts] == [("overload", "open", 30)]
        assert conn.execute(select(m.Recording.path)).scalar_one() == str(src)
        assert [w for w in conn.execute(select(m.Wheel.name)).scalars()] == ["w1"]
    # given alerts are stored as they are; storage evaluates no rules of its own
    a = Alert("misfit", "w1", "warning", "cleared", 1.0, 2.0, 7, 80.0, "x")
    sid2 = store_offline_run(engine, "other.csv", ests(5), alerts=[a])
    sid3 = store_offline_run(engine, "third.csv", ests(5, fz=9000.0))
    with engine.connect() as conn:
        rows = conn.execute(select(m.AlertRow.session_id, m.AlertRow.rule, m.AlertRow.count)).all()
        assert (sid2, "misfit", 7) in [tuple(r) for r in rows]
        assert sid3 not in [r.session_id for r in rows]
        assert conn.execute(select(m.Session.time_origin_s).where(m.Session.id == sid2)).scalar_one() == 0.0
    engine.dispose()


def test_raw_strain_roundtrip(db_url):
    engine = open_database(db_url)
    sid = start_session(engine, source="x")
    x = np.random.default_rng(0).normal(0, 500, 873)
    store_raw_strain(engine, sid, "w1", "r1.circ", 5, 0.5, 1000.0, x)
    got = load_raw_strain(engine, sid, "w1", "r1.circ", 5)
    assert got.dtype == np.dtype("<f4") and got.size == 873
    np.testing.assert_array_equal(got, x.astype("<f4"))
    assert load_raw_strain(engine, sid, "w1", "r1.circ", 6).size == 0
    engine.dispose()
