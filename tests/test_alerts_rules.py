"""Alert rules: each rule through raise -> hold -> clear, flapping input, config errors."""

from __future__ import annotations

import math

import pytest

from itire.errors import ConfigError
from itire.health import (
    CLOSED,
    AlertEngine,
    RuleSpec,
    hysteresis_step,
    parse_alert_config,
)
from itire.records import FLAG_SATURATED, DaqEvent, Estimate


def group(
    rev,
    wheel="w1",
    fz=3000.0,
    fx=100.0,
    speeds=(14.0, 14.0, 14.0),
    fzs=None,
    residual=5.0,
    flags=0,
    length=None,
    fused=True,
):
    """One revolution of one wheel: three sensors r1..r3 and (optionally) the fused estimate."""
    t0 = rev * 0.1
    fzs = fzs or (fz, fz, fz)
    out = [
        Estimate(
            rev,
            f"r{k + 1}",
            t0,
            t0 + 0.1,
            fzs[k],
            fx,
            speeds[k],
            "frtm",
            contact_length_m=length or math.nan,
            residual_ue=residual,
            flags=flags if k == 0 else 0,
            wheel=wheel,
            t_peak_s=t0 + 0.05,
        )
        for k in range(3)
    ]
    if fused:
        out.append(
            Estimate(
                rev,
                "fused",
                t0,
                t0 + 0.1,
                fz,
                fx,
                14.0,
                "fused",
                contact_length_m=length or math.nan,
                wheel=wheel,
                t_peak_s=t0 + 0.05,
            )
        )
    return out


def drive(engine, groups):
    """Feed revolutions; returns [(revolution, state, count)] of the alert changes."""
    out = []
    for g in groups:
        for a in engine.process_revolution(g):
            out.append((g[0].revolution, a.rule, a.state, a.count))
    return out


def cfg(**rules):
    return parse_alert_config(rules, source="test.yaml")


# --------------------------------------------------------------------------- the step function
def test_step_raise_hold_clear_and_dedup():
    spec = RuleSpec("x", raise_at=10.0, clear_at=8.0, min_revolutions=3, clear_revolutions=2)
    st = CLOSED
    events = []
    values = [5, 11, 12, 13, 14, 9, 12, 9.5, 7, 7.5, 20, 5]
    for i, v in enumerate(values):
        st, a = hysteresis_step(spec, st, float(i), v, "w1")
        if a:
            events.append((i, a.state, a.count, a.first_seen_s, a.value))
    # raised at the third consecutive value > 10 (first seen at the first of them); one alert
    # while open (9, 9.5 are between the thresholds: hold); cleared after two values < 8
    assert events == [(3, "open", 3, 1.0, 13.0), (9, "cleared", 5, 1.0, 14.0)]
    assert not st.open


def test_step_flapping_across_raise_never_raises():
    spec = RuleSpec("x", raise_at=10.0, clear_at=8.0, min_revolutions=3)
    st = CLOSED
    for i in range(200):
        st, a = hysteresis_step(spec, st, float(i), 11.0 if i % 2 else 9.0, "w1")
        assert a is None
    assert not st.open


def test_step_flapping_while_open_does_not_clear():
    spec = RuleSpec("x", raise_at=10.0, clear_at=8.0, min_revolutions=1, clear_revolutions=3)
    st, a = hysteresis_step(spec, CLOSED, 0.0, 11.0, "w1")
    assert a and a.state == "open"
    changes = []
    for i in range(1, 101):
        st, a = hysteresis_step(spec, st, float(i), 12.0 if i % 2 else 7.0, "w1")
        if a:
            changes.append(a.state)
    assert changes == [] and st.open and st.count == 51


def test_step_min_seconds_and_nan():
    spec = RuleSpec("x", raise_at=10.0, clear_at=8.0, min_revolutions=1, min_seconds=1.0)
    st = CLOSED
    st, a = hysteresis_step(spec, st, 0.0, 11.0, "w1")
    assert a is None
    st, a = hysteresis_step(spec, st, 0.5, float("nan"), "w1")  # missing: no change
    assert a is None and st.run == 1
    st, a = hysteresis_step(spec, st, 1.0, 11.0, "w1")
    assert a is not None and a.state == "open" and a.first_seen_s == 0.0


def test_step_updates_open_alert_at_interval():
    spec = RuleSpec("x", raise_at=10.0, clear_at=8.0, min_revolutions=1)
    st, a = hysteresis_step(spec, CLOSED, 0.0, 11.0, "w1", update_interval_s=5.0)
    ups = []
    for i in range(1, 12):
        st, a = hysteresis_step(spec, st, float(i), 11.0, "w1", update_interval_s=5.0)
        if a:
            ups.append((i, a.count))
    assert ups == [(5, 6), (10, 11)]


def test_step_below_direction():
    spec = RuleSpec(
        "lift", raise_at=200.0, clear_at=400.0, direction="below", min_revolutions=2, clear_revolutions=2
    )
    st = CLOSED
    seq = []
    for i, v in enumerate([500, 100, 150, 300, 50, 450, 500]):
        st, a = hysteresis_step(spec, st, float(i), v, "w1")
        if a:
            seq.append((i, a.state))
    assert seq == [(2, "open"), (6, "cleared")]


# --------------------------------------------------------------------------- each rule
RULE_CASES = {
    "overload": (
        lambda i: group(i, fz=7000.0, fx=100.0),
        lambda i: group(i, fz=5800.0, fx=100.0),
        lambda i: group(i, fz=3000.0),
    ),
    "lift": (
        lambda i: group(i, fz=50.0, fx=0.0),
        lambda i: group(i, fz=300.0, fx=0.0),
        lambda i: group(i, fz=3000.0),
    ),
    "friction": (
        lambda i: group(i, fz=3000.0, fx=-2700.0),
        lambda i: group(i, fz=3000.0, fx=2250.0),
        lambda i: group(i, fz=3000.0, fx=300.0),
    ),
    "speed_mismatch": (
        lambda i: group(i, speeds=(14.0, 14.0, 15.4)),
        lambda i: group(i, speeds=(14.0, 14.0, 14.56)),
        lambda i: group(i, speeds=(14.0, 14.0, 14.1)),
    ),
    "rosette_disagreement": (
        lambda i: group(i, fzs=(3000.0, 3000.0, 3900.0)),
        lambda i: group(i, fzs=(3000.0, 3000.0, 3450.0)),
        lambda i: group(i, fzs=(3000.0, 3000.0, 3050.0)),
    ),
    "misfit": (
        lambda i: group(i, residual=80.0),
        lambda i: group(i, residual=40.0),
        lambda i: group(i, residual=5.0),
    ),
    "saturation": (
        lambda i: group(i, flags=FLAG_SATURATED),
        None,
        lambda i: group(i),
    ),
}


@pytest.mark.parametrize("rule", list(RULE_CASES))
def test_rule_raise_hold_clear(rule):
    bad, between, good = RULE_CASES[rule]
    config = cfg()
    spec = config.rules[rule]
    if between is None:  # a 0/1 observation has no band between the thresholds: hold on bad
        between = bad
        n_hold_counts = 5
    else:
        n_hold_counts = 0
    seq = [bad(i) for i in range(spec.min_revolutions)]
    seq += [between(spec.min_revolutions + i) for i in range(5)]
    seq += [good(spec.min_revolutions + 5 + i) for i in range(spec.clear_revolutions)]
    changes = [c for c in drive(AlertEngine(config), seq) if c[1] == rule]
    n_raise = spec.min_revolutions
    assert [(r, s) for r, _, s, _ in changes] == [
        (n_raise - 1, "open"),
        (n_raise + 5 + spec.clear_revolutions - 1, "cleared"),
    ]
    assert changes[1][3] == n_raise + n_hold_counts
    others = {c[1] for c in drive(AlertEngine(config), seq)} - {rule}
    assert others == set()  # no other rule fired on this input


@pytest.mark.parametrize("rule", list(RULE_CASES))
def test_rule_flapping_does_not_flap(rule):
    bad, _, good = RULE_CASES[rule]
    config = cfg(**{rule: {"min_revolutions": 2, "clear_revolutions": 2}})
    # alternate bad/good: never two bad in a row -> never raised
    seq = [bad(i) if i % 2 else good(i) for i in range(60)]
    assert [c for c in drive(AlertEngine(config), seq) if c[1] == rule] == []
    # raised by a run of bad, then alternating: stays open, one alert, no clear
    seq = [bad(i) for i in range(5)] + [bad(i) if i % 2 else good(i) for i in range(5, 65)]
    changes = [(c[0], c[2]) for c in drive(AlertEngine(config), seq) if c[1] == rule]
    assert changes == [(1, "open")]


def test_rules_are_per_wheel():
    engine = AlertEngine(cfg(overload={"min_revolutions": 2}))
    seq = []
    for i in range(5):
        seq += [group(i, wheel="w1", fz=7000.0), group(i, wheel="w2", fz=3000.0)]
    changes = drive(engine, seq)
    assert [(c[1], c[2]) for c in changes] == [("overload", "open")]
    assert [a.wheel for a in engine.open_alerts()] == ["w1"]


def test_force_rules_use_sensor_median_without_fused():
    engine = AlertEngine(cfg(overload={"min_revolutions": 1}))
    changes = drive(engine, [group(0, fzs=(7000.0, 7100.0, 1000.0), fused=False)])
    assert ("overload", "open") in [(c[1], c[2]) for c in changes]


def test_contact_length_fitted_baseline():
    config = cfg(contact_length={"baseline_revolutions": 20, "min_revolutions": 5, "clear_revolutions": 3})
    engine = AlertEngine(config)
    coef = 0.09 / 3000.0**0.5
    loads = [2500.0, 3000.0, 3500.0, 4000.0]

    def rev(i, scale):
        fz = loads[i % 4]
        return group(i, fz=fz, fx=0.0, length=scale * coef * fz**0.5)

    seq = [rev(i, 1.0) for i in range(40)]  # baseline and normal running: load changes alone never alert
    seq += [rev(i, 1.25) for i in range(40, 45)]  # pressure loss: 25 % longer patch for the load
    seq += [rev(i, 1.1) for i in range(45, 50)]  # hold (between 1.08 and 1.15)
    seq += [rev(i, 1.0) for i in range(50, 53)]  # re-inflated
    changes = [(c[0], c[2]) for c in drive(engine, seq) if c[1] == "contact_length"]
    assert changes == [(44, "open"), (52, "cleared")]


def test_contact_length_configured_law():
    engine = AlertEngine(cfg(contact_length={"coef_m": 0.09 / 3000.0**0.5, "min_revolutions": 1}))
    changes = drive(engine, [group(0, fz=3000.0, length=0.12)])
    assert [(c[1], c[2]) for c in changes] == [("contact_length", "open")]


def _ev_drive(engine, items):
    out = []
    for it in items:
        alerts = engine.process_event(it) if isinstance(it, DaqEvent) else engine.process_revolution(it)
        out += [(a.rule, a.state, a.count) for a in alerts]
    return out


def test_flat_channel_from_daq_events():
    engine = AlertEngine(cfg(flat_channel={"hold_s": 1.0, "clear_revolutions": 3}))
    items = [group(0), DaqEvent(0.15, "flat_channel", wheel="w1", detail="r2.circ")]
    items += [group(i) for i in range(1, 8)]  # t = 0.15 .. 0.75: within hold -> held
    items += [DaqEvent(0.8, "flat_channel", wheel="w1")]
    items += [group(i) for i in range(8, 30)]  # the events stop: cleared 3 revolutions after hold expires
    changes = []
    for it in items:
        if isinstance(it, DaqEvent):
            changes += [("event", a.state) for a in engine.process_event(it)]
        else:
            changes += [(it[0].revolution, a.state) for a in engine.process_revolution(it)]
    # raised by the event; revolutions up to t_peak 1.75 s are within 1 s of the last event (0.8 s);
    # revolutions 18, 19, 20 are clear: cleared at the third
    assert changes == [("event", "open"), (20, "cleared")]


def test_frame_gap_rate_from_daq_events():
    engine = AlertEngine(
        cfg(frame_gap_rate={"raise": 6.0, "clear": 1.0, "window_s": 10.0, "clear_revolutions": 2})
    )
    items: list = []
    # 2 gaps in 10 s = 12/min > 6/min: raised at the second
    items += [DaqEvent(1.0, "gap", wheel="w1"), DaqEvent(2.0, "gap", wheel="w1")]
    changes = _ev_drive(engine, items)
    assert changes == [("frame_gap_rate", "open", 1)]  # one observation beyond the threshold
    # revolutions well after the window: rate 0 -> cleared after two
    changes = _ev_drive(engine, [group(130), group(131), group(132)])
    assert changes == [("frame_gap_rate", "cleared", 1)]
    # a single gap in the window (6/min, not > 6) does not raise
    assert _ev_drive(engine, [DaqEvent(20.0, "gap", wheel="w1")]) == []


def test_silent_node_raised_by_event_cleared_by_revolution():
    engine = AlertEngine()
    assert _ev_drive(engine, [DaqEvent(5.0, "silent", wheel="w2")]) == [("silent_node", "open", 1)]
    assert _ev_drive(engine, [DaqEvent(6.0, "silent", wheel="w2")]) == []  # de-duplicated
    assert _ev_drive(engine, [group(70, wheel="w1")]) == []  # another wheel speaking does not clear it
    assert _ev_drive(engine, [group(71, wheel="w2")]) == [("silent_node", "cleared", 2)]


def test_saturation_from_daq_event():
    engine = AlertEngine(cfg(saturation={"hold_s": 0.5}))
    changes = _ev_drive(engine, [DaqEvent(0.0, "saturated", wheel="w1")] + [group(i) for i in range(12)])
    assert [(r, s) for r, s, _ in changes] == [("saturation", "open"), ("saturation", "cleared")]


def test_feed_groups_estimates_and_run_offline():
    engine = AlertEngine(cfg(overload={"min_revolutions": 2}))
    out = []
    for i in range(6):
        for e in group(i, fz=7000.0 if i >= 2 else 3000.0):
            out += engine.feed(e)
    out += engine.finish()
    assert [(a.rule, a.state, a.count) for a in out] == [("overload", "open", 2)]
    ests = [e for i in range(6) for e in group(i, fz=7000.0 if i >= 2 else 3000.0)]
    offline = AlertEngine(cfg(overload={"min_revolutions": 2})).run(ests)
    # raised, then the final snapshot of the still open alert (count 4)
    assert [(a.rule, a.state, a.count) for a in offline] == [("overload", "open", 2), ("overload", "open", 4)]


# --------------------------------------------------------------------------- configuration
def test_config_defaults_and_overrides():
    c = parse_alert_config(None)
    assert c.rules["overload"].raise_at == 6000.0
    c = cfg(overload={"raise": 5000, "clear": 4500, "severity": "critical", "min_seconds": 1.5}, misfit=False)
    assert (c.rules["overload"].raise_at, c.rules["overload"].clear_at) == (5000.0, 4500.0)
    assert c.rules["overload"].min_seconds == 1.5 and not c.rules["misfit"].enabled
    assert "misfit" not in c.thresholds()


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"overload": {"raise": "high"}}, r"test.yaml: alerts.overload.raise: Input should be a valid num"),
        ({"overload": {"clear": 7000}}, r"alerts.overload.clear: must be <= raise \(6000\), got 7000"),
        ({"lift": {"clear": 100}}, r"alerts.lift.clear: must be >= raise \(200\), got 100"),
        ({"overlaod": {}}, r"alerts.overlaod: unknown key"),
        ({"misfit": {"rise": 3}}, r"alerts.misfit.rise: unknown key"),
        (
            {"misfit": {"severity": "fatal"}},
            r"alerts.misfit.severity: Input should be 'info', 'warning' or 'critical'",
        ),
        ({"misfit": {"min_revolutions": 0}}, r"misfit.min_revolutions: Input should be greater than or"),
        ({"misfit": {"min_revolutions": 2.5}}, r"misfit.min_revolutions: Input should be a valid integer"),
        ({"misfit": 3}, r"alerts.misfit: expected a mapping"),
        ({"contact_length": {"exponent": -1}}, r"contact_length.exponent: Input should be greater than 0"),
        ({"update_interval_s": "x"}, r"alerts.update_interval_s: Input should be a valid number"),
    ],
)
def test_config_errors_name_the_key_path(raw, message):
    with pytest.raises(ConfigError, match=message):
        parse_alert_config(raw, source="test.yaml")
    with pytest.raises(ConfigError, match="alerts: expected a mapping"):
        parse_alert_config([1, 2], source="x")  # type: ignore[arg-type]
