"""``itire simulate``: writes the strain CSV + truth table; bad input exits 2 and writes nothing."""

from __future__ import annotations

import numpy as np
import pytest

from itire.cli import main
from itire.simulator.generate import read_truth_csv
from itire.strain_csv import read_strain_csv


def test_simulate_writes_csv_and_truth(tmp_path, capsys):
    out = tmp_path / "t2.csv"
    assert main(["simulate", "--scenario", "paper-test-2", "--out", str(out)]) == 0
    rec = read_strain_csv(out)
    truth = read_truth_csv(tmp_path / "t2.truth.csv")
    assert len(truth) == 40
    assert rec.channels[:3] == ("r1.circ", "r1.diag", "r1.lat") and len(rec.channels) == 9
    assert rec.angle_rad is not None
    assert rec.time_s[-1] < truth[-1].t_end_s
    assert [r.fx_n for r in truth[::10]] == pytest.approx([275.0, 125.0, 225.0, 375.0], rel=5e-3)
    assert rec.channel("r1.circ").max() > 1500  # bending model by default


def test_simulate_options_measurement_and_model(tmp_path):
    a, b, c = (tmp_path / f"{k}.csv" for k in "abc")
    args = ["simulate", "--scenario", "paper-test-1", "--strain-model", "paper", "--noise-ue", "5"]
    assert main([*args, "--offset-ue", "100", "--seed", "4", "--out", str(a)]) == 0
    assert main([*args, "--offset-ue", "100", "--seed", "4", "--out", str(b)]) == 0
    assert main([*args, "--offset-ue", "100", "--seed", "5", "--out", str(c)]) == 0
    ra, rb, rc = read_strain_csv(a), read_strain_csv(b), read_strain_csv(c)
    np.testing.assert_array_equal(ra.strain_ue, rb.strain_ue)
    assert not np.array_equal(ra.strain_ue, rc.strain_ue)
    # paper model (tens of ue) plus the 100 ue offset
    assert 90 < np.mean(ra.channel("r1.circ")) < 110
    assert ra.channel("r1.circ").max() < 200


def test_list(capsys):
    assert main(["simulate", "--list"]) == 0
    out = capsys.readouterr().out
    assert "paper-test-1" in out and "paper-test-2" in out


@pytest.mark.parametrize(
    ("scenario_text", "extra", "message"),
    [
        (None, ["--scenario", "no-such-scenario"], "unknown scenario"),
        ("segments: [{revolutions: 2, fz_n: -5, speed_kmh: 10}]\n", [], "segments.0.fz_n: Input"),
        ("segments: [\n", [], "not valid YAML"),
        ("segments: [{revolutions: 2, fz_n: 500, speed_kmh: 10}]\nwheels: 4\n", [], "wheels: unknown key"),
    ],
)
def test_bad_input_exits_2_without_output(tmp_path, capsys, scenario_text, extra, message):
    out = tmp_path / "run.csv"
    if scenario_text is not None:
        f = tmp_path / "sc.yaml"
        f.write_text(scenario_text)
        extra = ["--scenario", str(f)]
    rc = main(["simulate", *extra, "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == (["sc.yaml"] if scenario_text else [])


def test_unsupported_suffix_and_missing_dir(tmp_path, capsys):
    assert main(["simulate", "--scenario", "paper-test-1", "--out", str(tmp_path / "x.parquet")]) == 2
    assert "unsupported output format" in capsys.readouterr().err
    assert main(["simulate", "--scenario", "paper-test-1", "--out", str(tmp_path / "no" / "x.csv")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["simulate", "--out", str(tmp_path / "x.csv")]) == 2
    assert list(tmp_path.iterdir()) == []
