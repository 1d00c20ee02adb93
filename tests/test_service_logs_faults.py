"""itire.service.logs (the log line format) and itire.service.faults (ITIRE_FAULT parsing)."""

from __future__ import annotations

import io
import logging
import re
import time
from pathlib import Path

import pytest

from itire.cli import main
from itire.errors import ConfigError
from itire.service import faults, logs


@pytest.fixture
def captured(monkeypatch):
    """The ``itire`` logger set up by setup_logging, writing into a StringIO."""

    def make(journal: bool) -> io.StringIO:
        if journal:
            monkeypatch.setenv("JOURNAL_STREAM", "8:1234")
        else:
            monkeypatch.delenv("JOURNAL_STREAM", raising=False)
        out = io.StringIO()
        logs.setup_logging(0, stream=out)
        return out

    lg = logging.getLogger("itire")
    saved = (lg.handlers[:], lg.level, lg.propagate)
    yield make
    lg.handlers[:], lg.level, lg.propagate = saved


def test_event_line_with_time_stamp_quoting_and_redaction(captured):
    out = captured(journal=False)
    logs.log_event(
        logging.WARNING,
        "storage",
        rate=1 / 3,
        note="two words",
        empty="",
        url="postgresql://team:hunter2@db/itire",
    )
    line = out.getvalue().strip()
    m = re.fullmatch(r"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3})Z (.*)", line)
    assert m, line
    head = 'level=warning logger=itire.service event=storage rate=0.333333 note="two words" empty=""'
    assert m.group(2).startswith(head)
    assert "hunter2" not in line


def test_journald_gets_the_syslog_priority_instead_of_a_time(captured):
    out = captured(journal=True)
    logs.log_event(logging.ERROR, "failed", reason="x")
    logging.getLogger("itire.daq.reader").info("event=daq kind=gap")
    logging.getLogger("itire.daq.reader").debug("event=per_frame")  # INFO without -v
    assert out.getvalue().splitlines() == [
        "<3>level=error logger=itire.service event=failed reason=x",
        "<6>level=info logger=itire.daq.reader event=daq kind=gap",
    ]


def test_one_line_is_type_and_first_line_without_secrets():
    exc = OSError("cannot reach postgresql://u:s3cret@host/db\nsecond line")
    text = logs.one_line(exc)
    assert text.startswith("OSError: cannot reach postgresql://u:")
    assert "s3cret" not in text and "second" not in text
    assert logs.one_line(RuntimeError()) == "RuntimeError"


def test_fault_plan_parses_every_hook():
    assert faults.parse_faults(None) == faults.FaultPlan()
    assert faults.parse_faults("") == faults.FaultPlan()
    plan = faults.parse_faults("worker-crash@1.5, hang@2,clock-step@0.5:-3600")
    assert plan == faults.FaultPlan(worker_crash_s=1.5, hang_s=2.0, clock_step=(0.5, -3600.0))
    assert faults.parse_faults("hang").hang_s == 0.0


@pytest.mark.parametrize("spec", ["hang@soon", "worker-crash@1s", "clock-step@1", "clock-step@1:+1h"])
def test_malformed_fault_names_the_entry(spec):
    with pytest.raises(ConfigError, match=r"^ITIRE_FAULT: '"):
        faults.parse_faults(spec)


@pytest.mark.parametrize("spec", ["no-such-fault@3", "hang@1,worker_crash@2", "clock-step@1:+5, hang2"])
def test_unknown_fault_name_is_refused_with_the_known_names(spec):
    bad = next(p.strip() for p in spec.split(",") if p.strip().partition("@")[0] not in faults.FAULT_NAMES)
    with pytest.raises(ConfigError) as exc:
        faults.parse_faults(spec)
    msg = str(exc.value)
    assert msg.startswith(f"ITIRE_FAULT: {bad!r}: unknown fault")
    assert all(name in msg for name in faults.FAULT_NAMES)


def test_trailing_comma_and_spaces_are_not_unknown_faults():
    assert faults.parse_faults(" hang@2 , ") == faults.FaultPlan(hang_s=2.0)


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("no-such-fault@3", "ITIRE_FAULT: 'no-such-fault@3': unknown fault 'no-such-fault' (known: "),
        ("worker-crash@x", "ITIRE_FAULT: 'worker-crash@x': expected worker-crash@SECONDS"),
    ],
)
def test_itire_run_refuses_a_bad_fault_plan_before_storing(spec, expected, monkeypatch, tmp_path, capsys):
    """Through the CLI: one line on stderr, exit 2, no traceback, no database created."""
    monkeypatch.setenv("ITIRE_FAULT", spec)
    config = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"
    db = tmp_path / "x.db"
    argv = ["run", "--config", str(config), "--db", str(db), "--simulate", "drive-demo", "--duration", "1"]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2
    assert err.strip().splitlines() == [err.strip()] and expected in err and "Traceback" not in err
    assert not db.exists()


def test_wall_clock_step_and_back(monkeypatch):
    monkeypatch.setattr(time, "time", time.time)
    monkeypatch.setattr(time, "time_ns", time.time_ns)
    faults.step_wall_clock(3600.0)
    assert 3599.0 < time.time() - faults.REAL_TIME() < 3601.0
    assert 3599e9 < time.time_ns() - faults.REAL_TIME_NS() < 3601e9
