"""itire paper --out DIR: reproduce the paper's numerical tests 1 and 2.

Prints, per load level, the applied and estimated means and the mean-trend percentage error
beside the paper's figure; writes paper-style PNG figures and DIR/summary.json
({test: {method: {fz_pct, fx_pct, speed_pct}}}).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from itire.cli import _progress
from itire.errors import InputError
from itire.fileio import write_atomic


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "paper",
        help="reproduce the paper's numerical tests (benchmark, figures, summary.json)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--out", required=True, type=Path, metavar="DIR", help="output directory for figures and summary.json"
    )
    p.add_argument("--test", action="append", choices=("paper-test-1", "paper-test-2"), help="only this test")
    p.add_argument("--channel", default="r1.circ", help="channel the figures are computed on (r1.circ)")
    p.add_argument("--seed", type=int, default=0, help="random seed (the paper tests are noise-free)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    _progress.add_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.analysis import paper

    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    if not args.no_figures:  # before the benchmark runs, not after
        from itire.errors import require

        require("matplotlib", "report", "the figures", " (or --no-figures)")
    tests = tuple(args.test) if args.test else paper.PAPER_TESTS
    from itire.estimator.pipeline import revolution_progress

    show = _progress.enabled(args)
    with _progress.Bar(show, "paper: estimating", "rev") as bar, revolution_progress(bar):
        results = paper.run_paper(tests=tests, channel=args.channel, seed=args.seed, progress=show)
    print(paper.format_report(results))
    out.mkdir(parents=True, exist_ok=True)
    if not args.no_figures:
        for path in paper.write_figures(results, out):
            print(f"wrote {path}")
    summary = paper.summary_json(results)
    write_atomic(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    print(f"wrote {out / 'summary.json'}")
    return 0
