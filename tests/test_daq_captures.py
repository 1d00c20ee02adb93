"""Captures in every format python-can's LogReader reads replay through the live decode path
(PEAK .trc, gzip-compressed .asc.gz/.log.gz/.blf.gz), written here with
python-can's own writers; corrupt captures are one clean line naming the file, exit 2, nothing
stored (issue 11; issue 10 item 8)."""

from __future__ import annotations

import dataclasses
import gzip
import shutil
import sqlite3
from pathlib import Path

import can
import numpy as np
import pytest

from itire.cli import main
from itire.config import load_config
from itire.daq.replay import capture_suffix, replay_capture
from itire.simulator.generate import simulate
from itire.simulator.node import node_frames, write_log
from itire.simulator.scenario import load_scenario

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "itire.yaml"


@pytest.fixture(scope="module")
def frames():
    sc = load_scenario("paper-test-1")
    segs = tuple(dataclasses.replace(s, revolutions=2) for s in sc.segments[:2])
    sc = dataclasses.replace(sc, segments=segs)
    return node_frames(simulate(sc, seed=0))


def _write(frames, path: Path) -> None:
    w = can.Logger(str(path))  # python-can picks the writer (and gzip) from the suffix
    try:
        for m in frames.messages(t0=1_700_000_000.0):
            w.on_message_received(m)
    finally:
        w.stop()


@pytest.mark.parametrize("suffix", [".trc", ".asc.gz", ".log.gz", ".blf.gz"])
def test_every_logreader_format_replays_like_blf(frames, tmp_path, suffix):
    cfg = load_config(EXAMPLE)
    ref = tmp_path / "ref.blf"
    write_log(frames, ref)
    path = tmp_path / f"cap{suffix}"
    if suffix == ".blf.gz":  # python-can has no gzip BLF writer: compress the BLF file
        with open(ref, "rb") as src, gzip.open(path, "wb") as dst:
            shutil.copyfileobj(src, dst)
    else:
        _write(frames, path)
    assert capture_suffix(path) == suffix
    a, b = replay_capture(ref, cfg), replay_capture(path, cfg)
    assert a.counters["w1.samples"] > 0 and b.counters == a.counters
    ra, rb = a.record("w1"), b.record("w1")
    np.testing.assert_array_equal(rb.strain_ue, ra.strain_ue)
    np.testing.assert_allclose(rb.time_s - rb.time_s[0], ra.time_s - ra.time_s[0], atol=2e-4)  # .trc: 0.1 ms
    out = tmp_path / "est.csv"
    assert main(["estimate", "--input", str(path), "--config", str(EXAMPLE), "--out", str(out)]) == 0
    assert out.read_text().count("\n") > 1


@pytest.mark.parametrize(
    "name,content",
    [("empty.blf", b""), ("random.blf", bytes(np.random.default_rng(1).integers(0, 256, 4000, np.uint8))),
     ("short.blf", b"LOGG\x90\x00\x00\x00"), ("random.asc.gz", b"\x1f\x8b\x08garbage"),
     ("random.mf4", bytes(np.random.default_rng(2).integers(0, 256, 4000, np.uint8))),
     ("binary.trc", bytes(np.random.default_rng(3).integers(128, 256, 4000, np.uint8))),
     ("binary.log", bytes(np.random.default_rng(4).integers(128, 256, 4000, np.uint8)))],
)  # fmt: skip
def test_corrupt_capture_is_one_line_exit_2_nothing_stored(tmp_path, capsys, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    db = tmp_path / "s.db"
    code = main(["estimate", "--input", str(path), "--config", str(EXAMPLE), "--db", str(db)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and str(path) in err and "Traceback" not in err
    if db.exists():  # nothing stored
        with sqlite3.connect(db) as c:
            assert c.execute("SELECT count(*) FROM sessions").fetchone()[0] == 0
