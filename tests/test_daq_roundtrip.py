"""Round trip: simulator -> CAN log -> itire estimate equals simulator -> CSV -> itire estimate.

The CAN path differs from the CSV path only by what the node contract quantises:
* strain: 16-bit ADC counts through the exact bridge inverse (0.35 ue/LSB with the default
  chain, |error| <= 0.18 ue; asserted exactly: decoded == strain_from_counts(counts));
* the angle reference: 2 pi/65536 rad per LSB at 100 Hz, extrapolated with OMEGA (0.01 rad/s)
  (|error| < 2e-4 rad, asserted).
Their effect on the estimates, measured on paper-test-1 (40 revolutions): <= 0.05 % of Fz,
<= 0.27 N of Fx, <= 3.3e-5 m/s of speed; asserted here: 0.1 % / 0.5 N / 1e-4 m/s.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from itire.cli import main
from itire.config import load_config
from itire.daq.replay import read_capture, replay_capture
from itire.simulator.generate import simulate
from itire.simulator.node import node_counts, node_frames, write_log
from itire.simulator.scenario import load_scenario

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"


@pytest.fixture(scope="module")
def result():
    sc = load_scenario("paper-test-1")
    sc = dataclasses.replace(sc, segments=tuple(dataclasses.replace(s, revolutions=3) for s in sc.segments))
    return simulate(sc, seed=0)


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".mf4"])
def test_log_decodes_to_the_quantised_record(result, tmp_path, suffix):
    from itire.daq.bridge import strain_from_counts

    cfg = load_config(EXAMPLE)
    path = tmp_path / f"cap{suffix}"
    write_log(node_frames(result), path)
    rep = replay_capture(path, cfg)
    assert not any(
        k.endswith(("gaps", "duplicates", "malformed", "late")) and v for k, v in rep.counters.items()
    )
    rec = rep.record("w1")
    counts9, _ = node_counts(result)
    n = result.record.time_s.shape[0]
    assert rec.strain_ue.shape == (n, 9)
    np.testing.assert_array_equal(rec.strain_ue, strain_from_counts(counts9, cfg.wheels[0].bridges[0]))
    assert (
        np.abs(rec.strain_ue - result.record.strain_ue).max()
        <= 0.5 * cfg.wheels[0].bridges[0].ue_per_count * 1.01
    )
    np.testing.assert_allclose(rec.time_s, result.record.time_s, atol=1e-6)  # MF4 stores float timestamps
    err = np.angle(np.exp(1j * (rec.angle_rad - result.record.angle_rad)))
    assert np.abs(err).max() < 2e-4


def test_fd_log_decodes_the_same(result, tmp_path):
    cfg = load_config(EXAMPLE)
    path = tmp_path / "fd.blf"
    write_log(node_frames(result, fd=True), path)
    fd = read_capture(path, cfg)["w1"]
    path2 = tmp_path / "cl.blf"
    write_log(node_frames(result), path2)
    cl = read_capture(path2, cfg)["w1"]
    n = fd.time_s.shape[0]
    assert n >= cl.time_s.shape[0] - 2  # FD sends whole triples only
    np.testing.assert_array_equal(fd.strain_ue, cl.strain_ue[:n])
    err = np.angle(np.exp(1j * (fd.angle_rad - cl.angle_rad[:n])))
    assert np.abs(err).max() < 2e-4


def _rows(path):
    with open(path) as f:
        return {(r["revolution"], r["channel"]): r for r in csv.DictReader(f)}


def test_estimates_can_log_equal_csv(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scen = tmp_path / "s.yaml"
    scen.write_text(
        "name: rt\nsample_rate_hz: 1000.0\nsegments:\n"
        "  - {revolutions: 4, fz_n: 300.0, speed_kmh: 10.0, slip_ratio: 0.02}\n"
        "  - {revolutions: 4, fz_n: 800.0, speed_kmh: 10.0, slip_ratio: -0.02}\n"
    )
    assert main(["simulate", "--scenario", str(scen), "--out", "run.blf"]) == 0
    assert Path("run.truth.csv").is_file()
    assert main(["simulate", "--scenario", str(scen), "--out", "run.csv"]) == 0
    assert main(["estimate", "--input", "run.blf", "--config", str(EXAMPLE), "--out", "can.csv"]) == 0
    assert main(["estimate", "--input", "run.csv", "--out", "csv.csv"]) == 0
    a, b = _rows("can.csv"), _rows("csv.csv")
    assert set(a) == set(b) and len(a) >= 8
    for k in a:
        assert float(a[k]["fz_n"]) == pytest.approx(float(b[k]["fz_n"]), rel=1e-3), k
        assert float(a[k]["fx_n"]) == pytest.approx(float(b[k]["fx_n"]), abs=0.5), k
        assert float(a[k]["speed_mps"]) == pytest.approx(float(b[k]["speed_mps"]), abs=1e-4), k
        assert a[k]["flags"] == b[k]["flags"]
    # braking segment really estimated as braking on both paths
    assert any(float(r["fx_n"]) < 0 for r in a.values())


def test_estimate_can_log_needs_config(tmp_path, result, capsys):
    write_log(node_frames(result), tmp_path / "x.log")
    assert main(["estimate", "--input", str(tmp_path / "x.log")]) == 2
    assert "needs --config" in capsys.readouterr().err
