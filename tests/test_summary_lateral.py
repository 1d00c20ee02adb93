"""``query summary`` with the lateral estimate: the Fy figures and spectrum, the friction
utilisation sqrt(Fx^2 + Fy^2)/Fz, time near the friction limit, compare's Fy columns."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from itire.analysis import summary as sa
from itire.records import Estimate
from itire.storage.api import store_offline_run
from itire.storage.db import open_database

N = 300


def _drive(seed: int = 5):
    """A seeded drive of one wheel: loads, traction and a slalom of lateral force; every 7th
    revolution has no lateral estimate (NaN)."""
    rng = np.random.default_rng(seed)
    k = np.arange(N)
    fz = 900.0 + 300.0 * np.sin(k / 17.0) + rng.normal(0, 20, N)
    fx = rng.normal(100.0, 150.0, N)
    fy = 1500.0 * np.sin(k / 9.0) * (fz / 900.0)
    fy[k % 7 == 3] = np.nan
    return fz, fx, fy


def _store(url, fz, fx, fy, config=None):
    ests = [
        Estimate(i, ch, 0.1 * i, 0.1 * i + 0.1, fz[i], fx[i], 15.0, "frtm-fit", wheel="FL", fy_n=fy[i])
        for i in range(N)
        for ch in ("r1.circ", "fused")
    ]
    return store_offline_run(url, "slalom.csv", ests, config=config)


def test_summary_has_the_fy_figures_spectrum_and_combined_utilisation(db_url):
    fz, fx, fy = _drive()
    engine = open_database(db_url)
    try:
        sid = _store(engine, fz, fx, fy, config={"alerts": {"lateral_grip": {"mu": 1.6}}})
        ws = sa.summary(engine, sid, load_bins=12)["wheels"][0]
    finally:
        engine.dispose()
    has = np.isfinite(fy)
    assert ws["fy_n"]["revolutions"] == int(has.sum()) < N
    assert ws["fy_n"]["min"] == pytest.approx(np.nanmin(fy)) and ws["fy_n"]["max"] == pytest.approx(
        np.nanmax(fy)
    )
    assert ws["fy_n"]["mean"] == pytest.approx(np.nanmean(fy))
    assert ws["fy_n"]["p5"] == pytest.approx(np.percentile(fy[has], 5))
    assert ws["fy_n"]["p95"] == pytest.approx(np.percentile(fy[has], 95))
    spec = ws["lateral_spectrum"]
    hist, edges = np.histogram(fy[has], bins=12, range=(np.nanmin(fy), np.nanmax(fy)))
    assert [b["revolutions"] for b in spec] == hist.tolist()
    assert [b["fy_lo_n"] for b in spec] == pytest.approx(edges[:-1].tolist())
    assert sum(b["time_s"] for b in spec) == pytest.approx(0.1 * has.sum())
    mu = np.where(has, np.hypot(fx, np.nan_to_num(fy)) / fz, np.abs(fx) / fz)
    fu = ws["friction_utilisation"]
    assert fu["with_fy"] == int(has.sum())
    assert fu["p95"] == pytest.approx(np.percentile(mu, 95)) and fu["max"] == pytest.approx(mu.max())
    assert sum(b["revolutions"] for b in fu["histogram"]) == N
    # time near the friction limit: the session's own mu (1.6) and raise share (0.9)
    grip = ws["time_above_s"]["lateral_grip"]
    near = has & (mu / 1.6 > 0.9)
    assert grip["threshold"] == 0.9 and near.sum() > 5
    assert grip["time_s"] == pytest.approx(0.1 * near.sum())
    # the longitudinal friction rule still sees |Fx|/Fz only
    assert ws["time_above_s"]["friction"]["time_s"] == pytest.approx(0.1 * np.sum(np.abs(fx) / fz > 0.8))


def test_a_session_without_lateral_estimates(tmp_path):
    fz, fx, _ = _drive()
    url = f"sqlite:///{tmp_path / 'a.db'}"
    sid = _store(url, fz, fx, np.full(N, np.nan))
    engine = open_database(url)
    try:
        ws = sa.summary(engine, sid)["wheels"][0]
        rows = sa.compare(engine, sessions=[sid])
    finally:
        engine.dispose()
    assert ws["fy_n"]["revolutions"] == 0 and ws["fy_n"]["max"] is None and ws["fy_n"]["p95"] is None
    assert ws["lateral_spectrum"] == [] and ws["friction_utilisation"]["with_fy"] == 0
    assert ws["friction_utilisation"]["p95"] == pytest.approx(np.percentile(np.abs(fx) / fz, 95))
    assert ws["time_above_s"]["lateral_grip"]["time_s"] == 0.0
    assert rows[0]["fy_p95_n"] is None


def test_compare_and_the_cli_print_the_fy_spectrum(tmp_path, capsys):
    from itire.cli import main

    fz, fx, fy = _drive()
    db = tmp_path / "s.db"
    sid = _store(f"sqlite:///{db}", fz, fx, fy)
    engine = open_database(db)
    try:
        rows = sa.compare(engine, sessions=[sid])
    finally:
        engine.dispose()
    has = np.isfinite(fy)
    assert rows[0]["fy_p5_n"] == pytest.approx(np.percentile(fy[has], 5))
    assert rows[0]["fy_p95_n"] == pytest.approx(np.percentile(fy[has], 95))
    assert main(["query", "summary", "--db", str(db), "--session", str(sid), "--bins", "8"]) == 0
    out = capsys.readouterr().out
    assert "lateral force spectrum (Fy, > 0 to the left)" in out and "sqrt(Fx^2+Fy^2)/Fz" in out
    table = out.split("lateral force spectrum")[1].split("\n\n")[0].splitlines()[1:]
    assert table[0].split() == ["fy_lo_n", "fy_hi_n", "revolutions", "time_s"]
    hist, _ = np.histogram(fy[has], bins=8, range=(np.nanmin(fy), np.nanmax(fy)))
    assert [int(r.split()[2]) for r in table[1:]] == hist.tolist()
    assert main(["query", "summary", "--db", str(db), "--session", str(sid), "--format", "csv"]) == 0
    got = list(csv.reader(io.StringIO(capsys.readouterr().out)))
    keys = {k: v for _, k, v in got[1:]}
    assert float(keys["fy_n.p95"]) == pytest.approx(np.percentile(fy[has], 95))
    assert (
        sum(
            int(v)
            for k, v in keys.items()
            if k.startswith("lateral_spectrum.") and k.endswith(".revolutions")
        )
        == has.sum()
    )
    assert math.isclose(float(keys["friction_utilisation.with_fy"]), has.sum())
