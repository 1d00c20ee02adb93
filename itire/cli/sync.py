"""``itire sync``: copy sessions from one database into another (:mod:`itire.storage.sync`).

    itire sync --from car.db --to postgresql+psycopg://team@server/itire

Idempotent (sessions are matched by their uuid), incremental (only new and changed sessions are
written) and resumable (one transaction per session: after an interruption, run it again).
Progress on stderr when it is a terminal (``--no-progress`` turns it off); one summary line on
stdout. Passwords in URLs are never printed.
"""

from __future__ import annotations

import argparse
import time

from itire.cli import _progress


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "sync",
        help="copy sessions (with their revolutions, events, alerts, raw strain) into another database",
        description=(
            "Copy every session of one itire database (a SQLite file or a SQLAlchemy URL) into another,"
            " with its wheels, write batches, revolutions, DAQ events, alerts, recordings and raw strain."
            " Sessions are matched by their uuid: a second sync writes nothing, only new or changed"
            " sessions are copied, and an interrupted sync is completed by running it again (one"
            " transaction per session). Passwords in URLs are never printed."
        ),
    )
    p.add_argument(
        "--from", dest="source", required=True, metavar="PATH|URL", help="source database (must exist)"
    )
    p.add_argument(
        "--to",
        dest="target",
        required=True,
        metavar="PATH|URL",
        help="target database (created or upgraded to the current schema)",
    )
    _progress.add_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.errors import InputError
    from itire.redact import redact_url
    from itire.storage.db import database_url, open_database
    from itire.storage.sync import SyncTotals, source_sessions, sync_session

    src_url, dst_url = database_url(args.source), database_url(args.target)
    if src_url == dst_url:
        raise InputError(f"--from and --to are the same database ({redact_url(src_url)})")
    t0 = time.perf_counter()
    source = open_database(args.source, create=False)
    try:
        target = open_database(args.target)
        try:
            sessions = source_sessions(source)
            totals = SyncTotals()
            with _progress.bar(args, "sync", unit="session", total=len(sessions)) as bar:
                for sid, _ in sessions:
                    totals.add(sync_session(source, target, sid))
                    bar.done()
        finally:
            target.dispose()
    finally:
        source.dispose()
    rows = totals.rows
    print(
        f"sync: {totals.sessions} sessions ({totals.copied} copied, {totals.updated} updated,"
        f" {totals.unchanged} unchanged); rows written: {rows.get('revolutions', 0)} revolutions,"
        f" {rows.get('daq_events', 0)} events, {rows.get('alerts', 0)} alerts,"
        f" {rows.get('raw_strain', 0)} raw strain, {rows.get('write_batches', 0)} batches;"
        f" {redact_url(src_url)} -> {redact_url(dst_url)} in {time.perf_counter() - t0:.1f} s"
    )
    return 0
