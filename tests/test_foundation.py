"""The tire file and strain-CSV contracts: valid input round-trips, bad input names file/field."""

from __future__ import annotations

import numpy as np
import pytest

from itire.errors import ConfigError, DataError
from itire.records import StrainRecord
from itire.strain_csv import read_strain_csv, write_strain_csv
from itire.tire import TireParams, dump_tire, load_tire, parse_tire


def test_tire_defaults_are_table2():
    t = TireParams()
    assert (t.b, t.h, t.EI, t.R, t.rho, t.kw, t.kv, t.p0) == (0.175, 0.002, 0.03, 0.23, 2000, 5e5, 1e5, 1e5)
    assert t.y == pytest.approx(0.001)  # h / 2: inner liner
    assert t.sbfe_gain == pytest.approx(6e5 / 0.001)


def test_tire_file_round_trip(tmp_path):
    t = TireParams(kw=7e5, kv=3e4, h=0.005)
    path = tmp_path / "tire.yaml"
    dump_tire(t, path, comment="identified")
    assert load_tire(path) == t
    assert load_tire(None) == TireParams()


@pytest.mark.parametrize(
    "data, needle",
    [
        ({"kw": 5e5, "stiffness": 3}, "stiffness: unknown key"),
        ({"kv": -1e5}, "kv: Input should be greater than or equal to 100"),
        ({"R": "big"}, "R: Input should be a valid number, got 'big'"),
        ({"p0": -1.0}, "p0: Input should be greater than or equal to 0"),
        ({"h": True}, "h: Input should be a valid number, got True"),
        ({"R": 1000000}, "R: Input should be less than or equal to 2, got 1000000"),
        ({"EI": 1e300}, "EI: Input should be less than or equal to 10000"),
        ({"h": 1e-300}, "h: Input should be greater than or equal to 0.0001"),
        ([1, 2], "expected a mapping"),
    ],
)
def test_tire_bad_values_name_the_key(data, needle):
    with pytest.raises(ConfigError, match=needle) as exc:
        parse_tire(data, "car.yaml")
    assert str(exc.value).startswith("car.yaml: ")
    assert "\n" not in str(exc.value)


def test_tire_file_not_yaml(tmp_path):
    p = tmp_path / "t.yaml"
    p.write_text("kw: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_tire(p)


def _record(n=50, angle=True):
    t = np.arange(n) / 1000.0
    return StrainRecord(
        time_s=t,
        strain_ue=np.column_stack([np.sin(t * 50) * 100, np.cos(t * 50) * 10]),
        channels=("r1.circ", "r1.lat"),
        angle_rad=np.mod(t * 50 + np.pi, 2 * np.pi) - np.pi if angle else None,
    )


@pytest.mark.parametrize("angle", [True, False])
def test_strain_csv_round_trip(tmp_path, angle):
    rec = _record(angle=angle)
    path = tmp_path / "s.csv"
    write_strain_csv(rec, path)
    back = read_strain_csv(path)
    assert back.channels == rec.channels
    np.testing.assert_allclose(back.time_s, rec.time_s, atol=1e-9)
    np.testing.assert_allclose(back.strain_ue, rec.strain_ue, atol=1e-6)
    assert (back.angle_rad is None) == (not angle)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


@pytest.mark.parametrize(
    "text, needle",
    [
        ("t,r1.circ\n0,1\n", "no 'time_s' column"),
        ("time_s,r1.circ\n0,1\n0.002,2\n0.001,3\n", "column 'time_s', row 3: time not strictly increasing"),
        ("time_s,r1.circ\n0,1\n0.001,nan\n", "column 'r1.circ', row 2: not a finite number"),
        ("time_s,r1.circ\n0,1\n0.001,abc\n", "row 2, field 2: not a number"),
        ("time_s,r1.circ\n0,1\n0.001\n", "row 2: 1 fields, expected 2"),
        ("time_s,strain\n0,1\n", "must be named <rosette>.<grid>"),
        ("time_s\n0\n", "no strain channel"),
        ("", "empty file"),
        ("time_s,r1.circ\n", "no data rows"),
    ],
)
def test_strain_csv_bad_input(tmp_path, text, needle):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(DataError, match=needle) as exc:
        read_strain_csv(p)
    assert str(exc.value).startswith(str(p))


def test_strain_csv_missing_file(tmp_path):
    with pytest.raises(DataError, match="cannot read"):
        read_strain_csv(tmp_path / "nope.csv")
