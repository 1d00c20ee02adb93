"""Calibration from runs with known loads: start from perturbed parameters, recover the gain."""

from __future__ import annotations

from functools import lru_cache

import pytest

from itire.estimator.calibrate import calibrate_frtm, calibrate_sbfe
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, load_scenario
from itire.tire import TireParams, load_tire


@lru_cache(maxsize=4)
def run(model: str, noisy: bool):
    kw = {"measurement": MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0)} if noisy else {}
    sc = load_scenario("paper-test-1", strain_model=model, **kw)
    return sc, simulate(sc, seed=0)


@pytest.mark.parametrize("noisy", [False, True])
def test_sbfe_gain_is_recovered(noisy):
    sc, sim = run("paper", noisy)
    start = sc.tire.with_(kw=sc.tire.kw * 1.25, kv=sc.tire.kv * 1.25)
    res = calibrate_sbfe([(sim.record, sim.truth)], start, channels=["r1.circ"])
    assert res.tire.sbfe_gain == pytest.approx(sc.tire.sbfe_gain, rel=0.01)
    assert res.tire.kw / res.tire.kv == pytest.approx(start.kw / start.kv)  # the ratio is not identifiable
    assert res.rms_error_after_n < 0.2 * res.rms_error_before_n


def test_frtm_gauge_offset_is_recovered(tmp_path):
    sc, sim = run("bending", True)
    start = sc.tire.with_(y=sc.tire.y * 1.15)
    res = calibrate_frtm([(sim.record, sim.truth)], start, channels=["r1.circ"])
    assert res.tire.y == pytest.approx(sc.tire.y, rel=0.01)
    assert res.revolutions == 40
    from itire.tire import dump_tire

    out = tmp_path / "cal.yaml"
    dump_tire(res.tire, out, comment=res.describe())
    assert load_tire(out) == res.tire


def test_calibrate_cli_writes_a_tire_file(tmp_path):
    from itire.cli import main
    from itire.simulator.generate import write_truth_csv
    from itire.strain_csv import write_strain_csv
    from itire.tire import dump_tire

    sc, sim = run("paper", False)
    csv = tmp_path / "run.csv"
    write_strain_csv(sim.record, csv)
    write_truth_csv(sim.truth, tmp_path / "run.truth.csv")
    start = tmp_path / "start.yaml"
    dump_tire(TireParams(kw=600_000.0, kv=120_000.0), start)
    out = tmp_path / "cal.yaml"
    truth = str(tmp_path / "run.truth.csv")
    argv = ["calibrate", "--input", str(csv), "--truth", truth, "--tire", str(start)]
    rc = main([*argv, "--method", "sbfe", "--channel", "r1.circ", "--out", str(out)])
    assert rc == 0
    assert load_tire(out).sbfe_gain == pytest.approx(TireParams().sbfe_gain, rel=0.01)


@pytest.mark.slow
def test_frtm_stiffness_calibration_recovers_kw_kv_and_y():
    """Least squares on the strain residual with known loads: kw, kv and y from a wrong start
    (kw +30 %, y +10 %) on the 40 revolutions of test 1 (~30 s). kv is the weakly determined
    one: on a 9-revolution run it came out 14 % off."""
    sc, sim = run("bending", False)
    start = sc.tire.with_(kw=sc.tire.kw * 1.3, y=sc.tire.y * 1.1)
    # 45 Nelder-Mead evaluations: with the damped, per-speed fit 30 left kv 5.7 % off (45: 1.4 %)
    res = calibrate_frtm([(sim.record, sim.truth)], start, channels=["r1.circ"], stiffness=True, max_evals=45)
    assert res.tire.kw == pytest.approx(sc.tire.kw, rel=0.02)
    assert res.tire.kv == pytest.approx(sc.tire.kv, rel=0.05)
    assert res.tire.y == pytest.approx(sc.tire.y, rel=0.01)
