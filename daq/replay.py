"""Replay a CAN capture (every format ``can.LogReader`` reads: BLF, ASC, candump .log, MF4, PEAK
.trc, python-can's CSV and SQLite, and each gzip-compressed) through the live decode path.

The frames go, in batches of ``daq.batch_size``, through the same
:class:`itire.daq.assembler.FrameProcessor` as live acquisition (decode, gap/duplicate/order
detection, conversion, counter timing anchored to the log's timestamps), so a recording
gives the same samples as the live stream did.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from itire.daq.assembler import FrameProcessor
from itire.errors import DataError
from itire.records import DaqEvent, SampleBlock, StrainRecord


def capture_suffixes() -> tuple[str, ...]:
    """The capture suffixes python-can's ``can.LogReader`` reads (``.asc``, ``.blf``, ``.csv``,
    ``.db``, ``.log``, ``.mf4``, ``.trc``, plugins), each also gzip-compressed (``.asc.gz``)."""
    from can.io.player import MESSAGE_READERS

    plain = tuple(sorted(MESSAGE_READERS))
    return plain + tuple(s + ".gz" for s in plain)


def capture_suffix(path: str | Path) -> str | None:
    """The capture suffix of ``path`` (``".blf"``, ``".log.gz"``; lower case) when python-can
    reads it, else None."""
    suffixes = [x.lower() for x in Path(path).suffixes]
    if not suffixes:
        return None
    key = "".join(suffixes[-2:]) if suffixes[-1] == ".gz" else suffixes[-1]
    return key if key in capture_suffixes() else None


@dataclass(frozen=True, slots=True)
class Replay:
    """Everything a replay produced: blocks per wheel, events and counters."""

    blocks: dict[str, list[SampleBlock]]
    events: tuple[DaqEvent, ...]
    counters: dict[str, int]
    source: str

    def record(self, wheel: str) -> StrainRecord:
        return blocks_to_record(self.blocks[wheel], f"{self.source}:{wheel}")


def blocks_to_record(blocks: list[SampleBlock], source: str = "") -> StrainRecord:
    """Concatenate a wheel's blocks into a StrainRecord (times jump across gaps; ``angle_rad``
    only when every block carries it)."""
    if not blocks:
        raise DataError(f"{source}: no complete samples decoded")
    t = np.concatenate([b.time_s for b in blocks])
    s = np.concatenate([b.strain_ue for b in blocks])
    ang = None
    if all(b.angle_rad is not None for b in blocks):
        ang = np.concatenate([b.angle_rad for b in blocks])
    return StrainRecord(time_s=t, strain_ue=s, channels=blocks[0].channels, angle_rad=ang, source=source)


def rotated_files(base: str | Path) -> list[Path]:
    """The files of a rotating recording (``can.SizedRotatingLogger``) in time order: the rolled-over
    ``<stem>_<time>_#NNN<suffix>`` files by their counter, then the current ``base``."""
    base = Path(base)

    def key(p: Path):
        tail = p.stem.rsplit("_#", 1)
        return int(tail[1]) if len(tail) == 2 and tail[1].isdigit() else -1

    rolled = sorted(base.parent.glob(f"{base.stem}_*_#*{base.suffix}"), key=key)
    return rolled + ([base] if base.is_file() else [])


def replay_capture(path: str | Path | list, config) -> Replay:
    """Decode a capture file (or several, in order: e.g. :func:`rotated_files`) for every wheel
    of ``config`` (an :class:`itire.config.Config`)."""
    paths = [Path(p) for p in path] if isinstance(path, list | tuple) else [Path(path)]
    proc = FrameProcessor(config.wheels, config.contract(), config.daq.reorder_window)
    blocks: dict[str, list[SampleBlock]] = {w.name: [] for w in config.wheels}
    size = config.daq.batch_size

    def run(frames):
        for b in proc.process(frames):
            blocks[b.wheel].append(b)

    for p in paths:
        _read_file(p, run, size)
    for b in proc.flush():
        blocks[b.wheel].append(b)
    return Replay(blocks, tuple(proc.events), proc.counters(), ",".join(str(p) for p in paths))


def _read_file(p: Path, run, size: int) -> None:
    import can

    if not p.is_file():
        raise DataError(f"{p}: no such capture file")
    batch: list[tuple] = []
    try:
        reader = can.LogReader(str(p))
    except Exception as exc:  # the readers check headers here: BLFParseError, struct.error, OSError, ...
        raise DataError(f"{p}: cannot read the capture: {_what(exc)}") from None
    try:
        for msg in reader:
            batch.append((msg.timestamp, msg.arbitration_id, msg.dlc, bytes(msg.data), msg.is_error_frame))
            if len(batch) >= size:
                run(batch)
                batch = []
    except DataError:
        raise
    except Exception as exc:  # a corrupt log: the readers raise assorted types
        raise DataError(f"{p}: cannot read the capture: {_what(exc)}") from None
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    run(batch)


def _what(exc: BaseException) -> str:
    name = type(exc).__name__
    if name == "error":  # struct.error, zlib.error: say whose
        name = f"{type(exc).__module__}.error"
    return f"{name}: {exc}"


def read_capture(path: str | Path, config) -> dict[str, StrainRecord]:
    """``{wheel: StrainRecord}`` of a capture; wheels without any sample are left out (an
    empty capture is a DataError)."""
    rep = replay_capture(path, config)
    out = {w: rep.record(w) for w, bl in rep.blocks.items() if bl}
    if not out:
        raise DataError(f"{path}: no frames of the configured nodes ({', '.join(rep.blocks)}) in the capture")
    return out


def capture_segments(path: str | Path, config) -> list[tuple[str, StrainRecord]]:
    """``[(wheel, record), ...]``: one record per contiguous run of samples (a new one after each gap),
    so a revolution a gap falls in is never estimated across it."""
    rep = replay_capture(path, config)
    out: list[tuple[str, StrainRecord]] = []
    for wheel, blocks in rep.blocks.items():
        run: list[SampleBlock] = []
        for b in blocks:
            if b.gap_before and run:
                out.append((wheel, blocks_to_record(run, f"{rep.source}:{wheel}")))
                run = []
            run.append(b)
        if run:
            out.append((wheel, blocks_to_record(run, f"{rep.source}:{wheel}")))
    if not out:
        raise DataError(f"{path}: no frames of the configured nodes ({', '.join(rep.blocks)}) in the capture")
    return out
