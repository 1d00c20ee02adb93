"""``itire report``: PNG figures and one self-contained HTML page of a session
(:mod:`itire.analysis.report`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from itire.cli import _progress


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="figures and an HTML page of a session (loads, trend, strain, speed, alerts)",
        description=(
            "Write loads per revolution, the mean trend, measured vs regenerated strain (when the raw "
            "strain was stored), speed and the alert timeline of one session as PNGs and one "
            "self-contained HTML page (images inlined)."
        ),
    )
    p.add_argument("--db", required=True, metavar="PATH|URL", help="database (SQLite path or SQLAlchemy URL)")
    p.add_argument(
        "--session", required=True, type=int, metavar="N", help="session id (itire query sessions)"
    )
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument(
        "--truth",
        action="append",
        default=[],
        metavar="[WHEEL=]FILE",
        help="applied loads (a simulator *.truth.csv), per wheel; repeatable",
    )
    _progress.add_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.analysis.report import write_report
    from itire.cli._paths import check_output_dir
    from itire.errors import InputError
    from itire.simulator.generate import read_truth_csv

    check_output_dir(args.out)
    truth = {}
    for spec in args.truth:
        wheel, sep, path = spec.partition("=")
        if not sep:
            wheel, path = "", spec
        truth[wheel] = read_truth_csv(path)
    if "" in truth:
        from itire.storage.db import open_database

        engine = open_database(args.db, create=False)
        try:
            from sqlalchemy import select

            from itire.storage import models as m

            with engine.connect() as conn:
                names = list(
                    conn.execute(select(m.Wheel.name).where(m.Wheel.session_id == args.session)).scalars()
                )
        finally:
            engine.dispose()
        if len(names) != 1:
            raise InputError(f"--truth: the session has wheels {', '.join(names)}; give WHEEL=FILE")
        truth[names[0]] = truth.pop("")
    with _progress.bar(args, "report", "figure") as bar:
        page = write_report(args.db, args.session, args.out, truth=truth or None, progress=bar.wrap)
    print(page)
    return 0
