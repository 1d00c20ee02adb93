"""``itire calibrate``: identify estimator parameters from runs with known loads, write a tire file.

With ``--truth`` (simulator truth tables): SBFE's single gain ``(kw + kv) / y`` (kw and kv
scaled), or FRTM-fit's gauge offset ``y`` (and with ``--stiffness`` also ``kw, kv``).

With ``--loads`` (a drum rig's load-cell CSV per run: ``time_s, fz_n, fx_n`` and optionally
``pressure_pa`` or ``pressure_bar``): any subset of ``y, kw, kv, EI, cw, cv`` and a pressure
offset ``dp`` (``--fit y,kw,kv,dp``) by least squares over the FRTM forward model, each with
its standard error and correlations; ``--validate RUN --validate-loads LOADS`` (repeatable)
reports FRTM-fit's errors on held-out runs before and after. See :mod:`itire.estimator.calibrate`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from itire.cli import _progress
from itire.errors import InputError


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="identify estimator parameters from runs with known loads and write a tire file",
        description=(
            "Calibrate the estimator on strain records with known loads starting from --tire, and write "
            "the calibrated tire file to --out. Known loads: simulator truth tables (--truth, one per "
            "--input) or a rig's load-cell CSVs (--loads, one per --input: rig calibration of --fit)."
        ),
    )
    p.add_argument(
        "--input", action="append", required=True, metavar="RUN.csv", help="strain record (repeatable)"
    )
    p.add_argument(
        "--truth", action="append", type=Path, metavar="RUN.truth.csv",
        help="truth table of the preceding --input (repeatable, same count)",
    )  # fmt: skip
    p.add_argument(
        "--loads", action="append", type=Path, metavar="LOADS.csv",
        help="rig load-cell CSV of the preceding --input: time_s, fz_n, fx_n[, pressure_pa|pressure_bar]",
    )  # fmt: skip
    p.add_argument("--tire", metavar="START.yaml", help="starting tire file (default: Table 2)")
    p.add_argument("--method", choices=("sbfe", "frtm-fit"), default="sbfe", help="estimator to calibrate")
    p.add_argument("--channel", action="append", metavar="NAME", help="channels to use (default all *.circ)")
    p.add_argument(
        "--strain-model", choices=("bending", "paper"), default="bending", help="FRTM-fit strain model"
    )
    p.add_argument("--stiffness", action="store_true", help="FRTM-fit: also adjust kw, kv (slow)")
    p.add_argument(
        "--fit", default="y,kw,kv,dp", metavar="P,P,...",
        help="rig: parameters to fit, of y, kw, kv, EI, cw, cv, dp (pressure offset) (default y,kw,kv,dp)",
    )  # fmt: skip
    p.add_argument("--stride", type=int, default=1, metavar="N", help="rig: use every N-th steady revolution")
    p.add_argument("--max-evals", type=int, default=100, metavar="N", help="rig: forward-model evaluations")
    p.add_argument("--validate", action="append", default=[], metavar="RUN.csv", help="rig: held-out run")
    p.add_argument(
        "--validate-loads", action="append", default=[], type=Path, metavar="LOADS.csv",
        help="rig: load-cell CSV of the preceding --validate",
    )  # fmt: skip
    p.add_argument("--out", required=True, type=Path, metavar="TIRE.yaml", help="calibrated tire file")
    _progress.add_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.cli._paths import check_output_file

    check_output_file(args.out)  # before any work
    from itire.cli.estimate import load_input
    from itire.tire import dump_tire, load_tire

    tire = load_tire(args.tire)
    if args.loads:
        return _rig(args, tire)
    if not args.truth:
        raise InputError("give --truth (simulator truth tables) or --loads (rig load-cell CSVs) per --input")
    from itire.estimator.calibrate import calibrate_frtm, calibrate_sbfe
    from itire.simulator.generate import read_truth_csv

    if len(args.input) != len(args.truth):
        raise InputError(
            f"{len(args.input)} --input but {len(args.truth)} --truth: give one truth table per input"
        )
    runs = []
    for inp, tr in zip(args.input, args.truth, strict=True):
        truth = read_truth_csv(tr)
        for _, record in load_input(inp, args):
            runs.append((record, truth))
    from itire.estimator.pipeline import revolution_progress

    with _progress.bar(args, f"calibrate {args.method}", "rev") as bar, revolution_progress(bar):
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


def _pairs(inputs, loads, args, what: str):
    from itire.cli.estimate import load_input
    from itire.estimator.calibrate import read_load_csv

    if len(inputs) != len(loads):
        raise InputError(f"{len(inputs)} {what} runs but {len(loads)} load-cell files: give one per run")
    out = []
    for inp, lc in zip(inputs, loads, strict=True):
        cell = read_load_csv(lc)
        for _, record in load_input(inp, args):
            out.append((record, cell))
    return out


def _rig(args: argparse.Namespace, tire) -> int:
    from itire.estimator.calibrate import RIG_PARAMETERS, calibrate_rig, rig_revolutions, validate_rig
    from itire.tire import dump_tire

    names = tuple(n.strip() for n in args.fit.split(",") if n.strip())
    unknown = [n for n in names if n not in RIG_PARAMETERS]
    if unknown or not names:
        raise InputError(f"--fit {args.fit}: expected names of {', '.join(RIG_PARAMETERS)}")
    if args.stride < 1 or args.max_evals < 1:
        raise InputError("--stride and --max-evals must be >= 1")
    train = _pairs(args.input, args.loads, args, "--input")
    held = _pairs(args.validate, args.validate_loads, args, "--validate")
    revs = rig_revolutions(train, tire, args.channel, strain_model=args.strain_model, stride=args.stride)
    res = calibrate_rig(revs, tire, names, strain_model=args.strain_model, max_evals=args.max_evals)
    text = res.describe()
    if held:
        before = validate_rig(held, tire, 0.0, args.channel, strain_model=args.strain_model)
        after = validate_rig(
            held, res.tire, res.pressure_offset_pa, args.channel, strain_model=args.strain_model
        )
        text += "\n" + format_validation(before, after)
    dp = res.pressure_offset_pa
    note = (
        f"pressure offset (true - reading) {dp / 1e5:+.4f} bar: p0 here includes it; add it to a live "
        "pressure reading (offset_bar)"
    )
    dump_tire(res.tire, args.out, comment=f"itire calibrate --loads (rig): {text}\n{note}")
    print(text, file=sys.stderr)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def format_validation(before, after) -> str:
    """Held-out errors before and after, one row each."""
    head = f"held-out ({after.revolutions} revolutions)"
    rows = [f"{head:<33} {'Fz rms':>9} {'Fz mean':>9} {'Fx rms':>9} {'Fx mean':>9}"]
    for label, v in (("before (start tire)", before), ("after (calibrated)", after)):
        rows.append(
            f"{label:<33} {v.fz_rms_n:>7.1f} N {v.fz_mean_n:>+7.1f} N {v.fx_rms_n:>7.1f} N "
            f"{v.fx_mean_n:>+7.1f} N   ({v.fz_rms_pct:.2f} % / {v.fx_rms_pct:.2f} % rms)"
        )
    return "\n".join(rows)
