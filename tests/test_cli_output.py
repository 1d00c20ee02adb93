"""One table formatter and the CSV/JSON writers for ``itire estimate`` and ``itire query``;
``query revolutions`` streams with a default limit; ``query summary`` defaults to the latest session."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from itire.cli import main
from itire.cli._output import Limited, format_table, write_csv, write_json, write_rows
from itire.cli.query import DEFAULT_REVOLUTION_LIMIT
from itire.records import Estimate
from itire.storage.api import store_offline_run


def test_table_names_columns_by_the_data_and_right_aligns_numbers():
    rows = [
        {"wheel": "w1", "revolution": 0, "speed_mps": 2.5, "residual_ue": math.nan, "flag_names": ""},
        {
            "wheel": "front-left",
            "revolution": 12,
            "speed_mps": 13.25,
            "residual_ue": 0.5,
            "flag_names": "gap",
        },
    ]
    lines = format_table(rows).splitlines()
    assert lines[0].split() == ["wheel", "revolution", "speed_mps", "residual_ue", "flag_names"]
    # numbers end at their header's right edge, text starts at its header's left edge
    for name in ("revolution", "speed_mps", "residual_ue"):
        right = lines[0].index(name) + len(name)
        for line in lines[2:]:
            assert line[right - 1] != " " and (len(line) == right or line[right] == " "), (name, line)
    assert lines[1].startswith("w1 ") and lines[2].startswith("front-left ")
    # one number of decimals per float column: the decimal points line up
    col = lines[0].index("speed_mps") + len("speed_mps")
    assert [ln[:col].split()[-1] for ln in lines[1:]] == ["2.5000", "13.2500"]
    assert lines[1].split()[2:] == ["2.5000"]  # NaN residual is an empty cell, empty flags too


def test_csv_is_exact_and_json_has_null_and_nothing_is_written_before_the_first_row():
    rows = [{"a": 0.1 + 0.2, "b": None, "c": math.inf}, {"a": 1, "b": "x", "c": np.float64(2.0)}]
    buf = io.StringIO()
    assert write_csv(rows, buf) == 2
    got = list(csv.reader(io.StringIO(buf.getvalue())))
    assert got == [["a", "b", "c"], [repr(0.1 + 0.2), "", ""], ["1", "x", "2.0"]]
    buf = io.StringIO()
    assert write_json(rows, buf) == 2
    want = [{"a": 0.1 + 0.2, "b": None, "c": None}, {"a": 1, "b": "x", "c": 2.0}]
    assert json.loads(buf.getvalue()) == want

    def failing():
        raise ValueError("no such session")
        yield {}  # pragma: no cover

    for fmt in ("table", "csv", "json"):
        buf = io.StringIO()
        with pytest.raises(ValueError):
            write_rows(failing(), fmt, buf)
        assert buf.getvalue() == ""


def test_limited_says_when_rows_were_left_out():
    shown = Limited(iter(range(6)), 5)
    assert list(shown) == [0, 1, 2, 3, 4] and shown.truncated
    shown = Limited(iter(range(5)), 5)
    assert list(shown) == [0, 1, 2, 3, 4] and not shown.truncated
    shown = Limited(iter(range(7)), None)
    assert len(list(shown)) == 7 and not shown.truncated


def _estimates(n: int, wheel: str = "w1") -> list[Estimate]:
    return [
        Estimate(i, "fused", 0.1 * i, 0.1 * i + 0.1, 500.0 + i, 10.0, 14.0, "fused", wheel=wheel,
                 t_peak_s=0.1 * i + 0.05)
        for i in range(n)
    ]  # fmt: skip


@pytest.fixture
def big(db_url):
    n = DEFAULT_REVOLUTION_LIMIT + 200
    s1 = store_offline_run(db_url, "big.csv", _estimates(n), (), time_origin_s=1.7e9)
    s2 = store_offline_run(db_url, "small.csv", _estimates(3, "w2"), (), time_origin_s=1.7e9 + 3600)
    return db_url, n, s1, s2


def _cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_query_revolutions_stops_at_the_default_limit_and_all_lists_every_row(big, capsys):
    url, n, s1, _ = big
    code, out, err = _cli(capsys, "query", "revolutions", "--db", url, "--session", str(s1))
    lines = out.splitlines()
    assert code == 0, err
    assert len(lines) == 1 + DEFAULT_REVOLUTION_LIMIT + 1  # header, rows, footer
    assert lines[-1].startswith(f"(first {DEFAULT_REVOLUTION_LIMIT} rows") and "--all" in lines[-1]
    code, out, err = _cli(capsys, "query", "revolutions", "--db", url, "--session", str(s1),
                          "--format", "csv")  # fmt: skip
    rows = list(csv.DictReader(io.StringIO(out)))
    assert len(rows) == DEFAULT_REVOLUTION_LIMIT and f"first {DEFAULT_REVOLUTION_LIMIT} rows" in err
    code, out, err = _cli(capsys, "query", "revolutions", "--db", url, "--session", str(s1), "--all",
                          "--format", "json")  # fmt: skip
    rows = json.loads(out)
    assert code == 0 and [r["revolution"] for r in rows] == list(range(n)) and err == ""
    code, out, _ = _cli(capsys, "query", "revolutions", "--db", url, "--session", str(s1), "--limit", "7")
    assert len(out.splitlines()) == 1 + 7 + 1
    code, out, _ = _cli(capsys, "query", "revolutions", "--db", url, "--session", str(s1), "--limit", str(n))
    assert len(out.splitlines()) == 1 + n  # exactly the limit: no footer
    with pytest.raises(SystemExit):
        main(["query", "revolutions", "--db", url, "--limit", "3", "--all"])


def test_query_summary_defaults_to_the_latest_session(big, capsys):
    url, _, s1, s2 = big
    code, out, err = _cli(capsys, "query", "summary", "--db", url, "--format", "json")
    assert code == 0 and json.loads(out)["session"] == s2 and json.loads(out)["wheels"][0]["wheel"] == "w2"
    assert f"session {s2} (the latest" in err
    code, out, _ = _cli(capsys, "query", "summary", "--db", url, "--session", str(s1), "--format", "json")
    assert json.loads(out)["session"] == s1


def test_query_summary_of_an_empty_database(tmp_path, capsys):
    from itire.storage.db import open_database

    db = tmp_path / "empty.db"
    open_database(db).dispose()
    code, out, err = _cli(capsys, "query", "summary", "--db", str(db))
    assert code == 2 and out == "" and "no sessions" in err


@pytest.fixture(scope="module")
def run_csv(tmp_path_factory):
    import dataclasses

    from itire.simulator.generate import simulate, write_truth_csv
    from itire.simulator.scenario import Segment, load_scenario
    from itire.strain_csv import write_strain_csv

    sc = load_scenario("paper-test-1")
    sim = simulate(dataclasses.replace(sc, segments=(Segment(4, 500.0, 10 / 3.6, 0.02),)), seed=0)
    d = tmp_path_factory.mktemp("run")
    write_strain_csv(sim.record, d / "run.csv")
    write_truth_csv(sim.truth, d / "run.truth.csv")
    return d / "run.csv"


def test_estimate_format_csv_and_json_match_the_out_files(run_csv, tmp_path, capsys):
    base = ["estimate", "--input", str(run_csv), "--channel", "r1.circ"]
    truth = str(run_csv.with_name("run.truth.csv"))
    for fmt in ("csv", "json"):
        code, out, err = _cli(capsys, *base, "--format", fmt, "--truth", truth)
        assert code == 0, err
        assert "max over levels" in err and "max over levels" not in out  # stdout stays parseable
        path = tmp_path / f"est.{fmt}"
        assert _cli(capsys, *base, "--out", str(path))[0] == 0
        assert out == path.read_text()
    rows = json.loads(out)
    assert [r["revolution"] for r in rows] == [0, 1, 2, 3] and all(abs(r["fz_n"] - 500) < 0.5 for r in rows)
    assert rows[0]["fz_sd_n"] is None or math.isfinite(rows[0]["fz_sd_n"])  # NaN is null, not NaN


def test_estimate_table_uses_the_data_names(run_csv, capsys):
    code, out, _ = _cli(capsys, "estimate", "--input", str(run_csv), "--channel", "r1.circ")
    head = out.splitlines()[0].split()
    assert code == 0 and head[:5] == ["revolution", "wheel", "channel", "t_peak_s", "fz_n"]
    assert "speed_mps" in head and "residual_ue" in head and "speed" not in head and "resid" not in head
    rows = [ln.split() for ln in out.splitlines()[1:5]]
    assert [r[0] for r in rows] == ["0", "1", "2", "3"]
    assert all(abs(float(r[head.index("fz_n")]) - 500) < 0.5 for r in rows)


def test_estimate_format_and_out_suffix_must_agree(run_csv, tmp_path, capsys):
    out = tmp_path / "est.csv"
    code, _, err = _cli(capsys, "estimate", "--input", str(run_csv), "--format", "json", "--out", str(out))
    assert code == 2 and "--format json" in err and not out.exists()
