"""Estimates back onto the bus (``publish.estimates``): the ITIRE_ESTIMATE codec against cantools'
own decoder, the settings, and the logger sending one frame per revolution on a virtual bus."""

from __future__ import annotations

import math
import sqlite3
import threading
import time
from pathlib import Path

import can
import pytest

from itire.config import config_from_dict
from itire.daq.codec import DBC_PATH, Contract, default_contract
from itire.daq.publish import EstimateCodec, EstimatePublisher, parse_publish_settings
from itire.errors import ConfigError
from itire.records import FLAG_OUTLIER, FLAG_SMOOTHED, Estimate
from itire.service import LoggerService, ServiceOptions

WAIT = 30.0


def _est(rev=7, fz=612.3, fx=-41.7, v=5.43, flags=FLAG_SMOOTHED, wheel="w1", sd=7.4) -> Estimate:
    return Estimate(rev, "smoothed", 1.0, 1.4, fz, fx, v, "frtm-fit", flags=flags, wheel=wheel, fz_sd_n=sd)


def test_codec_matches_cantools_decoding_of_the_dbc():
    contract = default_contract()
    codec = EstimateCodec(contract)
    can_id, data = codec.encode(_est(rev=300, flags=FLAG_SMOOTHED | FLAG_OUTLIER), node=2)
    assert can_id == 0x300 + 2 * contract.node_stride and len(data) == 8
    msg = contract.db.get_message_by_name("ITIRE_ESTIMATE")
    bits = sorted((s.start, s.start + s.length) for s in msg.signals)  # Intel: start is the LSB
    assert msg.length == 8 and bits[-1][1] <= 64
    assert all(a[1] <= b[0] for a, b in zip(bits, bits[1:], strict=False))  # no overlap
    # cantools decodes the template (node 0) ID of the message
    got = contract.db.decode_message(0x300, data)
    assert got["REVOLUTION"] == 300 % 256 and got["FLAGS"] == FLAG_SMOOTHED | FLAG_OUTLIER
    assert got["FZ"] == pytest.approx(612.3, abs=0.25)
    assert got["FX"] == pytest.approx(-41.7, abs=0.25)
    assert got["SPEED"] == pytest.approx(5.43, abs=0.025)
    assert got["FZ_SD"] == 7.0
    back = codec.decode(data)
    assert back["fz_n"] == got["FZ"] and back["fx_n"] == got["FX"] and back["revolution"] == 44
    assert back["fz_sd_n"] == 7.0
    # the quality field saturates (a poor estimate stays visible); an unknown sd is not available
    big = contract.db.decode_message(0x300, codec.encode(_est(sd=500.0), 0)[1])
    assert big["FZ_SD"] == 62.0 and str(big["FZ"]) != "NOT_AVAILABLE"
    none = contract.db.decode_message(0x300, codec.encode(_est(sd=math.nan), 0)[1])
    assert str(none["FZ_SD"]) == "NOT_AVAILABLE"


@pytest.mark.parametrize(
    ("fz", "fx", "v", "missing"),
    [
        (math.nan, 10.0, 5.0, "FZ"),
        (20000.0, 10.0, 5.0, "FZ"),  # beyond the signal's range: not clipped, not available
        (-3.0, 10.0, 5.0, "FZ"),  # negative normal load cannot be sent
        (600.0, math.inf, 5.0, "FX"),
        (600.0, -9000.0, 5.0, "FX"),
        (600.0, 10.0, math.nan, "SPEED"),
    ],
)
def test_values_that_cannot_be_sent_are_not_available(fz, fx, v, missing):
    contract = default_contract()
    _, data = EstimateCodec(contract).encode(_est(fz=fz, fx=fx, v=v), node=0)
    got = contract.db.decode_message(0x300, data)
    assert str(got[missing]) == "NOT_AVAILABLE"
    others = {"FZ", "FX", "SPEED"} - {missing}
    assert all(isinstance(got[k], float) for k in others)


def test_settings_are_validated():
    assert parse_publish_settings(None).estimates is False
    assert parse_publish_settings({"estimates": True, "use": "fused"}).use == "fused"
    with pytest.raises(ConfigError, match=r"c\.yaml: publish\.estimates: Input should be a valid boolean"):
        parse_publish_settings({"estimates": "yes"}, "c.yaml")
    with pytest.raises(ConfigError, match=r"publish\.use: Input should be 'smoothed' or 'fused'"):
        parse_publish_settings({"use": "raw"})
    with pytest.raises(ConfigError, match=r"publish\.rate: unknown key"):
        parse_publish_settings({"rate": 10})


def test_a_dbc_without_the_message_is_a_config_error(tmp_path):
    text = Path(DBC_PATH).read_text()
    start = text.index("BO_ 768 ITIRE_ESTIMATE")
    end = text.index("\n\n", start)
    dbc = tmp_path / "node-only.dbc"
    rest = [ln for ln in (text[:start] + text[end + 2 :]).splitlines() if " 768 " not in ln]  # CM_, VAL_, BA_
    dbc.write_text("\n".join(rest) + "\n")
    with pytest.raises(ConfigError, match=r"node-only\.dbc: publish\.estimates needs a ITIRE_ESTIMATE"):
        EstimateCodec(Contract(dbc))


def test_publisher_counts_a_missing_bus_and_send_errors_without_raising():
    codec = EstimateCodec(default_contract())

    class Failing(can.BusABC):
        def __init__(self):
            super().__init__(channel="failing")

        def send(self, msg, timeout=None):
            raise can.CanOperationError("transmit buffer full")

        def _recv_internal(self, timeout):
            return None, False

    bus: list = [None]
    pub = EstimatePublisher(codec, {"w1": 0}, lambda: bus[0])
    assert pub.publish(_est()) is False
    bus[0] = Failing()
    assert pub.publish(_est()) is False
    assert pub.publish(_est(wheel="w9")) is False  # not a wheel of this logger: nothing sent
    c = pub.counters()
    assert (c["sent"], c["dropped"]) == (0, 2) and "transmit buffer full" in c["last_error"]


SCENARIO = {
    "name": "publish",
    "sample_rate_hz": 1000.0,
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
    "segments": [{"revolutions": 10, "fz_n": 650.0, "speed_kmh": 20.0, "slip_ratio": 0.02}],
}


def test_logger_sends_each_revolutions_estimate_as_a_frame(tmp_path):
    from itire.service.sim import NodePlan, SimulatedNodes
    from itire.simulator.scenario import scenario_from_dict

    channel = "itire-test-publish"
    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": channel},
            "wheels": [{"name": "w1", "node": 1}],
            "storage": {"database": str(tmp_path / "p.db")},
            "estimator": {"workers": 0},
            "publish": {"estimates": True},
        },
        source="publish.yaml",
        base_dir=tmp_path,
    )
    kwargs = cfg.bus.bus_kwargs()
    dash = can.Bus(**kwargs)  # the dash logger on the same bus
    frames: list[can.Message] = []
    lateral: list[can.Message] = []
    stop = threading.Event()

    def listen():
        while not stop.is_set():
            m = dash.recv(0.05)
            if m is not None and m.arbitration_id == 0x300 + 16:
                frames.append(m)
            elif m is not None and m.arbitration_id == 0x301 + 16:  # ITIRE_LATERAL after it
                lateral.append(m)

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    sim = SimulatedNodes(
        can.Bus(**kwargs), [NodePlan("w1", scenario_from_dict(SCENARIO, "pub"), 1)], speed=4.0
    )
    opts = ServiceOptions(status_path=tmp_path / "status.json", tick_s=0.02)
    svc = LoggerService(cfg, bus_factory=lambda: can.Bus(**kwargs), options=opts)
    svc.start()
    sim.start()
    deadline = time.monotonic() + WAIT
    try:
        code = svc.run(until=lambda: (sim.check() or sim.done.is_set()) or time.monotonic() > deadline)
        counters = svc.status()["counters"]
    finally:
        sim.stop()
        sim.bus.shutdown()
        stop.set()
        listener.join(5)
        dash.shutdown()
    assert code == 0
    con = sqlite3.connect(tmp_path / "p.db")
    rows = con.execute(
        "SELECT revolution, fz_n, fx_n, speed_mps, flags, fy_n FROM revolutions WHERE channel = 'smoothed' "
        "AND session_id = ? ORDER BY revolution",
        (svc.session_id,),
    ).fetchall()
    con.close()
    assert len(rows) >= 6
    codec = EstimateCodec(cfg.contract())
    sent = [codec.decode(m.data) for m in frames]
    assert counters["published"] == len(sent) == len(rows) and counters["publish_dropped"] == 0
    lat = [codec.decode_lateral(m.data) for m in lateral]
    assert counters["published_lateral"] == len(lat) == len(rows)
    for (*_, fy), f, la in zip(rows, sent, lat, strict=True):
        assert la["revolution"] == f["revolution"]
        assert la["fy_n"] == pytest.approx(fy, abs=0.25) if fy is not None else math.isnan(la["fy_n"])
    for (rev, fz, fx, v, flags, _fy), f in zip(rows, sent, strict=True):
        assert f["revolution"] == rev % 256 and f["flags"] == flags & 0xFF and flags & FLAG_SMOOTHED
        assert f["fz_n"] == pytest.approx(fz, abs=0.25) and f["fx_n"] == pytest.approx(fx, abs=0.25)
        assert f["speed_mps"] == pytest.approx(v, abs=0.025)
