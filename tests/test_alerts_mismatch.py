"""The ``model_mismatch`` rule and flagged (``poor_fit``) estimates out of the load rules.

On synthetic estimates: the rule's window, hysteresis and configuration; end to end: strain of
another tire estimated with the Table 2 file raises ``model_mismatch`` in the stored session
(``itire simulate`` -> ``itire estimate --db`` -> ``itire query alerts``), the matching tire
does not.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from itire.cli import main
from itire.errors import ConfigError
from itire.health import AlertEngine, count_poor_fit, mismatch_step, parse_alert_config
from itire.records import FLAG_POOR_FIT, FLAG_SATURATED, Estimate


def revolution(rev, poor=(False, False, False), fz=3000.0, saturated=(False, False, False), fused_flags=None):
    """One revolution of wheel w1: sensors r1..r3 (flags as given) and the fused estimate.

    The fused estimate carries the OR of its sensors' flags, as ``estimator.fusion`` does when
    the flagged sensors are fused (``fused_flags`` overrides it).
    """
    t0 = rev * 0.1
    sensors = [
        Estimate(
            rev,
            f"r{k + 1}",
            t0,
            t0 + 0.1,
            fz,
            100.0,
            14.0,
            "frtm-fit",
            residual_ue=5.0,
            flags=(FLAG_POOR_FIT if poor[k] else 0) | (FLAG_SATURATED if saturated[k] else 0),
            wheel="w1",
            t_peak_s=t0 + 0.05,
        )  # fmt: skip
        for k in range(3)
    ]
    flags = 0
    for e in sensors:
        flags |= e.flags
    fused = Estimate(
        rev, "fused", t0, t0 + 0.1, fz, 100.0, 14.0, "frtm-fit", residual_ue=5.0,
        flags=flags if fused_flags is None else fused_flags, wheel="w1", t_peak_s=t0 + 0.05,
    )  # fmt: skip
    return sensors + [fused]


def changes(engine, groups, rule="model_mismatch"):
    """[(revolution, state)] of the rule's alert changes."""
    out = []
    for g in groups:
        out += [(g[0].revolution, a.state) for a in engine.process_revolution(g) if a.rule == rule]
    return out


ALL_POOR = (True, True, True)


def test_raises_once_the_window_is_full_and_the_share_stays_high():
    config = parse_alert_config({})
    spec = config.rules["model_mismatch"]
    n = spec.window_revolutions + spec.min_revolutions + 10
    got = changes(AlertEngine(config), [revolution(i, ALL_POOR) for i in range(n)])
    # the first share is observed with the window full, then min_revolutions of them above raise
    assert got == [(spec.window_revolutions + spec.min_revolutions - 2, "open")]


def test_clears_when_the_share_falls():
    config = parse_alert_config({"model_mismatch": {"window_revolutions": 10, "clear_revolutions": 2}})
    spec = config.rules["model_mismatch"]
    bad = [revolution(i, ALL_POOR) for i in range(20)]
    good = [revolution(20 + i) for i in range(20)]
    got = changes(AlertEngine(config), bad + good)
    # after g good revolutions the share is (10 - g) / 10: within clear (< 0.25) from g = 8 on
    g_within = next(g for g in range(1, 11) if (10 - g) / 10 < spec.clear_at)
    assert got == [(13, "open"), (20 + g_within - 1 + spec.clear_revolutions - 1, "cleared")]


def test_a_low_share_never_raises():
    """One rosette of three flagged on every revolution (share 1/3 < 0.5), and a seeded 10 %
    false-alarm rate on every rosette: no alert."""
    config = parse_alert_config({})
    one_of_three = [revolution(i, (True, False, False)) for i in range(200)]
    assert changes(AlertEngine(config), one_of_three) == []
    rng = np.random.default_rng(5)
    noisy = [revolution(i, tuple(rng.uniform(size=3) < 0.1)) for i in range(500)]
    assert sum(any(e.flags & FLAG_POOR_FIT for e in g) for g in noisy) > 100  # flags did occur
    assert changes(AlertEngine(config), noisy) == []


def test_saturated_and_unfitted_estimates_are_not_counted():
    sat = revolution(0, ALL_POOR, saturated=(True, False, False))
    assert count_poor_fit(sat) == (2, 2)
    nan = [Estimate(0, "r1", 0.0, 0.1, math.nan, math.nan, 14.0, "frtm-fit", flags=FLAG_POOR_FIT, wheel="w1")]
    spec = parse_alert_config({}).rules["model_mismatch"]
    assert mismatch_step(spec, (), nan) == ((), None)  # nothing fitted: the window does not move
    # every sensor clipped on every revolution: the saturation rule's business, not this one's
    clipped = [revolution(i, ALL_POOR, saturated=(True, True, True)) for i in range(100)]
    assert changes(AlertEngine(parse_alert_config({})), clipped) == []


def test_disabled():
    config = parse_alert_config({"model_mismatch": False})
    assert changes(AlertEngine(config), [revolution(i, ALL_POOR) for i in range(100)]) == []


def test_flagged_estimates_are_left_out_of_the_load_rules_by_default():
    """Every sensor and the fused estimate say 7000 N (overload) but are poor fits: no overload
    by default (model_mismatch instead); with ``load_exclude_flags: []`` the overload is raised."""
    groups = [revolution(i, ALL_POOR, fz=7000.0) for i in range(60)]
    engine = AlertEngine(parse_alert_config({}))
    raised = {a.rule for g in groups for a in engine.process_revolution(g)}
    assert "overload" not in raised and "model_mismatch" in raised, raised
    engine = AlertEngine(parse_alert_config({"load_exclude_flags": []}))
    raised = {a.rule for g in groups for a in engine.process_revolution(g)}
    assert {"overload", "model_mismatch"} <= raised


def test_a_flagged_fused_estimate_falls_back_to_the_clean_sensors():
    """One rosette a poor fit at 9000 N pulls a fused estimate (that carries its flag) above the
    overload threshold; the load rules take the median of the two clean rosettes instead."""
    groups = []
    for i in range(30):
        g = revolution(i, (True, False, False), fz=3000.0)
        g[0] = Estimate(i, "r1", g[0].t_start_s, g[0].t_end_s, 9000.0, 100.0, 14.0, "frtm-fit",
                        flags=FLAG_POOR_FIT, wheel="w1", t_peak_s=g[0].t_peak_s)  # fmt: skip
        g[3] = Estimate(i, "fused", g[3].t_start_s, g[3].t_end_s, 6500.0, 100.0, 14.0, "frtm-fit",
                        flags=FLAG_POOR_FIT, wheel="w1", t_peak_s=g[3].t_peak_s)  # fmt: skip
        groups.append(g)
    assert changes(AlertEngine(parse_alert_config({})), groups, "overload") == []
    kept = changes(AlertEngine(parse_alert_config({"load_exclude_flags": []})), groups, "overload")
    assert kept == [(2, "open")]
    # the other flags are not excluded unless configured
    sat = [revolution(i, saturated=(True, True, True), fz=7000.0) for i in range(5)]
    assert changes(AlertEngine(parse_alert_config({})), sat, "overload") == [(2, "open")]
    only_sat = parse_alert_config({"load_exclude_flags": ["saturated"]})
    assert changes(AlertEngine(only_sat), sat, "overload") == []


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"model_mismatch": {"window_revolutions": 0}}, r"alerts.model_mismatch.window_revolutions: Input"),
        ({"model_mismatch": {"raise": 0.2, "clear": 0.3}}, r"alerts.model_mismatch.clear: must be <= raise"),
        ({"load_exclude_flags": ["poor-fit"]}, r"alerts.load_exclude_flags.0: Input should be "),
        ({"load_exclude_flags": "poor_fit"}, r"alerts.load_exclude_flags: Input should be a valid"),
    ],
)
def test_config_errors(raw, message):
    with pytest.raises(ConfigError, match=message):
        parse_alert_config(raw, source="test.yaml")


# --------------------------------------------------------------------------- end to end
# another tire (the geometry of the misfit-rate tests, tests/test_est_trust.py) and the Table 2 tire
ANOTHER = "{b: 0.2, h: 0.003, EI: 0.08, R: 0.26, kw: 9.0e5, kv: 0.6e5, cw: 60.0, cv: 60.0, p0: 1.3e5}"
TABLE2 = "{}"  # the scenario's default tire is Table 2, as examples/tire-table2.yaml


def stored_alerts(tmp_path, tire_yaml: str, capsys) -> list[dict]:
    scen = tmp_path / "s.yaml"
    scen.write_text(
        "name: mismatch\nsample_rate_hz: 1000.0\n"
        f"tire: {tire_yaml}\n"
        "measurement: {ideal: false, noise_ue_rms: 2.0}\n"
        "segments:\n"
        "  - {revolutions: 18, fz_n: 450.0, speed_kmh: 30.0, slip_ratio: 0.015}\n"
        "  - {revolutions: 18, fz_n: 850.0, speed_kmh: 30.0, slip_ratio: -0.02}\n"
    )
    run, db = tmp_path / "run.csv", tmp_path / "itire.db"
    assert main(["simulate", "--scenario", str(scen), "--out", str(run), "--seed", "3"]) == 0
    tire = str(Path(__file__).resolve().parents[1] / "examples" / "tire-table2.yaml")
    args = [
        "estimate",
        "--input",
        str(run),
        "--tire",
        tire,
        "--db",
        str(db),
        "--out",
        str(tmp_path / "e.csv"),
    ]
    assert main(args) == 0
    capsys.readouterr()
    assert main(["query", "alerts", "--db", str(db), "--format", "json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_another_tire_raises_model_mismatch_the_matching_one_does_not(tmp_path, capsys):
    (tmp_path / "other").mkdir()
    (tmp_path / "same").mkdir()
    other = stored_alerts(tmp_path / "other", ANOTHER, capsys)
    same = stored_alerts(tmp_path / "same", TABLE2, capsys)
    print("another tire:", sorted((a["rule"], a["state"], a["value"]) for a in other))
    print("matching tire:", sorted((a["rule"], a["state"], a["value"]) for a in same))
    assert [a["rule"] for a in other if a["rule"] == "model_mismatch"] == ["model_mismatch"]
    mm = next(a for a in other if a["rule"] == "model_mismatch")
    assert mm["value"] >= 0.9  # the worst share: nearly every revolution flagged
    assert [a["rule"] for a in same if a["rule"] == "model_mismatch"] == []


def service_alerts(tire: dict) -> list:
    """The live path without a bus: the service's estimation stage (configured tire: Table 2) fed
    25 ms blocks of strain simulated with ``tire``, its revolutions through the service's rules."""
    from itire.config import config_from_dict
    from itire.records import SampleBlock
    from itire.service.core import alert_config_for
    from itire.service.estimation import EstimationStage, RevolutionResult, _dispatch
    from itire.simulator.generate import simulate
    from itire.simulator.scenario import scenario_from_dict

    cfg = config_from_dict(
        {"bus": {"interface": "virtual", "channel": "x"}, "wheels": [{"name": "w1", "node": 0}]},
        source="mismatch.yaml",
    )
    scenario = {
        "name": "mismatch", "sample_rate_hz": 1000.0, "tire": tire,
        "measurement": {"ideal": False, "noise_ue_rms": 2.0},
        "segments": [{"revolutions": 36, "fz_n": 700.0, "speed_kmh": 30.0, "slip_ratio": 0.02}],
    }  # fmt: skip
    rec = simulate(scenario_from_dict(scenario, "mismatch"), seed=4).record
    stage, engine = EstimationStage(cfg), AlertEngine(alert_config_for(cfg))
    chans, n, alerts = tuple(rec.channels), len(rec.time_s), []
    blocks = [
        SampleBlock("w1", chans, a, rec.time_s[a : a + 25], rec.strain_ue[a : a + 25],
                    np.zeros((len(rec.time_s[a : a + 25]), len(chans)), bool), rec.angle_rad[a : a + 25])
        for a in range(0, n, 25)
    ]  # fmt: skip
    outputs = [out for b in blocks for out in _dispatch(stage, "block", b)] + _dispatch(stage, "flush", None)
    results = [obj for kind, obj in outputs if kind == "result" and isinstance(obj, RevolutionResult)]
    assert len(results) >= 30
    for r in results:
        alerts += engine.process_revolution(r.alert_group())
    return alerts + engine.open_alerts()


def test_the_live_stage_raises_model_mismatch_for_another_tire_only():
    other = {"b": 0.2, "h": 0.003, "EI": 0.08, "R": 0.26, "kw": 9.0e5, "kv": 0.6e5, "cw": 60.0, "cv": 60.0}
    assert "model_mismatch" in {a.rule for a in service_alerts({**other, "p0": 1.3e5})}
    assert "model_mismatch" not in {a.rule for a in service_alerts({})}
