"""The strain CSV contract: read, validate and write.

A header row; ``time_s`` in seconds, strictly increasing; optional ``angle_rad`` (the
reference rosette's angle from the contact-patch centre in the direction of rotation; any
finite angle, wrapped to [-pi, pi) on reading); every other column one strain channel in
microstrain, tension positive, named ``<rosette>.<grid>``. UTF-8 text. Errors name the file,
the column and the row (1-based data row, the header is line 1, so data row k is on line k + 1).

Plausibility (``docs/input-ranges.md``): the sample rate (1 / median ``time_s`` step) must lie in
:data:`SAMPLE_RATE_RANGE_HZ` (a ``time_s`` written in milli- or microseconds is caught here),
and every strain value within +/- :data:`MAX_STRAIN_UE` microstrain (10 % strain; the bridge
saturates near 11 600 microstrain).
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
#: accepted sample rate of a strain CSV, Hz
SAMPLE_RATE_RANGE_HZ = (10.0, 200_000.0)
#: largest accepted absolute strain, microstrain
MAX_STRAIN_UE = 1e5


def read_strain_csv(path: str | Path) -> StrainRecord:
    p = Path(path)
    from itire.schema import read_text

    text = read_text(p, "strain CSV", DataError, limit=1 << 31)
    header_line, _, body = text.partition("\n")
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
            f"{p}: column 'time_s', row {k + 1}: time not strictly increasing "
            f"({float(t[k - 1])!r} then {float(t[k])!r})"
        )
    rate = 1.0 / float(np.median(steps)) if steps.size else None
    lo, hi = SAMPLE_RATE_RANGE_HZ
    if rate is not None and not lo <= rate <= hi:
        raise DataError(
            f"{p}: column 'time_s': implausible sample rate {rate:.4g} Hz (median step {1 / rate:.4g} s; "
            f"expected {lo:g} to {hi:g} Hz): time_s must be in seconds"
        )
    angle = data[:, header.index("angle_rad")] if "angle_rad" in header else None
    if angle is not None:
        # any finite angle, wrapped to [-pi, pi) (values within rounding of +/-pi are kept as written)
        out = np.abs(angle) > np.pi + 1e-6
        if out.any():
            angle = np.where(out, np.mod(angle + np.pi, 2 * np.pi) - np.pi, angle)
    cols = [header.index(c) for c in channels]
    big = np.abs(data[:, cols]) > MAX_STRAIN_UE
    if big.any():
        row, j = np.argwhere(big)[0]
        raise DataError(
            f"{p}: column {channels[j]!r}, row {row + 1}: strain {float(data[row, cols[j]]):.6g} ue outside "
            f"+/-{MAX_STRAIN_UE:g} ue (strain columns are in microstrain)"
        )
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
