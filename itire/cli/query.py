"""``itire query``: sessions, revolutions, alerts, events, summary and compare from a database.

    itire query sessions|revolutions|alerts|events|summary|compare --db PATH|URL
        [--session N] [--wheel W] [--since T] [--until T] [--format table|csv|json]

T is ISO-8601 (UTC unless zoned) or seconds (on the session's time axis; epoch seconds for
``sessions``). Output goes to stdout; a database that cannot be opened, an unknown session
or wheel, or a malformed time is a one-line error and exit code 2.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

WHAT = ("sessions", "revolutions", "alerts", "events", "summary", "compare")


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "query",
        help="query a database of sessions, revolutions, alerts and events",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("what", choices=WHAT, help="what to list or compute")
    p.add_argument("--db", required=True, metavar="PATH|URL", help="SQLite file or SQLAlchemy URL")
    p.add_argument(
        "--session", type=int, action="append", metavar="N", help="session id (repeat for compare)"
    )
    p.add_argument("--wheel", metavar="W", help="wheel name")
    p.add_argument("--channel", metavar="C", help="channel (summary: default fused, else the first)")
    p.add_argument("--tire", metavar="ID", help="tire identity (sessions, compare)")
    p.add_argument("--since", metavar="T", help="from time T (ISO-8601 or seconds)")
    p.add_argument("--until", metavar="T", help="until time T (ISO-8601 or seconds)")
    p.add_argument("--state", choices=("open", "cleared"), help="alerts: only this state")
    p.add_argument("--kind", help="events: only this kind")
    p.add_argument("--limit", type=int, metavar="N", help="at most N rows")
    p.add_argument(
        "--bins", type=int, default=20, metavar="N", help="summary: load-spectrum bins (default 20)"
    )
    p.add_argument("--format", choices=("table", "csv", "json"), default="table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.analysis import summary
    from itire.errors import InputError
    from itire.storage import query as q
    from itire.storage.db import open_database

    if args.limit is not None and args.limit < 0:
        raise InputError("--limit: must be >= 0")
    if args.bins < 1:
        raise InputError("--bins: must be >= 1")
    since = q.parse_time(args.since, "--since")
    until = q.parse_time(args.until, "--until")
    sessions = args.session or []
    if len(sessions) > 1 and args.what != "compare":
        raise InputError(f"--session: give one session for {args.what} (several only for compare)")
    session = sessions[0] if sessions else None
    engine = open_database(args.db, create=False)
    try:
        common = {"wheel": args.wheel, "since": since, "until": until}
        if args.what == "sessions":
            rows = q.list_sessions(engine, session=session, tire=args.tire, **common)
        elif args.what == "revolutions":
            rows = q.list_revolutions(
                engine, session=session, channel=args.channel, limit=args.limit, **common
            )
        elif args.what == "alerts":
            rows = q.list_alerts(engine, session=session, state=args.state, limit=args.limit, **common)
        elif args.what == "events":
            rows = q.list_events(engine, session=session, kind=args.kind, limit=args.limit, **common)
        elif args.what == "summary":
            if session is None:
                raise InputError("summary: --session N is required")
            result = summary.summary(engine, session, channel=args.channel, load_bins=args.bins, **common)
            _emit_summary(result, args.format)
            return 0
        else:
            if not sessions and args.tire is None:
                raise InputError("compare: give --tire ID or --session N (repeatable)")
            rows = summary.compare(
                engine, tire=args.tire, sessions=sessions or None, channel=args.channel, **common
            )
    finally:
        engine.dispose()
    _emit_rows(rows, args.format)
    return 0


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        return f"{v:.6g}"
    return str(v)


def _exact(v: Any) -> str:
    """CSV cells: full precision (the shortest repr that round-trips), empty for None/NaN."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return str(v)


def _table(rows: Sequence[dict[str, Any]], out) -> None:
    if not rows:
        print("(no rows)", file=out)
        return
    cols = list(rows[0].keys())
    cells = [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)).rstrip(), file=out)
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip(), file=out)


def _emit_rows(rows: list[dict[str, Any]], fmt: str, out=None) -> None:
    out = out or sys.stdout
    if fmt == "json":
        json.dump(rows, out, indent=1, default=_json_default, allow_nan=False)
        out.write("\n")
    elif fmt == "csv":
        if rows:
            w = csv.DictWriter(out, fieldnames=list(rows[0].keys()), lineterminator="\n")
            w.writeheader()
            for r in rows:
                w.writerow({k: _exact(v) for k, v in r.items()})
    else:
        _table(rows, out)


def _json_default(o: Any) -> Any:
    return str(o)


def _clean(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_clean(v) for v in o]
    return o


def _flatten(d: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _flatten(v, key + ".")
        elif isinstance(v, list):
            continue  # tables printed separately
        else:
            out.append((key, v))
    return out


def _emit_summary(result: dict[str, Any], fmt: str, out=None) -> None:
    out = out or sys.stdout
    if fmt == "json":
        json.dump(_clean(result), out, indent=1, allow_nan=False)
        out.write("\n")
        return
    head = {k: v for k, v in result.items() if k != "wheels"}
    if fmt == "csv":
        w = csv.writer(out, lineterminator="\n")
        w.writerow(["wheel", "key", "value"])
        for k, v in head.items():
            w.writerow(["", k, _exact(v)])
        for ws in result["wheels"]:
            for k, v in _flatten(ws):
                w.writerow([ws["wheel"], k, _exact(v)])
            for name in ("load_spectrum", "misfit_trend"):
                for i, row in enumerate(ws.get(name, [])):
                    for k, v in row.items():
                        w.writerow([ws["wheel"], f"{name}.{i}.{k}", _exact(v)])
            for i, row in enumerate(ws.get("friction_utilisation", {}).get("histogram", [])):
                for k, v in row.items():
                    w.writerow([ws["wheel"], f"friction_utilisation.histogram.{i}.{k}", _exact(v)])
        return
    for k, v in head.items():
        print(f"{k:12s} {_fmt(v)}", file=out)
    for ws in result["wheels"]:
        print(f"\n== wheel {ws['wheel']} (channel {ws.get('channel')})", file=out)
        _table([{"key": k, "value": v} for k, v in _flatten(ws)], out)
        if ws.get("load_spectrum"):
            print("\nload spectrum (Fz)", file=out)
            _table(ws["load_spectrum"], out)
        hist = ws.get("friction_utilisation", {}).get("histogram")
        if hist:
            print("\nfriction utilisation |Fx|/Fz", file=out)
            _table(hist, out)
        if ws.get("misfit_trend"):
            print("\nmisfit trend", file=out)
            _table(ws["misfit_trend"], out)
