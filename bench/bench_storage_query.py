"""Query speed on a season of data: ``summary`` of one session and the alert list at 10 M revolution rows.

    python bench/bench_storage_query.py [--rows 10000000] [--sessions 100] [--db PATH] [--keep]

Builds a SQLite database with the itire schema (Alembic head) holding ``--rows`` revolution
rows spread over ``--sessions`` sessions (2 wheels x 4 channels r1, r2, r3, fused per
revolution, 10 revolutions/s), a few DAQ events and ~30 alerts per session. The bulk fill
uses raw ``sqlite3`` ``executemany`` of generated tuples with the two revolution indexes
dropped during the fill and rebuilt afterwards, journal off (benchmark set-up only; the
product writes through :class:`itire.storage.writer.StorageWriter`). Then it times, through the
public API (:mod:`itire.storage.query`), with a fresh engine and a warm-up call each:
``summary`` of one session (middle and last), ``summary`` of one wheel, the alert list of
one session and of all sessions, ``list_sessions``, and ``compare`` over one tire.
"""

from __future__ import annotations

import argparse
import sqlite3
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from itire.analysis import summary as sa
from itire.storage import query as q
from itire.storage.db import open_database

CHANNELS = ("r1", "r2", "r3", "fused")
WHEELS = ("w1", "w2")


def build(path: Path, rows: int, sessions: int, seed: int = 7) -> None:
    engine = open_database(path)
    engine.dispose()
    con = sqlite3.connect(path)
    con.execute("PRAGMA journal_mode=OFF")
    con.execute("PRAGMA synchronous=OFF")
    con.execute("PRAGMA cache_size=-400000")
    idx = con.execute(
        "SELECT name, sql FROM sqlite_master WHERE type='index' AND tbl_name='revolutions'"
    ).fetchall()
    for name, _ in idx:
        con.execute(f'DROP INDEX "{name}"')
    rng = np.random.default_rng(seed)
    per_session = rows // sessions
    per_rev = len(CHANNELS) * len(WHEELS)
    t_build = time.perf_counter()
    for s in range(sessions):
        started = 1.7e9 + s * 86400.0
        tire = f"TIRE-{s % 4}"
        sid = con.execute(
            "INSERT INTO sessions (started_s, ended_s, time_origin_s, source_kind, source, status,"
            " software_version, tire_id) VALUES (?, ?, ?, 'live', 'socketcan:can0', 'closed', 'bench', ?)",
            (started, started + per_session / per_rev * 0.1, started, tire),
        ).lastrowid
        for w in WHEELS:
            con.execute("INSERT INTO wheels (session_id, name, tire_id) VALUES (?, ?, ?)", (sid, w, tire))
        n = per_session if s < sessions - 1 else rows - per_session * (sessions - 1)
        k = np.arange(n)
        rev = k // per_rev
        wheel = np.array(WHEELS)[(k // len(CHANNELS)) % len(WHEELS)]
        chan = np.array(CHANNELS)[k % len(CHANNELS)]
        t0 = rev * 0.1
        fz = 3000.0 + 800.0 * np.sin(rev / 500.0) + rng.normal(0, 150, n)
        fx = rng.normal(0, 900, n)
        speed = 14.0 + rng.normal(0, 0.1, n)
        length = 0.0016 * np.sqrt(np.abs(fz))
        resid = 3.0 + rev * 1e-4 + rng.exponential(1.0, n)
        cols = (
            np.full(n, sid), np.full(n, s), wheel, chan, rev, np.full(n, "frtm"), t0, t0 + 0.1, t0 + 0.05,
            fz, fx, speed, np.full(n, 0.2), length, resid, np.zeros(n, dtype=int),
        )  # fmt: skip
        con.executemany(
            "INSERT INTO revolutions (session_id, batch, wheel, channel, revolution, method, t_start_s,"
            " t_end_s, t_peak_s, fz_n, fx_n, speed_mps, patch_half_angle_rad, contact_length_m, residual_ue,"
            " flags)"
            " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            zip(*(c.tolist() for c in cols), strict=True),
        )
        alerts = []
        for j in range(30):
            w = WHEELS[j % 2]
            rule = ("overload", "friction", "misfit", "lift", "frame_gap_rate")[j % 5]
            ts = float(j * (n / per_rev * 0.1) / 30)
            alerts.append(
                (sid, rule, w, "warning", "cleared", ts, ts + 2.0, 20, 7000.0, f"{rule} on {w}", ts + 2.5)
            )
        con.executemany(
            "INSERT INTO alerts (session_id, rule, wheel, severity, state, first_seen_s, last_seen_s, count,"
            " value, message, cleared_s) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            alerts,
        )
        con.executemany(
            "INSERT INTO daq_events (session_id, time_s, kind, wheel, count, detail)"
            " VALUES (?, ?, 'gap', 'w1', 1, '')",
            [(sid, float(x)) for x in range(0, 100, 10)],
        )
        con.commit()
    t_fill = time.perf_counter() - t_build
    for _, sql in idx:
        con.execute(sql)
    con.execute("ANALYZE")
    con.commit()
    con.execute("PRAGMA journal_mode=WAL")
    con.close()
    t_index = time.perf_counter() - t_build - t_fill
    size_gb = path.stat().st_size / 1e9
    print(f"built {rows:,d} revolution rows in {sessions} sessions: fill {t_fill:.1f} s, ", end="")
    print(f"indexes+analyze {t_index:.1f} s, {size_gb:.2f} GB")


def timed(label: str, fn, repeat: int = 5) -> float:
    fn()  # warm-up (page cache, statement cache)
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append((time.perf_counter() - t) * 1000.0)
    size = len(out) if isinstance(out, list) else sum(w["revolutions"] for w in out["wheels"])
    print(
        f"{label:52s} median {statistics.median(ts):7.1f} ms  "
        f"(min {min(ts):6.1f}, max {max(ts):6.1f}; {size:,d})"
    )
    return statistics.median(ts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=10_000_000)
    ap.add_argument("--sessions", type=int, default=100)
    ap.add_argument("--db", type=Path, help="build here (default: a temporary directory)")
    ap.add_argument("--keep", action="store_true", help="reuse --db if it exists")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=None if args.db else "/var/tmp") as tmp:
        path = args.db or Path(tmp) / "season.db"
        if not (args.keep and path.exists()):
            if path.exists():
                path.unlink()
            build(path, args.rows, args.sessions)
        engine = open_database(path, create=False)
        ids = [r["session"] for r in q.list_sessions(engine)]
        mid, last = sorted(ids)[len(ids) // 2], max(ids)
        print(f"revolution rows per session: {args.rows // args.sessions:,d} "
              f"(fused rows per wheel {args.rows // args.sessions // 8:,d})")  # fmt: skip
        timed(f"summary session {mid} (2 wheels, fused)", lambda: sa.summary(engine, mid))
        timed(f"summary session {last} (2 wheels, fused)", lambda: sa.summary(engine, last))
        timed(
            f"summary session {mid} wheel w1 channel r1",
            lambda: sa.summary(engine, mid, wheel="w1", channel="r1"),
        )
        timed(f"alerts of session {mid}", lambda: q.list_alerts(engine, session=mid))
        timed("alerts of all sessions", lambda: q.list_alerts(engine))
        timed("open alerts of all sessions", lambda: q.list_alerts(engine, state="open"))
        timed("sessions", lambda: q.list_sessions(engine))
        timed("compare tire TIRE-0 wheel w1", lambda: sa.compare(engine, tire="TIRE-0", wheel="w1"), repeat=1)
        engine.dispose()


if __name__ == "__main__":
    main()
