"""The skidpad and the slalom end to end: simulated sensor node -> python-can virtual bus -> the
logger (DAQ, segmentation, in-plane and lateral fits, fusion, smoothing, health rules, storage,
the ITIRE_LATERAL frame) -> SQLite -> query summary -> the report.

Fy is checked per revolution against what the simulator applied, within the issue's goal for a
correct tire file (3 %, or 10 N near zero); Mz within 10 % where it is not near zero.
"""

from __future__ import annotations

import math
import threading
import time

import can
import pytest

from itire.config import config_from_dict
from itire.service import LoggerService, ServiceOptions
from itire.simulator.scenario import load_scenario

WAIT_S = 60.0


def _run(tmp_path, scenario: str, channel: str, alerts: dict | None = None):
    from itire.service.sim import NodePlan, SimulatedNodes

    db = tmp_path / f"{scenario}.db"
    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": channel},
            "wheels": [{"name": "FL", "node": 2}],  # a left wheel by its name
            "storage": {"database": str(db), "flush_interval_s": 0.05},
            "estimator": {"workers": 0},
            "publish": {"estimates": True},
            "alerts": alerts or {},
        },
        source=f"{scenario}.yaml",
        base_dir=tmp_path,
    )
    kwargs = cfg.bus.bus_kwargs()
    dash = can.Bus(**kwargs)
    lateral_frames: list[can.Message] = []
    stop = threading.Event()
    lat_id = 0x301 + 2 * 16

    def listen():
        while not stop.is_set():
            m = dash.recv(0.05)
            if m is not None and m.arbitration_id == lat_id:
                lateral_frames.append(m)

    listener = threading.Thread(target=listen, daemon=True)
    listener.start()
    sc = load_scenario(scenario)
    sim = SimulatedNodes(can.Bus(**kwargs), [NodePlan("FL", sc, 2, seed=3)], speed=4.0)
    opts = ServiceOptions(status_path=tmp_path / "status.json", tick_s=0.02)
    svc = LoggerService(cfg, bus_factory=lambda: can.Bus(**kwargs), options=opts)
    svc.start()
    sim.start()
    deadline = time.monotonic() + WAIT_S
    try:
        code = svc.run(until=lambda: (sim.check() or sim.done.is_set()) or time.monotonic() > deadline)
    finally:
        sim.stop()
        sim.bus.shutdown()
        stop.set()
        listener.join(5)
        dash.shutdown()
    assert code == 0 and time.monotonic() < deadline
    return db, svc.session_id, sim.results["FL"].truth, cfg, lateral_frames


@pytest.mark.parametrize("scenario", ["skidpad", "slalom"])
def test_lateral_scenario_through_the_bus_logger_database_and_report(tmp_path, scenario):
    from itire.analysis import summary
    from itire.analysis.report import build_figures, load_session, write_report
    from itire.daq.publish import EstimateCodec
    from itire.storage.db import open_database
    from itire.storage.query import list_alerts, list_revolutions

    alerts = {"lateral_grip": {"mu": 1.6}}  # the skidpad's 1.5 g is 94 % of it
    db, sid, truth, cfg, frames = _run(tmp_path, scenario, f"itire-e2e-{scenario}", alerts)
    by_rev = {t.revolution: t for t in truth}
    engine = open_database(db, create=False)
    try:
        fused = list_revolutions(engine, session=sid, channel="fused")
        smoothed = list_revolutions(engine, session=sid, channel="smoothed")
        pair = list_revolutions(engine, session=sid, channel="r1.circ")
        grip = [a for a in list_alerts(engine, session=sid) if a["rule"] == "lateral_grip"]
        ws = summary.summary(engine, sid)["wheels"][0]
    finally:
        engine.dispose()
    assert len(fused) >= len(truth) - 4  # the first revolutions go to the segmenter's start-up
    lateral = [r for r in fused if r["fy_n"] is not None]
    cornering = [r for r in lateral if abs(by_rev[r["revolution"]].fy_n) > 100.0]
    assert len(lateral) >= len(fused) - 2 and len(cornering) >= (20 if scenario == "skidpad" else 12)
    for r in lateral:
        t = by_rev[r["revolution"]]
        assert abs(r["fy_n"] - t.fy_n) <= max(10.0, 0.03 * abs(t.fy_n)), (r["revolution"], r["fy_n"], t.fy_n)
        assert r["fy_sd_n"] is not None and r["fy_sd_n"] > 0
        if abs(t.mz_nm) > 1.0:
            assert r["mz_nm"] == pytest.approx(t.mz_nm, rel=0.10)
        assert abs(r["fz_n"] - t.fz_n) <= 0.02 * t.fz_n  # the in-plane fit is decoupled from the bending
    assert any(r["fy_n"] is not None for r in pair)  # the pair's own rows carry it too
    assert sum(r["fy_n"] is not None for r in smoothed) >= len(lateral) - 2
    # the dash: one ITIRE_LATERAL frame per smoothed revolution, its Fy the stored one
    codec = EstimateCodec(cfg.contract())
    sent = [codec.decode_lateral(m.data) for m in frames]
    assert len(sent) == len(smoothed)
    for f, r in zip(sent, smoothed, strict=True):
        assert f["revolution"] == r["revolution"] % 256
        if r["fy_n"] is None:
            assert math.isnan(f["fy_n"])
        else:
            assert f["fy_n"] == pytest.approx(r["fy_n"], abs=0.25)
    # health: friction utilisation near the limit on the skidpad raises lateral_grip, the exit clears it
    if scenario == "skidpad":
        assert [a["state"] for a in grip] == ["cleared"] and grip[0]["value"] > 0.9
        assert ws["time_above_s"]["lateral_grip"]["time_s"] > 2.0
    else:
        assert grip == []  # the slalom stays far from 1.6 g
    assert ws["fy_n"]["revolutions"] == len(lateral) and ws["lateral_spectrum"]
    assert ws["friction_utilisation"]["with_fy"] == len(lateral)
    # the report draws the stored Fy
    figs = build_figures(load_session(db, sid, {"FL": truth}))
    fy_ax = figs["lateral.png"].axes[0]
    (line,) = [ln for ln in fy_ax.get_lines() if ln.get_label() == "fused"]
    drawn = [y for y in line.get_ydata() if math.isfinite(y)]
    assert drawn == pytest.approx([r["fy_n"] for r in fused if r["fy_n"] is not None])
    page = write_report(db, sid, tmp_path / "report", truth={"FL": truth})
    assert (tmp_path / "report" / "gg.png").is_file() and "Fy min [N]" in page.read_text()
