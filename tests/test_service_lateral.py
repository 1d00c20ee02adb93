"""The live estimation stage fills the lateral fields as the offline pipeline does: the pair's rows,
``fused`` and ``smoothed``; the pair's in-plane rows decoupled from the lateral bending."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lateral_sim import simulate_corner

from itire.config import config_from_dict
from itire.records import SampleBlock
from itire.service.estimation import EstimationStage, RevolutionResult, _dispatch
from itire.tire import TireParams


def _results(alpha_deg: float, seed: int = 7) -> tuple[list[RevolutionResult], object]:
    cfg = config_from_dict(
        {"bus": {"interface": "virtual", "channel": "x"}, "wheels": [{"name": "w1", "node": 0}]},
        source="lateral.yaml",
    )
    rec, truth = simulate_corner(
        TireParams(),
        700.0,
        60.0,
        math.radians(alpha_deg),
        speed_kmh=40.0,
        noise_ue=1.0,
        revolutions=7,
        seed=seed,
    )
    wheel = cfg.wheels[0]
    cols = []
    for ch in wheel.channels:  # the node's nine channels: lat and diag as simple images of circ
        ros, grid = ch.split(".")
        circ = rec.channel(f"{ros}.circ")
        cols.append(circ if grid == "circ" else (-0.3 if grid == "lat" else 0.35) * circ)
    strain = np.column_stack(cols)
    stage = EstimationStage(cfg)
    out: list[RevolutionResult] = []
    n = len(rec.time_s)
    for a in range(0, n, 25):
        b = min(n, a + 25)
        blk = SampleBlock("w1", tuple(wheel.channels), a, rec.time_s[a:b], strain[a:b],
                          np.zeros((b - a, len(cols)), bool), rec.angle_rad[a:b])  # fmt: skip
        out += [o for k, o in _dispatch(stage, "block", blk) if k == "result"]
    out += [o for k, o in _dispatch(stage, "flush", None) if k == "result"]
    return out, truth


def test_live_lateral_fields_on_pair_fused_and_smoothed():
    results, truth = _results(2.0)
    full = [r for r in results if len(r.sensors) == 3 and r.fused is not None]
    assert len(full) >= 4
    for r in full:
        by = {e.channel: e for e in r.sensors}
        for ch in ("r1.circ", "r2.circ"):
            assert by[ch].fy_n == pytest.approx(truth.fy_n, rel=0.01)
            assert by[ch].fz_n == pytest.approx(700.0, rel=5e-3)  # decoupled from the lateral bending
        assert math.isnan(by["r3.circ"].fy_n)
        assert r.fused.fy_n == pytest.approx(truth.fy_n, rel=0.01)
        assert r.fused.mz_nm == pytest.approx(truth.mz_nm, rel=0.05)
        assert math.isfinite(r.smoothed.fy_n) and math.isfinite(r.smoothed.fy_sd_n)
        assert math.isnan(r.fused.slip_angle_rad)  # live slip angle is off by default


def test_live_zero_slip_gives_zero_with_an_uncertainty():
    results, _ = _results(0.0, seed=8)
    full = [r for r in results if r.fused is not None and math.isfinite(r.fused.fy_n)]
    assert len(full) >= 4
    for r in full:
        assert 0 < r.fused.fy_sd_n < 1.0
        assert abs(r.fused.fy_n) <= 4 * r.fused.fy_sd_n + 0.05
