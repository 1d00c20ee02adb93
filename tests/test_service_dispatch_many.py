"""The live stage's batches (``_dispatch_many``: a DAQ batch's commands in one call): the rows are
exactly those of the blocks handed on one by one (gaps included), one output list a command."""

from __future__ import annotations

import math

import numpy as np
import pytest

from itire.config import config_from_dict
from itire.records import SampleBlock
from itire.service.estimation import EstimationStage, _dispatch, _dispatch_many
from itire.simulator.generate import simulate
from itire.simulator.scenario import scenario_from_dict

BLOCK = 25  # samples: a 25 ms DAQ batch at 1 kHz


def _scenario(name: str, speed_kmh: float, fz_n: float) -> dict:
    return {
        "name": name,
        "sample_rate_hz": 1000.0,
        "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
        "segments": [{"revolutions": 14, "fz_n": fz_n, "speed_kmh": speed_kmh, "slip_ratio": 0.02}],
    }


@pytest.fixture(scope="module")
def drive() -> tuple[object, list[list[SampleBlock]]]:
    """Four wheels at different speeds (their revolutions end at unrelated times); w2 loses 60
    samples at 1.0 s (a gap: the block after it says so, a revolution is split and lost)."""
    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": "x"},
            "wheels": [{"name": f"w{i + 1}", "node": i} for i in range(4)],
        },
        source="dispatch.yaml",
    )
    per_wheel = []
    for i, (v, fz) in enumerate(((14.0, 600.0), (19.0, 750.0), (16.5, 500.0), (22.0, 820.0))):
        rec = simulate(scenario_from_dict(_scenario(f"w{i + 1}", v, fz), "dispatch"), seed=10 + i).record
        keep = np.ones(len(rec.time_s), bool)
        if i == 1:
            keep[1000:1060] = False
        blocks, gap = [], False
        for a in range(0, len(rec.time_s), BLOCK):
            sl = np.arange(a, min(len(rec.time_s), a + BLOCK))
            sl = sl[keep[sl]]
            if len(sl) == 0:
                gap = True
                continue
            blocks.append(
                SampleBlock(f"w{i + 1}", tuple(rec.channels), int(sl[0]), rec.time_s[sl], rec.strain_ue[sl],
                            np.zeros((len(sl), len(rec.channels)), bool), rec.angle_rad[sl], gap_before=gap)
            )  # fmt: skip
            gap = False
        per_wheel.append(blocks)
    # one DAQ batch: each wheel's block of the same interval; the wheels' order rotates from one
    # batch to the next (the reader's order is no contract), so every wheel is sometimes first
    n = max(len(b) for b in per_wheel)
    batches = [[b[j] for b in per_wheel if j < len(b)] for j in range(n)]
    batches = [batch[j % len(batch) :] + batch[: j % len(batch)] for j, batch in enumerate(batches)]
    return cfg, batches


def _rows(outputs) -> list[tuple]:
    rows = []
    for kind, obj in outputs:
        if kind == "result":
            rows += [e.as_row() for e in obj.rows()]
    return [tuple(sorted((k, "nan" if isinstance(v, float) and math.isnan(v) else v)
                         for k, v in r.items())) if isinstance(r, dict) else r for r in rows]  # fmt: skip


def test_batched_rows_are_those_of_the_blocks_one_by_one(drive):
    cfg, batches = drive
    one = EstimationStage(cfg)
    ref = [o for batch in batches for blk in batch for o in _dispatch(one, "block", blk)]
    ref += _dispatch(one, "flush", None)
    many = EstimationStage(cfg)
    got = []
    for batch in batches:
        lists = list(_dispatch_many(many, [("block", b) for b in batch]))
        assert len(lists) == len(batch)  # one output list a command, in order
        got += [o for outs in lists for o in outs]
    got += _dispatch(many, "flush", None)
    assert len(ref) == len(got)
    fused = [o for k, o in ref if k == "result" and o.fused is not None]
    assert len(fused) >= 12 and one.estimate_errors == 0
    assert _rows(ref) == _rows(got)  # the same rows in the same order
