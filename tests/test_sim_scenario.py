"""Scenario files: strict validation with key paths, overrides, built-ins."""

from __future__ import annotations

import math

import pytest
import yaml

from itire.errors import ConfigError
from itire.simulator.scenario import MeasurementParams, Scenario, load_scenario, scenario_from_dict

SEG = {"revolutions": 2, "fz_n": 500.0, "speed_kmh": 10.0, "slip_ratio": 0.02}


def _seg(**kw):
    d = dict(SEG)
    d.update(kw)
    return d


def test_minimal_scenario_and_defaults():
    sc = scenario_from_dict({"segments": [SEG]}, "run.yaml")
    assert sc.name == "run"
    assert sc.segments[0].speed_mps == pytest.approx(10 / 3.6)
    assert sc.segments[0].mu_s == 0.8 and sc.segments[0].mu_d == 0.55
    assert sc.modes == 400 and sc.strain_model == "bending"
    assert sc.start_angle_rad == -math.pi
    assert sc.measurement.ideal


def test_full_scenario_round_trip(tmp_path):
    data = {
        "name": "full",
        "sample_rate_hz": 2000,
        "strain_model": "paper",
        "n_modes": 80,
        "tire": {"kw": 400000.0, "p0": 2.0e5},
        "contact": {"patch_law": "fixed", "phi_r_ref": 0.12, "k_x": None, "patch_points": 60},
        "measurement": {"ideal": False, "noise_ue_rms": 5.0, "bridge": {"adc_bits": 16}},
        "layout": [
            {"name": "r1", "mount_angle_deg": 0},
            {"name": "r9", "mount_angle_rad": 1.0, "grids": ["circ"]},
        ],
        "segments": [{"revolutions": 2, "fz_n": 500.0, "speed_mps": 3.0}, _seg(accel_mps2=0.5)],
    }
    p = tmp_path / "full.yaml"
    p.write_text(yaml.safe_dump(data))
    sc = load_scenario(str(p))
    assert sc.sample_rate_hz == 2000.0 and sc.strain_model == "paper" and sc.modes == 80
    assert sc.tire.kw == 400000.0 and sc.tire.p0 == 2.0e5
    assert sc.contact.phi_r_ref == 0.12 and sc.contact.patch_points == 60
    assert sc.measurement == MeasurementParams(ideal=False, noise_ue_rms=5.0)
    assert sc.layout.channels == ("r1.circ", "r1.diag", "r1.lat", "r9.circ")
    assert sc.segments[0].speed_mps == 3.0 and sc.segments[1].accel_mps2 == 0.5


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"segments": [SEG], "colour": 1}, "run.yaml: colour: unknown key"),
        ({}, "run.yaml: segments: missing key"),
        ({"segments": []}, "run.yaml: segments: List should have at least 1 item after validation, not 0"),
        ({"segments": [SEG, SEG, _seg(fz_n=-3)]}, "run.yaml: segments.2.fz_n: Input should be greater than "),
        ({"segments": [_seg(fz_n="heavy")]}, "run.yaml: segments.0.fz_n: Input should be a valid number, go"),
        ({"segments": [_seg(revolutions=2.5)]}, "run.yaml: segments.0.revolutions: Input should be a valid "),
        ({"segments": [_seg(revolutions=0)]}, "run.yaml: segments.0.revolutions: Input should be greater th"),
        ({"segments": [_seg(speed_mps=2.0)]}, "run.yaml: segments.0: give exactly one of 'speed_mps' or 'sp"),
        ({"segments": [_seg(mu_d=0.9)]}, "run.yaml: segments.0: mu_s: must be >= mu_d (0.9), got 0.8"),
        ({"segments": [_seg(slip=0.1)]}, "run.yaml: segments.0.slip: unknown key"),
        ({"segments": [{"fz_n": 500, "speed_kmh": 10}]}, "run.yaml: segments.0.revolutions: missing key"),
        ({"segments": [SEG], "strain_model": "membrane"}, "run.yaml: strain_model: Input should be 'bending"),
        ({"segments": [SEG], "tire": {"kw": -1}}, "run.yaml: tire.kw: Input should be greater than or equal"),
        ({"segments": [SEG], "tire": {"stiffness": 1}}, "run.yaml: tire.stiffness: unknown key"),
        ({"segments": [SEG], "contact": {"patch_law": "round"}}, "run.yaml: contact.patch_law: Input should"),
        ({"segments": [SEG], "contact": {"mu": 1}}, "run.yaml: contact.mu: unknown key"),
        ({"segments": [SEG], "measurement": {"ideal": "yes"}}, "run.yaml: measurement.ideal: Input should b"),
        (
            {"segments": [SEG], "measurement": {"bridge": {"gain": 0}}},
            "run.yaml: measurement.bridge.gain: Input should be greater than 0, got 0",
        ),
        ({"segments": [SEG], "measurement": {"noise_ue_rms": -1}}, "run.yaml: measurement.noise_ue_rms: Inp"),
        (
            {"segments": [SEG], "layout": [{"name": "r1"}, {"name": "r1"}]},
            "run.yaml: layout: duplicate rosette r1",
        ),
        ({"segments": [SEG], "layout": [{"name": "r1", "grids": ["x"]}]}, "run.yaml: layout.0.grids.0: Inpu"),
        ({"segments": [SEG], "n_modes": 400, "grid_points": 512}, "run.yaml: grid_points: 512 too coarse fo"),
        ({"segments": [SEG], "sample_rate_hz": 0}, "run.yaml: sample_rate_hz: Input should be greater than "),
        ([1, 2], "run.yaml: expected a mapping, got list"),
    ],
)
def test_validation_errors_name_the_key_path(data, message):
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(data, "run.yaml")
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


def test_load_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown scenario"):
        load_scenario("paper-test-9")
    bad = tmp_path / "bad.yaml"
    bad.write_text("segments: [\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: not valid YAML"):
        load_scenario(str(bad))
    with pytest.raises(ConfigError, match="override: unknown scenario field 'colour'"):
        load_scenario("paper-test-1", colour="red")


def test_overrides():
    sc = load_scenario("paper-test-1", strain_model="paper")
    assert sc.strain_model == "paper" and sc.modes == 100
    assert isinstance(sc, Scenario)
    with pytest.raises(ConfigError, match="strain_model"):
        load_scenario("paper-test-1", strain_model="membrane")
