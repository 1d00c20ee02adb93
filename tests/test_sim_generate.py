"""Scenario -> strain record + truth: built-ins, time/angle semantics, strain models, grid accuracy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.daq.bridge import BridgeParams
from itire.layout import DEFAULT_LAYOUT
from itire.physics import frtm
from itire.physics.contact import ContactParams, line_loads
from itire.simulator.generate import (
    read_truth_csv,
    segment_fourier,
    segment_loads,
    simulate,
    truth_for_time,
    write_truth_csv,
)
from itire.simulator.scenario import BUILTIN_SCENARIOS, MeasurementParams, Scenario, Segment, load_scenario
from itire.tire import TireParams

TIRE = TireParams()
KMH = 1 / 3.6


@pytest.fixture(scope="module")
def test1():
    return simulate(load_scenario("paper-test-1"))


@pytest.fixture(scope="module")
def test2():
    return simulate(load_scenario("paper-test-2"))


def test_builtins_listed():
    assert {"paper-test-1", "paper-test-2"} <= set(BUILTIN_SCENARIOS)


def test_paper_test_1_truth_matches_section_3(test1):
    truth = test1.truth
    assert len(truth) == 40
    assert [r.fz_n for r in truth] == [250.0] * 10 + [500.0] * 10 + [750.0] * 10 + [1000.0] * 10
    assert [r.revolution for r in truth] == list(range(40))
    for r in truth:
        assert r.speed_mps == pytest.approx(10 * KMH, rel=1e-12)
        assert r.t_end_s - r.t_start_s == pytest.approx(2 * math.pi * TIRE.R / (10 * KMH), rel=1e-12)
    # slip 0.02, mu_d 0.55: partly sliding, Fx grows with Fz (~126 N at 500 N)
    assert truth[10].fx_n == pytest.approx(126.27, abs=0.05)
    assert all(0 < r.fx_n < 0.55 * r.fz_n for r in truth)
    assert test1.counts is None and test1.scenario.measurement.ideal


def test_paper_test_2_truth_matches_section_3(test2):
    truth = test2.truth
    assert len(truth) == 40
    assert all(r.fz_n == 500.0 for r in truth)
    mus = [0.55] * 10 + [0.25] * 10 + [0.45] * 10 + [0.75] * 10
    for r, mu in zip(truth, mus, strict=True):
        assert r.fx_n == pytest.approx(mu * 500.0, rel=5e-3)  # fully sliding
        assert r.speed_mps == pytest.approx(20 * KMH, rel=1e-12)


def test_time_and_angle_semantics(test1):
    rec, truth = test1.record, test1.truth
    fs = 1000.0
    np.testing.assert_allclose(rec.time_s, np.arange(len(rec.time_s)) / fs, rtol=0, atol=1e-12)
    assert rec.time_s[-1] < truth[-1].t_end_s <= rec.time_s[-1] + 1 / fs
    assert rec.angle_rad[0] == pytest.approx(-math.pi)
    assert np.all(rec.angle_rad >= -math.pi) and np.all(rec.angle_rad < math.pi)
    # revolutions are contiguous and the angle at each sample follows Omega t exactly
    for a, b in zip(truth, truth[1:], strict=False):
        assert b.t_start_s == a.t_end_s
    omega = 10 * KMH / TIRE.R
    expected = np.mod(-math.pi + omega * rec.time_s + math.pi, 2 * math.pi) - math.pi
    np.testing.assert_allclose(np.unwrap(rec.angle_rad), np.unwrap(expected), atol=1e-9)
    # within a revolution r1 passes phi = 0 at its middle, where the circ strain peaks (Fz > 0)
    r = truth[15]
    mask = (rec.time_s >= r.t_start_s) & (rec.time_s < r.t_end_s)
    i_peak = np.argmax(rec.channel("r1.circ")[mask])
    assert abs(rec.angle_rad[mask][i_peak]) < 0.05
    assert truth_for_time(truth, 0.5 * (r.t_start_s + r.t_end_s)) == r
    assert truth_for_time(truth, r.t_start_s) == r
    assert truth_for_time(truth, -1.0) is None
    assert truth_for_time(truth, truth[-1].t_end_s) is None


def test_rosettes_follow_mount_angles(test1):
    rec = test1.record
    assert rec.channels == DEFAULT_LAYOUT.channels
    np.testing.assert_array_equal(rec.channel("r1.circ"), rec.channel("r2.circ"))  # same cross-section
    # r3 is 123.75 deg ahead: its strain equals r1's evaluated at angle + 123.75 deg
    sc = test1.scenario
    seg = sc.segments[1]
    alpha, beta = segment_fourier(sc, seg, segment_loads(sc, seg), seg.speed_mps / TIRE.R)
    t = test1.truth[12]
    mask = (rec.time_s >= t.t_start_s) & (rec.time_s < t.t_end_s)
    exact = frtm.eval_fourier(alpha, beta, rec.angle_rad[mask] + math.radians(123.75))
    np.testing.assert_allclose(rec.channel("r3.circ")[mask], exact, atol=5e-4 * np.max(np.abs(exact)))


def test_lateral_and_diagonal_model(test1):
    rec = test1.record
    c, lat, d = rec.channel("r1.circ"), rec.channel("r1.lat"), rec.channel("r1.diag")
    np.testing.assert_allclose(lat, -0.3 * c, atol=1e-12)
    np.testing.assert_allclose(d, 0.5 * (c + lat), atol=1e-12)


def test_signal_levels_bending_vs_paper(test1):
    bend = test1.record.channel("r1.circ")
    assert 2400 < bend.max() < 2800  # ~ +2600 ue at 1000 N (docs/physics.md section 5)
    sc = load_scenario("paper-test-1", strain_model="paper")
    paper = simulate(sc).record.channel("r1.circ")
    assert 10 < paper.max() < 100


@pytest.mark.parametrize("model", ["bending", "paper"])
def test_grid_interpolation_accuracy(model):
    sc = load_scenario("paper-test-1", strain_model=model)
    for seg in sc.segments[::3]:
        loads = segment_loads(sc, seg)
        alpha, beta = segment_fourier(sc, seg, loads, seg.speed_mps / TIRE.R)
        grid = frtm.grid_from_fourier(alpha, beta, sc.grid_points)
        phi = np.random.default_rng(3).uniform(-math.pi, math.pi, 4000)
        phi = np.concatenate([phi, np.linspace(-0.3, 0.3, 2001)])  # dense through the patch
        exact = frtm.eval_fourier(alpha, beta, phi)
        err = np.max(np.abs(frtm.sample_periodic(grid, phi) - exact))
        assert err < 5e-4 * np.max(np.abs(exact)), err


def _strain_exact(loads, model, omega, n_modes):
    table = frtm.modal_table(TIRE, omega, n_modes)
    return table, frtm.strain_fourier(table, loads.phi0, loads.Qv, loads.Qw, model)


def test_bending_strain_has_no_n0_n1_and_matches_eq14():
    loads = line_loads(500.0, 0.02, 0.8, 0.55, None, TIRE, ContactParams())
    omega = 10 * KMH / TIRE.R
    table, (alpha, beta) = _strain_exact(loads, "bending", omega, 400)
    assert alpha[0] == 0 and alpha[1] == 0 and beta[1] == 0
    # Eq. 14 by central differences of the model's own v, w (frtm.displacements):
    # eps = y/R^2 (dv/dphi - d2w/dphi2), through the patch and its edges.
    phi = np.linspace(-0.6, 0.6, 61)
    h = 1e-5
    y, R = TIRE.y, TIRE.R

    def v_at(p):
        return frtm.displacements(table, p, loads.phi0, loads.Qv, loads.Qw)[0]

    def w_at(p):
        return frtm.displacements(table, p, loads.phi0, loads.Qv, loads.Qw)[1]

    dv = (v_at(phi + h) - v_at(phi - h)) / (2 * h)
    d2w = (w_at(phi + h) - 2 * w_at(phi) + w_at(phi - h)) / h**2
    eps_num = y / R**2 * (dv - d2w)
    eps = frtm.eval_fourier(alpha, beta, phi)
    scale = np.max(np.abs(eps))
    rel = np.max(np.abs(eps_num - eps)) / scale
    assert rel < 2e-6, rel


def test_paper_model_peak_at_centre_about_22_ue():
    loads = line_loads(500.0, 0.0, 0.8, 0.55, None, TIRE, ContactParams())
    assert loads.fx_n == 0.0
    _, (alpha, beta) = _strain_exact(loads, "paper", 10 * KMH / TIRE.R, 100)
    grid = frtm.grid_from_fourier(alpha, beta, 8192) * 1e6
    assert np.argmax(grid) == 0  # the maximum at the contact centre phi = 0
    assert grid.max() == pytest.approx(22.0, abs=1.5)


def test_acceleration_integrates_angle_exactly():
    seg = Segment(revolutions=5, fz_n=500.0, speed_mps=2.0, slip_ratio=0.0, accel_mps2=1.0)
    sc = Scenario(name="acc", segments=(seg,))
    res = simulate(sc)
    circ = 2 * math.pi * TIRE.R
    for k, r in enumerate(res.truth):
        # s(t) = v0 t + a t^2 / 2 hits k and k+1 circumferences at the boundaries
        for t, kk in ((r.t_start_s, k), (r.t_end_s, k + 1)):
            assert 2.0 * t + 0.5 * t * t == pytest.approx(kk * circ, rel=1e-12, abs=1e-12)
        assert r.speed_mps == pytest.approx(circ / (r.t_end_s - r.t_start_s))
    speeds = [r.speed_mps for r in res.truth]
    assert all(b > a for a, b in zip(speeds, speeds[1:], strict=False))
    t = res.record.time_s
    expected = np.mod((2.0 * t + 0.5 * t * t) / TIRE.R, 2 * math.pi) - math.pi
    np.testing.assert_allclose(np.unwrap(res.record.angle_rad), np.unwrap(expected), atol=1e-9)


def test_determinism_with_seed():
    m = MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0, offset_spread_ue=3.0)
    sc = load_scenario("paper-test-2", measurement=m)
    a, b, c = simulate(sc, seed=7), simulate(sc, seed=7), simulate(sc, seed=8)
    np.testing.assert_array_equal(a.counts, b.counts)
    np.testing.assert_array_equal(a.record.strain_ue, b.record.strain_ue)
    assert not np.array_equal(a.counts, c.counts)
    assert a.counts.dtype == np.int32 and a.counts.shape == a.record.strain_ue.shape
    ideal = simulate(load_scenario("paper-test-2"))
    resid = a.record.strain_ue - ideal.record.strain_ue
    # offset 100 ue + N(0, 3) per channel, white noise 5 ue rms, quantisation ~0.1 ue rms
    assert np.mean(resid) == pytest.approx(100.0, abs=5.0)
    assert np.std(resid - resid.mean(axis=0)) == pytest.approx(5.0, rel=0.05)
    assert not a.saturated.any()


def test_truth_csv_round_trip(tmp_path, test1):
    p = tmp_path / "x.truth.csv"
    write_truth_csv(test1.truth, p)
    back = read_truth_csv(p)
    assert len(back) == len(test1.truth)
    for a, b in zip(back, test1.truth, strict=True):
        assert a.revolution == b.revolution
        assert a.t_start_s == pytest.approx(b.t_start_s, abs=1e-9)
        assert a.fx_n == pytest.approx(b.fx_n, rel=1e-8)
        assert a.patch_half_angle_rad == pytest.approx(b.patch_half_angle_rad, rel=1e-8)
    assert p.read_text().splitlines()[0] == (
        "revolution,t_start_s,t_end_s,fz_n,fx_n,speed_mps,patch_half_angle_rad,slip_angle_rad,fy_n,mz_nm"
    )


def test_truth_csv_without_lateral_columns_reads_them_as_zero(tmp_path, test1):
    """A truth table written before the lateral model (seven columns) still reads."""
    p = tmp_path / "old.truth.csv"
    write_truth_csv(test1.truth, p)
    lines = [",".join(line.split(",")[:7]) for line in p.read_text().splitlines()]
    p.write_text("\n".join(lines) + "\n")
    back = read_truth_csv(p)
    assert len(back) == len(test1.truth)
    assert all(r.fy_n == 0.0 and r.slip_angle_rad == 0.0 and r.mz_nm == 0.0 for r in back)
    assert back[3].fz_n == pytest.approx(test1.truth[3].fz_n, rel=1e-8)


@pytest.mark.parametrize("points", [100, 101])
@pytest.mark.parametrize("model", ["bending", "paper"])
def test_symmetric_fourier_fast_path_matches_frtm(points, model):
    from itire.simulator.generate import strain_fourier_symmetric

    loads = line_loads(750.0, 0.02, 0.8, 0.55, None, TIRE, ContactParams(patch_points=points))
    damped = TIRE.with_(cw=50.0, cv=30.0)  # non-zero damping phase n gamma_n
    for tire in (TIRE, damped):
        table = frtm.modal_table(tire, 20 * KMH / TIRE.R, 400)
        a0, b0 = frtm.strain_fourier(table, loads.phi0, loads.Qv, loads.Qw, model)
        a1, b1 = strain_fourier_symmetric(table, loads.phi0, loads.Qv, loads.Qw, model)
        scale = max(np.max(np.abs(a0)), np.max(np.abs(b0)))
        assert np.max(np.abs(a1 - a0)) < 1e-12 * scale
        assert np.max(np.abs(b1 - b0)) < 1e-12 * scale
    # asymmetric angles fall back to the exact frtm routine
    phi0 = loads.phi0 + 0.01
    a0, b0 = frtm.strain_fourier(table, phi0, loads.Qv, loads.Qw, model)
    a1, b1 = strain_fourier_symmetric(table, phi0, loads.Qv, loads.Qw, model)
    np.testing.assert_array_equal(a0, a1)


def test_all_builtins_load_and_noisy_variants_share_the_truth():
    for name in BUILTIN_SCENARIOS:
        sc = load_scenario(name)
        assert sc.name == name and sc.revolutions > 0
    clean, noisy = simulate(load_scenario("paper-test-1")), simulate(load_scenario("paper-test-1-noisy"))
    assert noisy.truth == clean.truth
    assert noisy.counts is not None and clean.counts is None
    resid = noisy.record.strain_ue - clean.record.strain_ue
    assert np.mean(resid) == pytest.approx(100.0, abs=0.5)
    assert np.std(resid) == pytest.approx(5.0, rel=0.05)


def test_self_consistent_patch_in_a_simulation():
    sc = load_scenario("paper-test-1", contact=ContactParams(patch_law="self-consistent"))
    res = simulate(sc)
    phis = [r.patch_half_angle_rad for r in res.truth[::10]]
    assert all(b > a for a, b in zip(phis, phis[1:], strict=False))
    # the flattened ring loses its curvature 1/R at the centre: bending strain of the order y/R
    peak = res.record.channel("r1.circ").max()
    assert 1.0 * TIRE.y / TIRE.R * 1e6 < peak < 1.3 * TIRE.y / TIRE.R * 1e6


def test_saturation_flagged_in_a_simulation():
    # range about +/-2300 ue
    m = MeasurementParams(ideal=False, bridge=BridgeParams(adc_full_scale_v=0.3))
    res = simulate(load_scenario("paper-test-1", measurement=m))
    sat_rows = res.saturated.any(axis=1)
    t = res.record.time_s
    first, last = res.truth[0], res.truth[-1]
    assert not sat_rows[t < res.truth[10].t_start_s].any()  # 250 N: peak ~1540 ue, in range
    assert sat_rows[(t >= last.t_start_s - 5.0)].any()  # 1000 N: peak ~2620 ue, clipped
    assert first.fz_n == 250.0
    # a clipped sample reads the rail, not the true strain
    i = np.argwhere(res.saturated)[0]
    assert res.counts[tuple(i)] in (-32768, 32767)


def test_drift_is_linear_in_time():
    m = MeasurementParams(ideal=False, drift_ue_per_s=10.0)
    res = simulate(load_scenario("paper-test-2", measurement=m))
    clean = simulate(load_scenario("paper-test-2"))
    resid = res.record.channel("r3.lat") - clean.record.channel("r3.lat")
    slope, intercept = np.polyfit(res.record.time_s, resid, 1)
    assert slope == pytest.approx(10.0, rel=1e-3)
    assert abs(intercept) < 0.2
