"""Bad input (issue 10 items 7 and 8) and the configuration schema (issue 11): every case is one
line per error naming the file and key/column, exit 2, no traceback, nothing written or stored."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from itire.cli import main
from itire.errors import ConfigError, DataError
from itire.records import StrainRecord
from itire.strain_csv import read_strain_csv, write_strain_csv
from itire.tire import parse_tire

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _config(tmp_path: Path, edit=None, name: str = "itire.yaml") -> Path:
    d = yaml.safe_load((EXAMPLES / "itire.yaml").read_text())
    d["wheels"][0]["tire"] = str(EXAMPLES / "tire-table2.yaml")
    if edit is not None:
        edit(d)
    p = tmp_path / name
    p.write_text(yaml.safe_dump(d))
    return p


def _record(n: int = 3000, rate: float = 1000.0, angle: bool = True) -> StrainRecord:
    t = np.arange(n) / rate
    omega = 2 * math.pi * 3.0  # 3 revolutions per second
    phase = np.mod(omega * t + math.pi, 2 * math.pi) - math.pi
    x = 300.0 * np.exp(-8 * phase**2) + 20.0 * np.cos(phase) + 1e-3 * np.arange(n)
    return StrainRecord(t, np.column_stack([x, 0.5 * x]), ("r1.circ", "r2.circ"), phase if angle else None)


# --------------------------------------------------------------------------- configuration
def test_config_with_three_errors_reports_all_three_with_key_paths(tmp_path, capsys):
    def edit(d):
        d["wheels"][0]["bridge"]["gauge_factor"] = -2.1
        d["bus"]["bitrate"] = "fast"
        d["daq"]["colour"] = "red"

    p = _config(tmp_path, edit)
    rc, out, err = run_cli(capsys, "config", "check", p)
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert sorted(lines) == sorted(
        [
            "itire.yaml: wheels.0.bridge.gauge_factor: Input should be greater than 0, got -2.1",
            "itire.yaml: bus.bitrate: Input should be a valid integer, got 'fast'",
            "itire.yaml: daq.colour: unknown key",
        ]
    )


def test_config_errors_of_every_section_at_once():
    d = yaml.safe_load((EXAMPLES / "itire.yaml").read_text())
    d.update(storage={"batch_size": 0}, estimator={"method": "magic"}, publish={"use": 1},
             alerts={"overload": {"raise": "high"}})  # fmt: skip
    d["wheels"][0]["node"] = True
    with pytest.raises(ConfigError) as exc:
        from itire.config import config_from_dict

        config_from_dict(d, "c.yaml", EXAMPLES)
    keys = sorted(line.split(": ")[1] for line in str(exc.value).splitlines())
    assert keys == [
        "alerts.overload.raise", "estimator.method", "publish.use", "storage.batch_size", "wheels.0.node",
    ]  # fmt: skip


def test_config_check_ok_and_schema(tmp_path, capsys):
    rc, out, _ = run_cli(capsys, "config", "check", _config(tmp_path))
    assert rc == 0 and out.strip().endswith(": OK")
    rc, out, _ = run_cli(capsys, "config", "schema")
    doc = json.loads(out)
    assert rc == 0 and doc["additionalProperties"] is False and doc["required"] == ["wheels"]
    sections = {"bus", "dbc", "wheels", "daq", "storage", "alerts", "estimator", "publish"}
    assert set(doc["properties"]) == sections
    wheel = doc["$defs"]["WheelSection"]
    assert wheel["additionalProperties"] is False and "rosettes" in wheel["properties"]
    assert doc["$defs"]["BridgeSection"]["properties"]["gauge_factor"]["exclusiveMinimum"] == 0
    assert doc["$defs"]["StorageSettings"]["additionalProperties"] is False
    rc, out, _ = run_cli(capsys, "config", "schema", "--for", "tire")
    tire = json.loads(out)["properties"]
    assert rc == 0 and (tire["R"]["minimum"], tire["R"]["maximum"]) == (0.05, 2.0)
    rc, out, _ = run_cli(capsys, "config", "schema", "--for", "scenario")
    assert rc == 0 and "segments" in json.loads(out)["required"]


def test_unknown_bus_interface_is_a_config_error(tmp_path, capsys):
    p = _config(tmp_path, lambda d: d["bus"].update(interface="nosuch"))
    db = tmp_path / "x.db"
    rc, _, err = run_cli(capsys, "run", "--config", p, "--db", db, "--duration", "1")
    assert rc == 2 and "bus.interface: unknown python-can interface 'nosuch'" in err
    assert len(err.strip().splitlines()) == 1 and not db.exists()


# --------------------------------------------------------------------------- tire file (item 7)
def test_tire_implausible_values_all_named_at_once():
    with pytest.raises(ConfigError) as exc:
        parse_tire({"h": True, "R": 1000000, "EI": 1e300, "kw": 1e-300}, "car.yaml")
    lines = str(exc.value).splitlines()
    assert len(lines) == 4 and all(line.startswith("car.yaml: ") for line in lines)
    assert "car.yaml: h: Input should be a valid number, got True" in lines
    assert "car.yaml: R: Input should be less than or equal to 2, got 1000000" in lines


@pytest.mark.parametrize("text", ["h: 1.0e-300\n", "EI: 1.0e+300\n", "h: true\n", "R: 1000000\n", "y: 0\n"])
def test_bad_tire_file_exits_2(text, tmp_path, capsys):
    tire = tmp_path / "tire.yaml"
    tire.write_text(text)
    csv = tmp_path / "run.csv"
    write_strain_csv(_record(), csv)
    out = tmp_path / "out.csv"
    rc, _, err = run_cli(capsys, "estimate", "--input", csv, "--tire", tire, "--out", out)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and str(tire) in err
    assert not out.exists()


def test_yaml_1e5_is_a_number(tmp_path):
    from itire.tire import load_tire

    p = tmp_path / "t.yaml"
    p.write_text("p0: 2e5\nkw: 6E5\n")
    t = load_tire(p)
    assert (t.p0, t.kw) == (2e5, 6e5)


# --------------------------------------------------------------------------- strain CSV (item 7)
@pytest.mark.parametrize("scale", [1e6, 1e-3], ids=["microseconds", "kiloseconds"])
def test_csv_time_in_wrong_unit_is_named(scale, tmp_path):
    rec = _record()
    p = tmp_path / "run.csv"
    write_strain_csv(StrainRecord(rec.time_s * scale, rec.strain_ue, rec.channels, rec.angle_rad), p)
    with pytest.raises(DataError, match=r"column 'time_s': implausible sample rate .* must be in seconds"):
        read_strain_csv(p)


def test_csv_huge_strain_is_named(tmp_path):
    p = tmp_path / "run.csv"
    p.write_text("time_s,r1.circ\n0,1\n0.001,1e300\n0.002,3\n")
    with pytest.raises(DataError, match=r"column 'r1.circ', row 2: strain 1e\+300 ue outside"):
        read_strain_csv(p)


def test_csv_angles_are_wrapped_not_rejected(tmp_path):
    p = tmp_path / "run.csv"
    p.write_text("time_s,angle_rad,r1.circ\n0,3.141593,1\n0.001,4.0,2\n0.002,-7.0,3\n")
    rec = read_strain_csv(p)
    assert rec.angle_rad[0] == 3.141593  # within rounding of pi: kept as written
    assert rec.angle_rad[1] == pytest.approx(4.0 - 2 * math.pi)
    assert rec.angle_rad[2] == pytest.approx(-7.0 + 2 * math.pi)


def test_csv_unknown_rosette_names_the_column(tmp_path, capsys):
    rec = _record()
    p = tmp_path / "run.csv"
    write_strain_csv(StrainRecord(rec.time_s, rec.strain_ue, ("r1.circ", "front.circ"), rec.angle_rad), p)
    out = tmp_path / "est.csv"
    rc, _, err = run_cli(capsys, "estimate", "--input", p, "--out", out)
    assert rc == 2 and "column 'front.circ': rosette 'front' is not in the sensor layout" in err
    assert not out.exists()


# --------------------------------------------------------------------------- tracebacks (item 8)
@pytest.mark.parametrize("what", ["csv", "tire", "config", "scenario"])
def test_not_utf8_is_one_line(what, tmp_path, capsys):
    bad = tmp_path / f"bad.{what}"
    bad.write_bytes(b"time_s,r1.circ\n0,\xff\xfe1\n" if what == "csv" else b"kw: 5\n\xff\xfe: 1\n")
    argv = {
        "csv": ["estimate", "--input", bad],
        "tire": ["estimate", "--input", EXAMPLES / "tire-table2.yaml", "--tire", bad],
        "config": ["config", "check", bad],
        "scenario": ["simulate", "--scenario", bad, "--out", tmp_path / "o.csv"],
    }[what]
    if what == "tire":
        csv = tmp_path / "run.csv"
        write_strain_csv(_record(), csv)
        argv[2] = csv
    rc, _, err = run_cli(capsys, *argv)
    assert rc == 2 and "not UTF-8" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o.csv").exists()


def test_deep_yaml_is_one_line(tmp_path, capsys):
    p = tmp_path / "deep.yaml"
    p.write_text("a: " + "[" * 5000 + "]" * 5000 + "\n")
    rc, _, err = run_cli(capsys, "config", "check", p)
    assert rc == 2 and "nested deeper than" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("where", ["missing", "readonly", "isdir"])
def test_out_destination_checked_before_anything_is_stored(where, tmp_path, capsys):
    csv = tmp_path / "run.csv"
    write_strain_csv(_record(), csv)
    out = {
        "missing": tmp_path / "nope" / "est.csv",
        "readonly": Path("/proc/itire-est.csv"),  # a read-only file system, even for root
        "isdir": tmp_path / "d.csv",
    }[where]
    if where == "isdir":
        out.mkdir()
    db = tmp_path / "s.db"
    rc, _, err = run_cli(capsys, "estimate", "--input", csv, "--out", out, "--db", db)
    assert rc == 2 and "--out" in err and len(err.strip().splitlines()) == 1, err
    assert not db.exists()


def test_simulate_calibrate_out_checked_first(tmp_path, capsys):
    rc, _, err = run_cli(capsys, "simulate", "--scenario", "paper-test-1", "--out", "/proc/x.csv")
    assert rc == 2 and "cannot write" in err
    csv = tmp_path / "run.csv"
    write_strain_csv(_record(), csv)
    out = tmp_path / "no" / "t.yaml"
    rc, _, err = run_cli(capsys, "calibrate", "--input", csv, "--truth", csv, "--out", out)
    assert rc == 2 and "does not exist" in err


def test_report_out_onto_a_file(tmp_path, capsys):
    f = tmp_path / "report"
    f.write_text("x")
    rc, _, err = run_cli(capsys, "report", "--db", tmp_path / "none.db", "--session", "1", "--out", f)
    assert rc == 2 and "exists and is not a directory" in err and f.read_text() == "x"


@pytest.mark.parametrize(
    "doc",
    ['{"time": "yesterday"}', '{"counters": 3}', '{"wheels": {"w1": {"gaps": "many"}}}', '{"alerts": [1]}'],
)
def test_monitor_malformed_status(doc, tmp_path, capsys):
    p = tmp_path / "status.json"
    p.write_text(doc)
    rc, _, err = run_cli(capsys, "monitor", "--status", p, "--count", "1")
    assert rc == 2 and "not an itire status document" in err


def test_huge_scenario_is_refused_before_allocation(tmp_path, capsys):
    p = tmp_path / "huge.yaml"
    p.write_text("segments: [{revolutions: 1000000, fz_n: 500, speed_kmh: 1}]\nsample_rate_hz: 200000\n")
    out = tmp_path / "o.csv"
    rc, _, err = run_cli(capsys, "simulate", "--scenario", p, "--out", out)
    assert rc == 2 and "samples" in err and not out.exists()


def test_messages_print_plain_numbers(tmp_path):
    p = tmp_path / "run.csv"
    p.write_text("time_s,r1.circ\n0.001,1\n0.001,2\n")
    with pytest.raises(DataError) as exc:
        read_strain_csv(p)
    assert "np.float64" not in str(exc.value) and "(0.001 then 0.001)" in str(exc.value)
