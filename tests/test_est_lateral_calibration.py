"""Lateral rig calibration: ky, EIy, a scale of the rosettes' lateral offsets and kby from
revolutions with a known Fy (and Mz, slip angle).

The simulated campaign's true tire differs from the starting file in ky, EIy and kby, and its
rosettes sit 10 % farther from the band centreline than configured, all at once. Each must be
recovered within 3 of its stated standard errors while the start lies outside that interval;
the offset scale is reported as not identifiable from the strain alone (a pure scale), and the
held-out Fy and Mz errors fall.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache

import numpy as np
import pytest
import yaml

from itire.cli import main
from itire.config import load_rosettes
from itire.errors import InputError
from itire.estimator.calibrate import (
    calibrate_lateral,
    lateral_rig_revolutions,
    load_cell_from_truth,
    read_load_csv,
    scaled_layout,
    validate_lateral,
    write_load_csv,
)
from itire.layout import DEFAULT_LAYOUT
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, Segment, load_scenario
from itire.strain_csv import write_strain_csv
from itire.tire import TireParams, dump_tire, load_tire

NOMINAL = TireParams()
TRUE = replace(NOMINAL, ky=NOMINAL.ky * 1.15, EIy=NOMINAL.EIy * 0.90, kby=NOMINAL.kby * 1.2)
SCALE = 1.10  # true lateral offsets / configured
MEAS = MeasurementParams(ideal=False, noise_ue_rms=1.0, offset_ue=50.0)


def _run(p_bar: float, loads, alphas_deg, seed: int, speed_kmh: float = 40.0, revs: int = 4):
    segs = tuple(
        Segment(revs, fz, speed_kmh / 3.6, 0.0, slip_angle_rad=math.radians(a))
        for fz in loads
        for a in alphas_deg
    )
    sc = load_scenario(
        "paper-test-1", tire=replace(TRUE, p0=p_bar * 1e5), segments=segs, measurement=MEAS,
        layout=scaled_layout(DEFAULT_LAYOUT, SCALE),
    )  # fmt: skip
    sim = simulate(sc, seed=seed)
    cell = load_cell_from_truth(sim.truth, 100.0, 2.0, p_bar * 1e5, seed=seed, lateral=True, noise_nm=0.05)
    return sim.record, cell


@lru_cache(maxsize=1)
def campaign():
    train = [_run(0.9, (500.0, 900.0), (0.5, 1.0, -1.0), 1), _run(1.1, (500.0, 900.0), (0.5, 1.0, -1.0), 2)]
    revs = lateral_rig_revolutions(train, NOMINAL)
    return train, revs, calibrate_lateral(revs, NOMINAL, ("ky", "EIy", "offset_scale", "kby"))


def test_lateral_calibration_recovers_band_offsets_and_bristles_within_their_standard_errors():
    _, revs, res = campaign()
    assert res.revolutions == len(revs) >= 20 and res.uses_mz and res.converged
    truth = {"ky": TRUE.ky, "EIy": TRUE.EIy, "offset_scale": SCALE, "kby": TRUE.kby}
    for n, v in truth.items():
        se = res.se[n]
        assert np.isfinite(se) and se > 0, n
        assert abs(res.value[n] - v) <= 3.0 * se, (n, res.value[n], v, se)
        assert abs(res.start[n] - v) > 3.0 * se, (n, res.start[n], v, se)  # the start is far off
    # the weighted residual is noise after the fit (reduced chi-square ~1), far from it before
    assert 0.7 < res.misfit_after < 1.3 < 100 < res.misfit_before
    assert res.corr.shape == (4, 4) and np.allclose(np.diag(res.corr), 1.0)
    # a pure scale of the strain: the strain alone cannot tell it (README: "cannot be detected")
    assert res.identifiable_without_loads == {"ky": True, "EIy": True, "offset_scale": False}
    assert res.fy_rms_after_n < 0.2 * res.fy_rms_before_n
    assert (res.tire.ky, res.tire.EIy, res.tire.kby) == (res.value["ky"], res.value["EIy"], res.value["kby"])


def test_held_out_fy_and_mz_errors_fall_and_the_misfit_clears():
    _, _, res = campaign()
    held = [_run(1.0, (700.0, 1100.0), (-0.75, 1.5), 7, speed_kmh=60.0, revs=3)]
    before = validate_lateral(held, NOMINAL, DEFAULT_LAYOUT)
    after = validate_lateral(held, res.tire, scaled_layout(DEFAULT_LAYOUT, res.offset_scale))
    assert after.revolutions == before.revolutions >= 6
    assert after.fy_rms_n < 0.1 * before.fy_rms_n
    assert after.mz_rms_nm < 0.2 * before.mz_rms_nm
    assert before.poor_fit_pct >= 90.0 and after.poor_fit_pct <= 10.0


def test_fy_alone_without_mz_also_recovers_the_band():
    _, revs, _ = campaign()
    res = calibrate_lateral(revs, NOMINAL, ("ky", "EIy", "offset_scale"), use_mz=False)
    assert not res.uses_mz
    for n, v in {"ky": TRUE.ky, "EIy": TRUE.EIy, "offset_scale": SCALE}.items():
        assert abs(res.value[n] - v) <= 3.0 * res.se[n], (n, res.value[n], v, res.se[n])


def test_lateral_load_cell_columns_round_trip_and_are_required(tmp_path):
    train, revs, _ = campaign()
    cell = train[0][1]
    p = tmp_path / "loads.csv"
    write_load_csv(cell, p)
    back = read_load_csv(p)
    for f in ("fz_n", "fy_n", "mz_nm", "slip_angle_rad", "pressure_pa"):
        assert np.array_equal(getattr(back, f), getattr(cell, f)), f
    text = p.read_text().replace("slip_angle_rad", "slip_angle_deg", 1)
    p.write_text(text)
    assert np.allclose(read_load_csv(p).slip_angle_rad, np.radians(cell.slip_angle_rad))
    p.write_text(text.replace("fy_n", "slip_angle_rad", 1))
    with pytest.raises(InputError, match="'slip_angle_rad' and 'slip_angle_deg': give one"):
        read_load_csv(p)
    no_fy = replace(cell, fy_n=None)
    with pytest.raises(InputError, match="no column 'fy_n'"):
        lateral_rig_revolutions([(train[0][0], no_fy)], NOMINAL)
    no_alpha = [replace(r, slip_angle_rad=math.nan) for r in revs]
    with pytest.raises(InputError, match="kby needs the slip angle"):
        calibrate_lateral(no_alpha, NOMINAL, ("kby",))


def test_cli_fits_the_lateral_parameters_and_writes_the_rosettes(tmp_path, capsys):
    start = tmp_path / "start.yaml"
    dump_tire(NOMINAL, start)
    argv = [
        "calibrate",
        "--tire",
        str(start),
        "--fit",
        "ky,EIy,offset_scale",
        "--out",
        str(tmp_path / "t.yaml"),
    ]
    rec, cell = _run(1.0, (500.0, 900.0), (0.5, 1.0, -1.0), 3, revs=3)
    write_strain_csv(rec, tmp_path / "run.csv")
    write_load_csv(cell, tmp_path / "run.loads.csv")
    argv += ["--input", str(tmp_path / "run.csv"), "--loads", str(tmp_path / "run.loads.csv")]
    # a fitted offset scale must go somewhere: refused before any work, one line, exit 2
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out-rosettes" in err[0] and not (tmp_path / "t.yaml").exists()
    assert main([*argv, "--out-rosettes", str(tmp_path / "ros.yaml")]) == 0
    err = capsys.readouterr().err
    assert "offset_scale" in err and "not identifiable from the strain alone" in err
    cal = load_tire(tmp_path / "t.yaml")
    assert cal.ky == pytest.approx(TRUE.ky, rel=0.02) and cal.EIy == pytest.approx(TRUE.EIy, rel=0.02)
    ros = load_rosettes(tmp_path / "ros.yaml")  # the file itire estimate --rosettes reads
    offsets = {r.name: r.lateral_offset_m for r in ros.layout.rosettes}
    assert offsets["r1"] == pytest.approx(0.033, rel=0.01) and offsets["r2"] == pytest.approx(
        -0.033, rel=0.01
    )
    assert offsets["r3"] == 0.0 and ros.side == "left"
    assert yaml.safe_load((tmp_path / "ros.yaml").read_text())["rosettes"][0]["name"] == "r1"
