"""``itire calibrate``: identify estimator parameters from runs with known loads, write a tire file.

SBFE: the single gain ``(kw + kv) / y`` (kw and kv scaled); FRTM-fit: the gauge offset ``y``
(and with ``--stiffness`` also ``kw, kv``). See :mod:`itire.estimator.calibrate`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from itire.errors import InputError


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="identify estimator parameters from runs with known loads and write a tire file",
        description=(
            "Calibrate the estimator on strain records with their truth tables (pairs of --input and "
            "--truth) starting from --tire, and write the calibrated tire file to --out."
        ),
    )
    p.add_argument(
        "--input", action="append", required=True, metavar="RUN.csv", help="strain record (repeatable)"
    )
    p.add_argument(
        "--truth", action="append", required=True, type=Path, metavar="RUN.truth.csv",
        help="truth table of the preceding --input (repeatable, same count)",
    )  # fmt: skip
    p.add_argument("--tire", metavar="START.yaml", help="starting tire file (default: Table 2)")
    p.add_argument("--method", choices=("sbfe", "frtm-fit"), default="sbfe", help="estimator to calibrate")
    p.add_argument("--channel", action="append", metavar="NAME", help="channels to use (default all *.circ)")
    p.add_argument(
        "--strain-model", choices=("bending", "paper"), default="bending", help="FRTM-fit strain model"
    )
    p.add_argument("--stiffness", action="store_true", help="FRTM-fit: also adjust kw, kv (slow)")
    p.add_argument("--out", required=True, type=Path, metavar="TIRE.yaml", help="calibrated tire file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.cli._paths import check_output_file

    check_output_file(args.out)  # before any work
    from itire.cli.estimate import load_input
    from itire.estimator.calibrate import calibrate_frtm, calibrate_sbfe
    from itire.simulator.generate import read_truth_csv
    from itire.tire import dump_tire, load_tire

    if len(args.input) != len(args.truth):
        raise InputError(
            f"{len(args.input)} --input but {len(args.truth)} --truth: give one truth table per input"
        )
    tire = load_tire(args.tire)
    runs = []
    for inp, tr in zip(args.input, args.truth, strict=True):
        truth = read_truth_csv(tr)
        for _, record in load_input(inp, args):
            runs.append((record, truth))
    if args.method == "sbfe":
        res = calibrate_sbfe(runs, tire, args.channel)
    else:
        res = calibrate_frtm(
            runs, tire, args.channel, strain_model=args.strain_model, stiffness=args.stiffness
        )
    dump_tire(res.tire, args.out, comment=f"itire calibrate --method {args.method}\n{res.describe()}")
    print(res.describe(), file=sys.stderr)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
