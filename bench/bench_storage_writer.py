"""Throughput of the batching storage writer: revolution rows/s on SQLite (and PostgreSQL).

    python bench/bench_storage_writer.py [--rows 500000] [--batch 10000]

PostgreSQL is measured too when env ``ITIRE_TEST_PG_URL`` is set (a scratch database is
created on that server and dropped afterwards). Rows are real :class:`itire.records.Estimate`
records submitted to :class:`itire.storage.writer.StorageWriter`; the time runs from the first
submit to the end of ``stop()`` (everything committed).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
from sqlalchemy import create_engine, func, select, text
from sqlalchemy.engine import make_url

from itire.records import Estimate
from itire.storage import models as m
from itire.storage.api import start_session
from itire.storage.db import database_url, open_database
from itire.storage.writer import StorageWriter


def make_estimates(n: int, seed: int = 1) -> list[Estimate]:
    rng = np.random.default_rng(seed)
    fz = rng.normal(3000, 300, n)
    fx = rng.normal(0, 500, n)
    chans = ("r1", "r2", "r3", "fused")
    out = []
    for i in range(n):
        rev = i // 8
        t0 = rev * 0.1
        out.append(
            Estimate(
                revolution=rev,
                channel=chans[i % 4],
                t_start_s=t0,
                t_end_s=t0 + 0.1,
                fz_n=float(fz[i]),
                fx_n=float(fx[i]),
                speed_mps=14.4,
                method="frtm",
                patch_half_angle_rad=0.2,
                contact_length_m=0.09,
                residual_ue=5.0,
                flags=0,
                wheel="w1" if i % 8 < 4 else "w2",
                t_peak_s=t0 + 0.05,
            )
        )
    return out


def run(url: str, estimates: list[Estimate], batch: int) -> float:
    engine = open_database(url)
    sid = start_session(engine, source="bench", wheels=["w1", "w2"])
    w = StorageWriter(engine, sid, capacity=len(estimates) + 1, batch_size=batch).start()
    t0 = time.perf_counter()
    for e in estimates:
        w.submit(e)
    assert w.stop(timeout=600)
    dt = time.perf_counter() - t0
    with engine.connect() as conn:
        n = conn.execute(select(func.count()).select_from(m.RevolutionRow)).scalar_one()
    assert n == len(estimates), (n, len(estimates))
    st = w.status()
    engine.dispose()
    print(
        f"{make_url(database_url(url)).get_backend_name():10s} {len(estimates):>9,d} rows in {dt:6.2f} s = "
        f"{len(estimates) / dt:>9,.0f} rows/s  "
        f"({st.committed_batches} batches of <= {batch}, dropped {st.dropped})"
    )
    return len(estimates) / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=500_000)
    ap.add_argument("--batch", type=int, default=10_000)
    args = ap.parse_args()
    estimates = make_estimates(args.rows)
    with tempfile.TemporaryDirectory() as tmp:
        run(str(Path(tmp) / "bench.db"), estimates, args.batch)
    admin = os.environ.get("ITIRE_TEST_PG_URL")
    if admin:
        name = f"itire_bench_{uuid.uuid4().hex[:8]}"
        eng = create_engine(admin, isolation_level="AUTOCOMMIT")
        with eng.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        try:
            run(
                make_url(admin).set(database=name).render_as_string(hide_password=False),
                estimates,
                args.batch,
            )
        finally:
            with eng.connect() as conn:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
            eng.dispose()
    else:
        print("postgresql: skipped (ITIRE_TEST_PG_URL not set)")


if __name__ == "__main__":
    main()
