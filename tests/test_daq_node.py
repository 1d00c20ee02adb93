"""The simulator as a sensor node: frames, pacing, ENOBUFS backoff, the CLI on a virtual bus; timing."""

from __future__ import annotations

import dataclasses
import errno
from pathlib import Path

import can
import numpy as np
import pytest

from itire.cli import main
from itire.cli._bus import parse_bus_spec
from itire.config import load_config
from itire.daq.assembler import WheelAssembler, WheelSpec
from itire.daq.bridge import BridgeParams
from itire.daq.codec import default_contract
from itire.daq.conversion import Conversion
from itire.daq.reader import Reader
from itire.simulator.generate import simulate
from itire.simulator.node import FrameSet, node_frames, publish
from itire.simulator.scenario import load_scenario

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"
C = default_contract()


@pytest.fixture(scope="module")
def result():
    sc = load_scenario("paper-test-1")
    sc = dataclasses.replace(sc, segments=(dataclasses.replace(sc.segments[0], revolutions=2),))
    return simulate(sc, seed=0)


def test_node_frame_schedule(result):
    fr = node_frames(result)
    n = result.record.time_s.shape[0]
    ids = fr.ids
    assert (ids == 0x100).sum() == n and (ids == 0x102).sum() == n
    assert (ids == 0x103).sum() == len(range(0, n, 10))
    assert (ids == 0x104).sum() == n // 100
    assert np.all(np.diff(fr.t) >= 0)
    # per instant: r1, r2, r3 then (every 10th) the angle frame, all stamped with the sample time
    assert ids[:4].tolist() == [0x100, 0x101, 0x102, 0x103] and fr.t[:4].tolist() == [0.0] * 4
    fd = node_frames(result, node=3, fd=True)
    assert set(np.unique(fd.ids).tolist()) == {0x138, 0x134} and (fd.dlc[fd.ids == 0x138] == 64).all()


class ChokingBus(can.BusABC):
    """A bus whose send raises ENOBUFS ``choke`` times, then records frames."""

    def __init__(self, choke: int, error=None):
        super().__init__(channel="choke")
        self.choke = choke
        self.sent: list[can.Message] = []
        text = "Failed to transmit: [Errno 105] No buffer space available"
        self.error = error or can.CanOperationError(text, error_code=errno.ENOBUFS)

    def send(self, msg, timeout=None):
        if self.choke > 0:
            self.choke -= 1
            raise self.error
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        return None, False


def _frames(n=30):
    ids, data = C.encode_strain(np.zeros((n // 3, 9), int), 0, 0)
    return FrameSet(np.repeat(np.arange(n // 3) * 1e-3, 3), ids, data, np.full(ids.shape[0], 8))


def test_publish_retries_on_enobufs():
    bus = ChokingBus(choke=4)
    stats = publish(bus, _frames(), paced=False, retry_initial_s=1e-5, retry_max_s=1e-4)
    assert stats.retries == 4 and len(bus.sent) == 30 and stats.dropped == 0
    assert [m.arbitration_id for m in bus.sent[:3]] == [0x100, 0x101, 0x102]


def test_publish_gives_up_after_max_retry_and_drops_when_link_down():
    with pytest.raises(can.CanOperationError):
        publish(ChokingBus(choke=10**6), _frames(), paced=False, retry_initial_s=1e-4, retry_max_s=1e-3,
                max_retry_s=0.01)  # fmt: skip
    down = ChokingBus(choke=5, error=can.CanOperationError("Network is down", error_code=errno.ENETDOWN))
    stats = publish(down, _frames(), paced=False)
    assert stats.dropped == 5 and len(down.sent) == 25


def test_publish_paced_follows_the_sample_clock():
    bus = ChokingBus(choke=0)
    stats = publish(bus, _frames(150), paced=True, speed=1.0)
    assert len(bus.sent) == 150
    # 50 instants 1 ms apart: pacing makes the run last at least the record's span (49 ms)
    assert stats.seconds >= 0.049


def test_parse_bus_spec():
    assert parse_bus_spec("socketcan:vcan0") == {"interface": "socketcan", "channel": "vcan0"}
    with pytest.raises(ValueError):
        parse_bus_spec("vcan0")


def test_cli_simulate_on_virtual_bus_to_reader(tmp_path):
    """``itire simulate --bus virtual:CH --as-fast-as-possible`` -> Reader on the same channel."""
    cfg = load_config(EXAMPLE)
    ch = "test-node-cli"
    rx = can.Bus(interface="virtual", channel=ch)
    blocks = []
    reader = Reader(rx, cfg, on_block=blocks.append, recv_timeout=0.01).start()
    scen = tmp_path / "s.yaml"
    scen.write_text(
        "name: t\nsegments:\n  - {revolutions: 2, fz_n: 500.0, speed_kmh: 10.0, slip_ratio: 0.02}\n"
    )
    assert main(["simulate", "--scenario", str(scen), "--bus", f"virtual:{ch}", "--as-fast-as-possible"]) == 0
    reader.stop()
    reader.check()
    rx.shutdown()
    c = reader.counters()
    result = simulate(load_scenario(scen), seed=0)
    n = result.record.time_s.shape[0]
    assert c["w1.samples"] == n and c.get("w1.gaps", 0) == 0 and c["w1.status_frames"] == n // 100
    s = np.concatenate([b.strain_ue for b in blocks])
    assert np.abs(s - result.record.strain_ue).max() < 0.2  # 16-bit quantisation only


def test_cli_bus_errors_are_input_errors(tmp_path, capsys):
    scen = tmp_path / "s.yaml"
    scen.write_text(
        "name: t\nsegments:\n  - {revolutions: 1, fz_n: 500.0, speed_kmh: 10.0, slip_ratio: 0.02}\n"
    )
    assert main(["simulate", "--scenario", str(scen), "--bus", "vcan0"]) == 2
    assert "INTERFACE:CHANNEL" in capsys.readouterr().err
    assert main(["simulate", "--scenario", str(scen), "--bus", "nosuchinterface:x"]) == 2
    assert "cannot open the bus" in capsys.readouterr().err


def test_time_anchor_robust_to_host_jitter():
    """Host timestamps late by 0..3 ms (exponential, 1 ms mean) and bursty: sample times stay on
    the node's clock within 0.5 ms, strictly increasing, one period apart within a block."""
    spec = WheelSpec("w1", 0, 1000.0, ("r1.circ",), (0,), Conversion.uniform(BridgeParams(), 1))
    asm = WheelAssembler(spec, reorder_window=8)
    rng = np.random.default_rng(7)
    n = 20000
    u = np.arange(n)
    true_t = 50.0 + u * 1e-3
    host = true_t + np.minimum(rng.exponential(1e-3, n), 3e-3)
    host = np.maximum.accumulate(host)  # delivered in order
    blocks = []
    for i in range(0, n, 500):
        sl = slice(i, i + 500)
        blocks += asm.feed(np.zeros(500, np.int64), (u[sl] % 65536).astype(np.uint16),
                           np.zeros((500, 3), np.int16), host[sl])  # fmt: skip
    blocks += asm.flush()
    t = np.concatenate([b.time_s for b in blocks])
    assert t.shape == (n,)
    assert np.all(np.diff(t) > 0)
    assert np.abs(t - true_t).max() < 5e-4
    for b in blocks:
        np.testing.assert_allclose(np.diff(b.time_s), 1e-3, rtol=1e-9, atol=1e-12)


def test_time_anchor_tracks_clock_drift():
    """The node's clock runs 100 ppm fast against the host for 120 s, batches of 50 samples (the
    live reader's 50 ms): the slow anchor tracking keeps sample times within 0.3 ms of the host's
    view of the true sampling instants (plus jitter), still strictly increasing."""
    spec = WheelSpec("w1", 0, 1000.0, ("r1.circ",), (0,), Conversion.uniform(BridgeParams(), 1))
    asm = WheelAssembler(spec, reorder_window=8)
    rng = np.random.default_rng(3)
    n = 120_000
    u = np.arange(n)
    true_host = 10.0 + u * 1e-3 * (1 - 100e-6)  # the node's 1 ms is 0.9999 ms of host time
    host = true_host + np.minimum(rng.exponential(5e-4, n), 2e-3)
    blocks = []
    for i in range(0, n, 50):
        sl = slice(i, i + 50)
        blocks += asm.feed(np.zeros(50, np.int64), (u[sl] % 65536).astype(np.uint16),
                           np.zeros((50, 3), np.int16), host[sl])  # fmt: skip
    blocks += asm.flush()
    t = np.concatenate([b.time_s for b in blocks])
    assert t.shape == (n,) and np.all(np.diff(t) > 0)
    assert np.abs(t - true_host)[5000:].max() < 3e-4  # after the first 5 s of settling
