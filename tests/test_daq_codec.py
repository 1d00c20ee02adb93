"""Batch codec: round trips (incl. hypothesis), cantools agreement, fault flags, bus-load arithmetic."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from itire.daq import busload
from itire.daq.codec import Contract, default_contract, encode_strain_frames, pack_payloads

C = default_contract()


def _counts(rng, n):
    return rng.integers(-32768, 32768, size=(n, 9))


def test_dbc_layout_derived():
    assert C.node_stride == 16 and C.max_nodes == 16
    assert C.node_ids(2) == {
        "r1": 0x120,
        "r2": 0x121,
        "r3": 0x122,
        "angle": 0x123,
        "status": 0x124,
        "fd": 0x128,
    }
    assert C.strain_dtype.itemsize == 8 and C.fd_dtype.itemsize == 64
    assert C.fd_msg.is_fd and not C.strain_msgs[0].is_fd
    assert C.signal_exists("ITIRE_STRAIN_R2.DIAG") and not C.signal_exists("ITIRE_STRAIN_R2.FOO")


def test_classical_round_trip_and_cantools_agree():
    rng = np.random.default_rng(1)
    counts = _counts(rng, 50)
    ids, data = C.encode_strain(counts, 65530, node=3)
    assert ids.shape == (150,) and data.shape == (150, 8)
    d = C.decode_batch(ids, data, np.full(150, 8))
    assert not d.unknown.any() and not d.malformed.any()
    assert (d.s_node == 3).all()
    np.testing.assert_array_equal(d.s_rosette, np.tile([0, 1, 2], 50))
    np.testing.assert_array_equal(d.s_counter, np.repeat((65530 + np.arange(50)) % 65536, 3))
    np.testing.assert_array_equal(d.s_counts.reshape(50, 9), counts)
    # cantools' own per-frame decode of the same bytes
    for i in range(0, 150, 7):
        msg = C.db.get_message_by_frame_id(C.template_id(int(ids[i])))
        dec = msg.decode(bytes(data[i]))
        assert dec["COUNTER"] == d.s_counter[i]
        assert [dec[g] for g in ("CIRC", "DIAG", "LAT")] == list(d.s_counts[i])


def test_cantools_encoded_frames_decode():
    msg = C.db.get_message_by_name("ITIRE_STRAIN_R3")
    raw = msg.encode({"COUNTER": 4242, "CIRC": -32768, "DIAG": 7, "LAT": 32767})
    d = C.decode_batch(np.array([msg.frame_id + 16 * 5]), np.frombuffer(raw, np.uint8)[None], np.array([8]))
    assert d.s_node.tolist() == [5] and d.s_rosette.tolist() == [2] and d.s_counter.tolist() == [4242]
    assert d.s_counts.tolist() == [[-32768, 7, 32767]]


def test_angle_status_round_trip_and_cantools():
    ctr = np.array([0, 10, 65535])
    ang = np.array([-np.pi, 0.5, 3.1])
    ids, data = C.encode_angle(ctr, ang, np.array([0, 1, 70000]), np.array([72.3, -1.0, 0.0]), node=1)
    sids, sdata = C.encode_status(
        1, np.array([7]), state=2, sat_flags=0x1FF, excitation_v=2.5, temperature_c=-12
    )
    allids = np.concatenate([ids, sids])
    d = C.decode_batch(allids, np.concatenate([data, sdata]), np.full(4, 8))
    np.testing.assert_array_equal(d.a_counter, ctr)
    np.testing.assert_allclose(d.a_angle_rad, ang, atol=2 * np.pi / 65536 / 2 + 1e-12)
    np.testing.assert_array_equal(d.a_index_count, [0, 1, 70000 % 65536])
    np.testing.assert_allclose(d.a_omega, [72.3, -1.0, 0.0], atol=0.005)
    assert (
        d.st_state.tolist() == [2] and d.st_sat_flags.tolist() == [0x1FF] and d.st_heartbeat.tolist() == [7]
    )
    assert d.st_excitation_v.tolist() == [2.5] and d.st_temperature_c.tolist() == [-12.0]
    dec = C.db.decode_message(C.angle_msg.frame_id, bytes(data[1]))
    assert dec["ANGLE"] == pytest.approx(d.a_angle_rad[1]) and dec["OMEGA"] == pytest.approx(d.a_omega[1])
    dec = C.db.decode_message(C.status_msg.frame_id, bytes(sdata[0]), decode_choices=False)
    assert dec["SAT_FLAGS"] == 0x1FF and dec["EXCITATION"] == pytest.approx(2.5)


def test_fd_round_trip_and_cantools():
    rng = np.random.default_rng(2)
    counts = _counts(rng, 31)  # 10 frames, one sample left over
    ang = rng.uniform(-np.pi, np.pi, 31)
    ids, data = C.encode_fd(counts, 65534, 2, angle_rad=ang, index_count=np.arange(31))
    assert ids.shape == (10,) and data.shape == (10, 64)
    d = C.decode_batch(ids, data, np.full(10, 64))
    assert d.s_counts.shape == (90, 3)
    np.testing.assert_array_equal(d.s_counts.reshape(30, 9), counts[:30])
    np.testing.assert_array_equal(d.s_counter, np.repeat((65534 + np.arange(30)) % 65536, 3))
    np.testing.assert_array_equal(d.s_rosette, np.tile([0, 1, 2], 30))
    np.testing.assert_allclose(d.a_angle_rad, ang[::3][:10], atol=1e-4)
    dec = C.db.decode_message(C.fd_msg.frame_id, bytes(data[4]))
    assert dec["COUNTER"] == (65534 + 12) % 65536 and dec["S1_R2_LAT"] == counts[13, 5]


def test_unknown_and_malformed_flagged_not_raised():
    ids, data = C.encode_strain(np.zeros((2, 9), int), 0, 0)
    ids = np.concatenate([ids, [0x7FF, 0x105, 0x99, 0x100 + 16 * 16]])
    data = np.concatenate([data, np.zeros((4, 8), np.uint8)])
    dlc = np.array([8, 8, 8, 8, 7, 8, 8, 8, 8, 8])  # row 4 short
    d = C.decode_batch(ids, data, dlc)
    assert d.malformed.tolist() == [False] * 4 + [True] + [False] * 5
    assert d.unknown.tolist() == [False] * 6 + [True] * 4
    assert d.s_counts.shape == (5, 3)
    # FD frame in an 8-wide batch cannot be decoded: malformed, not a crash
    d = C.decode_batch(np.array([0x108]), np.zeros((1, 8), np.uint8), np.array([64]))
    assert d.malformed.tolist() == [True]


def test_pack_payloads():
    data, n = pack_payloads([b"\x01" * 8, b"\x02\x03", b""])
    assert data.shape == (3, 8) and n.tolist() == [8, 2, 0]
    assert data[1].tolist() == [2, 3, 0, 0, 0, 0, 0, 0]
    data, n = pack_payloads([bytes(range(8))] * 2)
    assert data[1].tolist() == list(range(8))


def test_list_api():
    frames = encode_strain_frames(np.arange(9)[None], 5, 0)
    assert [f[0] for f in frames] == [0x100, 0x101, 0x102]
    assert frames[1][1] == bytes([5, 0, 3, 0, 4, 0, 5, 0])


def test_bad_dbc_is_config_error(tmp_path):
    from itire.errors import ConfigError

    p = tmp_path / "x.dbc"
    p.write_text("this is not a dbc BO_ x")
    with pytest.raises(ConfigError):
        Contract(p)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 40),
    counter0=st.integers(0, 65535),
    node=st.integers(0, 15),
    seed=st.integers(0, 2**32 - 1),
    fd=st.booleans(),
)
def test_property_round_trip(n, counter0, node, seed, fd):
    rng = np.random.default_rng(seed)
    counts = _counts(rng, n)
    if fd:
        ids, data = C.encode_fd(counts, counter0, node)
        n = (n // 3) * 3
    else:
        ids, data = C.encode_strain(counts, counter0, node)
    d = C.decode_batch(ids, data, np.full(ids.shape[0], data.shape[1]))
    assert (d.s_node == node).all()
    np.testing.assert_array_equal(d.s_counts.reshape(-1, 9), counts[:n])
    expect = (counter0 + np.arange(n)) % 65536  # the 16-bit counter wraps
    np.testing.assert_array_equal(d.s_counter.reshape(-1, 3)[:, 0], expect)


def test_busload_numbers():
    assert busload.classical_frame_bits(8) == 111
    assert busload.classical_frame_bits(8, worst_case=True) == 135
    assert busload.classical_frame_bits(8, extended=True) == 131
    one = busload.classical_load(1, 1000.0)
    assert one.frames_per_s == 3110 and one.load_max < 0.5
    assert busload.classical_load(2, 1000.0).load_min > 0.5
    fd = busload.fd_load(4, 1000.0, data_bps=5e6)
    assert fd.load_max < 0.5
