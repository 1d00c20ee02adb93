"""Live pressure and temperature: a TPMS signal of another DBC decoded with the node's frames, stamped
on the blocks, followed by the fit (a model per pressure band) and recorded on every estimate;
``itire estimate --pressure-bar``."""

from __future__ import annotations

import math

import cantools
import numpy as np
import pytest

from itire.config import config_from_dict
from itire.daq.assembler import FrameProcessor
from itire.daq.bridge import BridgeParams, counts_from_strain
from itire.errors import ConfigError
from itire.records import FLAG_POOR_FIT, Estimate, SampleBlock
from itire.service.estimation import EstimationStage, _dispatch
from itire.simulator.generate import simulate
from itire.simulator.scenario import scenario_from_dict

TPMS_DBC = """VERSION ""
BS_:
BU_: TPMS
BO_ 1025 TPMS_FL: 8 TPMS
 SG_ PRESSURE : 0|16@1+ (0.1,0) [0|6553.5] "kPa" Vector__XXX
 SG_ TEMP : 16|8@1- (1,0) [-128|127] "degC" Vector__XXX
"""


def _config(tmp_path, pressure):
    (tmp_path / "tpms.dbc").write_text(TPMS_DBC)
    wheel = {"name": "w1", "node": 0}
    if pressure is not None:
        wheel["pressure"] = pressure
    data = {"bus": {"interface": "virtual", "channel": "x"}, "wheels": [wheel]}
    return config_from_dict(data, source="t.yaml", base_dir=tmp_path)


def test_pressure_configuration_errors_name_the_key(tmp_path):
    cases = [
        ({"constant_bar": "high"}, "pressure.constant_bar"),
        ({"dbc": "tpms.dbc", "message": "TPMS_RR", "signal": "PRESSURE"}, "pressure.message"),
        ({"dbc": "tpms.dbc", "message": "TPMS_FL", "signal": "P"}, "pressure.signal"),
        ({"dbc": "none.dbc", "message": "TPMS_FL", "signal": "PRESSURE"}, "pressure.dbc"),
        ({"dbc": "tpms.dbc", "message": "TPMS_FL", "signal": "PRESSURE", "unit": "atm"}, "pressure.unit"),
        ({"constant_bar": 1.0, "signal": "X"}, "pressure.signal"),
        ({"bar": 1.0}, "pressure.bar"),
    ]
    for p, key in cases:
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            _config(tmp_path, p)
    assert _config(tmp_path, {"constant_bar": 1.2, "offset_bar": 0.05}).wheels[0].pressure.constant_pa == (
        pytest.approx(1.25e5)
    )


def test_tpms_frames_and_status_temperature_are_stamped_on_the_blocks(tmp_path):
    cfg = _config(tmp_path, {"dbc": "tpms.dbc", "message": "TPMS_FL", "signal": "PRESSURE", "unit": "kPa",
                             "absolute": True, "offset_bar": 0.01})  # fmt: skip
    contract = cfg.contract()
    proc = FrameProcessor(cfg.wheels, contract)
    assert any(f["can_id"] == 1025 for f in proc.filters())
    tpms = cantools.database.load_string(TPMS_DBC, "dbc").get_message_by_name("TPMS_FL")
    counts = counts_from_strain(np.random.default_rng(0).normal(0, 500.0, (400, 9)), BridgeParams())
    ids, data = contract.encode_strain(counts, 0, 0)
    sids, sdata = contract.encode_status(0, np.arange(4), temperature_c=37.0)
    frames = [
        (1000.0 + (i // 3) * 1e-3, int(a), len(b), bytes(b), False)
        for i, (a, b) in enumerate(zip(ids, data, strict=True))
    ]
    frames.insert(0, (999.9, 1025, 8, tpms.encode({"PRESSURE": 221.3, "TEMP": 30}), False))
    frames.insert(1, (999.9, int(sids[0]), len(sdata[0]), bytes(sdata[0]), False))
    blocks = proc.process(frames) + proc.flush()
    assert blocks and sum(len(b.time_s) for b in blocks) > 300
    first = blocks[0]
    # 221.3 kPa absolute - 101.325 kPa + 0.01 bar offset
    assert first.pressure_pa == pytest.approx(221.3e3 - 101_325.0 + 1.0e3)
    assert first.temperature_c == 37.0
    assert proc.pressure.frames == 1 and proc.stats["unknown_ids"] == 0
    # a stale reading is no reading
    assert math.isnan(proc.pressure.pressure_pa("w1", 999.9 + 11.0))


def test_the_fit_follows_the_live_pressure_and_records_it(tmp_path):
    """Strain of a tire at 1.3 bar: with the reading on the blocks the stage fits at 1.3 bar (Fz close
    to the applied load); without it, the tire file's 1.0 bar (the sensors' Fz off by ~20 %, every
    one of them poor_fit, so fusion leaves them out and no fused load comes)."""
    scen = {
        "name": "p", "sample_rate_hz": 1000.0, "tire": {"p0": 1.3e5},
        "measurement": {"ideal": False, "noise_ue_rms": 1.0},
        "segments": [{"revolutions": 6, "fz_n": 700.0, "speed_kmh": 20.0, "slip_ratio": 0.02}],
    }  # fmt: skip
    rec = simulate(scenario_from_dict(scen, "p"), seed=1).record
    cfg = _config(tmp_path, None)

    def fused_fz(pressure_pa: float) -> tuple[list[float], list[float], list[Estimate]]:
        stage = EstimationStage(cfg, keep_windows=False)
        chans = tuple(rec.channels)
        fz, used, sensors = [], [], []
        n = len(rec.time_s)
        for a in range(0, n, 50):
            b = min(n, a + 50)
            sat = np.zeros((b - a, len(chans)), bool)
            blk = SampleBlock("w1", chans, a, rec.time_s[a:b], rec.strain_ue[a:b], sat, rec.angle_rad[a:b],
                              pressure_pa=pressure_pa, temperature_c=41.0)  # fmt: skip
            for kind, obj in _dispatch(stage, "block", blk):
                if kind == "result":
                    sensors += obj.sensors
                    used += [e.pressure_pa for e in obj.sensors]
                    assert all(e.temperature_c == 41.0 for e in obj.sensors)
                if kind == "result" and obj.fused is not None and math.isfinite(obj.fused.fz_n):
                    fz.append(obj.fused.fz_n)
                    assert obj.fused.pressure_pa == obj.smoothed.pressure_pa == used[-1]
        return fz, used, sensors

    fz_live, used, _ = fused_fz(1.3012e5)  # quantised to the 0.01 bar band
    assert len(fz_live) >= 3 and set(used) == {1.30e5}
    fz_file, used0, sensors = fused_fz(float("nan"))
    assert set(used0) == {1.0e5}
    assert fz_file == [] and len(sensors) >= 9 and all(e.flags & FLAG_POOR_FIT for e in sensors)
    err_live = abs(np.mean(fz_live) / 700.0 - 1)
    err_file = abs(np.mean([e.fz_n for e in sensors]) / 700.0 - 1)
    assert err_live < 0.02 < 0.1 < err_file, (err_live, err_file)


def test_estimate_pressure_bar_is_used_and_recorded(tmp_path, capsys):
    import csv

    from itire.cli import main
    from itire.strain_csv import write_strain_csv

    scen = {
        "name": "p", "sample_rate_hz": 1000.0, "tire": {"p0": 1.2e5},
        "segments": [{"revolutions": 4, "fz_n": 600.0, "speed_kmh": 15.0, "slip_ratio": 0.02}],
    }  # fmt: skip
    sim = simulate(scenario_from_dict(scen, "p"), seed=0)
    src = tmp_path / "run.csv"
    write_strain_csv(sim.record, src)
    means = {}
    for bar in (None, 1.2):
        out = tmp_path / f"out{bar}.csv"
        argv = ["estimate", "--input", str(src), "--channel", "r1.circ", "--smooth", "rts", "--out", str(out)]
        assert main(argv + ([] if bar is None else ["--pressure-bar", str(bar)])) == 0
        rows = list(csv.DictReader(out.open()))
        assert {float(r["pressure_pa"]) for r in rows} == {1.0e5 if bar is None else 1.2e5}
        # smoothed rows carry the smoother's posterior sd
        assert all(float(r["fz_sd_n"]) > 0 for r in rows)
        means[bar] = np.mean([float(r["fz_n"]) for r in rows])
    assert abs(means[1.2] / 600 - 1) < 0.01 < abs(means[None] / 600 - 1)
    assert main(["estimate", "--input", str(src), "--pressure-bar", "-1"]) == 2
    assert "--pressure-bar" in capsys.readouterr().err
