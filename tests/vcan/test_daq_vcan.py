"""The simulator as a sensor node on real SocketCAN (vcan0, inside user-mode Linux) and the DAQ reading it.

Two processes: ``itire simulate --bus socketcan:vcan0`` publishes, paced to the sample clock;
this pytest process runs :class:`itire.daq.reader.Reader` on its own socketcan bus. UML is one slow
CPU (~1-1.4k frames/s lockstep), so the node runs one rosette (r1: 3 channels) at 500 Hz:
500 strain + 50 angle + 5 status = 555 frames/s.
"""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from itire.config import config_from_dict
from itire.daq.bridge import strain_from_counts
from itire.daq.reader import Reader

REPO = Path(__file__).resolve().parents[2]
RATE_HZ = 500.0


def scenario_file(tmp_path: Path, revolutions: int) -> Path:
    # 10 km/h: one revolution of the 0.23 m ring takes 0.520 s
    sc = {
        "name": "vcan-node",
        "sample_rate_hz": RATE_HZ,
        "layout": [{"name": "r1", "mount_angle_deg": 0.0}],
        "segments": [{"revolutions": revolutions, "fz_n": 500.0, "speed_kmh": 10.0, "slip_ratio": 0.02}],
    }
    p = tmp_path / "vcan-node.yaml"
    p.write_text(yaml.safe_dump(sc))
    return p


def reader_config(channel: str, **daq):
    d = yaml.safe_load((REPO / "examples" / "itire.yaml").read_text())
    d["bus"] = {"interface": "socketcan", "channel": channel}
    w = d["wheels"][0]
    w["sample_rate_hz"] = RATE_HZ
    w["rosettes"] = [{"name": "r1", "mount_angle_deg": 0.0}]
    w["channels"] = {}
    d["daq"].update(daq)
    return config_from_dict(d, source="vcan", base_dir=REPO / "examples")


def expected_strain(scenario: Path):
    """What the node sends, as the DAQ must decode it: counts of the simulation through the exact inverse."""
    from itire.simulator.generate import simulate
    from itire.simulator.node import node_counts
    from itire.simulator.scenario import load_scenario

    res = simulate(load_scenario(scenario), seed=0)
    counts9, _ = node_counts(res)
    bridge = res.scenario.measurement.bridge
    return strain_from_counts(counts9[:, :3], bridge), res


def start_node(scenario: Path, channel: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "itire",
        "simulate",
        "--scenario",
        str(scenario),
        "--bus",
        f"socketcan:{channel}",
    ]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


class Collector:
    def __init__(self):
        self.blocks = []
        self.events = []
        self.samples = 0
        self.lock = threading.Lock()
        self.conds: list[tuple[callable, threading.Event]] = []

    def when(self, predicate) -> threading.Event:
        ev = threading.Event()
        with self.lock:
            self.conds.append((predicate, ev))
        return ev

    def _check(self):
        for pred, ev in self.conds:
            if not ev.is_set() and pred(self):
                ev.set()

    def on_block(self, b):
        with self.lock:
            self.blocks.append(b)
            self.samples += b.time_s.shape[0]
            self._check()

    def on_event(self, e):
        with self.lock:
            self.events.append(e)
            self._check()

    def kinds(self):
        return [e.kind for e in self.events]

    def by_counter(self) -> dict[int, np.ndarray]:
        out = {}
        for b in self.blocks:
            for i in range(b.time_s.shape[0]):
                out[b.counter0 + i] = b.strain_ue[i]
        return out


def run_node(proc: subprocess.Popen, timeout: float) -> None:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, f"itire simulate failed ({proc.returncode}): {err}"


def test_node_to_reader_20s_zero_loss(vcan_channel, tmp_path):
    scenario = scenario_file(tmp_path, revolutions=40)  # 20.8 s
    expect, res = expected_strain(scenario)
    n = expect.shape[0]
    assert n / RATE_HZ >= 20.0
    cfg = reader_config(vcan_channel)
    col = Collector()
    reader = Reader(None, cfg, bus_factory=lambda: can.Bus(**cfg.bus.bus_kwargs()), on_block=col.on_block,
                    on_event=col.on_event, recv_timeout=0.05).start()  # fmt: skip
    try:
        run_node(start_node(scenario, vcan_channel), timeout=240)
    finally:
        reader.stop()
    reader.check()
    c = reader.counters()
    print(f"\n20 s run: counters {c}")
    assert c["queue_dropped"] == 0
    for k in ("w1.gaps", "w1.missing_samples", "w1.duplicates", "w1.out_of_order", "w1.late", "malformed",
              "unknown_ids", "bus_errors"):  # fmt: skip
        assert c.get(k, 0) == 0, f"{k}: {c} {[e for e in col.events if e.kind != 'silent'][:5]}"
    assert c["w1.samples"] == n, c
    assert c["w1.frames"] == n  # one rosette: one strain frame per sample, none lost
    assert c["w1.status_frames"] == n // int(RATE_HZ / 10)
    got = np.concatenate([b.strain_ue for b in col.blocks])
    np.testing.assert_array_equal(got, expect)
    t = np.concatenate([b.time_s for b in col.blocks])
    assert np.all(np.diff(t) > 0)
    # sample times come from the counter: the mean step is the node's period
    assert (t[-1] - t[0]) / (n - 1) == pytest.approx(1.0 / RATE_HZ, rel=1e-3)
    ang = np.concatenate([b.angle_rad for b in col.blocks])
    err = np.angle(np.exp(1j * (ang - res.record.angle_rad)))
    assert np.abs(err).max() < 1e-3


def test_interface_down_up_reconnect_and_gap(vcan_channel, tmp_path):
    scenario = scenario_file(tmp_path, revolutions=20)  # 10.4 s
    expect, _ = expected_strain(scenario)
    cfg = reader_config(vcan_channel, reconnect_initial_s=0.05, reconnect_max_s=0.5)
    col = Collector()
    started = col.when(lambda c: c.samples >= 1500)  # 3 s of data in
    noticed = col.when(lambda c: "bus_error" in c.kinds())
    reader = Reader(None, cfg, bus_factory=lambda: can.Bus(**cfg.bus.bus_kwargs()), on_block=col.on_block,
                    on_event=col.on_event, recv_timeout=0.05).start()  # fmt: skip
    proc = start_node(scenario, vcan_channel)
    try:
        assert started.wait(120), f"no data from the node: {proc.poll()}"
        subprocess.run(["ip", "link", "set", vcan_channel, "down"], check=True)
        try:
            assert noticed.wait(30), f"the reader did not notice the interface going down: {col.kinds()}"
        finally:
            subprocess.run(["ip", "link", "set", vcan_channel, "up"], check=True)
        resumed = col.when(lambda c: any(e.kind == "gap" for e in c.events))
        assert resumed.wait(60), f"no data after the interface came back: {col.kinds()}"
        assert reader.running
        run_node(proc, timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
        reader.stop()
    reader.check()
    c = reader.counters()
    kinds = col.kinds()
    print(f"\ndown/up: counters {c}\nevents {[(e.kind, e.count, e.detail) for e in col.events]}")
    assert c["bus_errors"] >= 1 and "reconnect" in kinds and c["reconnects"] >= 1, (c, kinds)
    gaps = [e for e in col.events if e.kind == "gap"]
    assert gaps and c["w1.missing_samples"] > 0
    assert sum(g.count for g in gaps) == c["w1.missing_samples"]
    assert any(b.gap_before for b in col.blocks)
    # every sample that did arrive is exact, and the missing ones are absent (not filled)
    got = col.by_counter()
    assert len(got) + c["w1.missing_samples"] <= expect.shape[0]
    for counter, row in got.items():
        np.testing.assert_array_equal(row, expect[counter])
    assert len(got) > expect.shape[0] // 2


@pytest.fixture(autouse=True)
def _interface_up(vcan_channel):
    yield
    subprocess.run(["ip", "link", "set", vcan_channel, "up"], check=False)
