"""The estimation stage's output order: a sensor's estimate is handed on (and so stored) as soon
as it is fitted, before its revolution's other sensors are in; the revolution's group follows with
fusion's verdict on the sensors as flag updates."""

from __future__ import annotations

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


def _outputs(scale_r2: tuple[float, float, float] | None = None) -> list[list[tuple[str, object]]]:
    """The stage's outputs, one list per 25 ms block (``scale_r2 = (t0, t1, factor)``: r2.circ's
    strain multiplied by ``factor`` from t0 to t1, s)."""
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
        batches.append(_dispatch(stage, "block", blk))
    batches.append(_dispatch(stage, "flush", None))
    return batches


def test_each_sensor_estimate_is_handed_on_before_its_revolution_completes():
    batches = _outputs()
    first_seen: dict[tuple[str, int], int] = {}
    group_at: dict[int, int] = {}
    for i, outs in enumerate(batches):
        for kind, obj in outs:
            if kind == "estimate":
                assert isinstance(obj, Estimate)
                key = (obj.channel, obj.revolution)
                assert key not in first_seen, f"{key} handed on twice"
                first_seen[key] = i
            elif kind == "result":
                assert isinstance(obj, RevolutionResult)
                group_at[obj.revolution] = i
                # every sensor of the group was handed on before (or in) this batch, ahead of the group
                for s in obj.sensors:
                    assert first_seen[(s.channel, s.revolution)] <= i
                assert obj.fused is not None and obj.smoothed is not None
                assert [e.channel for e in obj.derived()] == ["fused", "smoothed"]
    assert batches[-1][-1] == ("done", None)
    full = [k for k in group_at if all((c, k) in first_seen for c in ("r1.circ", "r2.circ", "r3.circ"))]
    assert len(full) >= 5
    # r3, 123.75 deg ahead of r1/r2 in the direction of rotation, passes the patch a third of a turn
    # before them: its estimate leaves in an earlier block than the revolution's group, which
    # comes with the last of r1/r2
    early = [k for k in full if first_seen[("r3.circ", k)] < group_at[k]]
    assert early == full
    # (groups leave in revolution order: one after an incomplete one waits for it to go stale)
    steady = [k for k in full if k - 1 in full]
    assert len(steady) >= 4
    assert all(max(first_seen[("r1.circ", k)], first_seen[("r2.circ", k)]) == group_at[k] for k in steady)


def test_fusion_outlier_verdict_comes_as_a_flag_update_of_the_sensor_already_handed_on():
    clean = {
        o.revolution: o
        for outs in _outputs()
        for kind, o in outs
        if kind == "estimate" and o.channel == "r2.circ"
    }
    batches = _outputs(
        scale_r2=(clean[4].t_start_s, clean[4].t_end_s, 1.5)
    )  # r2 reads 50 % high in revolution 4
    handed: dict[tuple[str, int], Estimate] = {}
    updates: dict[tuple[str, int], Estimate] = {}
    for outs in batches:
        for kind, obj in outs:
            if kind == "estimate":
                handed[(obj.channel, obj.revolution)] = obj
            elif kind == "result":
                for u in obj.flag_updates:
                    updates[(u.channel, u.revolution)] = u
    assert set(updates) == {("r2.circ", 4)}
    u = updates[("r2.circ", 4)]
    before = handed[("r2.circ", 4)]
    assert not before.flags & FLAG_OUTLIER and u.flags == before.flags | FLAG_OUTLIER
    assert (u.fz_n, u.fx_n) == (before.fz_n, before.fx_n)
