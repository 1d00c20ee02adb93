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
        # ... and one ITIRE_LATERAL frame after each
        lateral = dict(re.findall(r"^  (\S+) +(\d+) frames, last with Fy:", r.stdout, re.M))
        assert {w: int(n) for w, n in lateral.items()} == smoothed
        # the corners: the stored lateral force against what the simulator applied, per revolution
        from itire.cli.demo import FRONT, REAR
        from itire.simulator.generate import simulate
        from itire.simulator.scenario import scenario_from_dict

        for wheel, spec in (("front-left", FRONT), ("rear-left", REAR)):
            truth = {t.revolution: t for t in simulate(scenario_from_dict(spec, wheel)).truth}
            rows = con.execute(
                "SELECT revolution, fy_n FROM revolutions WHERE channel = 'fused' AND wheel = ? "
                "AND fy_n IS NOT NULL", (wheel,),
            ).fetchall()  # fmt: skip
            cornering = [(k, fy) for k, fy in rows if abs(truth[k].fy_n) > 100.0]
            assert len(cornering) >= 10 and len(rows) >= 30
            for k, fy in rows:
                assert abs(fy - truth[k].fy_n) <= max(10.0, 0.03 * abs(truth[k].fy_n)), (wheel, k)
        assert {"lateral.png", "gg.png"} <= {p.name for p in report.iterdir()}
        assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    finally:
        con.close()
