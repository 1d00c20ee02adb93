"""Query API and ``itire query`` CLI on SQLite and PostgreSQL: figures checked against numpy."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from itire.analysis import summary as sa
from itire.cli import main
from itire.health import AlertEngine, parse_alert_config
from itire.records import DaqEvent, Estimate
from itire.storage import query as q
from itire.storage.api import store_offline_run
from itire.storage.db import open_database
from itire.tire import TireParams


def run_estimates(seed: int, n: int = 400, wheels=("w1", "w2"), fz_mean=3000.0, length_scale=1.0):
    """Three sensors + fused per revolution and wheel; revolution period 0.1 s, 14 m/s."""
    rng = np.random.default_rng(seed)
    out = []
    truth = {}
    for w in wheels:
        fz = rng.normal(fz_mean, 400.0, n)
        fx = rng.normal(0.0, 800.0, n)
        res = np.linspace(2.0, 20.0, n)
        truth[w] = (fz, fx, res)
        for i in range(n):
            t0 = i * 0.1
            length = length_scale * 0.0016 * math.sqrt(fz[i])
            for ch in ("r1", "r2", "r3"):
                out.append(
                    Estimate(i, ch, t0, t0 + 0.1, fz[i] + rng.normal(0, 20), fx[i], 14.0, "frtm",
                             contact_length_m=length, residual_ue=res[i], wheel=w, t_peak_s=t0 + 0.05)
                )  # fmt: skip
            out.append(
                Estimate(i, "fused", t0, t0 + 0.1, fz[i], fx[i], 14.0, "fused", contact_length_m=length,
                         residual_ue=res[i], wheel=w, t_peak_s=t0 + 0.05)
            )  # fmt: skip
    return out, truth


@pytest.fixture
def populated(db_url, tmp_path):
    src = tmp_path / "run1.csv"
    src.write_text("x\n")
    e1, t1 = run_estimates(1)
    events = [DaqEvent(1.0, "gap", "w1", 2, "2 frames"), DaqEvent(3.0, "bus_error", None, 1, "")]
    config = {"alerts": {"overload": {"raise": 3500.0, "clear": 3400.0, "min_revolutions": 2}}}
    rules = parse_alert_config(config["alerts"])
    s1 = store_offline_run(
        db_url, src, e1, events, config=config, tire_id="TIRE-A", time_origin_s=1.7e9,
        alerts=AlertEngine(rules).run(e1, events),
    )  # fmt: skip
    e2, t2 = run_estimates(2, fz_mean=3100.0, length_scale=1.2)
    s2 = store_offline_run(
        db_url, "run2.csv", e2, (), config=config, tire_id="TIRE-A", time_origin_s=1.7e9 + 3600,
        alerts=AlertEngine(rules).run(e2, []),
    )  # fmt: skip
    e3, _ = run_estimates(3, n=50, wheels=("w1",))
    s3 = store_offline_run(
        db_url, "run3.csv", e3, (), tire=TireParams(R=0.3), tire_id="TIRE-B", time_origin_s=1.7e9 + 7200,
        alerts=AlertEngine(parse_alert_config({})).run(e3, []),
    )  # fmt: skip
    engine = open_database(db_url, create=False)
    yield engine, db_url, (s1, s2, s3), (t1, t2)
    engine.dispose()


def test_sessions_and_lists(populated):
    engine, _, (s1, s2, s3), _ = populated
    rows = q.list_sessions(engine)
    assert [r["session"] for r in rows] == [s3, s2, s1]
    assert (
        rows[-1]["status"] == "closed" and rows[-1]["wheels"] == "w1,w2" and rows[-1]["tire_id"] == "TIRE-A"
    )
    assert rows[-1]["started"].startswith("2023-11-14T22:13:20")
    assert [r["session"] for r in q.list_sessions(engine, tire="TIRE-B")] == [s3]
    assert [r["session"] for r in q.list_sessions(engine, since=1.7e9 + 1800)] == [s3, s2]
    assert [r["session"] for r in q.list_sessions(engine, until="2023-11-14T22:43:20Z")] == [s1]

    revs = q.list_revolutions(engine, session=s1, wheel="w1", channel="fused", since=9.95, until=11.95)
    assert [r["revolution"] for r in revs] == list(range(100, 120))
    # absolute ISO bound through the session's time origin (1.7e9): 1.7e9 + 10 s
    revs2 = q.list_revolutions(
        engine, session=s1, wheel="w1", channel="fused", since="2023-11-14T22:13:29.950Z"
    )
    assert revs2[0]["revolution"] == 100
    assert len(q.list_revolutions(engine, session=s1)) == 400 * 4 * 2
    # across sessions with an absolute bound: only session 1's rows starting before 1.7e9 + 0.95 s
    early = q.list_revolutions(engine, channel="fused", wheel="w2", until="2023-11-14T22:13:20.950Z")
    assert {r["session"] for r in early} == {s1} and len(early) == 10

    ev = q.list_events(engine, session=s1)
    assert [(e["kind"], e["wheel"], e["count"]) for e in ev] == [("gap", "w1", 2), ("bus_error", None, 1)]
    assert q.list_events(engine, session=s1, kind="gap", wheel="w1")[0]["time_s"] == 1.0


def test_alerts_stored_from_offline_run(populated):
    engine, _, (s1, _, s3), (t1, _) = populated
    alerts = q.list_alerts(engine, session=s1)
    assert alerts and all(a["rule"] == "overload" for a in alerts)  # nothing else on this input
    # at most one open alert per wheel and rule
    opens = [(a["wheel"], a["rule"]) for a in alerts if a["state"] == "open"]
    assert len(opens) == len(set(opens))
    # count equals the revolutions beyond the raise threshold inside alert episodes: bounded by all of them
    for w in ("w1", "w2"):
        n_over = int(np.sum(t1[w][0] > 3500.0))
        assert 0 < sum(a["count"] for a in alerts if a["wheel"] == w) <= n_over
    assert q.list_alerts(engine, session=s3) == []  # default threshold 6000 N never reached
    w3 = sa.summary(engine, s3)["wheels"][0]
    assert w3["distance_2pir_m"] == pytest.approx(50 * 2 * math.pi * 0.3)
    assert {a["state"] for a in q.list_alerts(engine, session=s1, state="cleared")} == {"cleared"}


def test_summary_figures(populated):
    engine, _, (s1, _, _), (t1, _) = populated
    res = sa.summary(engine, s1, wheel="w1", load_bins=10)
    assert res["session"] == s1 and len(res["wheels"]) == 1
    ws = res["wheels"][0]
    fz, fx, resid = t1["w1"]
    assert ws["channel"] == "fused" and ws["revolutions"] == 400
    assert ws["duration_s"] == pytest.approx(40.0)
    assert ws["distance_m"] == pytest.approx(400 * 14.0 * 0.1)
    assert ws["distance_2pir_m"] is None  # no tire parameters stored with this run
    assert ws["fz_n"]["min"] == pytest.approx(fz.min()) and ws["fz_n"]["max"] == pytest.approx(fz.max())
    assert ws["fz_n"]["mean"] == pytest.approx(fz.mean())
    assert ws["fz_n"]["p95"] == pytest.approx(np.percentile(fz, 95))
    assert ws["fx_n"]["p5"] == pytest.approx(np.percentile(fx, 5))
    spectrum = ws["load_spectrum"]
    assert len(spectrum) == 10 and sum(b["revolutions"] for b in spectrum) == 400
    hist, _ = np.histogram(fz, bins=10, range=(fz.min(), fz.max()))
    assert [b["revolutions"] for b in spectrum] == hist.tolist()
    assert sum(b["time_s"] for b in spectrum) == pytest.approx(40.0)
    # time above the session's own overload threshold (3500 N from its config snapshot)
    above = ws["time_above_s"]["overload"]
    assert above["threshold"] == 3500.0 and above["time_s"] == pytest.approx(0.1 * np.sum(fz > 3500.0))
    mu = np.abs(fx) / fz
    assert ws["friction_utilisation"]["p95"] == pytest.approx(np.percentile(mu, 95))
    assert sum(b["revolutions"] for b in ws["friction_utilisation"]["histogram"]) == 400
    trend = ws["misfit_trend"]
    t_start = np.arange(400) * 0.1
    t1_ = 399 * 0.1 + 0.1
    bucket = np.minimum(((t_start - 0.0) / ((t1_ - 0.0) / 10)).astype(int), 9)
    assert len(trend) == 10 and [b["revolutions"] for b in trend] == np.bincount(bucket).tolist()
    assert [b["residual_ue_mean"] for b in trend] == pytest.approx(
        [resid[bucket == k].mean() for k in range(10)]
    )
    assert trend[0]["residual_ue_mean"] < trend[-1]["residual_ue_mean"]  # the residual grows over the run
    assert ws["alerts"].get("overload", 0) >= 1
    # a time window
    part = sa.summary(engine, s1, wheel="w1", since=10.0, until=19.99)["wheels"][0]
    assert part["revolutions"] == 100 and part["fz_n"]["mean"] == pytest.approx(fz[100:200].mean())
    # both wheels without --wheel; a sensor channel on request
    assert [w["wheel"] for w in sa.summary(engine, s1)["wheels"]] == ["w1", "w2"]
    assert sa.summary(engine, s1, wheel="w1", channel="r2")["wheels"][0]["revolutions"] == 400


def test_compare_across_sessions_of_one_tire(populated):
    engine, _, (s1, s2, _), (t1, t2) = populated
    rows = sa.compare(engine, tire="TIRE-A", wheel="w1")
    assert [r["session"] for r in rows] == [s1, s2]
    assert rows[0]["fz_mean_n"] == pytest.approx(t1["w1"][0].mean())
    assert rows[1]["fz_mean_n"] == pytest.approx(t2["w1"][0].mean())
    # contact length / sqrt(Fz): 20 % up in session 2 (the pressure-loss trend)
    assert rows[1]["contact_coef"] / rows[0]["contact_coef"] == pytest.approx(1.2)
    assert len(sa.compare(engine, tire="TIRE-A")) == 4
    assert [r["session"] for r in sa.compare(engine, sessions=[s2, s1], wheel="w2")] == [s2, s1]


def test_bad_input_is_a_query_error(populated):
    engine, _, (s1, _, _), _ = populated
    with pytest.raises(q.QueryError, match="session 999: no such session"):
        sa.summary(engine, 999)
    with pytest.raises(q.QueryError, match=r"wheel 'w9': not in session \d+ \(wheels: w1, w2\)"):
        q.list_revolutions(engine, session=s1, wheel="w9")
    with pytest.raises(q.QueryError, match="wheel 'w9': no such wheel"):
        q.list_alerts(engine, wheel="w9")
    with pytest.raises(q.QueryError, match="since: 'yesterday' is not an ISO-8601 time"):
        q.list_events(engine, since="yesterday")
    with pytest.raises(q.QueryError, match="tire 'NOPE'"):
        sa.compare(engine, tire="NOPE")
    # an injection attempt is just a string that matches nothing
    with pytest.raises(q.QueryError, match="no such wheel"):
        q.list_revolutions(engine, wheel="w1' OR '1'='1")
    assert len(q.list_sessions(engine)) == 3


def cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_formats(populated, capsys):
    _, url, (s1, s2, _), (t1, _) = populated
    code, out, err = cli(capsys, "query", "sessions", "--db", url, "--format", "json")
    assert code == 0, err
    assert [r["session"] for r in json.loads(out)][-1] == s1
    code, out, _ = cli(capsys, "query", "revolutions", "--db", url, "--session", str(s1), "--wheel", "w2",
                       "--channel", "fused", "--until", "0.55", "--format", "csv")  # fmt: skip
    rows = list(csv.DictReader(io.StringIO(out)))
    assert code == 0 and [int(r["revolution"]) for r in rows] == [0, 1, 2, 3, 4, 5]
    assert float(rows[0]["fz_n"]) == pytest.approx(t1["w2"][0][0], rel=1e-6)
    code, out, _ = cli(capsys, "query", "summary", "--db", url, "--session", str(s1), "--format", "json")
    summ = json.loads(out)
    assert code == 0 and summ["wheels"][0]["revolutions"] == 400
    code, out, _ = cli(capsys, "query", "summary", "--db", url, "--session", str(s1), "--wheel", "w1")
    assert code == 0 and "load spectrum" in out and "fz_n.p95" in out
    code, out, _ = cli(capsys, "query", "summary", "--db", url, "--session", str(s1), "--format", "csv")
    assert code == 0 and out.startswith("wheel,key,value\n") and "w1,fz_n.mean," in out
    code, out, _ = cli(capsys, "query", "compare", "--db", url, "--tire", "TIRE-A", "--wheel", "w1")
    assert code == 0 and len(out.strip().splitlines()) == 3  # header + 2 sessions
    code, out, _ = cli(capsys, "query", "compare", "--db", url, "--session", str(s1), "--session", str(s2))
    assert code == 0 and len(out.strip().splitlines()) == 5
    code, out, _ = cli(capsys, "query", "alerts", "--db", url, "--session", str(s1), "--state", "cleared")
    assert code == 0 and "overload" in out
    code, out, _ = cli(capsys, "query", "events", "--db", url, "--format", "json")
    assert code == 0 and len(json.loads(out)) == 2


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["summary", "--session", "999"], "session 999: no such session"),
        (["summary", "--session", "1", "--wheel", "zz"], "wheel 'zz': not in session 1"),
        (
            ["revolutions", "--since", "soon"],
            "--since: 'soon' is not an ISO-8601 time or a number of seconds",
        ),
        (["compare"], "compare: give --tire ID or --session N"),
    ],
)
def test_cli_bad_input_exit_2(populated, capsys, argv, message):
    _, url, _, _ = populated
    code, out, err = cli(capsys, "query", argv[0], "--db", url, *argv[1:])
    assert code == 2 and out == ""
    assert err.strip().count("\n") == 0 and message in err


def test_cli_unreachable_or_missing_db(capsys, tmp_path):
    code, _, err = cli(capsys, "query", "sessions", "--db", "postgresql+psycopg://x@127.0.0.1:1/none")
    assert code == 2 and "cannot connect" in err and err.strip().count("\n") == 0
    code, _, err = cli(capsys, "query", "sessions", "--db", str(tmp_path / "none.db"))
    assert code == 2 and "no such database file" in err
    assert not (tmp_path / "none.db").exists()  # a query never creates a database


def test_revolution_dt_overlapping_windows_and_gap():
    # windows of 0.13 s every 0.1 s (overlapping), then a 5 s gap, then two more
    ts = np.array([0.0, 0.1, 0.2, 5.2, 5.3])
    te = ts + 0.13
    dt = sa.revolution_dt(ts, te)
    np.testing.assert_allclose(dt, [0.1, 0.1, 0.13, 0.1, 0.13])
    assert sa.revolution_dt(np.array([1.0]), np.array([1.2]))[0] == pytest.approx(0.2)
