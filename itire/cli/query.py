"""itire query: sessions, revolutions, alerts, events, summary and compare from a database.

T is ISO-8601 (UTC unless zoned) or seconds (on the session's time axis; epoch seconds for
sessions). Output goes to stdout. revolutions streams its rows and stops after --limit
(default 1000, said in a footer: on stdout under the table, on stderr for csv and json);
--all lists every row. summary without --session takes the latest session and says so (on
stderr). A database that cannot be opened, an unknown session or wheel, or a malformed time
is a one-line error and exit code 2.

examples:
  itire query sessions --db itire.db
  itire query revolutions --db itire.db --session 3 --channel fused --all --format csv
  itire query summary --db itire.db --format json
  itire query compare --db postgresql+psycopg://team@server/itire --tire FS-2026-FL
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import sys
from typing import Any

from itire.cli._output import FORMAT_HELP, FORMATS, Limited, exact, json_value, write_rows, write_table
from itire.cli._output import cell as _fmt

WHAT = ("sessions", "revolutions", "alerts", "events", "summary", "compare")
#: query revolutions prints at most this many rows unless --limit or --all
DEFAULT_REVOLUTION_LIMIT = 1000


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "query",
        help="query a database of sessions, revolutions, alerts and events",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("what", choices=WHAT, help="what to list or compute")
    p.add_argument("--db", required=True, metavar="PATH|URL", help="SQLite file or SQLAlchemy URL")
    p.add_argument(
        "--session", type=int, action="append", metavar="N",
        help="session id (repeat for compare; summary: default the latest session)",
    )  # fmt: skip
    p.add_argument("--wheel", metavar="W", help="wheel name")
    p.add_argument("--channel", metavar="C", help="channel (summary: default fused, else the first)")
    p.add_argument("--tire", metavar="ID", help="tire identity (sessions, compare)")
    p.add_argument("--since", metavar="T", help="from time T (ISO-8601 or seconds)")
    p.add_argument("--until", metavar="T", help="until time T (ISO-8601 or seconds)")
    p.add_argument("--state", choices=("open", "cleared"), help="alerts: only this state")
    p.add_argument("--kind", help="events: only this kind")
    lim = p.add_mutually_exclusive_group()
    lim.add_argument(
        "--limit", type=int, metavar="N",
        help=f"at most N rows (revolutions: default {DEFAULT_REVOLUTION_LIMIT}; others: all)",
    )  # fmt: skip
    lim.add_argument("--all", action="store_true", help="every row (revolutions: no default limit)")
    p.add_argument(
        "--bins", type=int, default=20, metavar="N", help="summary: load-spectrum bins (default 20)"
    )
    p.add_argument("--format", choices=FORMATS, default="table", help=FORMAT_HELP)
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
    limit = None if args.all else args.limit
    engine = open_database(args.db, create=False)
    try:
        common = {"wheel": args.wheel, "since": since, "until": until}
        if args.what == "sessions":
            rows = q.list_sessions(engine, session=session, tire=args.tire, **common)
        elif args.what == "revolutions":
            if limit is None and not args.all:
                limit = DEFAULT_REVOLUTION_LIMIT
            source = q.iter_revolutions(
                engine, session=session, channel=args.channel,
                limit=None if limit is None else limit + 1, **common,
            )  # fmt: skip
            with contextlib.closing(source):
                shown = Limited(source, limit)
                n = write_rows(shown, args.format, sys.stdout)
            if shown.truncated:
                note = f"(first {n} rows: --limit N for more or fewer, --all for every row)"
                print(note, file=sys.stdout if args.format == "table" else sys.stderr)
            return 0
        elif args.what == "alerts":
            rows = q.list_alerts(engine, session=session, state=args.state, limit=limit, **common)
        elif args.what == "events":
            rows = q.list_events(engine, session=session, kind=args.kind, limit=limit, **common)
        elif args.what == "summary":
            if session is None:
                session = q.latest_session(engine)
                if session is None:
                    raise InputError(f"{args.db}: no sessions")
                print(f"summary of session {session} (the latest; --session N for another)", file=sys.stderr)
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
    write_rows(rows, args.format, sys.stdout)
    return 0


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
        json.dump(json_value(result), out, indent=1, allow_nan=False)
        out.write("\n")
        return
    head = {k: v for k, v in result.items() if k != "wheels"}
    if fmt == "csv":
        w = csv.writer(out, lineterminator="\n")
        w.writerow(["wheel", "key", "value"])
        for k, v in head.items():
            w.writerow(["", k, exact(v)])
        for ws in result["wheels"]:
            for k, v in _flatten(ws):
                w.writerow([ws["wheel"], k, exact(v)])
            for name in ("load_spectrum", "lateral_spectrum", "misfit_trend"):
                for i, row in enumerate(ws.get(name, [])):
                    for k, v in row.items():
                        w.writerow([ws["wheel"], f"{name}.{i}.{k}", exact(v)])
            for i, row in enumerate(ws.get("friction_utilisation", {}).get("histogram", [])):
                for k, v in row.items():
                    w.writerow([ws["wheel"], f"friction_utilisation.histogram.{i}.{k}", exact(v)])
        return
    for k, v in head.items():
        print(f"{k:12s} {_fmt(v)}", file=out)
    for ws in result["wheels"]:
        print(f"\n== wheel {ws['wheel']} (channel {ws.get('channel')})", file=out)
        write_table([{"key": k, "value": v} for k, v in _flatten(ws)], out)
        if ws.get("load_spectrum"):
            print("\nload spectrum (Fz)", file=out)
            write_table(ws["load_spectrum"], out)
        if ws.get("lateral_spectrum"):
            print("\nlateral force spectrum (Fy, > 0 to the left)", file=out)
            write_table(ws["lateral_spectrum"], out)
        hist = ws.get("friction_utilisation", {}).get("histogram")
        if hist:
            with_fy = ws["friction_utilisation"].get("with_fy")
            print("\nfriction utilisation " + ("sqrt(Fx^2+Fy^2)/Fz" if with_fy else "|Fx|/Fz"), file=out)
            write_table(hist, out)
        if ws.get("misfit_trend"):
            print("\nmisfit trend", file=out)
            write_table(ws["misfit_trend"], out)
