"""The estimation stage's outputs: a wheel revolution leaves whole, as one group holding its
sensors' estimates with their final flags (fusion's outlier verdict set in them), the fused and the
smoothed one; r3's estimate, fitted a third of a turn earlier, waits for its group."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from itire.config import config_from_dict
from itire.records import FLAG_OUTLIER, Estimate, SampleBlock
from itire.service.estimation import EstimationStage, RevolutionResult, _dispatch
from itire.simulator.generate import simulate
from itire.simulator.scenario import scenario_from_dict

SCENARIO = {
    "name": "stage",
    "sample_rate_hz": 1000.0,
    "measurement": {"ideal": False, "noise_ue_rms": 2.0, "offset_ue": 30.0},
    "segments": [{"revolutions": 8, "fz_n": 600.0, "speed_kmh": 15.0, "slip_ratio": 0.02}],
}


def _outputs(scale_r2: tuple[float, float, float] | None = None, fitted: dict | None = None):
    """The stage's outputs, one list per 25 ms block (``scale_r2 = (t0, t1, factor)``: r2.circ's
    strain multiplied by ``factor`` from t0 to t1, s); ``fitted`` collects the sensor estimates as
    fitted, before fusion (``take_fresh``)."""
    cfg = config_from_dict(
        {"bus": {"interface": "virtual", "channel": "x"}, "wheels": [{"name": "w1", "node": 0}]},
        source="stage.yaml",
    )
    res = simulate(scenario_from_dict(SCENARIO, "stage"), seed=3)
    rec = res.record
    strain = rec.strain_ue.copy()
    chans = list(rec.channels)
    if scale_r2:
        t0, t1, factor = scale_r2
        strain[(rec.time_s >= t0) & (rec.time_s <= t1), chans.index("r2.circ")] *= factor
    stage = EstimationStage(cfg)
    batches = []
    n = len(rec.time_s)
    for a in range(0, n, 25):
        b = min(n, a + 25)
        blk = SampleBlock("w1", tuple(chans), a, rec.time_s[a:b], strain[a:b],
                          np.zeros((b - a, len(chans)), bool), rec.angle_rad[a:b])  # fmt: skip
        batches.append(_step(stage, "block", blk, fitted))
    batches.append(_step(stage, "flush", None, fitted))
    return batches


def _step(stage, kind, obj, fitted):
    if fitted is None:
        return _dispatch(stage, kind, obj)
    res = stage.process_block(obj) if kind == "block" else stage.flush()
    fitted.update({(e.channel, e.revolution): e for e in stage.take_fresh()})
    return [("result", r) for r in res]


def test_a_wheel_revolution_leaves_the_stage_whole_with_r3_waiting_for_its_group():
    batches = _outputs()
    seen: dict[tuple[str, int], int] = {}
    groups: dict[int, RevolutionResult] = {}
    group_at: dict[int, int] = {}
    for i, outs in enumerate(batches):
        assert all(kind in ("result", "event", "done") for kind, _ in outs), outs
        for kind, obj in outs:
            if kind != "result":
                continue
            assert isinstance(obj, RevolutionResult)
            groups[obj.revolution], group_at[obj.revolution] = obj, i
            for s in obj.sensors:
                key = (s.channel, s.revolution)
                assert key not in seen, f"{key} handed on twice"
                seen[key] = i
            rows = obj.rows()
            assert rows == [*obj.sensors, *obj.derived()]
            assert [e.channel for e in obj.derived()] == ["fused", "smoothed"]
    assert batches[-1][-1] == ("done", None)
    trio = ["r1.circ", "r2.circ", "r3.circ"]
    full = [k for k, g in groups.items() if [s.channel for s in g.sensors] == trio]
    assert len(full) >= 5
    # r3, 123.75 deg ahead of r1/r2, ends its window a third of a turn (several 25 ms blocks at
    # 15 km/h) before the pair: its estimate waited for the group, which came with the pair's block
    for k in full:
        r1, r2, r3 = groups[k].sensors
        assert r3.t_end_s < min(r1.t_end_s, r2.t_end_s) - 0.1, (k, r3.t_end_s, r1.t_end_s)
        assert group_at[k] * 0.025 >= max(r1.t_end_s, r2.t_end_s) - 0.025


def _fitted_and_grouped(scale_r2=None) -> tuple[dict, dict]:
    """The sensor estimates as fitted (``take_fresh``, before fusion) and as their groups hold them."""
    fitted: dict[tuple[str, int], Estimate] = {}
    grouped: dict[tuple[str, int], Estimate] = {}
    for outs in _outputs(scale_r2, fitted):
        for kind, obj in outs:
            if kind == "result":
                grouped.update({(s.channel, s.revolution): s for s in obj.sensors})
    return fitted, grouped


def test_fusion_outlier_verdict_is_set_in_the_sensor_row_itself():
    clean, _ = _fitted_and_grouped()
    r2 = clean[("r2.circ", 4)]
    fitted, grouped = _fitted_and_grouped(scale_r2=(r2.t_start_s, r2.t_end_s, 1.5))  # r2 50 % high in rev 4
    assert set(grouped) == set(fitted)
    changed = {k for k in grouped if grouped[k] != fitted[k]}
    assert changed == {("r2.circ", 4)}
    before, after = fitted[("r2.circ", 4)], grouped[("r2.circ", 4)]
    assert not before.flags & FLAG_OUTLIER and after.flags == before.flags | FLAG_OUTLIER
    assert replace(after, flags=before.flags) == before  # nothing else changed
