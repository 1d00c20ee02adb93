"""Progress bars: on stderr only when it is a terminal, never with --no-progress or under
systemd, nothing (and no error) without tqdm; the estimator reports every revolution."""

from __future__ import annotations

import argparse
import dataclasses
import io
import os
import sys

import pytest

from itire.cli import _progress


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def _ns(**kw) -> argparse.Namespace:
    return argparse.Namespace(**{"no_progress": False, **kw})


def test_shown_only_on_a_terminal_and_not_with_no_progress(monkeypatch):
    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    monkeypatch.delenv("INVOCATION_ID", raising=False)
    assert _progress.enabled(_ns(), Tty())
    assert not _progress.enabled(_ns(no_progress=True), Tty())
    assert not _progress.enabled(_ns(), io.StringIO())  # a pipe or a file


def test_silent_under_systemd(monkeypatch, tmp_path):
    log = open(tmp_path / "journal", "w")  # stands for the journal stream systemd connects
    st = os.fstat(log.fileno())
    env = {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
    assert _progress.under_systemd(log, env)
    other = open(tmp_path / "other", "w")
    assert not _progress.under_systemd(other, env)  # JOURNAL_STREAM inherited, stderr elsewhere
    monkeypatch.setattr(sys, "stdin", io.StringIO())  # a service: stdin is /dev/null
    assert _progress.under_systemd(other, {"INVOCATION_ID": "0123abcd"})
    monkeypatch.setattr(sys, "stdin", Tty())  # a shell in a terminal systemd started
    assert not _progress.under_systemd(other, {"INVOCATION_ID": "0123abcd"})
    log.close()
    other.close()


def test_the_bar_draws_on_stderr_and_counts(monkeypatch):
    err = Tty()
    monkeypatch.setattr(sys, "stderr", err)
    with _progress.Bar(True, "estimate", "rev") as bar:
        assert bar.active
        bar.planned(4)
        assert list(bar.wrap(["a", "b"])) == ["a", "b"]  # a list: its length joins the total
        bar.done(2)
        assert (bar._bar.n, bar._bar.total) == (4, 6)
    assert "estimate" in err.getvalue() and "rev" in err.getvalue()


def test_without_tqdm_there_is_no_bar_and_no_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)  # import tqdm raises ImportError
    err = Tty()
    monkeypatch.setattr(sys, "stderr", err)
    with _progress.Bar(True, "report") as bar:
        assert not bar.active
        bar.planned(3)
        assert list(bar.wrap(range(3))) == [0, 1, 2]
        bar.done()
    assert err.getvalue() == ""


class Sink:
    def __init__(self) -> None:
        self.planned_n = 0
        self.done_n = 0

    def planned(self, n: int) -> None:
        self.planned_n += n

    def done(self, n: int = 1) -> None:
        self.done_n += n
        assert self.done_n <= self.planned_n  # never ahead of what was announced


@pytest.mark.parametrize("method", ["frtm-fit", "sbfe"])
def test_the_estimator_reports_every_revolution(method):
    from itire.estimator.pipeline import estimate_record, revolution_progress
    from itire.simulator.generate import simulate
    from itire.simulator.scenario import Segment, load_scenario

    sc = load_scenario("paper-test-1")
    sim = simulate(dataclasses.replace(sc, segments=(Segment(4, 500.0, 10 / 3.6, 0.02),)), seed=0)
    sink = Sink()
    with revolution_progress(sink):
        rows = estimate_record(sim.record, sc.tire, method=method, channels=["r1.circ", "r2.circ"])
    sensor_rows = [e for e in rows if e.channel != "fused"]
    assert sink.planned_n == sink.done_n == len(sensor_rows) > 0
    before = sink.done_n
    estimate_record(sim.record, sc.tire, method=method, channels=["r1.circ"])
    assert sink.done_n == before  # outside the context nothing reaches the sink


@pytest.mark.parametrize("no_progress", [False, True])
def test_sync_counts_sessions_on_the_shared_bar(monkeypatch, tmp_path, capsys, no_progress):
    from builders import storage_estimate

    from itire.cli import main
    from itire.storage.api import store_offline_run

    monkeypatch.delenv("JOURNAL_STREAM", raising=False)
    monkeypatch.delenv("INVOCATION_ID", raising=False)
    car = tmp_path / "car.db"
    for k in range(3):
        src = tmp_path / f"run{k}.csv"
        src.write_text("time_s\n")
        store_offline_run(car, src, [storage_estimate(i) for i in range(5)])
    err = Tty()
    monkeypatch.setattr(sys, "stderr", err)
    args = ["sync", "--from", str(car), "--to", str(tmp_path / "fleet.db")]
    assert main(args + (["--no-progress"] if no_progress else [])) == 0
    assert "sync: 3 sessions (3 copied" in capsys.readouterr().out
    if no_progress:
        assert err.getvalue() == ""
    else:
        drawn = err.getvalue()  # the bar of itire.cli._progress: the sessions are its total
        assert "sync:" in drawn and "0/3" in drawn and "session/s" in drawn
