"""The estimation backends agree: the stage in a thread (``estimator.workers: 0``), in one child
process (1) and in two children with the wheels shared out (2) store the same rows for the same
blocks, and the packed block encoding of the pipe loses nothing."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from itire.config import config_from_dict
from itire.records import Estimate, SampleBlock
from itire.service.estimation import (
    InlineBackend,
    ProcessBackend,
    decode_block,
    encode_block,
    parse_estimator_settings,
)
from itire.simulator.generate import simulate
from itire.simulator.scenario import scenario_from_dict

WAIT_S = 120.0  # the children build their fit models first

SCENARIO = {
    "name": "backend",
    "sample_rate_hz": 1000.0,
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
    "segments": [{"revolutions": 6, "fz_n": 600.0, "speed_kmh": 20.0, "slip_ratio": 0.02}],
}


def _blocks(wheels: int) -> list[SampleBlock]:
    """25 ms blocks of each wheel (its own seed), interleaved in time as the DAQ hands them on."""
    out = []
    for w in range(wheels):
        rec = simulate(scenario_from_dict(SCENARIO, "backend"), seed=10 + w).record
        n = len(rec.time_s)
        sat = np.zeros(rec.strain_ue.shape, bool)
        sat[100, 0] = w == 1  # one saturated sample: its flag must survive the pipe
        for a in range(0, n, 25):
            b = min(n, a + 25)
            out.append(SampleBlock(f"w{w + 1}", tuple(rec.channels), a, rec.time_s[a:b], rec.strain_ue[a:b],
                                   sat[a:b], rec.angle_rad[a:b], pressure_pa=1.0e5 + w))  # fmt: skip
    out.sort(key=lambda blk: (float(blk.time_s[-1]), blk.wheel))
    return out


def _rows(workers: int, wheels: int, blocks: list[SampleBlock]) -> list[dict]:
    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": "x"},
            "wheels": [{"name": f"w{i + 1}", "node": i} for i in range(wheels)],
            "estimator": {"workers": workers},
        },
        source="backend.yaml",
    )
    settings = parse_estimator_settings(cfg.estimator, cfg.source)
    got: list[Estimate] = []
    done = threading.Event()

    def handle(kind: str, obj) -> None:
        if kind == "result":
            got.extend(obj.rows())
        elif kind == "done":
            done.set()

    backend = (ProcessBackend if workers else InlineBackend)(cfg, settings, handle)
    backend.start()
    try:
        for k in range(0, len(blocks), 4):  # the wheels' blocks of one DAQ batch in one message
            backend.send_many([("block", blk) for blk in blocks[k : k + 4]])
        backend.send_many([("flush", None)])
        assert done.wait(WAIT_S), "the backend did not answer the flush"
        assert backend.join(WAIT_S)
        assert backend.estimate_errors == 0
        assert backend.revolutions == sum(1 for e in got if e.channel.startswith("r"))
    finally:
        backend.close()
    rows = [e.as_row() for e in got]
    rows.sort(key=lambda r: (r["wheel"], r["revolution"], r["channel"]))
    return rows


def test_packed_block_round_trip_is_exact():
    blk = _blocks(2)[3]
    back = decode_block(encode_block(blk))
    for f in ("time_s", "strain_ue", "saturated", "angle_rad"):
        a, b = getattr(blk, f), getattr(back, f)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    assert (back.wheel, back.channels, back.counter0, back.pressure_pa) == (
        blk.wheel, blk.channels, blk.counter0, blk.pressure_pa)  # fmt: skip
    back.strain_ue[0, 0] += 1.0  # writable (the segmenter may work in place)
    no_angle = SampleBlock("w1", ("a",), 0, np.arange(3.0), np.ones((3, 1)), np.zeros((3, 1), bool))
    assert decode_block(encode_block(no_angle)).angle_rad is None


@pytest.mark.parametrize("workers", [1, 2])
def test_child_processes_store_the_rows_of_the_stage_in_a_thread(workers):
    wheels = 3  # two children: w1 and w3 in one, w2 in the other
    blocks = _blocks(wheels)
    inline = _rows(0, wheels, blocks)
    assert {r["wheel"] for r in inline} == {"w1", "w2", "w3"}
    assert sum(r["channel"] == "fused" for r in inline) >= 3 * wheels
    # repr: NaN fields (no temperature reading) compare equal, floats to the last bit
    assert repr(_rows(workers, wheels, blocks)) == repr(inline)
