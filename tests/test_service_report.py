"""``itire report``: PNGs and a self-contained HTML page from a stored session."""

from __future__ import annotations

import base64
import re

import numpy as np

from itire.cli import main
from itire.records import Alert, DaqEvent, Estimate, TruthRevolution


def _session(tmp_path):
    from itire.storage.api import store_offline_run, store_raw_strain
    from itire.storage.db import open_database

    est, truth = [], []
    for k in range(12):
        fz = 500.0 if k < 6 else 900.0
        t = 10.0 + 0.3 * k
        truth.append(TruthRevolution(k, t, t + 0.3, fz, 20.0, 5.0, 0.15))
        for j, ch in enumerate(("r1.circ", "r2.circ", "fused")):
            est.append(Estimate(k, ch, t, t + 0.3, fz + j, 20.0 + j, 5.0, "frtm-fit", 0.15, 0.07, 2.0,
                                wheel="w1", t_peak_s=t + 0.15, fz_sd_n=3.0 + j, fx_sd_n=1.0))  # fmt: skip
    alerts = [
        Alert("overload", "w1", "critical", "open", 11.8, 11.8, 1, 900.0, "overload on w1"),
        Alert("overload", "w1", "critical", "cleared", 11.8, 13.0, 4, 500.0, "overload cleared"),
    ]
    events = [DaqEvent(12.0, "gap", "w1", 5, "counter 1..5 missing")]
    db = tmp_path / "r.db"
    sid = store_offline_run(db, "synthetic", est, events, alerts=alerts, time_origin_s=0.0)
    eng = open_database(db)
    theta = np.linspace(-np.pi, np.pi, 300, endpoint=False)
    store_raw_strain(eng, sid, "w1", "r1.circ", 6, 11.8, 1000.0, 2000.0 * np.exp(-((theta / 0.1) ** 2)))
    eng.dispose()
    return db, sid, truth


def test_report_writes_pngs_and_a_self_contained_page(tmp_path):
    from itire.analysis.report import write_report

    db, sid, truth = _session(tmp_path)
    page = write_report(db, sid, tmp_path / "out", truth={"w1": truth})
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["alerts.png", "loads.png", "report.html", "speed.png", "strain.png", "trend.png"]
    for n in names[:-1]:
        if n.endswith(".png"):
            assert (tmp_path / "out" / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = page.read_text()
    srcs = re.findall(r"src='([^']*)'", text)
    assert len(srcs) == 5 and all(s.startswith("data:image/png;base64,") for s in srcs)  # nothing external
    assert base64.b64decode(srcs[0].split(",", 1)[1])[:4] == b"\x89PNG"
    assert "overload" in text and "cleared" in text and "<td>w1</td><td>12</td>" in text


def test_report_cli_and_unknown_session(tmp_path, capsys):
    db, sid, _ = _session(tmp_path)
    assert main(["report", "--db", str(db), "--session", str(sid), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "report.html").is_file()
    assert main(["report", "--db", str(db), "--session", "99", "--out", str(tmp_path / "p")]) == 2
    assert "no session 99" in capsys.readouterr().err


def test_the_uncertainty_band_comes_from_the_sd_columns():
    from itire.analysis.report import sd_band

    s = {
        "rev": np.array([0.0, 1.0, 2.0, 3.0]),
        "fz": np.array([500.0, 510.0, np.nan, 505.0]),
        "fz_sd": np.array([5.0, np.nan, 4.0, 2.5]),
    }
    rev, lo, hi = sd_band(s, "fz")
    assert rev.tolist() == [0.0, 3.0]
    assert lo.tolist() == [490.0, 500.0] and hi.tolist() == [510.0, 510.0]
