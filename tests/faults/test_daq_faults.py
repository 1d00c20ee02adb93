"""The fault campaign, DAQ half: the sensor node misbehaves on a python-can ``virtual`` bus while
the whole logger (:class:`itire.service.LoggerService`: reader, estimation, alerts, SQLite) runs.

Each test publishes a simulated drive paced at real time (the host's arrival times then match
the node's sample clock, as on the car), injects one fault into the frame stream, lets the
logger stop once everything was sent, and checks the promise in the database: the session is
closed (exit 0), the fault is a DAQ event, every revolution the fault did not destroy is
estimated, and the stored revolution times lie on the drive's true times. The row it records
carries what it measured.

Faults: a node restart at counters 5, 1000, 2055, 30000, 65530 (after 3.1 s from counter 0); a
stray frame with a counter 2000 ahead; a frozen node (no frame for 3 s, then the counter
resumes where it stopped). Bus-off and interface down/up need a real SocketCAN interface: see
tests/vcan/ (user-mode Linux).
"""

from __future__ import annotations

import itertools
import sqlite3
import threading
import time
from dataclasses import dataclass

import can
import numpy as np
import pytest

from itire.config import config_from_dict
from itire.service import LoggerService, ServiceOptions
from itire.simulator.generate import simulate
from itire.simulator.node import FrameSet, node_frames, publish
from itire.simulator.scenario import scenario_from_dict

SCENARIO = {
    "name": "daq-fault",
    "sample_rate_hz": 1000.0,
    "strain_model": "bending",
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 20.0},
    "segments": [{"revolutions": 8, "fz_n": 600.0, "speed_kmh": 30.0, "slip_ratio": 0.02}],
}
TIME_TOL_S = 0.05  # stored revolution times vs the drive's (pacing and host latency, under load)
_chan = itertools.count()


@dataclass
class Drive:
    frames: FrameSet
    truth_t: np.ndarray  # (n,) true revolution start times, stream seconds
    fault_t: float  # stream time of the fault
    n_truth: int


def _part(seed: int, counter0: int, t0: float, revolutions: int = 8):
    sc = {**SCENARIO, "segments": [{**SCENARIO["segments"][0], "revolutions": revolutions}]}
    res = simulate(scenario_from_dict(sc, "daq-fault"), seed=seed)
    fr = node_frames(res, node=0, counter0=counter0)
    starts = np.array([r.t_start_s for r in res.truth]) + t0
    return FrameSet(fr.t + t0, fr.ids, fr.data, fr.dlc), starts, float(res.record.time_s[-1]) + t0


def _join(a: FrameSet, b: FrameSet) -> FrameSet:
    return FrameSet(np.concatenate([a.t, b.t]), np.concatenate([a.ids, b.ids]),
                    np.concatenate([a.data, b.data]), np.concatenate([a.dlc, b.dlc]))  # fmt: skip


def restart_drive(counter: int, pause_s: float = 0.05) -> Drive:
    a, sa, end = _part(1, 0, 0.0, revolutions=18)  # 3.1 s: the counter is past 3000
    b, sb, _ = _part(2, counter, end + pause_s)
    return Drive(_join(a, b), np.concatenate([sa, sb]), float(b.t[0]), len(sa) + len(sb))


def frozen_drive(freeze_s: float = 3.0) -> Drive:
    a, sa, end = _part(1, 0, 0.0)
    n1 = int(round(end * 1000.0)) + 1
    b, sb, _ = _part(2, n1, end + 1e-3 + freeze_s)  # the counter goes on where it stopped
    return Drive(_join(a, b), np.concatenate([sa, sb]), float(b.t[0]), len(sa) + len(sb))


def stray_drive(ahead: int = 2000) -> Drive:
    a, sa, _ = _part(1, 0, 0.0)
    i = len(a) // 2
    while a.ids[i] != 0x100:
        i += 1
    data = a.data.copy()
    c = int(data[i, 0]) | int(data[i, 1]) << 8
    stray = data[i].copy()
    stray[0:2] = np.frombuffer(((c + ahead) % 65536).to_bytes(2, "little"), np.uint8)
    fr = FrameSet(np.insert(a.t, i, a.t[i]), np.insert(a.ids, i, 0x100), np.insert(data, i, stray, axis=0),
                  np.insert(a.dlc, i, 8))  # fmt: skip
    return Drive(fr, sa, float(a.t[i]), len(sa))


def run_logger(tmp_path, drive: Drive, workers: int = 0):
    """Publish the drive paced at real time through a running logger; returns what was stored."""
    ch = f"daq-fault-{next(_chan)}"
    db = tmp_path / "faults.db"
    cfg = config_from_dict(
        {"bus": {"interface": "virtual", "channel": ch}, "wheels": [{"name": "w1", "node": 0}],
         "storage": {"database": str(db), "flush_interval_s": 0.05}, "estimator": {"workers": workers},
         "daq": {"silence_timeout_s": 1.0}},
        source="faults.yaml", base_dir=tmp_path,
    )  # fmt: skip
    kwargs = cfg.bus.bus_kwargs()
    svc = LoggerService(cfg, bus_factory=lambda: can.Bus(**kwargs), options=ServiceOptions(tick_s=0.02))
    svc.start()
    tx = can.Bus(**kwargs)
    done = threading.Event()
    box: dict = {}

    def send():
        box["t0"] = time.time()
        try:
            box["stats"] = publish(tx, drive.frames, paced=True, speed=1.0)
        except BaseException as exc:  # surfaced below
            box["exc"] = exc
        finally:
            done.set()

    threading.Thread(target=send, daemon=True).start()
    try:
        code = svc.run(until=done.is_set)
    finally:
        done.wait(60)
        tx.shutdown()
    assert "exc" not in box, box.get("exc")
    with sqlite3.connect(db) as c:
        status = c.execute("SELECT status FROM sessions").fetchone()[0]
        # the reference rosette's windows: they start on the drive's revolution boundaries
        revs = c.execute("SELECT revolution, t_start_s, t_end_s, fz_n FROM revolutions "
                         "WHERE channel = 'r1.circ' ORDER BY t_start_s").fetchall()  # fmt: skip
        events = c.execute("SELECT kind, count, time_s FROM daq_events ORDER BY time_s").fetchall()
    t0 = box["t0"] - float(drive.frames.t[0])  # stream time -> host time
    return code, status, revs, events, t0


def check_times(revs, drive: Drive, t0: float) -> float:
    """Largest distance, s, from a stored revolution start to the nearest true start."""
    starts = np.array([r[1] for r in revs]) - t0
    return float(np.abs(starts[:, None] - drive.truth_t[None, :]).min(axis=1).max())


def kinds(events):
    return [e[0] for e in events]


@pytest.mark.parametrize("counter", [5, 1000, 2055, 30000, 65530])
def test_node_restart(tmp_path, campaign, counter):
    drive = restart_drive(counter)
    workers = 1 if counter == 5 else 0  # once with the estimator in its own process (it died there)
    code, status, revs, events, t0 = run_logger(tmp_path, drive, workers)
    assert code == 0 and status == "closed"
    assert kinds(events).count("node_restart") == 1
    assert not {"duplicate", "late", "gap", "status_lost"} & set(kinds(events))
    assert np.isfinite([r[3] for r in revs]).all()
    lost = drive.n_truth - len(revs)
    assert lost <= 1  # at most the revolution the restart cut
    worst = check_times(revs, drive, t0)
    assert worst < TIME_TOL_S
    after = [r for r in revs if r[1] - t0 >= drive.fault_t]
    assert after
    recover = after[0][2] - t0 - drive.fault_t
    campaign.row(
        f"node restart at counter {counter}" + (" (estimator in a child process)" if workers else ""),
        f"node_restart event, pending samples flushed, references restarted; session closed, exit {code}",
        f"{lost} of {drive.n_truth} revolutions; stored times within {worst * 1e3:.1f} ms of the drive's",
        recover,
    )


def test_stray_frame_with_a_far_counter(tmp_path, campaign):
    drive = stray_drive(2000)
    code, status, revs, events, t0 = run_logger(tmp_path, drive)
    assert code == 0 and status == "closed"
    ks = kinds(events)
    assert ks.count("stray") == 1 and not {"gap", "late", "node_restart"} & set(ks)
    lost = drive.n_truth - len(revs)
    assert lost == 0
    worst = check_times(revs, drive, t0)
    assert worst < TIME_TOL_S
    campaign.row(
        "one stray frame, counter 2000 ahead",
        f"frame dropped, stray event; stream kept its reference; exit {code}",
        f"1 frame (the stray); {lost} of {drive.n_truth} revolutions",
        0.0,
    )


def test_frozen_node_resumes(tmp_path, campaign):
    drive = frozen_drive(3.0)
    code, status, revs, events, t0 = run_logger(tmp_path, drive)
    assert code == 0 and status == "closed"
    ks = kinds(events)
    assert "silent" in ks and "resumed" in ks and ks.count("node_stall") == 1
    assert "node_restart" not in ks
    lost = drive.n_truth - len(revs)
    assert lost <= 1
    worst = check_times(revs, drive, t0)
    assert worst < TIME_TOL_S
    after = [r for r in revs if r[1] - t0 >= drive.fault_t]
    assert after
    campaign.row(
        "frozen node: no frame for 3 s, counter resumes where it stopped",
        f"silent after 1 s, resumed, node_stall: time re-anchored, no revolution across it; exit {code}",
        f"{lost} of {drive.n_truth} revolutions; stored times within {worst * 1e3:.1f} ms of the drive's",
        after[0][2] - t0 - drive.fault_t,
    )
