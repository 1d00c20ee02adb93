"""One transaction a wheel revolution: its three sensor rows (r3's with fusion's verdict in its
flags), fused and smoothed are committed together, with no UPDATE; and r3's row, which waits a
third of a turn for its group, is stored whatever becomes of the group (a gap, the stop, a dead
forwarding thread), in the thread backend (``estimator.workers: 0``) and the child process alike."""

from __future__ import annotations

import sqlite3
import threading
import time
from collections import defaultdict

import can
import numpy as np
import pytest
from sqlalchemy import event

from itire.config import config_from_dict
from itire.records import SampleBlock
from itire.service import LoggerService, ServiceOptions
from itire.service.estimation import (
    EstimationStage,
    InlineBackend,
    ProcessBackend,
    _dispatch,
    parse_estimator_settings,
)
from itire.simulator.generate import simulate
from itire.simulator.scenario import scenario_from_dict

WAIT_S = 60.0  # generous deadlines for events (never a sleep)
SENSORS = ("r1.circ", "r2.circ", "r3.circ")
SCENARIO = {
    "name": "tx",
    "sample_rate_hz": 1000.0,
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
    "segments": [{"revolutions": 10, "fz_n": 600.0, "speed_kmh": 20.0, "slip_ratio": 0.02}],
}


def _service(tmp_path, workers: int, channel: str, fault: str | None = None):
    from itire.service.sim import NodePlan, SimulatedNodes

    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": channel},
            "wheels": [{"name": "w1", "node": 0}],
            # no timer: only the service's wake-up after a command's outputs commits rows
            "storage": {"database": str(tmp_path / "t.db"), "flush_interval_s": 60.0},
            "estimator": {"workers": workers},
        },
        source="tx.yaml",
        base_dir=tmp_path,
    )
    kwargs = cfg.bus.bus_kwargs()
    sim = SimulatedNodes(
        can.Bus(**kwargs), [NodePlan("w1", scenario_from_dict(SCENARIO, "tx"), 0)], speed=4.0
    )
    opts = ServiceOptions(status_path=tmp_path / "status.json", tick_s=0.02, fault=fault)
    svc = LoggerService(cfg, bus_factory=lambda: can.Bus(**kwargs), options=opts)
    return svc, sim


def _run(svc, sim, until_extra=lambda: True) -> int:
    deadline = time.monotonic() + WAIT_S

    def until() -> bool:
        sim.check()
        return (sim.done.is_set() and until_extra()) or time.monotonic() > deadline

    sim.start()
    try:
        return svc.run(until=until)
    finally:
        sim.stop()
        sim.bus.shutdown()


def _rows(db) -> list[tuple[int, str, int, int]]:
    with sqlite3.connect(db) as con:
        return con.execute(
            "SELECT revolution, channel, batch, flags FROM revolutions ORDER BY batch, id"
        ).fetchall()


@pytest.mark.parametrize("workers", [0, 1])
def test_each_wheel_revolution_is_one_transaction_of_its_five_rows_without_update(tmp_path, workers):
    svc, sim = _service(tmp_path, workers, f"itire-test-tx-{workers}")
    svc.start()
    statements: list[str] = []
    event.listen(svc.engine, "before_cursor_execute", lambda c, cur, stmt, *a: statements.append(stmt))
    code = _run(svc, sim)
    assert code == 0
    rows = _rows(tmp_path / "t.db")
    by_rev: dict[int, dict[str, int]] = defaultdict(dict)
    for rev, ch, batch, _ in rows:
        assert ch not in by_rev[rev], (rev, ch)
        by_rev[rev][ch] = batch
    full = [k for k, chans in by_rev.items() if set(chans) == {*SENSORS, "fused", "smoothed"}]
    assert len(full) >= 8, by_rev
    for k in full:  # r3's row in its group's transaction, not one a third of a turn earlier
        assert len(set(by_rev[k].values())) == 1, (k, by_rev[k])
    # never more transactions holding rows than wheel revolutions (two a revolution before: r3's
    # row, then the group). Fewer is allowed: a writer that falls behind (a slow commit on a busy
    # disk) takes every group queued meanwhile into its next transaction, by design
    batches = {batch for _, _, batch, _ in rows}
    assert len(batches) <= len(by_rev), (len(batches), len(by_rev))
    assert not [s for s in statements if s.lstrip().upper().startswith("UPDATE REVOLUTIONS")]
    # every sensor revolution the stage estimated was stored (r3's last too, pending at the stop)
    assert svc.backend.revolutions == sum(1 for _, ch, _, _ in rows if ch in SENSORS)


@pytest.mark.parametrize("workers", [0, 1])
def test_a_dead_forwarding_thread_still_stores_the_groups_pending_in_the_stage(tmp_path, workers):
    svc, sim = _service(tmp_path, workers, f"itire-test-tx-crash-{workers}", fault="worker-crash@1.0")
    svc.start()
    code = _run(svc, sim, until_extra=lambda: False)  # ends when the main loop notices the failure
    assert code == 1 and svc._worker_exc is not None
    rows = _rows(tmp_path / "t.db")
    assert any(ch == "fused" for _, ch, _, _ in rows)
    assert svc.backend.revolutions == sum(1 for _, ch, _, _ in rows if ch in SENSORS) > 0


# --------------------------------------------------------------------------- the stage's groups
def _stage_config():
    return config_from_dict(
        {"bus": {"interface": "virtual", "channel": "x"}, "wheels": [{"name": "w1", "node": 0}]},
        source="tx.yaml",
    )


def _blocks(gap_at: float | None = None, stop_at: float | None = None) -> list[SampleBlock]:
    """25 ms blocks; the block holding ``gap_at`` comes after a gap (the samples before it lost),
    and the drive ends with the block holding ``stop_at``."""
    rec = simulate(scenario_from_dict(SCENARIO, "tx"), seed=5).record
    n, out, gap_done = len(rec.time_s), [], False
    for a in range(0, n, 25):
        b = min(n, a + 25)
        gap = gap_at is not None and not gap_done and rec.time_s[b - 1] >= gap_at
        gap_done |= gap
        out.append(SampleBlock("w1", tuple(rec.channels), a, rec.time_s[a:b], rec.strain_ue[a:b],
                               np.zeros((b - a, len(rec.channels)), bool), rec.angle_rad[a:b],
                               gap_before=gap))  # fmt: skip
        if stop_at is not None and rec.time_s[b - 1] >= stop_at:
            break
    return out


def _r3_ahead() -> tuple[int, float, float]:
    """A steady revolution ``k``: r3's window end and the pair's (s), from a clean run."""
    stage = EstimationStage(_stage_config())
    groups = [r for blk in _blocks() for kind, r in _dispatch(stage, "block", blk) if kind == "result"]
    g = next(g for g in groups if g.revolution == 4)
    ends = {s.channel: s.t_end_s for s in g.sensors}
    assert ends["r3.circ"] < min(ends["r1.circ"], ends["r2.circ"]) - 0.05
    return g.revolution, ends["r3.circ"], min(ends["r1.circ"], ends["r2.circ"])


def test_a_group_cut_by_a_gap_goes_out_with_r3():
    k, r3_end, pair_end = _r3_ahead()
    stage = EstimationStage(_stage_config())
    groups = [r for blk in _blocks(gap_at=(r3_end + pair_end) / 2)  # r3 fitted, the pair's window cut
              for kind, r in _dispatch(stage, "block", blk) if kind == "result"]  # fmt: skip
    cut = [g for g in groups if g.revolution == k]
    assert len(cut) == 1
    assert [s.channel for s in cut[0].sensors] == ["r3.circ"] and np.isfinite(cut[0].sensors[0].fz_n)
    assert cut[0].rows()[0] is cut[0].sensors[0]
    # every sensor window the stage fitted went out in some group, exactly once
    sent = [(s.channel, s.revolution) for g in groups for s in g.sensors]
    assert len(sent) == len(set(sent)) == stage.revolutions


@pytest.mark.parametrize("workers", [0, 1])
def test_the_stop_flush_hands_on_a_group_with_only_r3_in(workers):
    """SIGTERM's path: the service sends ``flush``; the group pending with r3's estimate goes out."""
    k, r3_end, pair_end = _r3_ahead()
    cfg = _stage_config()
    got, done = [], threading.Event()

    def handle(kind, obj):
        if kind == "result":
            got.append(obj)
        elif kind == "done":
            done.set()

    backend = (ProcessBackend if workers else InlineBackend)(cfg, parse_estimator_settings({}), handle)
    backend.start()
    try:
        backend.send_many([("block", blk) for blk in _blocks(stop_at=(r3_end + pair_end) / 2)])
        backend.send_many([("flush", None)])
        assert done.wait(WAIT_S)
        assert backend.join(WAIT_S)
    finally:
        backend.close()
    last = [g for g in got if g.revolution == k]
    assert len(last) == 1 and "r3.circ" in [s.channel for s in last[0].sensors]
    assert backend.revolutions == sum(len(g.sensors) for g in got)
