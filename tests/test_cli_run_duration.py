"""``itire run --duration S`` counts acquisition only: the clock starts once the service runs."""

from __future__ import annotations

import types
from pathlib import Path

import itire.service
from itire.cli import main

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"
STARTUP_S = 5.0  # a slow start-up (estimator processes, bus open), on a fake clock
TICK_S = 0.1  # the fake main loop's period


def test_duration_starts_after_the_service_started(monkeypatch, tmp_path):
    clock = types.SimpleNamespace(now=0.0)
    ticks = []

    class FakeService:
        def __init__(self, *a, **kw):
            pass

        def install_signal_handlers(self):
            pass

        def start(self):
            clock.now += STARTUP_S
            return self

        def run(self, until=None):
            while not until():
                clock.now += TICK_S
                ticks.append(clock.now)
            return 0

    monkeypatch.setattr(itire.service, "LoggerService", FakeService)
    monkeypatch.setattr("itire.cli.run.time", types.SimpleNamespace(monotonic=lambda: clock.now))
    assert main(["run", "--config", str(EXAMPLE), "--db", str(tmp_path / "x.db"), "--duration", "3"]) == 0
    acquired = ticks[-1] - STARTUP_S
    assert 3.0 - 1e-9 <= acquired <= 3.0 + TICK_S + 1e-9, acquired
