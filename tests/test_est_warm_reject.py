"""A failed fit is no warm start: after an abrupt step the next revolutions are fitted right.

The drive is ``bench_scaling.py``'s 90-130 km/h drive for its fourth wheel (segments of 20
revolutions, each a new speed, load and slip, joined by instantaneous steps), sent through the
node's CAN frames and decoded as the DAQ does: the angle the DAQ extrapolates from the node's
100 Hz angle frames is wrong for up to 10 ms after a speed step, so the one revolution of a
rosette whose window holds the step fails the misfit test (``poor_fit``, rightly). Warm-started
from it, r3's next six revolutions stayed in its wrong basin (Fz -483 to 287 N at 527 N
applied, each ``poor_fit``); now the revolutions after it start from the last accepted one.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from itire.config import config_from_dict
from itire.daq.replay import read_capture
from itire.estimator.pipeline import estimate_record
from itire.records import FLAG_POOR_FIT, SampleBlock
from itire.service.estimation import EstimationStage
from itire.simulator.generate import simulate, truth_for_time
from itire.simulator.node import node_frames, write_log
from itire.simulator.scenario import scenario_from_dict

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from bench_e2e import drive  # noqa: E402


@pytest.fixture(scope="module")
def stepped(tmp_path_factory):
    """(the decoded record of the stepped drive, its truth, the configuration)."""
    sc = scenario_from_dict(drive(14 / 60, 3, 1000.0, (90.0, 130.0)), "bench w4 90-130 km/h")
    res = simulate(sc, seed=3)
    path = tmp_path_factory.mktemp("stepped") / "w4.blf"
    write_log(node_frames(res, node=0), path)
    bus = {"interface": "virtual", "channel": "t"}
    cfg = config_from_dict({"bus": bus, "wheels": [{"name": "w1", "node": 0}]}, source="test")
    (rec,) = read_capture(path, cfg).values()
    return rec, res.truth, cfg


REVS = 20  # revolutions a segment of the drive
ANGLE_PERIOD_S = 0.011  # the node's angle frames come at 100 Hz


def _clean(est, truth):
    """The applied load if the revolution's window lies in one segment, else None: no step inside
    and none in the angle frame period before it (the DAQ's angle is extrapolated from the last
    angle frame, 10 ms at most, and is wrong across a speed step until the next)."""
    a = truth_for_time(truth, max(est.t_start_s - ANGLE_PERIOD_S, 0.0))
    b = truth_for_time(truth, est.t_end_s - 1e-4)
    if a is None or b is None or a.revolution // REVS != b.revolution // REVS:
        return None
    return a


def _check(estimates, truth):
    sensors = [e for e in estimates if e.channel.endswith(".circ")]
    clean = [(e, t) for e in sensors if (t := _clean(e, truth)) is not None]
    assert len(clean) > 800  # 3 rosettes x ~300 revolutions, those near the 14 steps left out
    wrong = [(e.channel, e.revolution, round(e.fz_n), round(t.fz_n)) for e, t in clean
             if not math.isfinite(e.fz_n) or abs(e.fz_n - t.fz_n) > 0.05 * t.fz_n]  # fmt: skip
    assert wrong == []
    # poor_fit in a clean revolution is the misfit test's false alarm (MISFIT_ALPHA = 0.002: ~1.7
    # expected here), never a run of them
    poor = sorted((e.channel, e.revolution) for e, _ in clean if e.flags & FLAG_POOR_FIT)
    assert len(poor) <= 5
    assert not any(a[0] == b[0] and b[1] == a[1] + 1 for a, b in zip(poor, poor[1:], strict=False))
    # the steps' own revolutions are still flagged: the model does not fit across a step
    assert sum(1 for e in sensors if e.flags & FLAG_POOR_FIT) >= 5


def test_live_stage_recovers_after_a_step(stepped):
    rec, truth, cfg = stepped
    stage = EstimationStage(cfg)
    sat = np.zeros((25, rec.strain_ue.shape[1]), bool)
    out = []
    for a in range(0, len(rec.time_s), 25):
        b = min(len(rec.time_s), a + 25)
        stage.process_block(
            SampleBlock("w1", tuple(rec.channels), a, rec.time_s[a:b].copy(), rec.strain_ue[a:b].copy(),
                        sat[: b - a].copy(), rec.angle_rad[a:b].copy())
        )  # fmt: skip
        out += stage.take_fresh()
    stage.flush()
    out += stage.take_fresh()
    _check(out, truth)


def test_offline_pipeline_recovers_after_a_step(stepped):
    rec, truth, cfg = stepped
    wc = cfg.wheel("w1")
    _check(estimate_record(rec, wc.tire, layout=wc.layout, wheel="w1", side=wc.side), truth)
