"""python-can's command-line bus options on ``itire run`` and ``itire simulate`` (issue 11):
listed in --help, and they override the configuration's ``bus:`` section."""

from __future__ import annotations

import json
import signal
import sqlite3
from pathlib import Path

import can
import numpy as np
import pytest

from itire.cli import main
from itire.config import load_config
from itire.daq.reader import Reader

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"
OPTIONS = ("-i", "--interface", "-c", "--channel", "-b", "--bitrate", "--fd", "--data-bitrate",
           "--bus-kwargs")  # fmt: skip
SCENARIO = "name: t\nsegments:\n  - {revolutions: 3, fz_n: 500.0, speed_kmh: 20.0, slip_ratio: 0.02}\n"


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_help_lists_python_cans_bus_arguments(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for opt in OPTIONS:
        assert f"{opt} " in out or f"{opt}," in out, opt


def test_simulate_publishes_on_the_bus_given_by_i_and_c(tmp_path):
    ch = "test-cli-bus-sim"
    rx = can.Bus(interface="virtual", channel=ch)
    blocks = []
    reader = Reader(rx, load_config(EXAMPLE), on_block=blocks.append, recv_timeout=0.01).start()
    scen = tmp_path / "s.yaml"
    scen.write_text(SCENARIO)
    try:
        code = main(["simulate", "--scenario", str(scen), "-i", "virtual", "-c", ch, "--as-fast-as-possible",
                     "--bus-kwargs", "receive_own_messages=False"])  # fmt: skip
    finally:
        reader.stop()
        rx.shutdown()
    assert code == 0
    from itire.simulator.generate import simulate
    from itire.simulator.scenario import load_scenario

    n = simulate(load_scenario(scen), seed=0).record.time_s.shape[0]
    assert reader.counters()["w1.samples"] == n
    assert np.isfinite(np.concatenate([b.strain_ue for b in blocks])).all()


def test_run_bus_options_override_the_configuration(tmp_path):
    cfg = tmp_path / "itire.yaml"
    cfg.write_text("bus: {interface: virtual, channel: from-the-config}\nwheels:\n  - {name: w1, node: 0}\n"
                   "estimator: {workers: 0}\n")  # fmt: skip
    scen = tmp_path / "s.yaml"
    scen.write_text(SCENARIO)
    db = tmp_path / "t.db"
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:  # itire run installs its SIGTERM/SIGINT handlers: give pytest its own back
        code = main(["run", "--config", str(cfg), "--db", str(db), "--simulate", str(scen), "--until-done",
                     "--speed", "4", "-c", "from-the-command-line", "-i", "virtual"])  # fmt: skip
    finally:
        for sig, h in saved.items():
            signal.signal(sig, h)
    assert code == 0
    with sqlite3.connect(db) as c:
        (config,) = c.execute("SELECT config FROM sessions").fetchone()
        n = c.execute("SELECT count(*) FROM revolutions WHERE channel = 'fused'").fetchone()[0]
    bus = json.loads(config)["bus"] if isinstance(config, str) else config["bus"]
    assert bus["channel"] == "from-the-command-line" and bus["interface"] == "virtual"
    assert n >= 1  # the drive went over the overriding channel


@pytest.mark.parametrize("command", ["run", "simulate"])
def test_bus_help_is_plain_text(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    assert "`" not in capsys.readouterr().out  # python-can's help quotes RST-style
