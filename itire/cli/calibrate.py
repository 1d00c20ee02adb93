"""``itire calibrate``: identify estimator parameters from runs with known loads, write a tire file.

With ``--truth`` (simulator truth tables): SBFE's single gain ``(kw + kv) / y`` (kw and kv
scaled), or FRTM-fit's gauge offset ``y`` (and with ``--stiffness`` also ``kw, kv``).

With ``--loads`` (a drum rig's load-cell CSV per run: ``time_s, fz_n, fx_n`` and optionally
``pressure_pa`` or ``pressure_bar``): any subset of ``y, kw, kv, EI, cw, cv`` and a pressure
offset ``dp`` (``--fit y,kw,kv,dp``) by least squares over the FRTM forward model, each with
its standard error and correlations; ``--validate RUN --validate-loads LOADS`` (repeatable)
reports FRTM-fit's errors on held-out runs before and after. See :mod:`itire.estimator.calibrate`.

The lateral model's parameters (``--fit ky,EIy,offset_scale[,kby]``, alone or after in-plane
names, which are then fitted first) need ``fy_n`` (and optionally ``mz_nm``; ``kby`` needs
``slip_angle_rad`` or ``slip_angle_deg``) in the load-cell CSVs and a layout with a rosette pair
of one cross-section (``--rosettes FILE``, default the paper's prototype at +-30 mm). A fitted
``offset_scale`` is written as a rosettes file with the scaled ``lateral_offset_mm``
(``--out-rosettes``, required then); held-out runs then also report the lateral fits' Fy and Mz
errors and their share flagged ``poor_fit``, before and after. ``docs/rig-calibration.md``.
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
        help="rig: parameters to fit, of y, kw, kv, EI, cw, cv, dp (pressure offset) and of the lateral "
        "model ky, EIy, offset_scale, kby (needs fy_n in the loads) (default y,kw,kv,dp)",
    )  # fmt: skip
    p.add_argument(
        "--rosettes", type=Path, metavar="ROSETTES.yaml",
        help="rig: the rosettes of the runs' wheel ('rosettes:' entries with lateral_offset_mm, side:)",
    )  # fmt: skip
    p.add_argument(
        "--out-rosettes", type=Path, metavar="ROSETTES.yaml",
        help="rig: write the rosettes with the fitted offset_scale applied to lateral_offset_mm",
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
    if getattr(args, "out_rosettes", None) is not None:
        check_output_file(args.out_rosettes)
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
    from itire.estimator.calibrate import (
        LATERAL_PARAMETERS,
        RIG_PARAMETERS,
        calibrate_rig,
        rig_revolutions,
        validate_rig,
    )
    from itire.tire import dump_tire

    names = tuple(n.strip() for n in args.fit.split(",") if n.strip())
    known = (*RIG_PARAMETERS, *LATERAL_PARAMETERS)
    unknown = [n for n in names if n not in known]
    if unknown or not names or len(set(names)) != len(names):
        raise InputError(f"--fit {args.fit}: expected distinct names of {', '.join(known)}")
    if args.stride < 1 or args.max_evals < 1:
        raise InputError("--stride and --max-evals must be >= 1")
    inplane = tuple(n for n in names if n in RIG_PARAMETERS)
    lateral = tuple(n for n in names if n in LATERAL_PARAMETERS)
    if "offset_scale" in lateral and args.out_rosettes is None:
        raise InputError(
            "--fit offset_scale: give --out-rosettes FILE for the rosettes with the fitted offsets"
        )
    rosettes = None
    if args.rosettes is not None:
        from itire.config import load_rosettes

        rosettes = load_rosettes(args.rosettes)  # before any work: a bad file is one line, exit 2
    train = _pairs(args.input, args.loads, args, "--input")
    held = _pairs(args.validate, args.validate_loads, args, "--validate")
    texts: list[str] = []
    dp = 0.0
    out_tire = tire
    if inplane:
        revs = rig_revolutions(train, tire, args.channel, strain_model=args.strain_model, stride=args.stride)
        res = calibrate_rig(revs, tire, inplane, strain_model=args.strain_model, max_evals=args.max_evals)
        texts.append(res.describe())
        if held:
            before = validate_rig(held, tire, 0.0, args.channel, strain_model=args.strain_model)
            after = validate_rig(
                held, res.tire, res.pressure_offset_pa, args.channel, strain_model=args.strain_model
            )
            texts.append(format_validation(before, after))
        dp = res.pressure_offset_pa
        out_tire = res.tire
    notes = []
    if inplane:
        notes.append(
            f"pressure offset (true - reading) {dp / 1e5:+.4f} bar: p0 here includes it; add it to a live "
            "pressure reading (offset_bar)"
        )
    if lateral:
        # from the in-plane result (its p0 includes dp; runs with a reading use reading + dp)
        lat_res, layout, text = _lateral(args, out_tire, lateral, train, held, rosettes, dp)
        out_tire = out_tire.with_(**{n: getattr(lat_res.tire, n) for n in ("ky", "EIy", "kby")})
        texts.append(text)
        if args.out_rosettes is not None:
            side = rosettes.side if rosettes is not None else "left"
            write_rosettes(
                layout, side, args.out_rosettes, f"itire calibrate: offset_scale {lat_res.offset_scale:.6g}"
            )
            notes.append(f"rosettes with the fitted offsets: {args.out_rosettes}")
    text = "\n".join(texts)
    dump_tire(out_tire, args.out, comment=f"itire calibrate --loads (rig): {text}\n" + "\n".join(notes))
    print(text, file=sys.stderr)
    print(f"wrote {args.out}", file=sys.stderr)
    if args.out_rosettes is not None and lateral:
        print(f"wrote {args.out_rosettes}", file=sys.stderr)
    return 0


def _lateral(args, tire, names, train, held, rosettes, dp: float):
    """The lateral stage: the calibration, the scaled layout and its text (with validation)."""
    from itire.estimator.calibrate import (
        calibrate_lateral,
        lateral_rig_revolutions,
        scaled_layout,
        validate_lateral,
    )
    from itire.layout import DEFAULT_LAYOUT

    layout = rosettes.layout if rosettes is not None else DEFAULT_LAYOUT
    side = rosettes.side if rosettes is not None else "left"
    revs = lateral_rig_revolutions(
        train, tire, layout, side, args.strain_model, stride=args.stride, pressure_offset_pa=dp
    )
    res = calibrate_lateral(revs, tire, names, max_evals=args.max_evals)
    new_layout = scaled_layout(layout, res.offset_scale)
    text = res.describe()
    if held:
        before = validate_lateral(held, tire, layout, side, args.strain_model, dp)
        after = validate_lateral(held, res.tire, new_layout, side, args.strain_model, dp)
        text += "\n" + format_lateral_validation(before, after)
    return res, new_layout, text


def write_rosettes(layout, side: str, path: Path, comment: str = "") -> None:
    """A rosettes file (``rosettes:`` and ``side:``) of ``layout``, atomically."""
    import math

    import yaml

    from itire.fileio import write_atomic

    doc = {
        "rosettes": [
            {
                "name": r.name,
                "mount_angle_deg": float(math.degrees(r.mount_angle_rad)),
                "grids": list(r.grids),
                "lateral_offset_mm": float(r.lateral_offset_m * 1000.0),
            }
            for r in layout.rosettes
        ],
        "side": side,
    }
    head = "".join(f"# {line}\n" for line in comment.splitlines())
    try:
        write_atomic(path, head + yaml.safe_dump(doc, sort_keys=False))
    except OSError as exc:
        raise InputError(f"{path}: cannot write the rosettes file: {exc.strerror or exc}") from None


def format_lateral_validation(before, after) -> str:
    """Held-out fused Fy and Mz errors before and after, one row each."""
    head = f"held-out lateral ({after.revolutions} revolutions)"
    rows = [f"{head:<33} {'Fy rms':>9} {'Fy mean':>9} {'Mz rms':>10} {'Mz mean':>10}"]
    for label, v in (("before (start tire, offsets)", before), ("after (calibrated)", after)):
        rows.append(
            f"{label:<33} {v.fy_rms_n:>7.2f} N {v.fy_mean_n:>+7.2f} N {v.mz_rms_nm:>6.3f} N m "
            f"{v.mz_mean_nm:>+6.3f} N m   ({v.fy_rms_pct:.2f} % / {v.mz_rms_pct:.2f} % rms; "
            f"poor_fit {v.poor_fit_pct:.0f} %)"
        )
    return "\n".join(rows)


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
