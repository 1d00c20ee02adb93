"""The simulator with slip angle: segments steady or varying per revolution, the combined-slip
patch of itire.physics.lateral, lateral bending strain at each rosette's offset (mirrored for a
right wheel), the truth's slip angle, Fy and Mz, and the built-in skidpad, slalom and braking in
a turn."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from itire.cli import main
from itire.errors import ConfigError
from itire.physics import frtm
from itire.physics import lateral as lat
from itire.simulator.generate import read_truth_csv, segment_fourier, segment_patch, simulate
from itire.simulator.scenario import load_scenario, scenario_from_dict

IDEAL = {"ideal": True}


def _scenario(segments, **kw):
    data = {"name": "lat", "sample_rate_hz": 2000.0, "measurement": IDEAL, "segments": segments}
    data.update(kw)
    return scenario_from_dict(data, "lat.yaml")


def _window(rec, r):
    return (rec.time_s >= r.t_start_s) & (rec.time_s < r.t_end_s)


def test_steady_slip_angle_truth_is_the_patch_and_strain_adds_the_lateral_bending():
    seg = {
        "revolutions": 4,
        "fz_n": 800.0,
        "speed_kmh": 36.0,
        "slip_angle_deg": 5.0,
        "mu_s": 2.0,
        "mu_d": 1.8,
    }
    sc = _scenario([seg])
    res = simulate(sc)
    V = 10.0
    patch = lat.lateral_patch(sc.tire, 800.0, 0.0, math.radians(5.0), speed_mps=V, mu_s=2.0, mu_d=1.8)
    for t in res.truth:
        assert t.slip_angle_rad == pytest.approx(math.radians(5.0))
        assert t.fy_n == pytest.approx(patch.fy_n, rel=1e-6) and t.fy_n < -500.0  # alpha > 0: to the right
        assert t.mz_nm == pytest.approx(patch.mz_nm, rel=1e-6) and t.mz_nm > 0
    rec = res.record
    m = _window(rec, res.truth[2])
    phi = rec.angle_rad[m]
    # r1 (+30 mm, outboard = +y on a left wheel) and r2 (-30 mm) share a cross-section: their
    # difference is the lateral bending alone, the in-plane strain cancels; checked against
    # the direct modal sum (not the simulator's FFT grid and interpolation)
    direct = lat.lateral_strain_ue(sc.tire, patch, phi, 0.030, speed_mps=V)
    diff = rec.channel("r1.circ")[m] - rec.channel("r2.circ")[m]
    np.testing.assert_allclose(diff, 2.0 * direct, atol=2e-3 * np.max(np.abs(direct)))
    assert np.max(np.abs(direct)) > 1000.0  # a signal far above any noise
    # and their mean is the in-plane strain of the combined-slip patch (its line loads)
    a, b = segment_fourier(
        sc, sc.segments[0], patch.contact_loads(), 2 * math.pi * 4 / (res.truth[-1].t_end_s)
    )
    inplane = frtm.eval_fourier(a, b, phi)
    mean = 0.5 * (rec.channel("r1.circ")[m] + rec.channel("r2.circ")[m])
    np.testing.assert_allclose(mean, inplane, atol=2e-3 * np.max(np.abs(inplane)))
    # r3 sits on the centreline: no lateral bending; lat follows circ (Poisson), as before
    np.testing.assert_allclose(rec.channel("r1.lat"), -0.3 * rec.channel("r1.circ"), atol=1e-12)


def test_a_right_wheel_mirrors_the_offsets():
    seg = {"revolutions": 3, "fz_n": 700.0, "speed_kmh": 30.0, "slip_angle_deg": -3.0}
    left, right = simulate(_scenario([seg])), simulate(_scenario([seg], side="right"))
    dl = left.record.channel("r1.circ") - left.record.channel("r2.circ")
    dr = right.record.channel("r1.circ") - right.record.channel("r2.circ")
    assert np.max(np.abs(dl)) > 500.0
    np.testing.assert_allclose(dr, -dl, atol=1e-9 * np.max(np.abs(dl)))
    assert [t.fy_n for t in left.truth] == [t.fy_n for t in right.truth]  # the force is the patch's


def test_zero_slip_angle_is_the_in_plane_model_alone():
    res = simulate(_scenario([{"revolutions": 3, "fz_n": 600.0, "speed_kmh": 20.0, "slip_ratio": 0.02}]))
    np.testing.assert_array_equal(res.record.channel("r1.circ"), res.record.channel("r2.circ"))
    assert all(t.fy_n == 0.0 and t.mz_nm == 0.0 and t.slip_angle_rad == 0.0 for t in res.truth)
    assert res.truth[0].fx_n > 0


def test_slip_angle_varying_per_revolution():
    alphas = [1.0, 3.0, 3.0, 0.0, -2.0]
    sc = _scenario([{"revolutions": 5, "fz_n": 700.0, "speed_kmh": 36.0, "slip_angle_deg": alphas}])
    res = simulate(sc)
    assert [round(math.degrees(t.slip_angle_rad), 9) for t in res.truth] == alphas
    fy = [t.fy_n for t in res.truth]
    assert fy[1] == fy[2] and fy[3] == 0.0 and fy[0] < 0 and fy[1] < fy[0] and fy[4] > 0
    rec = res.record
    for t in (res.truth[0], res.truth[1], res.truth[4]):
        patch = lat.lateral_patch(sc.tire, 700.0, 0.0, t.slip_angle_rad, speed_mps=10.0)
        assert t.fy_n == pytest.approx(patch.fy_n, rel=1e-6)
        m = _window(rec, t)
        direct = lat.lateral_strain_ue(sc.tire, patch, rec.angle_rad[m], 0.030, speed_mps=10.0)
        diff = rec.channel("r1.circ")[m] - rec.channel("r2.circ")[m]
        np.testing.assert_allclose(diff, 2.0 * direct, atol=2e-3 * np.max(np.abs(direct)))
    m = _window(rec, res.truth[3])
    np.testing.assert_array_equal(rec.channel("r1.circ")[m], rec.channel("r2.circ")[m])


def test_combined_slip_shares_the_friction_budget():
    seg = {
        "revolutions": 2,
        "fz_n": 800.0,
        "speed_kmh": 36.0,
        "slip_angle_deg": 4.0,
        "mu_s": 1.2,
        "mu_d": 1.0,
    }
    pure = simulate(_scenario([seg])).truth[0]
    braking = simulate(_scenario([{**seg, "slip_ratio": -0.04}])).truth[0]
    assert braking.fx_n < -200.0 and pure.fx_n == pytest.approx(0.0, abs=1e-6)
    assert abs(braking.fy_n) < abs(pure.fy_n)
    assert math.hypot(braking.fx_n, braking.fy_n) <= 1.0 * 800.0 * (1.2 / 1.0) + 1e-6


@pytest.mark.parametrize(
    ("seg", "message"),
    [
        (
            {"slip_angle_deg": [1.0, 2.0]},
            r"lat\.yaml: segments\.0: slip_angle_deg: 2 values for 3 revolutions",
        ),
        ({"slip_angle_deg": 31.0}, r"segments\.0: slip_angle_deg: must be within \+-30, got 31"),
        ({"slip_angle_rad": [0.1, 0.1, 0.7]}, r"segments\.0: slip_angle_rad: must be within \+-0\.5236"),
        ({"slip_angle_deg": 1.0, "slip_angle_rad": 0.1}, r"give at most one of 'slip_angle_deg'"),
        ({"slip_angle_deg": True}, r"segments\.0\.slip_angle_deg"),
        ({"slip_angle_deg": "4"}, r"segments\.0\.slip_angle_deg"),
    ],
)
def test_bad_slip_angles_are_one_line_naming_the_key(seg, message):
    with pytest.raises(ConfigError, match=message):
        _scenario([{"revolutions": 3, "fz_n": 700.0, "speed_kmh": 30.0, **seg}])


def test_a_longitudinal_force_the_patch_cannot_carry_is_refused():
    sc = _scenario(
        [{"revolutions": 2, "fz_n": 700.0, "speed_kmh": 30.0, "slip_ratio": -0.6, "slip_angle_deg": 3.0}]
    )
    with pytest.raises(
        ConfigError, match=r"lat: a segment with fz_n 700 N, slip_ratio -0\.6 and a slip angle: "
    ):
        simulate(sc)
    with pytest.raises(ConfigError, match=r"side: Input should be 'left' or 'right'"):
        _scenario([{"revolutions": 1, "fz_n": 700.0, "speed_kmh": 30.0}], side="inner")


def test_builtin_skidpad_slalom_and_braking_in_a_turn():
    skid = simulate(load_scenario("skidpad"))
    steady = [t for t in skid.truth if t.slip_angle_rad != 0.0]
    assert len(steady) == 30 and not skid.saturated.any()
    assert all(t.fy_n / t.fz_n == pytest.approx(-1.5, abs=0.03) for t in steady)  # 1.5 g, to the right
    slalom = simulate(load_scenario("slalom"))
    a = np.array([t.slip_angle_rad for t in slalom.truth])
    fy = np.array([t.fy_n for t in slalom.truth])
    assert len(set(np.round(a, 6))) > 6 and np.all(np.sign(fy[a != 0]) == -np.sign(a[a != 0]))
    assert not slalom.saturated.any()
    bt = simulate(load_scenario("braking-in-a-turn"))
    brake = [t for t in bt.truth if t.fx_n < -100.0]
    corner = [t for t in bt.truth if t.slip_angle_rad != 0.0 and t.fx_n == 0.0]
    assert brake and corner and not bt.saturated.any()
    assert all(t.slip_angle_rad == pytest.approx(math.radians(4.0)) for t in brake + corner)
    assert max(t.fy_n / t.fz_n for t in brake) > max(t.fy_n / t.fz_n for t in corner)  # less grip to the side


def test_simulate_cli_writes_the_lateral_truth(tmp_path):
    out = tmp_path / "skid.csv"
    assert main(["simulate", "--scenario", "skidpad", "--out", str(out)]) == 0
    truth = read_truth_csv(tmp_path / "skid.truth.csv")
    with (tmp_path / "skid.truth.csv").open() as f:
        header = next(csv.reader(f))
    assert header[-3:] == ["slip_angle_rad", "fy_n", "mz_nm"]
    ref = simulate(load_scenario("skidpad")).truth
    assert [t.fy_n for t in truth] == pytest.approx([t.fy_n for t in ref], rel=1e-8)
    assert [t.slip_angle_rad for t in truth] == pytest.approx([t.slip_angle_rad for t in ref], rel=1e-8)


def test_segment_patch_is_the_physics_call():
    sc = load_scenario("braking-in-a-turn")
    seg = sc.segments[1]
    p = segment_patch(sc, seg, seg.slip_angle(0), 13.0)
    q = lat.lateral_patch(sc.tire, seg.fz_n, p.fx_n, seg.slip_angle(0), speed_mps=13.0, mu_s=2.0, mu_d=1.8)
    assert p.fy_n == pytest.approx(q.fy_n) and p.fx_n < 0
