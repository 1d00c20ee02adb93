"""``itire demo``, the README's main job: end to end in a subprocess, as a newcomer runs it."""

from __future__ import annotations

import re
import sqlite3
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_demo_runs_and_shows_alerts_raised_and_cleared(tmp_path):
    db, report = tmp_path / "demo.db", tmp_path / "report"
    r = subprocess.run(
        [sys.executable, "-m", "itire", "demo", "--db", str(db), "--report", str(report)],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    out = r.stdout + r.stderr
    assert "Traceback" not in out
    for rule in ("overload", "silent_node"):
        assert f"{rule} " in out
    assert "still open" not in out  # both alerts were cleared
    assert (report / "report.html").is_file()
    con = sqlite3.connect(db)
    try:
        assert con.execute("SELECT status FROM sessions").fetchall() == [("closed",)]
        alerts = dict(con.execute("SELECT rule, state FROM alerts").fetchall())
        assert alerts == {"overload": "cleared", "silent_node": "cleared"}
        fused = con.execute(
            "SELECT wheel, COUNT(*) FROM revolutions WHERE channel = 'fused' GROUP BY wheel"
        ).fetchall()
        assert {w for w, _ in fused} == {"front-left", "rear-left"}
        assert all(n >= 30 for _, n in fused)
        smoothed = dict(
            con.execute("SELECT wheel, COUNT(*) FROM revolutions WHERE channel = 'smoothed' GROUP BY wheel")
        )
        # the dash logger on the bus received one ITIRE_ESTIMATE frame per smoothed revolution
        dash = dict(re.findall(r"^  (\S+) +(\d+) frames, last:", r.stdout, re.M))
        assert {w: int(n) for w, n in dash.items()} == smoothed
        assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    finally:
        con.close()
