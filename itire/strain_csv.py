"""The strain CSV contract: read, validate and write.

A header row; ``time_s`` in seconds, strictly increasing; optional ``angle_rad`` (the
reference rosette's angle from the contact-patch centre in the direction of rotation,
wrapped to [-pi, pi)); every other column one strain channel in microstrain, tension
positive, named ``<rosette>.<grid>``. Errors name the file, the column and the row
(1-based data row, the header is line 1, so data row k is on line k + 1).
"""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from itire.errors import DataError
from itire.fileio import atomic_path
from itire.records import StrainRecord

CHANNEL_RE = re.compile(r"^[A-Za-z0-9_-]+\.[A-Za-z0-9_-]+$")
RESERVED = ("time_s", "angle_rad")


def read_strain_csv(path: str | Path) -> StrainRecord:
    p = Path(path)
    try:
        with p.open(newline="") as fh:
            header_line = fh.readline()
            body = fh.read()
    except OSError as exc:
        raise DataError(f"{p}: cannot read: {exc.strerror or exc}") from None
    header = [h.strip() for h in next(csv.reader([header_line]), [])]
    if not header or header == [""]:
        raise DataError(f"{p}: empty file (expected a header row with time_s)")
    if "time_s" not in header:
        raise DataError(f"{p}: no 'time_s' column in the header ({', '.join(header)})")
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise DataError(f"{p}: duplicate column(s) {', '.join(dup)}")
    channels = [h for h in header if h not in RESERVED]
    for name in channels:
        if not CHANNEL_RE.match(name):
            raise DataError(
                f"{p}: column {name!r}: a strain channel must be named <rosette>.<grid> (e.g. r1.circ)"
            )
    if not channels:
        raise DataError(f"{p}: no strain channel column (expected e.g. r1.circ)")
    data = _parse_body(p, body, len(header))
    if data.shape[0] == 0:
        raise DataError(f"{p}: no data rows")
    bad = ~np.isfinite(data)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DataError(f"{p}: column {header[col]!r}, row {row + 1}: not a finite number")
    t = data[:, header.index("time_s")]
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise DataError(
            f"{p}: column 'time_s', row {k + 1}: time not strictly increasing ({t[k - 1]!r} then {t[k]!r})"
        )
    angle = data[:, header.index("angle_rad")] if "angle_rad" in header else None
    if angle is not None and (np.any(angle < -np.pi - 1e-9) or np.any(angle > np.pi + 1e-9)):
        k = int(np.flatnonzero((angle < -np.pi - 1e-9) | (angle > np.pi + 1e-9))[0])
        raise DataError(f"{p}: column 'angle_rad', row {k + 1}: {angle[k]!r} outside [-pi, pi)")
    strain = data[:, [header.index(c) for c in channels]]
    return StrainRecord(
        time_s=np.ascontiguousarray(t),
        strain_ue=np.ascontiguousarray(strain),
        channels=tuple(channels),
        angle_rad=None if angle is None else np.ascontiguousarray(angle),
        source=str(p),
    )


def _parse_body(p: Path, body: str, ncols: int) -> np.ndarray:
    if not body.strip():
        return np.empty((0, ncols))
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=",", dtype=float, ndmin=2)
    except ValueError:
        # Find the offending row for a precise message.
        for k, line in enumerate(body.splitlines(), start=1):
            if not line.strip():
                continue
            cells = line.split(",")
            if len(cells) != ncols:
                raise DataError(f"{p}: row {k}: {len(cells)} fields, expected {ncols}") from None
            for j, cell in enumerate(cells):
                try:
                    float(cell)
                except ValueError:
                    raise DataError(f"{p}: row {k}, field {j + 1}: not a number: {cell.strip()!r}") from None
        raise DataError(f"{p}: cannot parse as numbers") from None
    if data.shape[1] != ncols:
        raise DataError(f"{p}: {data.shape[1]} fields per row, header has {ncols}")
    return data


def write_strain_csv(record: StrainRecord, path: str | Path, precision: int = 6) -> None:
    """Write atomically (temporary file renamed into place): never a half-written file."""
    cols = ["time_s"] + (["angle_rad"] if record.angle_rad is not None else []) + list(record.channels)
    parts = [record.time_s[:, None]]
    if record.angle_rad is not None:
        parts.append(record.angle_rad[:, None])
    parts.append(record.strain_ue)
    data = np.hstack(parts)
    fmt = (
        ["%.9f"]
        + (["%.9f"] if record.angle_rad is not None else [])
        + [f"%.{precision}f"] * len(record.channels)
    )
    write_table_atomic(path, cols, data, fmt)


def write_table_atomic(
    path: str | Path, columns: Sequence[str], data: np.ndarray, fmt: Iterable[str]
) -> None:
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        fh.write(",".join(columns) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt=list(fmt))
