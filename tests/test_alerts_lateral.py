"""Friction utilisation sqrt(Fx^2 + Fy^2)/Fz and the lateral_grip rule (near the friction limit)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.errors import ConfigError
from itire.health import AlertEngine, friction_utilisation, observe_grip, parse_alert_config
from itire.records import Estimate


def group(rev, fz=1000.0, fx=0.0, fy=0.0, wheel="FL", fused=True, dt=0.1):
    """One revolution of one wheel: three sensors and (optionally) the fused estimate."""
    t0 = rev * dt
    chans = ["r1", "r2", "r3"] + (["fused"] if fused else [])
    return [
        Estimate(rev, c, t0, t0 + dt, fz, fx, 14.0, "frtm", wheel=wheel, t_peak_s=t0 + dt / 2, fy_n=fy)
        for c in chans
    ]


def grip_changes(config, groups):
    eng = AlertEngine(config)
    return [(g[0].revolution, a.state, a.count) for g in groups for a in eng.process_revolution(g)
            if a.rule == "lateral_grip"]  # fmt: skip


def test_friction_utilisation_is_the_road_plane_force_over_the_load():
    assert friction_utilisation(300.0, -400.0, 1000.0) == pytest.approx(0.5)
    assert friction_utilisation(-300.0, 400.0, 1000.0) == pytest.approx(0.5)  # signs do not matter
    rng = np.random.default_rng(3)
    fx, fy, fz = rng.normal(0, 800, 50), rng.normal(0, 1500, 50), rng.uniform(200, 1500, 50)
    got = friction_utilisation(fx, fy, fz)
    assert got.shape == (50,) and np.allclose(got, np.sqrt(fx**2 + fy**2) / fz)
    bad = friction_utilisation(
        np.array([10.0, 10.0, 10.0]), np.array([1.0, np.nan, 1.0]), np.array([0.0, 5.0, -3])
    )
    assert np.isnan(bad).all()  # no load, or no lateral estimate: unknown, not |Fx|/Fz


def test_observation_is_the_share_of_the_limit_and_needs_fy():
    assert observe_grip(group(0, fz=1000.0, fx=600.0, fy=-800.0), mu=2.0) == pytest.approx(0.5)
    assert observe_grip(group(0, fz=1000.0, fx=600.0, fy=math.nan), mu=2.0) is None
    # without a fused estimate the sensors' median
    g = group(0, fused=False)
    g = [Estimate(0, e.channel, 0.0, 0.1, 1000.0, 0.0, 14.0, "frtm", wheel="FL", fy_n=fy)
         for e, fy in zip(g, (1500.0, 1600.0, 9000.0), strict=True)]  # fmt: skip
    assert observe_grip(g, mu=2.0) == pytest.approx(0.8)


def test_raised_after_it_stays_near_the_limit_then_cleared():
    config = parse_alert_config({"lateral_grip": {"mu": 1.6}}, "c.yaml")
    spec = config.rules["lateral_grip"]
    assert (spec.raise_at, spec.clear_at, spec.min_revolutions, spec.min_seconds) == (0.9, 0.8, 5, 0.5)
    near = [group(i, fz=1000.0, fx=-300.0, fy=1480.0) for i in range(12)]  # 1510 N / 1600 N = 0.94
    between = [group(12 + i, fz=1000.0, fy=1350.0) for i in range(4)]  # 0.84: neither raise nor clear
    cruise = [group(16 + i, fz=1000.0, fy=400.0) for i in range(3)]
    changes = grip_changes(config, near + between + cruise)
    # 5 revolutions are 0.4 s between their centres: the sixth (0.5 s) raises it
    assert changes == [(5, "open", 6), (18, "cleared", 12)]


def test_a_short_excursion_or_no_lateral_estimate_raises_nothing():
    config = parse_alert_config({}, "c.yaml")
    blip = [group(i, fz=1000.0, fy=1700.0 if i % 6 < 4 else 500.0) for i in range(60)]  # 4 revs at the limit
    assert grip_changes(config, blip) == []
    no_fy = [group(i, fz=1000.0, fx=1700.0, fy=math.nan) for i in range(60)]
    assert grip_changes(config, no_fy) == []
    off = parse_alert_config({"lateral_grip": False})
    assert grip_changes(off, [group(i, fz=1000.0, fy=1790.0) for i in range(30)]) == []


def test_per_wheel_and_the_right_wheel_too():
    config = parse_alert_config({})
    seq = [group(i, fy=-1750.0, wheel="FR") for i in range(10)] + [group(i, fy=300.0) for i in range(10)]
    eng = AlertEngine(config)
    opened = [(a.wheel, a.state) for g in seq for a in eng.process_revolution(g) if a.rule == "lateral_grip"]
    assert opened == [("FR", "open")]  # a right-hand force is as near the limit as a left-hand one


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ({"lateral_grip": {"mu": 0}}, r"c\.yaml: alerts\.lateral_grip\.mu: Input should be greater than 0"),
        ({"lateral_grip": {"mu": "high"}}, r"alerts\.lateral_grip\.mu: Input should be a valid number"),
        (
            {"lateral_grip": {"raise": 0.7}},
            r"alerts\.lateral_grip\.clear: must be <= raise \(0\.7\), got 0\.8",
        ),
        ({"lateral_grip": {"limit": 1}}, r"alerts\.lateral_grip\.limit: unknown key"),
    ],
)
def test_config_errors_name_the_key(raw, message):
    with pytest.raises(ConfigError, match=message):
        parse_alert_config(raw, "c.yaml")
