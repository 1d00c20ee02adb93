"""Counts -> microstrain and rosette analysis against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.daq.bridge import BridgeParams
from itire.daq.conversion import Conversion, measure_zero, rosette_principal, strain_at_angle

# matched arms (R_c = Rg + 2 R_lead) so the TN-507 textbook formula is exact
P = BridgeParams(gauge_factor=2.0, gauge_ohm=120.0, completion_ohm=121.0, lead_ohm=0.5, excitation_v=2.5,
                 gain=100.0, adc_bits=16, adc_full_scale_v=1.5)  # fmt: skip


def test_counts_to_strain_hand_value():
    # one LSB = 1.5 / (100 * 2.5 * 32768) = 1.8310546875e-7 V/V; -10000 counts -> Vr = -1.8310546875e-3
    vr = -10000 * 1.5 / (100 * 2.5 * 32768)
    assert vr == pytest.approx(-1.8310546875e-3, rel=1e-15)
    # eps = -4 Vr / (GF (1 + 2 Vr)) (1 + 2 R_lead / Rg) = 0.00732421875 / 1.99267578125 * (121/120)
    hand = 0.00732421875 / 1.99267578125 * (121.0 / 120.0) * 1e6
    assert hand == pytest.approx(3706.1995, abs=1e-3)
    conv = Conversion.uniform(P, 2)
    out = conv.strain_ue(np.array([[-10000, 0]]))
    assert out[0, 0] == pytest.approx(hand, rel=1e-12)
    assert out[0, 1] == 0.0


def test_nonlinearity_lead_shunt_and_zero():
    conv = Conversion.uniform(P, 1)
    t = conv.strain_ue(np.array([[-20000]]))[0, 0]
    c = conv.strain_ue(np.array([[20000]]))[0, 0]
    assert t > 0 > c and t > -c  # quarter-bridge nonlinearity: tension reads larger per count
    no_lead = Conversion.uniform(BridgeParams(gauge_factor=2.0, gauge_ohm=120.0, completion_ohm=120.0,
                                              lead_ohm=0.0, excitation_v=2.5, gain=100.0), 1)  # fmt: skip
    vr = -20000 * 1.5 / (100 * 2.5 * 32768)
    assert no_lead.strain_ue(np.array([[-20000]]))[0, 0] == pytest.approx(
        -4 * vr / (2.0 * (1 + 2 * vr)) * 1e6
    )
    shunt = Conversion.uniform(BridgeParams(**{**_fields(P), "shunt_cal_factor": 1.02}), 1)
    assert shunt.strain_ue(np.array([[-20000]]))[0, 0] == pytest.approx(1.02 * t)
    z = conv.with_zero(np.array([100.0]))
    assert z.strain_ue(np.array([[-20000]]))[0, 0] == pytest.approx(t - 100.0)


def _fields(p):
    return {k: getattr(p, k) for k in p.__slots__}


def test_per_channel_bridges_and_saturation():
    p2 = BridgeParams(**{**_fields(P), "gauge_factor": 2.1})
    conv = Conversion((P, p2), np.zeros(2))
    out = conv.strain_ue(np.array([[-1000, -1000]]))
    assert out[0, 0] == pytest.approx(out[0, 1] * 2.1 / 2.0, rel=1e-12)
    sat = conv.saturated(np.array([[-32768, 0], [5, 32767]]))
    assert sat.tolist() == [[True, False], [False, True]]


def test_measure_zero_median():
    rng = np.random.default_rng(0)
    s = 12.5 + rng.normal(0, 1, (1001, 3))
    s[10] = 1e6  # a spike does not move the median
    np.testing.assert_allclose(measure_zero(s), 12.5, atol=0.15)
    with pytest.raises(ValueError):
        measure_zero(np.zeros((0, 3)))


def test_rosette_hand_values():
    # eps1 = 1000, eps2 = -300, principal axis at 30 deg from grid a:
    # eps(phi) = 350 + 650 cos(2 (phi - 30 deg)): a = 675, b = 350 + 650 cos(30 deg), c = 25
    a, b, c = 675.0, 350.0 + 650.0 * math.cos(math.radians(30.0)), 25.0
    p = rosette_principal(np.array([a]), np.array([b]), np.array([c]))
    assert p.eps1_ue[0] == pytest.approx(1000.0)
    assert p.eps2_ue[0] == pytest.approx(-300.0)
    assert p.theta_rad[0] == pytest.approx(math.radians(30.0))
    assert p.gamma_max_ue[0] == pytest.approx(1300.0)
    for ang, val in ((0.0, a), (math.pi / 4, b), (math.pi / 2, c)):
        assert strain_at_angle(p.eps1_ue, p.eps2_ue, p.theta_rad, ang)[0] == pytest.approx(val)
    # pure circumferential strain: theta 0, eps2 = 0
    p = rosette_principal(np.array([500.0]), np.array([250.0]), np.array([0.0]))
    assert (p.eps1_ue[0], p.eps2_ue[0], p.theta_rad[0]) == pytest.approx((500.0, 0.0, 0.0))
