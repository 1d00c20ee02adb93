"""Configuration: the example loads; every error names its key path and reason."""

from __future__ import annotations

import copy
from pathlib import Path

import pytest
import yaml

from itire.config import config_from_dict, load_config
from itire.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"


def _base():
    return yaml.safe_load(EXAMPLE.read_text())


def test_example_loads():
    cfg = load_config(EXAMPLE)
    assert cfg.bus.bus_kwargs() == {"interface": "virtual", "channel": "itire-demo"}
    (w,) = cfg.wheels
    assert w.name == "w1" and w.node == 0 and w.sample_rate_hz == 1000.0
    assert w.channels[0] == "r1.circ" and w.signals[-1] == "ITIRE_STRAIN_R3.LAT"
    assert w.layout.rosette("r3").mount_angle_rad == pytest.approx(2.15984494, rel=1e-6)
    assert w.tire_path == EXAMPLE.parent / "tire-table2.yaml" and w.tire.R == 0.23
    assert w.bridges[0].gauge_factor == 2.1
    assert dict(cfg.storage) == {}


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["bus"].update(bitrate="fast"), "bus.bitrate: Input should be a valid integer, got 'fa"),
        (lambda d: d["bus"].update(fd="yes"), "bus.fd: Input should be a valid boolean, got 'yes'"),
        (lambda d: d.update(bus=[1]), "bus: expected a mapping"),
        (lambda d: d.update(wheels=[]), "wheels: List should have at least 1 item"),
        (lambda d: d["wheels"][0].update(node=16), "wheels.0.node: must be in 0..15, got 16"),
        (lambda d: d["wheels"][0].update(colour=1), "wheels.0.colour: unknown key"),
        (
            lambda d: d["wheels"][0]["channels"].update({"r1.circ": "ITIRE_STRAIN_R1.NOPE"}),
            "wheels.0.channels.r1.circ: signal 'ITIRE_STRAIN_R1.NOPE' is not in the DBC",
        ),
        (
            lambda d: d["wheels"][0]["channels"].update({"r1.circ": "ITIRE_STATUS.HEARTBEAT"}),
            "wheels.0.channels.r1.circ: signal 'ITIRE_STATUS.HEARTBEAT' is not a strain signal",
        ),
        (
            lambda d: d["wheels"][0]["channels"].update({"r1.circ": "ITIRE_STRAIN_R1.DIAG"}),
            "wheels.0.channels.r1.diag: signal 'ITIRE_STRAIN_R1.DIAG' is mapped to two channels",
        ),
        (
            lambda d: d["wheels"][0]["channels"].update({"r9.circ": "ITIRE_STRAIN_R1.CIRC"}),
            "wheels.0.channels.r9.circ: not a channel",
        ),
        (
            lambda d: d["wheels"][0]["bridge"].update(gauge_factor=-2),
            "wheels.0.bridge.gauge_factor: Input should be greater than 0, got -2",
        ),
        (
            lambda d: d["wheels"][0]["bridge"].update(adc_bits=16.5),
            "wheels.0.bridge.adc_bits: Input should be a valid integer",
        ),
        (lambda d: d["wheels"][0].update(tire="missing.yaml"), "wheels.0.tire: tire file"),
        (lambda d: d["wheels"][0]["zero"].update(mode="auto"), "zero.mode: Input should be 'none'"),
        (
            lambda d: d["wheels"].append(copy.deepcopy(d["wheels"][0])),
            "wheels.1.name: duplicate wheel name 'w1'",
        ),
        (lambda d: d["daq"].update(queue_size=0), "daq.queue_size: Input should be greater than"),
        (lambda d: d["daq"].update(recording={"path": "x.trc"}), "daq.recording: format: expected one of"),
        (lambda d: d.update(storage=3), "storage: expected a mapping"),
        (lambda d: d.update(extra={}), "extra: unknown key"),
        (lambda d: d["bus"].update(interface="nosuch"), "bus.interface: unknown python-can interface"),
    ],
)
def test_errors_name_key_path(edit, message):
    d = _base()
    edit(d)
    with pytest.raises(ConfigError) as ei:
        config_from_dict(d, source="itire.yaml", base_dir=EXAMPLE.parent)
    assert str(ei.value).startswith("itire.yaml: ")
    assert message in str(ei.value)


def test_second_wheel_other_node_and_defaults(tmp_path):
    d = _base()
    w2 = {"name": "rear", "node": 1, "rosettes": [{"name": "r1"}]}
    d["wheels"].append(w2)
    d["daq"]["recording"] = {"path": "rec/cap.asc", "max_bytes": 1000}
    d["wheels"][0]["tire"] = str(EXAMPLE.parent / "tire-table2.yaml")  # absolute: base_dir is tmp
    cfg = config_from_dict(d, source="x", base_dir=tmp_path)
    w = cfg.wheel("rear")
    assert w.channels == ("r1.circ", "r1.diag", "r1.lat")
    assert w.signals == ("ITIRE_STRAIN_R1.CIRC", "ITIRE_STRAIN_R1.DIAG", "ITIRE_STRAIN_R1.LAT")
    assert cfg.daq.recording.format == "asc" and cfg.daq.recording.path == tmp_path / "rec" / "cap.asc"
    d["wheels"][1]["node"] = 0
    with pytest.raises(ConfigError, match=r"wheels\.1\.node: node 0 is already used by wheel 'w1'"):
        config_from_dict(d, source="x", base_dir=EXAMPLE.parent)


def test_bus_keys_not_invented():
    d = _base()
    d["bus"] = {"bitrate": 500000}
    cfg = config_from_dict(d, source="x", base_dir=EXAMPLE.parent)
    assert cfg.bus.bus_kwargs() == {"bitrate": 500000}  # interface/channel left to can.ini / CAN_*


def test_yaml_errors(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("bus: [\n")
    with pytest.raises(ConfigError, match="bad.yaml: not valid YAML"):
        load_config(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "none.yaml")
    p.write_text("- 1\n")
    with pytest.raises(ConfigError, match="bad.yaml: top level: expected a mapping"):
        load_config(p)


def test_python_can_env_used_when_bus_keys_missing(monkeypatch):
    """Keys not in the config come from python-can's own configuration (CAN_* environment)."""
    import can

    d = _base()
    d["bus"] = {}
    cfg = config_from_dict(d, source="x", base_dir=EXAMPLE.parent)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    bus = can.Bus(**cfg.bus.bus_kwargs())
    try:
        assert type(bus).__name__ == "VirtualBus" and bus.channel_info.endswith("from-env")
    finally:
        bus.shutdown()
