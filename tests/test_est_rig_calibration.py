"""Rig calibration: tire parameters from revolutions with known loads (a load cell).

The simulated campaign's true tire differs from the starting file in kw, kv, y and the
pressure reading at once; calibration must recover each within its stated standard error
(kw and the pressure offset are not a scale factor of the strain: a fit that only rescaled
could not find them).
"""

from __future__ import annotations

from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest

from itire.cli import main
from itire.estimator.calibrate import (
    calibrate_rig,
    load_cell_from_truth,
    read_load_csv,
    rig_revolutions,
    validate_rig,
    write_load_csv,
)
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, Segment, load_scenario
from itire.tire import TireParams

MODES = 200
NOMINAL = TireParams()
TRUE = replace(NOMINAL, kw=NOMINAL.kw * 1.2, kv=NOMINAL.kv * 0.85, y=NOMINAL.y * 1.1)
OFFSET_PA = 1.0e4  # true inflation - reading


def _run(reading_bar: float, speed_kmh: float, loads, seed: int, revs: int = 4):
    tire = replace(TRUE, p0=reading_bar * 1e5 + OFFSET_PA)
    segs = tuple(Segment(revs, fz, speed_kmh / 3.6, s) for fz in loads for s in (0.02, -0.02))
    meas = MeasurementParams(ideal=False, noise_ue_rms=1.5, offset_ue=50.0)
    sc = load_scenario("paper-test-1", tire=tire, segments=segs, measurement=meas, n_modes=MODES)
    sim = simulate(sc, seed=seed)
    return sim.record, load_cell_from_truth(sim.truth, 100.0, 2.0, reading_bar * 1e5, seed=seed)


@lru_cache(maxsize=1)
def campaign():
    train = [_run(0.9, 20.0, (400.0, 800.0), 1), _run(1.1, 40.0, (400.0, 800.0), 2)]
    revs = rig_revolutions(train, NOMINAL, channels=["r1.circ"], stride=2)
    return train, revs, calibrate_rig(revs, NOMINAL, ("y", "kw", "kv", "dp"), n_modes=MODES)


def test_calibration_recovers_several_parameters_within_their_standard_errors():
    _, revs, res = campaign()
    assert res.revolutions == len(revs) >= 8
    truth = {"y": TRUE.y, "kw": TRUE.kw, "kv": TRUE.kv, "dp": OFFSET_PA}
    for n, v in truth.items():
        se = res.se[n]
        assert np.isfinite(se) and se > 0, n
        assert abs(res.value[n] - v) <= 3.0 * se, (n, res.value[n], v, se)
        # informative: the start (Table 2, no offset) lies outside the same interval
        assert abs(res.start[n] - v) > 3.0 * se, (n, res.start[n], v, se)
    assert res.rms_after_ue < 0.5 * res.rms_before_ue
    assert res.corr.shape == (4, 4) and np.allclose(np.diag(res.corr), 1.0)
    assert res.tire.p0 == pytest.approx(NOMINAL.p0 + res.value["dp"])


def test_held_out_errors_fall_and_the_files_round_trip(tmp_path):
    train, _, res = campaign()
    held = [_run(1.0, 30.0, (600.0,), 7)]
    before = validate_rig(held, NOMINAL, 0.0, ["r1.circ"])
    after = validate_rig(held, res.tire, res.pressure_offset_pa, ["r1.circ"])
    assert after.revolutions == before.revolutions >= 6
    assert after.fz_rms_n < 0.25 * before.fz_rms_n
    assert after.fx_rms_n < 0.5 * before.fx_rms_n
    cell = train[0][1]
    p = tmp_path / "loads.csv"
    write_load_csv(cell, p)
    back = read_load_csv(p)
    assert np.array_equal(back.fz_n, cell.fz_n) and np.array_equal(back.pressure_pa, cell.pressure_pa)


def test_bad_load_cell_csv_is_one_line_exit_2(tmp_path, capsys):
    run = tmp_path / "run.csv"
    run.write_text("time_s,r1.circ\n0,1\n")
    bad = tmp_path / "loads.csv"
    bad.write_text("time_s,fz_n\n0,500\n0.1,500\n")
    rc = main(["calibrate", "--input", str(run), "--loads", str(bad), "--out", str(tmp_path / "t.yaml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "loads.csv" in err[0] and "'fx_n'" in err[0]
    assert not (tmp_path / "t.yaml").exists()
    bad.write_text("time_s,fz_n,fx_n\n0,500,1\n0.1,x,1\n")
    rc = main(["calibrate", "--input", str(run), "--loads", str(bad), "--out", str(tmp_path / "t.yaml")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "row 3, column 'fz_n'" in err[0]
    bad.write_text("time_s,fz_n,fx_n\n0,500,1\n0.1,500,1\n")
    rc = main(["calibrate", "--input", str(run), "--loads", str(bad), "--fit", "y,zz", "--out", "x.yaml"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--fit y,zz" in err[0]
