"""The lateral inputs: ``wheels[].side`` (default from the name), rosette ``lateral_offset_mm``
from the configuration into the layout, and ``itire estimate --rosettes FILE`` for CSV input."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from itire.cli import main
from itire.config import config_from_dict, default_side, load_config, load_rosettes
from itire.errors import ConfigError
from itire.layout import DEFAULT_LAYOUT, lateral_offset_y_m

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize(
    ("name", "side"),
    [("FL", "left"), ("RL", "left"), ("fr", "right"), ("RR", "right"), ("RF", "right"),
     ("front-right", "right"), ("rear_Right", "right"), ("front-left", "left"), ("w1", "left")],
)  # fmt: skip
def test_default_side_from_the_name(name, side):
    assert default_side(name) == side


def _cfg(wheels, tmp_path):
    return config_from_dict({"wheels": wheels}, source="c.yaml", base_dir=tmp_path)


def test_side_and_lateral_offsets_flow_into_the_wheel(tmp_path):
    ros = [
        {"name": "a", "mount_angle_deg": 0.0, "lateral_offset_mm": 42.5},
        {"name": "b", "mount_angle_deg": 0.0, "lateral_offset_mm": -20.0},
    ]
    cfg = _cfg([{"name": "FR", "node": 0, "rosettes": ros}, {"name": "w2", "node": 1, "side": "right"},
                {"name": "front-right", "node": 2, "side": "left"}], tmp_path)  # fmt: skip
    fr, w2, odd = cfg.wheels
    assert (fr.side, w2.side, odd.side) == ("right", "right", "left")  # explicit side wins over the name
    assert [r.lateral_offset_m for r in fr.layout.rosettes] == pytest.approx([0.0425, -0.020])
    # mirrored on the right wheel: outboard is -y
    assert lateral_offset_y_m(fr.layout.rosette("a"), fr.side) == pytest.approx(-0.0425)
    # without rosettes: the default layout's offsets, the same as itire.layout.DEFAULT_LAYOUT
    assert [r.lateral_offset_m for r in w2.layout.rosettes] == [
        r.lateral_offset_m for r in DEFAULT_LAYOUT.rosettes
    ]
    ex = load_config(EXAMPLES / "itire.yaml").wheels[0]
    assert ex.side == "left" and [r.lateral_offset_m for r in ex.layout.rosettes] == pytest.approx(
        [0.03, -0.03, 0]
    )


def test_bad_side_and_offset_are_one_line_each_with_the_key_path(tmp_path):
    with pytest.raises(ConfigError) as e:
        ros = [{"name": "r1", "lateral_offset_mm": 900.0}, {"name": "r2", "lateral_offset_mm": "x"}]
        _cfg([{"name": "FL", "side": "outer", "rosettes": ros}], tmp_path)
    lines = str(e.value).splitlines()
    assert any(ln.startswith("c.yaml: wheels.0.side: Input should be 'left' or 'right'") for ln in lines)
    assert any(
        ln.startswith("c.yaml: wheels.0.rosettes.0.lateral_offset_mm: Input should be less than")
        for ln in lines
    )
    assert any(
        ln.startswith("c.yaml: wheels.0.rosettes.1.lateral_offset_mm: Input should be a valid number")
        for ln in lines
    )


def test_load_rosettes_file(tmp_path):
    p = tmp_path / "ros.yaml"
    p.write_text(
        "side: right\nrosettes:\n"
        "  - {name: s1, lateral_offset_mm: 25}\n  - {name: s2, lateral_offset_mm: -25}\n"
    )
    got = load_rosettes(p)
    assert got.side == "right" and [r.name for r in got.layout.rosettes] == ["s1", "s2"]
    assert [r.lateral_offset_m for r in got.layout.rosettes] == pytest.approx([0.025, -0.025])
    p.write_text("rosettes:\n  - {name: s1}\n")
    assert load_rosettes(p).side == "left"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("rosettes:\n  - {name: s1, lateral_offset_mm: 600}\n",
         r"ros\.yaml: rosettes\.0\.lateral_offset_mm: Input should be less than or equal to 500"),
        ("rosettes: []\n", r"ros\.yaml: rosettes: List should have at least 1 item"),
        ("rosettes:\n  - {name: s1}\nside: middle\n", r"ros\.yaml: side: Input should be 'left' or 'right'"),
        ("rosettes:\n  - {name: s1, offset: 3}\n", r"ros\.yaml: rosettes\.0\.offset: unknown key"),
        ("- {name: s1}\n", r"ros\.yaml: expected a mapping with a 'rosettes:' list, got list"),
        ("rosettes: [\n", r"ros\.yaml: not valid YAML"),
    ],
)  # fmt: skip
def test_bad_rosettes_file_is_one_line(tmp_path, text, message):
    p = tmp_path / "ros.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message) as e:
        load_rosettes(p)
    assert len(str(e.value).splitlines()) == 1


def _renamed_csv(tmp_path: Path) -> Path:
    """A short simulated strain CSV whose rosettes are called s1/s2 instead of r1/r2."""
    (tmp_path / "s.yaml").write_text(
        "name: ros\nsegments:\n  - {revolutions: 3, fz_n: 600.0, speed_kmh: 10.0, slip_ratio: 0.02}\n"
    )
    assert main(["simulate", "--scenario", str(tmp_path / "s.yaml"), "--out", str(tmp_path / "run.csv")]) == 0
    with (tmp_path / "run.csv").open() as f:
        rows = list(csv.reader(f))
    keep = [i for i, c in enumerate(rows[0]) if c in ("time_s", "angle_rad", "r1.circ", "r2.circ")]
    out = tmp_path / "s.csv"
    with out.open("w", newline="") as f:
        w = csv.writer(f)
        for r in rows:
            w.writerow([r[i].replace("r1.", "s1.").replace("r2.", "s2.") for i in keep])
    return out


def test_estimate_rosettes_file_gives_the_layout_of_a_csv(tmp_path, capsys):
    src = _renamed_csv(tmp_path)
    capsys.readouterr()
    assert main(["estimate", "--input", str(src), "--out", str(tmp_path / "no.csv")]) == 2
    assert "rosette 's1' is not in the sensor layout" in capsys.readouterr().err
    assert not (tmp_path / "no.csv").exists()
    ros = tmp_path / "ros.yaml"
    ros.write_text(yaml.safe_dump({"rosettes": [{"name": "s1", "lateral_offset_mm": 30.0},
                                                {"name": "s2", "lateral_offset_mm": -30.0}]}))  # fmt: skip
    out = tmp_path / "est.csv"
    assert main(["estimate", "--input", str(src), "--rosettes", str(ros), "--out", str(out)]) == 0
    with out.open() as f:
        rows = list(csv.DictReader(f))
    assert {r["channel"] for r in rows} == {"s1.circ", "s2.circ", "fused"}
    assert all(abs(float(r["fz_n"]) - 600.0) < 5.0 for r in rows if r["channel"] == "fused")


def test_estimate_with_a_bad_rosettes_file_exits_2_before_any_work(tmp_path, capsys):
    ros = tmp_path / "ros.yaml"
    ros.write_text("rosettes:\n  - {name: s1, lateral_offset_mm: true}\n")
    out = tmp_path / "est.csv"
    code = main(
        ["estimate", "--input", str(tmp_path / "missing.csv"), "--rosettes", str(ros), "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err and not out.exists()
    assert err.strip().splitlines() == [
        f"itire estimate: error: {ros}: rosettes.0.lateral_offset_mm: "
        "Input should be a valid number, got True"
    ]
    assert main(["estimate", "--input", "x.csv", "--rosettes", str(tmp_path / "none.yaml")]) == 2
    assert "none.yaml: no such rosettes file" in capsys.readouterr().err


def test_the_side_reaches_the_lateral_fit(tmp_path):
    """A left wheel's cornering record read as a right wheel's: the offsets mirror, so does Fy."""
    (tmp_path / "c.yaml").write_text(
        "name: corner\nmeasurement: {ideal: false, noise_ue_rms: 2.0}\nsegments:\n"
        "  - {revolutions: 6, fz_n: 700.0, speed_kmh: 30.0, slip_angle_deg: 5.0, mu_s: 2.0, mu_d: 1.8}\n"
    )
    assert main(["simulate", "--scenario", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "c.csv")]) == 0
    truth = [float(r["fy_n"]) for r in csv.DictReader((tmp_path / "c.truth.csv").open())]
    fy = {}
    for side in ("left", "right"):
        ros = tmp_path / f"{side}.yaml"
        ros.write_text(yaml.safe_dump({"side": side, "rosettes": [
            {"name": "r1", "lateral_offset_mm": 30.0}, {"name": "r2", "lateral_offset_mm": -30.0},
            {"name": "r3", "mount_angle_deg": 123.75}]}))  # fmt: skip
        out = tmp_path / f"{side}.csv"
        assert (
            main(["estimate", "--input", str(tmp_path / "c.csv"), "--rosettes", str(ros), "--out", str(out)])
            == 0
        )
        fused = [r for r in csv.DictReader(out.open()) if r["channel"] == "fused" and r["fy_n"]]
        fy[side] = {int(r["revolution"]): float(r["fy_n"]) for r in fused}
    assert len(fy["left"]) >= 3 and fy["left"].keys() == fy["right"].keys()
    for k, v in fy["left"].items():
        assert v == pytest.approx(truth[k], rel=0.02) and truth[k] < -500.0
        assert fy["right"][k] == pytest.approx(-v, rel=0.02)
