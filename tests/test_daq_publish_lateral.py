"""The ITIRE_LATERAL frame (Fy, Mz, slip angle and their quality) against cantools' own decoder:
layout, ranges a Formula Student tire needs, NOT_AVAILABLE for what cannot be sent, saturating
quality fields, and the publisher sending it after ITIRE_ESTIMATE."""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest

from itire.daq.codec import DBC_PATH, Contract, default_contract
from itire.daq.publish import EstimateCodec, EstimatePublisher, parse_publish_settings
from itire.errors import ConfigError
from itire.records import FLAG_SMOOTHED, Estimate

TEMPLATE = 0x301


def _est(rev=7, fy=-1234.3, mz=37.41, alpha=-0.0712, fy_sd=18.2, mz_sd=2.6, wheel="w1") -> Estimate:
    return Estimate(
        rev, "smoothed", 1.0, 1.4, 900.0, -41.7, 15.0, "frtm-fit", flags=FLAG_SMOOTHED, wheel=wheel,
        fy_n=fy, mz_nm=mz, slip_angle_rad=alpha, fy_sd_n=fy_sd, mz_sd_nm=mz_sd,
    )  # fmt: skip


def test_layout_fills_64_bits_without_overlap_and_covers_the_ranges():
    msg = default_contract().db.get_message_by_name("ITIRE_LATERAL")
    assert msg.frame_id == TEMPLATE and msg.length == 8
    bits = sorted((s.start, s.start + s.length) for s in msg.signals)
    assert bits[0][0] == 0 and bits[-1][1] == 64
    assert all(a[1] == b[0] for a, b in zip(bits, bits[1:], strict=False))  # contiguous, no overlap
    sig = {s.name: s for s in msg.signals}
    # the largest valid raw value (the most negative is NOT_AVAILABLE) times the scale
    reach = {n: ((1 << (s.length - 1)) - 1) * s.scale for n, s in sig.items() if s.is_signed}
    assert reach["FY"] >= 4000.0 and reach["MZ"] >= 150.0 and reach["SLIP_ANGLE"] >= math.radians(20.0)
    assert (
        sig["FY"].scale <= 0.5 and sig["MZ"].scale <= 0.05 and sig["SLIP_ANGLE"].scale <= math.radians(0.01)
    )


def test_codec_matches_cantools_decoding():
    contract = default_contract()
    codec = EstimateCodec(contract)
    can_id, data = codec.encode_lateral(_est(rev=300), node=3)
    assert can_id == TEMPLATE + 3 * contract.node_stride and len(data) == 8
    got = contract.db.decode_message(TEMPLATE, data)
    assert got["REVOLUTION"] == 300 % 256
    assert got["FY"] == pytest.approx(-1234.3, abs=0.25)
    assert got["MZ"] == pytest.approx(37.41, abs=0.01)
    assert got["SLIP_ANGLE"] == pytest.approx(-0.0712, abs=0.5e-4)
    assert got["FY_SD"] == 18.0 and got["MZ_SD"] == 2.5
    back = codec.decode_lateral(data)
    assert (back["fy_n"], back["mz_nm"], back["slip_angle_rad"]) == (got["FY"], got["MZ"], got["SLIP_ANGLE"])
    assert back["revolution"] == 44 and back["fy_sd_n"] == 18.0 and back["mz_sd_nm"] == 2.5


def test_round_trip_over_the_whole_range():
    """Seeded values across the ranges: decoded within half an LSB, signs kept."""
    codec = EstimateCodec(default_contract())
    rng = np.random.default_rng(13)
    for fy, mz, a in zip(rng.uniform(-4000, 4000, 200), rng.uniform(-150, 150, 200),
                         rng.uniform(-0.349, 0.349, 200), strict=True):  # fmt: skip
        back = codec.decode_lateral(codec.encode_lateral(_est(fy=fy, mz=mz, alpha=a), 0)[1])
        assert abs(back["fy_n"] - fy) <= 0.25 + 1e-9 and abs(back["mz_nm"] - mz) <= 0.01 + 1e-9
        assert abs(back["slip_angle_rad"] - a) <= 0.5e-4 + 1e-12


@pytest.mark.parametrize(
    ("kw", "missing"),
    [
        ({"fy": math.nan}, "FY"),
        ({"fy": 5000.0}, "FY"),  # beyond the range: not clipped, not available
        ({"fy": -4200.0}, "FY"),
        ({"mz": math.inf}, "MZ"),
        ({"mz": 170.0}, "MZ"),
        ({"alpha": math.nan}, "SLIP_ANGLE"),  # not identifiable
        ({"alpha": math.radians(30.0)}, "SLIP_ANGLE"),
        ({"fy_sd": math.nan}, "FY_SD"),
        ({"mz_sd": math.nan}, "MZ_SD"),
    ],
)
def test_values_that_cannot_be_sent_are_not_available(kw, missing):
    contract = default_contract()
    _, data = EstimateCodec(contract).encode_lateral(_est(**kw), node=0)
    got = contract.db.decode_message(TEMPLATE, data)
    assert str(got[missing]) == "NOT_AVAILABLE"
    assert all(isinstance(got[k], float | int) for k in got if k != missing)


def test_quality_fields_saturate_and_an_unfitted_estimate_is_all_not_available():
    contract = default_contract()
    codec = EstimateCodec(contract)
    big = contract.db.decode_message(TEMPLATE, codec.encode_lateral(_est(fy_sd=900.0, mz_sd=500.0), 0)[1])
    assert (big["FY_SD"], big["MZ_SD"]) == (254.0, 63.0)
    plain = Estimate(5, "fused", 0.0, 0.1, 900.0, 0.0, 10.0, "frtm-fit")  # lateral fields NaN
    back = codec.decode_lateral(codec.encode_lateral(plain, 0)[1])
    assert back["revolution"] == 5
    assert all(math.isnan(back[k]) for k in ("fy_n", "mz_nm", "slip_angle_rad", "fy_sd_n", "mz_sd_nm"))


def _dbc_without_lateral(tmp_path) -> Path:
    text = Path(DBC_PATH).read_text()
    start = text.index("BO_ 769 ITIRE_LATERAL")
    end = text.index("\n\n", start)
    rest = [ln for ln in (text[:start] + text[end + 2 :]).splitlines() if " 769 " not in ln]
    dbc = tmp_path / "no-lateral.dbc"
    dbc.write_text("\n".join(rest) + "\n")
    return dbc


def test_setting_and_a_dbc_without_the_frame(tmp_path):
    assert parse_publish_settings(None).lateral is True
    assert parse_publish_settings({"lateral": False}).lateral is False
    with pytest.raises(ConfigError, match=r"publish\.lateral: Input should be a valid boolean"):
        parse_publish_settings({"lateral": "no"})
    contract = Contract(_dbc_without_lateral(tmp_path))
    with pytest.raises(ConfigError, match=r"no-lateral\.dbc: publish\.lateral needs a ITIRE_LATERAL"):
        EstimateCodec(contract, lateral=True)
    assert EstimateCodec(contract).encode_lateral(_est(), 0) is None  # an older DBC: the first frame only
    assert EstimateCodec(default_contract(), lateral=False).encode_lateral(_est(), 0) is None


def test_publisher_sends_the_lateral_frame_after_the_estimate_frame():
    contract = default_contract()
    codec = EstimateCodec(contract)
    tx = can.Bus(interface="virtual", channel="itire-test-lateral", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="itire-test-lateral")
    try:
        pub = EstimatePublisher(codec, {"w1": 2}, lambda: tx)
        for rev in range(5):
            assert pub.publish(_est(rev=rev, fy=100.0 * rev))
        got = [rx.recv(5.0) for _ in range(10)]
    finally:
        tx.shutdown()
        rx.shutdown()
    ids = [m.arbitration_id for m in got]
    assert ids == [0x300 + 32, TEMPLATE + 32] * 5
    pairs = [
        (codec.decode(a.data), codec.decode_lateral(b.data)) for a, b in zip(got[::2], got[1::2], strict=True)
    ]
    assert [(e["revolution"], la["revolution"]) for e, la in pairs] == [(r, r) for r in range(5)]
    assert [la["fy_n"] for _, la in pairs] == [100.0 * r for r in range(5)]
    c = pub.counters()
    assert (c["sent"], c["lateral_sent"], c["dropped"], c["lateral_dropped"]) == (5, 5, 0, 0)
