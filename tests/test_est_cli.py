"""``itire estimate`` and bad input: one-line errors naming file and column/row or key, exit 2,
no traceback, no output file."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from itire.cli import main
from itire.records import ESTIMATE_COLUMNS, StrainRecord
from itire.simulator.generate import simulate, write_truth_csv
from itire.simulator.scenario import Segment, load_scenario
from itire.strain_csv import write_strain_csv


@lru_cache(maxsize=1)
def short_run():
    sc = load_scenario("paper-test-1")
    sc = dataclasses.replace(sc, segments=(Segment(4, 500.0, 10 / 3.6, 0.02),))
    return simulate(sc, seed=0)


def with_channels(rec: StrainRecord, **columns: np.ndarray) -> StrainRecord:
    x = rec.strain_ue.copy()
    for name, values in columns.items():
        x[:, rec.channels.index(name.replace("_", "."))] = values
    return dataclasses.replace(rec, strain_ue=x)


@pytest.fixture
def good_csv(tmp_path) -> Path:
    sim = short_run()
    p = tmp_path / "run.csv"
    write_strain_csv(sim.record, p)
    write_truth_csv(sim.truth, tmp_path / "run.truth.csv")
    return p


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_estimate_writes_csv_and_json(good_csv, tmp_path, capsys):
    out = tmp_path / "est.csv"
    rc, _, err = run_cli(capsys, "estimate", "--input", str(good_csv), "--out", str(out))
    assert rc == 0, err
    lines = out.read_text().splitlines()
    assert lines[0].split(",") == list(ESTIMATE_COLUMNS)
    channels = [line.split(",")[2] for line in lines[1:]]
    assert set(channels) == {"r1.circ", "r2.circ", "r3.circ", "fused"}
    out_json = tmp_path / "est.json"
    argv = ["estimate", "--input", str(good_csv), "--channel", "r1.circ", "--out", str(out_json)]
    rc, _, _ = run_cli(capsys, *argv)
    rows = json.loads(out_json.read_text())
    assert rc == 0 and [r["revolution"] for r in rows] == [0, 1, 2, 3]
    assert all(abs(r["fz_n"] - 500.0) < 0.5 for r in rows)


def test_estimate_prints_a_table_and_the_error_summary(good_csv, capsys):
    truth = good_csv.with_name("run.truth.csv")
    rc, out, _ = run_cli(
        capsys, "estimate", "--input", str(good_csv), "--channel", "r1.circ", "--truth", str(truth)
    )
    assert rc == 0
    assert "fz_n" in out and "r1.circ" in out
    assert "max over levels: Fz" in out


def bad_record_cases():
    sim = short_run()
    rec = sim.record
    n = len(rec.time_s)
    x = rec.channel("r1.circ").copy()
    sat = x.copy()
    sat[1000:1300] = 5000.0  # stuck at the upper rail for 300 samples
    return {
        "flat": (with_channels(rec, r1_circ=np.full(n, 12.0)), ["r1.circ", "flat"]),
        "saturated": (with_channels(rec, r1_circ=sat), ["r1.circ", "saturated"]),
        "short": (dataclasses.replace(rec, time_s=rec.time_s[:400], strain_ue=rec.strain_ue[:400],
                                      angle_rad=rec.angle_rad[:400]), ["too short", "two revolutions"]),
        "short-no-angle": (dataclasses.replace(rec, time_s=rec.time_s[:400], strain_ue=rec.strain_ue[:400],
                                               angle_rad=None), ["r1.circ", "too short"]),
    }  # fmt: skip


@pytest.mark.parametrize("case", ["flat", "saturated", "short", "short-no-angle"])
def test_unusable_records(case, tmp_path, capsys):
    rec, words = bad_record_cases()[case]
    p = tmp_path / f"{case}.csv"
    write_strain_csv(rec, p)
    out = tmp_path / "out.csv"
    rc, _, err = run_cli(capsys, "estimate", "--input", str(p), "--out", str(out))
    assert rc == 2
    assert len(err.strip().splitlines()) == 1
    assert str(p) in err
    for w in words:
        assert w in err
    assert not out.exists()
    assert not list(tmp_path.glob(".out.csv*"))


def _write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("t,r1.circ\n0,1\n0.001,2\n", ["time_s"]),
        ("time_s,r1.circ\n0,1\n0.002,2\n0.001,3\n", ["time_s", "row 3", "not strictly increasing"]),
        ("time_s,r1.circ\n0,1\n0.001,nan\n0.002,3\n", ["r1.circ", "row 2", "not a finite number"]),
    ],
    ids=["no-time", "time-not-increasing", "nan"],
)
def test_bad_csv(text, words, tmp_path, capsys):
    p = _write(tmp_path / "bad.csv", text)
    out = tmp_path / "out.json"
    rc, _, err = run_cli(capsys, "estimate", "--input", str(p), "--out", str(out))
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and str(p) in err
    for w in words:
        assert w in err
    assert not out.exists()


@pytest.mark.parametrize(
    ("text", "words"),
    [("kw: 500000\nfoo: 1\n", ["foo: unknown key"]), ("kv: -100000\n", ["kv: Input should be greater than"])],
    ids=["unknown-key", "negative-stiffness"],
)
def test_bad_tire_file(text, words, good_csv, tmp_path, capsys):
    tire = _write(tmp_path / "tire.yaml", text)
    out = tmp_path / "out.csv"
    rc, _, err = run_cli(capsys, "estimate", "--input", str(good_csv), "--tire", str(tire), "--out", str(out))
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and str(tire) in err
    for w in words:
        assert w in err
    assert not out.exists()


def test_unsupported_suffixes(good_csv, tmp_path, capsys):
    rc, _, err = run_cli(capsys, "estimate", "--input", str(good_csv), "--out", str(tmp_path / "x.xlsx"))
    assert rc == 2 and "unsupported output" in err
    rc, _, err = run_cli(capsys, "estimate", "--input", str(tmp_path / "x.parquet"))
    assert rc == 2 and "unsupported input" in err


def test_no_traceback_in_a_subprocess(tmp_path):
    p = _write(tmp_path / "bad.csv", "time_s,r1.circ\n0,1\n0.002,2\n0.001,3\n")
    argv = [sys.executable, "-m", "itire", "estimate", "--input", str(p)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("itire estimate: error:")
    assert len(proc.stderr.strip().splitlines()) == 1
