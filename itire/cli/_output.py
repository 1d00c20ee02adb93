"""Rows on stdout or in a file: one table formatter, CSV and JSON, all streaming.

Rows are mappings (``Estimate.as_row()``, the dicts of :mod:`itire.storage.query`); the column
names are the data's own (``speed_mps``, ``residual_ue``), in every format. In the table, numbers
are right-aligned and text left-aligned; a column of floats gets one number of decimals, enough
for 6 significant digits of its largest value, so that the decimal points line up (outside
1e-4..1e6, and in columns mixing numbers and text, floats are printed with ``%.6g``);
missing values (None, NaN) are empty cells in the table and in CSV and ``null`` in JSON. CSV
cells carry full precision (the shortest ``repr`` that round-trips).

Every writer takes an iterable and pulls the first row before it writes anything, so an error
raised while fetching (an unknown session, say) leaves the output empty. The table sets its
column widths from the first :data:`WIDTH_ROWS` rows and then streams (a wider cell later on
just widens its own line).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import numbers
from collections.abc import Iterable, Iterator, Mapping, Sequence
from typing import Any, TextIO

FORMATS = ("table", "csv", "json")
FORMAT_HELP = (
    "output format: an aligned table for reading (default), CSV (full precision, empty cells "
    "for missing values) or JSON (a list of objects, null for missing values)"
)
#: the table's column widths are measured on this many rows
WIDTH_ROWS = 1000
NO_ROWS = "(no rows)"

Row = Mapping[str, Any]


def _missing(v: Any) -> bool:
    return v is None or (isinstance(v, float) and not math.isfinite(v))


def _number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def cell(v: Any) -> str:
    """A table cell: empty for None/NaN, floats to 6 significant digits, the rest as ``str``."""
    if _missing(v):
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def exact(v: Any) -> str:
    """A CSV cell: empty for None/NaN/inf, else ``str`` (floats: shortest round-trip repr)."""
    return "" if _missing(v) else str(v)


def json_value(v: Any) -> Any:
    """JSON-ready: non-finite floats become None, containers recursively."""
    if isinstance(v, float):
        return None if not math.isfinite(v) else v
    if isinstance(v, Mapping):
        return {str(k): json_value(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_value(x) for x in v]
    return v


def _decimals(values: Iterable[Any]) -> int | None:
    """Decimals for a column of floats: 6 significant digits of the largest magnitude."""
    mags = [abs(v) for v in values if isinstance(v, float) and math.isfinite(v) and v != 0.0]
    if not mags:
        return None
    top = max(mags)
    if not 1e-4 <= top < 1e6:
        return None
    return max(0, 5 - math.floor(math.log10(top)))


def _fixed(v: Any, decimals: int | None) -> str:
    if decimals is not None and isinstance(v, float) and math.isfinite(v):
        return f"{v:.{decimals}f}"
    return cell(v)


def _columns(first: Row, columns: Sequence[str] | None) -> list[str]:
    return list(columns) if columns is not None else list(first.keys())


def write_table(
    rows: Iterable[Row], out: TextIO, columns: Sequence[str] | None = None, *, width_rows: int = WIDTH_ROWS
) -> int:
    """Print ``rows`` as an aligned table (header = column names); returns the row count."""
    it = iter(rows)
    head = list(itertools.islice(it, width_rows))
    if not head:
        print(NO_ROWS, file=out)
        return 0
    cols = _columns(head[0], columns)
    values = [[r.get(c) for c in cols] for r in head]
    # a column is numeric when every value in it that is present is a number
    numeric = [
        any(_number(row[i]) for row in values) and all(_missing(row[i]) or _number(row[i]) for row in values)
        for i in range(len(cols))
    ]
    decimals = [_decimals(row[i] for row in values) if numeric[i] else None for i in range(len(cols))]

    def texts_of(row: Sequence[Any]) -> list[str]:
        return [_fixed(v, d) for v, d in zip(row, decimals, strict=True)]

    cells = [texts_of(row) for row in values]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]

    def line(texts: Sequence[str], right: Sequence[bool]) -> str:
        return "  ".join(
            t.rjust(w) if r else t.ljust(w) for t, w, r in zip(texts, widths, right, strict=True)
        ).rstrip()

    print(line(cols, numeric), file=out)
    for row, texts in zip(values, cells, strict=True):
        print(line(texts, [_number(v) for v in row]), file=out)
    n = len(head)
    for r in it:
        row = [r.get(c) for c in cols]
        print(line(texts_of(row), [_number(v) for v in row]), file=out)
        n += 1
    return n


def format_table(rows: Iterable[Row], columns: Sequence[str] | None = None) -> str:
    """:func:`write_table` into a string (without the final newline)."""
    import io

    buf = io.StringIO()
    write_table(rows, buf, columns)
    return buf.getvalue().rstrip("\n")


def write_csv(rows: Iterable[Row], out: TextIO, columns: Sequence[str] | None = None) -> int:
    """CSV with a header row (nothing at all for no rows); returns the row count."""
    it = iter(rows)
    first = next(it, None)
    if first is None:
        return 0
    cols = _columns(first, columns)
    w = csv.writer(out, lineterminator="\n")
    w.writerow(cols)
    n = 0
    for r in itertools.chain([first], it):
        w.writerow([exact(r.get(c)) for c in cols])
        n += 1
    return n


def write_json(rows: Iterable[Row], out: TextIO, columns: Sequence[str] | None = None) -> int:
    """A JSON list of objects, one per line; returns the row count."""
    n = 0
    for r in rows:
        d = r if columns is None else {c: r.get(c) for c in columns}
        out.write("[\n" if n == 0 else ",\n")
        out.write(json.dumps(json_value(dict(d)), default=str, allow_nan=False, ensure_ascii=False))
        n += 1
    out.write("\n]\n" if n else "[]\n")
    return n


WRITERS = {"table": write_table, "csv": write_csv, "json": write_json}


def write_rows(rows: Iterable[Row], fmt: str, out: TextIO, columns: Sequence[str] | None = None) -> int:
    """Write ``rows`` in format ``fmt`` (one of :data:`FORMATS`); returns the row count."""
    return WRITERS[fmt](rows, out, columns)


class Limited:
    """Iterate over at most ``limit`` rows (None: all); ``truncated`` tells whether more followed.

    Give it ``limit + 1`` rows from the source: the extra row tells that the limit was reached.
    """

    def __init__(self, rows: Iterable[Row], limit: int | None) -> None:
        self._rows, self.limit, self.truncated = rows, limit, False

    def __iter__(self) -> Iterator[Row]:
        for i, r in enumerate(self._rows):
            if self.limit is not None and i >= self.limit:
                self.truncated = True
                return
            yield r
