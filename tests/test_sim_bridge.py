"""Quarter bridge + ADC math (itire.daq.bridge): exactness, textbook nonlinearity, round trip, saturation."""

from __future__ import annotations

import numpy as np
import pytest

from itire.daq import bridge
from itire.daq.bridge import BridgeParams
from itire.errors import ConfigError

P = BridgeParams()


def test_defaults_cover_10000_ue_at_sub_half_ue_resolution():
    lo, hi = bridge.strain_range_ue(P)
    assert lo < -10_000 and hi > 10_000
    assert 0.3 <= P.ue_per_count <= 0.5


def test_exact_ratio_without_leads_is_the_quarter_bridge_formula():
    p = BridgeParams(lead_ohm=0.0)
    eps = np.array([-10_000.0, -1.0, 0.0, 1.0, 10_000.0])
    x = p.gauge_factor * eps * 1e-6
    np.testing.assert_allclose(bridge.ratio_from_strain(eps, p), -x / 4 / (1 + x / 2), rtol=1e-12, atol=1e-18)
    # tension gives a negative ratio; the response is nonlinear: |Vr(+10000)| < |Vr(-10000)|
    vr = bridge.ratio_from_strain(np.array([10_000.0, -10_000.0]), p)
    assert vr[0] < 0 < vr[1]
    assert abs(vr[0]) < abs(vr[1])
    asym = (abs(vr[1]) - abs(vr[0])) / abs(vr[0])
    x = p.gauge_factor * 0.01
    assert asym == pytest.approx((1 + x / 2) / (1 - x / 2) - 1, rel=1e-9)  # ~2.1 %


def test_textbook_inverse_tn507_with_lead_correction():
    # matched arms: the TN-507 formula with (1 + R_L/Rg) is exact
    p = BridgeParams(lead_ohm=0.5, completion_ohm=121.0)
    eps = np.linspace(-10_000, 10_000, 41)
    vr = bridge.ratio_from_strain(eps, p)
    np.testing.assert_allclose(bridge.strain_textbook(vr, p), eps, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(bridge.strain_from_ratio(vr, p), eps, rtol=1e-12, atol=1e-9)
    # default 120-ohm completion with 2 x 0.5 ohm leads: the textbook formula is close, the exact one exact
    vr = bridge.ratio_from_strain(eps, P)
    np.testing.assert_allclose(bridge.strain_from_ratio(vr, P), eps, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(bridge.strain_textbook(vr, P), eps, rtol=1e-4, atol=1e-6)
    # without the lead correction the reading is desensitised by Rg / (Rg + 2 R_lead)
    uncorrected = -4 * vr / (P.gauge_factor * (1 + 2 * vr)) * 1e6
    assert uncorrected[-1] / eps[-1] == pytest.approx(120.0 / 121.0, rel=2e-4)


def test_round_trip_within_half_lsb():
    rng = np.random.default_rng(1)
    eps = rng.uniform(-10_000, 10_000, 20_000)
    counts = bridge.counts_from_strain(eps, P)
    assert counts.dtype == np.int32
    back = bridge.strain_from_counts(counts, P)
    lsb = np.maximum(
        np.abs(bridge.strain_from_counts(counts + 1, P) - back),
        np.abs(back - bridge.strain_from_counts(counts - 1, P)),
    )
    assert np.all(np.abs(back - eps) <= 0.5 * lsb * (1 + 1e-9))
    # and the error really is of the order of the LSB (quantised, not exact)
    assert np.std(back - eps) == pytest.approx(P.ue_per_count / np.sqrt(12), rel=0.05)


def test_counts_and_ratio_inverse_and_adc_formula():
    c = np.arange(P.count_min, P.count_max + 1, 997, dtype=np.int32)
    np.testing.assert_array_equal(bridge.counts_from_ratio(bridge.ratio_from_counts(c, P), P), c)
    vr = 0.001
    expected = round(vr * P.excitation_v * P.gain / P.adc_full_scale_v * 2 ** (P.adc_bits - 1))
    assert int(bridge.counts_from_ratio(vr, P)) == expected


def test_saturation_flagged_at_rails():
    eps = np.array([[0.0, 15_000.0], [-15_000.0, 5_000.0]])
    counts = bridge.counts_from_strain(eps, P)
    assert counts.shape == (2, 2)
    assert counts[0, 1] == P.count_min  # tension -> negative ratio -> negative rail
    assert counts[1, 0] == P.count_max
    np.testing.assert_array_equal(bridge.saturated(counts, P), [[False, True], [True, False]])


def test_shunt_cal_factor_scales_the_inverse():
    p = BridgeParams(shunt_cal_factor=1.01)
    vr = bridge.ratio_from_strain(1000.0, BridgeParams())
    assert float(bridge.strain_from_ratio(vr, p)) == pytest.approx(1010.0, rel=1e-12)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"gauge_factor": 0.0}, "gauge_factor"),
        ({"lead_ohm": -1.0}, "lead_ohm"),
        ({"adc_bits": 40}, "adc_bits"),
        ({"excitation_v": float("nan")}, "excitation_v"),
    ],
)
def test_bridge_params_validation(kw, match):
    with pytest.raises(ConfigError, match=match):
        BridgeParams(**kw)
