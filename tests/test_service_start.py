"""Start-up failures: names too long for the database, a bus that does not open, and an
estimator child that must never keep the process alive."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest

from itire.config import config_from_dict
from itire.errors import ConfigError, DaqError
from itire.service import LoggerService, ServiceOptions

REPO = Path(__file__).resolve().parents[1]


def config(tmp_path, **wheel):
    data = {
        "bus": {"interface": "virtual", "channel": "start-test"},
        "wheels": [{"name": "w1", "node": 0, **wheel}],
        "storage": {"database": str(tmp_path / "t.db")},
        "estimator": {"workers": 0},
    }
    return config_from_dict(data, source="start.yaml", base_dir=tmp_path)


def sessions(db: Path):
    if not db.exists():
        return []
    con = sqlite3.connect(db)
    try:
        return con.execute("SELECT id, status FROM sessions").fetchall()
    except sqlite3.OperationalError:  # no schema yet
        return []
    finally:
        con.close()


def test_a_rosette_name_too_long_for_the_columns_is_a_config_error(tmp_path):
    long = "front_left_inner_liner_rosette_A"  # 32 characters: its channel "<name>.circ" needs 37
    # refused where the configuration is read (the schema bounds a rosette name so that its
    # channel names fit the 32-character columns), before any service, bus or database exists
    with pytest.raises(ConfigError, match=r"wheels\.0\.rosettes\.0\.name: String should have at most 27"):
        config(tmp_path, rosettes=[{"name": long, "mount_angle_deg": 0.0}])
    assert not (tmp_path / "t.db").exists()


def test_a_failed_start_leaves_no_session_per_restart(tmp_path):
    def broken_bus():
        raise OSError(19, "No such device")

    for _ in range(3):  # three restarts by systemd
        svc = LoggerService(config(tmp_path), bus_factory=broken_bus,
                            options=ServiceOptions(status_path=tmp_path / "status.json"))  # fmt: skip
        with pytest.raises(DaqError, match="cannot open the CAN bus"):
            svc.start()
    assert sessions(tmp_path / "t.db") == []


CHILD = textwrap.dedent(
    """
    import sys
    from itire.config import config_from_dict
    from itire.service.estimation import ProcessBackend, parse_estimator_settings
    cfg = config_from_dict({"bus": {"interface": "virtual", "channel": "x"},
                            "wheels": [{"name": "w1", "node": 0}], "storage": {"database": "x.db"}},
                           source="c.yaml")
    b = ProcessBackend(cfg, parse_estimator_settings({}), lambda *a: None)
    b.start()
    print(b.proc.pid, flush=True)
    raise OSError(28, "No space left on device")  # the main thread dies without closing the backend
    """
)


def test_the_estimator_child_never_keeps_the_process_alive(tmp_path):
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, cwd=tmp_path,
                       timeout=90)  # fmt: skip
    took = time.monotonic() - t0
    assert r.returncode == 1 and "No space left on device" in r.stderr
    pid = int(r.stdout.split()[0])
    assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()
    assert took < 60, took  # it ended (multiprocessing's exit handler would wait for ever)


def test_the_schema_name_bounds_fit_the_storage_columns(tmp_path):
    """The longest wheel and rosette names the configuration accepts fit the storage columns
    (the start-up check finds nothing); one character more is refused by the schema."""
    from itire.storage.api import name_width_problems

    wheel, rosette = "w" * 32, "r" * 27
    cfg = config(tmp_path, name=wheel, rosettes=[{"name": rosette, "mount_angle_deg": 0.0}])
    (w,) = cfg.wheels
    assert name_width_problems({w.name: list(w.channels)}) == []
    for kw in ({"name": wheel + "w"}, {"rosettes": [{"name": rosette + "r", "mount_angle_deg": 0.0}]}):
        with pytest.raises(ConfigError, match="String should have at most"):
            config(tmp_path, **kw)


def test_an_estimator_process_that_cannot_start_is_the_error_reported(tmp_path, monkeypatch):
    """The child's start failing (no fork, a spawn refused) is the error the start raises, not a
    later one from tearing down the threads that never started; no session is left behind."""
    import multiprocessing.context as mpc

    def refuse(self):
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(mpc.SpawnProcess, "start", refuse)
    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": "start-test-proc"},
            "wheels": [{"name": "w1", "node": 0}],
            "storage": {"database": str(tmp_path / "t.db")},
            "estimator": {"workers": 1},
        },
        source="start.yaml",
        base_dir=tmp_path,
    )
    kwargs = cfg.bus.bus_kwargs()
    svc = LoggerService(cfg, bus_factory=lambda: can.Bus(**kwargs),
                        options=ServiceOptions(status_path=tmp_path / "status.json"))  # fmt: skip
    with pytest.raises(OSError, match="Cannot allocate memory"):
        svc.start()
    assert sessions(tmp_path / "t.db") == []
