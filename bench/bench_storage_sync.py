"""Benchmark ``itire sync``: a car's SQLite database copied into SQLite and (with
``ITIRE_TEST_PG_URL``) into a fresh PostgreSQL database; then the second, incremental sync.

    python bench/bench_storage_sync.py [--sessions 4] [--rows 200000]

The source has ``--sessions`` closed live sessions of 2 wheels x 4 channels with ``--rows``
revolution rows in all (write batches of 1000 rows), a few events and alerts each, and raw
strain for one revolution in 50. Prints rows/s of the first sync and the time of the second
(nothing to copy). Timings are wall-clock on a shared machine: noisy.
"""

from __future__ import annotations

import argparse
import os
import sqlite3
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from sqlalchemy import text

from itire.storage.db import open_database
from itire.storage.sync import sync

WHEELS = ("w1", "w2")
CHANNELS = ("r1", "r2", "r3", "fused")


def build(path: Path, sessions: int, rows: int, seed: int = 0) -> None:
    open_database(path).dispose()  # the schema
    con = sqlite3.connect(path)
    rng = np.random.default_rng(seed)
    per_rev = len(WHEELS) * len(CHANNELS)
    per_session = rows // sessions
    for s in range(sessions):
        started = 1.7e9 + s * 86400.0
        sid = con.execute(
            "INSERT INTO sessions (uuid, started_s, ended_s, time_origin_s, source_kind, source, status,"
            " software_version, tire_id) VALUES (?, ?, ?, ?, 'live', 'socketcan:can0', 'closed', 'bench', ?)",
            (str(uuid.uuid4()), started, started + per_session / per_rev * 0.1, started, f"TIRE-{s % 2}"),
        ).lastrowid
        for w in WHEELS:
            con.execute("INSERT INTO wheels (session_id, name, tire_id) VALUES (?, ?, ?)", (sid, w, "T"))
        k = np.arange(per_session)
        rev = k // per_rev
        batch = k // 1000
        fz = 3000.0 + rng.normal(0, 150, per_session)
        con.executemany(
            "INSERT INTO revolutions (session_id, batch, wheel, channel, revolution, method, t_start_s,"
            " t_end_s, t_peak_s, fz_n, fx_n, speed_mps, patch_half_angle_rad, contact_length_m,"
            " residual_ue, flags) VALUES (?, ?, ?, ?, ?, 'frtm-fit', ?, ?, ?, ?, ?, 14.0, 0.2, 0.09, 3.0, 0)",
            [
                (sid, int(batch[i]), WHEELS[(i // len(CHANNELS)) % 2], CHANNELS[i % len(CHANNELS)],
                 int(rev[i]), rev[i] * 0.1, rev[i] * 0.1 + 0.1, rev[i] * 0.1 + 0.05, float(fz[i]), 10.0)
                for i in range(per_session)
            ],
        )  # fmt: skip
        con.executemany(
            "INSERT INTO write_batches (session_id, seq, revolutions, events, alerts, committed_s)"
            " VALUES (?, ?, ?, 0, 0, ?)",
            [(sid, b, 1000, started + b) for b in range(int(batch[-1]) + 1)],
        )
        con.executemany(
            "INSERT INTO daq_events (session_id, time_s, kind, wheel, count, detail)"
            " VALUES (?, ?, 'gap', 'w1', 3, '')",
            [(sid, t) for t in range(20)],
        )
        con.execute(
            "INSERT INTO alerts (session_id, rule, wheel, severity, state, first_seen_s, last_seen_s, count,"
            " value, message) VALUES (?, 'overload', 'w1', 'warning', 'cleared', 1, 2, 3, 7000, 'x')",
            (sid,),
        )
        blob = rng.normal(0, 300, 200).astype("<f4").tobytes()
        con.executemany(
            "INSERT INTO raw_strain (session_id, wheel, channel, revolution, t_start_s, sample_rate_hz,"
            " n_samples, strain_f32) VALUES (?, 'w1', 'r1.circ', ?, ?, 1000.0, 200, ?)",
            [(sid, r, r * 0.1, blob) for r in range(0, int(rev[-1]) + 1, 50)],
        )
        con.commit()
    con.close()


def bench(source: Path, target: str, label: str) -> None:
    src = open_database(source, create=False)
    dst = open_database(target)
    try:
        t0 = time.perf_counter()
        first = sync(src, dst)
        t1 = time.perf_counter()
        second = sync(src, dst)
        t2 = time.perf_counter()
    finally:
        src.dispose()
        dst.dispose()
    n = sum(first.rows.values())
    print(
        f"{label:<22} first: {first.copied} sessions, {n} rows in {t1 - t0:.2f} s"
        f" ({n / (t1 - t0):,.0f} rows/s);"
        f" second: {second.unchanged} unchanged in {(t2 - t1) * 1e3:.0f} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=4)
    ap.add_argument("--rows", type=int, default=200_000, help="revolution rows in all sessions")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        car = Path(tmp) / "car.db"
        t = time.perf_counter()
        build(car, args.sessions, args.rows)
        print(
            f"built {car.name}: {args.sessions} sessions, {args.rows} revolution rows"
            f" in {time.perf_counter() - t:.1f} s"
        )
        bench(car, str(Path(tmp) / "team.db"), "SQLite -> SQLite")
        pg = os.environ.get("ITIRE_TEST_PG_URL", "").strip()
        if pg:
            import sqlalchemy as sa

            admin = sa.create_engine(pg, isolation_level="AUTOCOMMIT")
            name = f"itire_bench_sync_{uuid.uuid4().hex[:8]}"
            with admin.connect() as c:
                c.execute(text(f'CREATE DATABASE "{name}"'))
            try:
                bench(
                    car,
                    admin.url.set(database=name).render_as_string(hide_password=False),
                    "SQLite -> PostgreSQL",
                )
            finally:
                with admin.connect() as c:
                    c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
                admin.dispose()


if __name__ == "__main__":
    main()
