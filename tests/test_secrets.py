"""No secret is stored or printed: a password in the PostgreSQL URL (and one in the bus
kwargs) is searched for in every row of every table, the logs, stdout/stderr and the status file."""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from itire.redact import MASK, redact_mapping, redact_text, redact_url

REPO = Path(__file__).resolve().parents[1]

SCENARIO = """
name: secret-test
sample_rate_hz: 1000.0
strain_model: bending
measurement: {ideal: false, noise_ue_rms: 2.0, offset_ue: 20.0}
segments:
  - {revolutions: 6, fz_n: 500.0, speed_kmh: 20.0, slip_ratio: 0.0}
"""


def test_redaction_helpers():
    url = "postgresql+psycopg://car:Pa55:w/rd@db.example:5432/itire?sslmode=require&password=Q2"
    out = redact_url(url)
    assert (
        "Pa55" not in out
        and "Q2" not in out
        and out.startswith(f"postgresql+psycopg://car:{MASK}@db.example")
    )
    assert "sslmode=require" in out
    assert redact_url("/var/lib/itire/itire.db") == "/var/lib/itire/itire.db"
    assert redact_url("postgresql://car@host/db") == "postgresql://car@host/db"
    text = f"cannot connect to {url}: refused"
    assert "Pa55" not in redact_text(text) and redact_text(text).endswith(": refused")
    snap = redact_mapping({"bus": {"interface": "x", "password": "B", "api_key": "K", "channel": "can0"},
                           "storage": {"database": url}, "wheels": [{"name": "w1"}]})  # fmt: skip
    assert snap["bus"] == {"interface": "x", "password": MASK, "api_key": MASK, "channel": "can0"}
    assert "Pa55" not in str(snap) and snap["wheels"] == [{"name": "w1"}]


def run(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("WATCHDOG_USEC", "WATCHDOG_PID", "ITIRE_FAULT",
                                                            "NOTIFY_SOCKET")}  # fmt: skip
    return subprocess.run([sys.executable, "-m", "itire", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=timeout)  # fmt: skip


@pytest.mark.postgres
@pytest.mark.slow
def test_no_password_in_rows_logs_or_status(_pg_admin_engine, tmp_path):
    import sqlalchemy as sa

    password = f"Pw-{uuid.uuid4().hex[:12]}"
    bus_secret = f"Bus-{uuid.uuid4().hex[:12]}"
    role, name = f"itire_u_{uuid.uuid4().hex[:8]}", f"itire_secret_{uuid.uuid4().hex[:8]}"
    with _pg_admin_engine.connect() as conn:
        conn.execute(sa.text(f"CREATE ROLE {role} LOGIN PASSWORD '{password}'"))
        conn.execute(sa.text(f'CREATE DATABASE "{name}" OWNER {role}'))
    url = _pg_admin_engine.url.set(username=role, password=password, database=name)
    db = url.render_as_string(hide_password=False)
    assert password in db
    try:
        (tmp_path / "scenario.yaml").write_text(SCENARIO)
        (tmp_path / "itire.yaml").write_text(
            f"bus: {{interface: virtual, channel: secret-test, password: {bus_secret}}}\n"
            "wheels:\n  - {name: w1, node: 0}\n"
            f"storage: {{database: '{db}', flush_interval_s: 0.05, batch_size: 50}}\n"
        )
        outputs = []
        r = run("run", "--config", "itire.yaml", "--db", db, "--status", "status.json",
                "--simulate", "scenario.yaml", "--until-done", "--speed", "4", cwd=tmp_path)  # fmt: skip
        outputs.append(r.stdout + r.stderr)
        assert r.returncode == 0, r.stdout + r.stderr
        r = run("simulate", "--scenario", "scenario.yaml", "--out", "run.csv", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        r = run("estimate", "--input", "run.csv", "--db", db, "--config", "itire.yaml", cwd=tmp_path)
        outputs.append(r.stdout + r.stderr)
        assert r.returncode == 0, r.stderr
        assert "stored session 2" in r.stderr
        for args in (("query", "sessions"), ("query", "summary", "--session", "1")):
            r = run(*args, "--db", db, cwd=tmp_path)
            outputs.append(r.stdout + r.stderr)
            assert r.returncode == 0, r.stderr
        r = run("report", "--db", db, "--session", "1", "--out", "report", cwd=tmp_path)
        outputs.append(r.stdout + r.stderr)
        # an error naming the database (nothing listens on port 1)
        unreachable = url.set(port=1).render_as_string(hide_password=False)
        r = run("query", "sessions", "--db", unreachable, cwd=tmp_path)
        outputs.append(r.stdout + r.stderr)
        assert r.returncode == 2 and MASK in r.stderr

        # every row of every table, as text
        engine = sa.create_engine(_pg_admin_engine.url.set(database=name))
        hits, n_rows = [], 0
        with engine.connect() as conn:
            tables = list(sa.inspect(conn).get_table_names())
            assert {"sessions", "revolutions", "alerts", "daq_events", "wheels"} <= set(tables)
            for t in tables:
                for (row,) in conn.execute(sa.text(f'SELECT CAST(t AS text) FROM "{t}" t')):
                    n_rows += 1
                    if password in row or bus_secret in row:
                        hits.append((t, row[:200]))
            config = conn.execute(sa.text("SELECT config::text FROM sessions WHERE id = 1")).scalar_one()
        engine.dispose()
        assert n_rows > 50 and not hits, hits
        assert MASK in config and "secret-test" in config  # the snapshot is there, with its secrets masked
        status = (tmp_path / "status.json").read_text()
        assert password not in status and bus_secret not in status and MASK in status
        for out in outputs:
            assert password not in out and bus_secret not in out, out
        for f in tmp_path.rglob("*"):
            if f.is_file() and f.suffix in (".html", ".json", ".csv", ".txt", ".log"):
                assert password not in f.read_text(errors="replace"), f
    finally:
        with _pg_admin_engine.connect() as conn:
            conn.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
            conn.execute(sa.text(f"DROP ROLE IF EXISTS {role}"))
