"""``itire estimate``: per-revolution Fz, Fx and speed from a strain record.

Input loading is one function, :func:`load_input`, dispatching on the file suffix through
:data:`LOADERS` (``suffix -> loader(path, args) -> [(wheel, StrainRecord), ...]``); extra
options go in :data:`EXTRA_ARGUMENTS` (``callable(parser)``). So CAN logs (``.blf/.asc/
.log/.mf4`` + ``--config``) can be added by the DAQ layer without touching the rest.

Output: ``--out FILE.csv`` or ``FILE.json`` (atomic: never a half-written file; nothing is
written when anything fails), otherwise a table on stdout. ``--truth`` adds the paper's
error summary per load level.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from itire.errors import InputError
from itire.records import ESTIMATE_COLUMNS, Estimate, StrainRecord

Loader = Callable[[Path, argparse.Namespace], list[tuple[str, StrainRecord]]]


def _load_csv(path: Path, args: argparse.Namespace) -> list[tuple[str, StrainRecord]]:
    from itire.strain_csv import read_strain_csv

    return [("w1", read_strain_csv(path))]


#: input suffix (lower case) -> loader(path, args)
LOADERS: dict[str, Loader] = {".csv": _load_csv}

#: extra argument hooks, each called with the subparser
EXTRA_ARGUMENTS: list[Callable[[argparse.ArgumentParser], None]] = []

OUTPUTS = (".csv", ".json")

# CAN logs (.blf/.asc/.log/.mf4) + --config: decoded through the DAQ's live path (itire.daq.replay)
from itire.daq import replay as _daq_replay  # noqa: E402

_daq_replay.register_cli(LOADERS, EXTRA_ARGUMENTS)


def load_input(path: str | Path, args: argparse.Namespace) -> list[tuple[str, StrainRecord]]:
    """``[(wheel, record), ...]`` from an input file, by its suffix (:data:`LOADERS`)."""
    p = Path(path)
    loader = LOADERS.get(p.suffix.lower())
    if loader is None:
        raise InputError(
            f"{p}: unsupported input type {p.suffix!r} (expected one of {', '.join(sorted(LOADERS))})"
        )
    if not p.exists():
        raise InputError(f"{p}: no such file")
    return loader(p, args)


def add_subparser(subparsers) -> None:
    from itire.estimator.pipeline import METHODS, SMOOTHING

    p = subparsers.add_parser(
        "estimate",
        help="estimate Fz, Fx and speed per revolution from a strain record",
        description=(
            "Estimate the normal load Fz, the longitudinal force Fx (> 0 traction) and the peripheral "
            "speed per revolution and channel (plus 'fused' when several channels are estimated) "
            "from a strain record. FRTM-fit (default) works on physical (bending) strain; the SBFE "
            "needs n = 1 strain content (the paper's printed model)."
        ),
    )
    p.add_argument(
        "--input", required=True, metavar="FILE", help=f"strain record ({', '.join(sorted(LOADERS))})"
    )
    p.add_argument(
        "--tire", metavar="TIRE.yaml",
        help="tire file (default: each configured wheel's tire with --config, else the paper's Table 2)",
    )  # fmt: skip
    p.add_argument("--method", choices=METHODS, default="frtm-fit", help="estimator (default frtm-fit)")
    p.add_argument(
        "--channel",
        action="append",
        metavar="NAME",
        help="channel to estimate (repeatable; default all *.circ)",
    )
    p.add_argument("--smooth", choices=SMOOTHING, default="none", help="smoothing across revolutions")
    p.add_argument(
        "--strain-model", choices=("bending", "paper"), default="bending", help="FRTM-fit strain model"
    )
    p.add_argument(
        "--segmentation", choices=("auto", "angle", "timing"), default="auto",
        help="revolution segmentation: angle column when present (auto), or strain-peak timing",
    )  # fmt: skip
    p.add_argument("--out", metavar="OUT.csv|OUT.json", type=Path, help="write the rows here (else print)")
    p.add_argument(
        "--truth", metavar="FILE.truth.csv", type=Path, help="truth table: print the error summary"
    )
    p.add_argument(
        "--db", metavar="PATH|URL", help="also store the run as a session (SQLite path or SQLAlchemy URL)"
    )
    p.add_argument("--tire-id", metavar="ID", help="tire identity stored with the session (with --db)")
    for hook in EXTRA_ARGUMENTS:
        hook(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.estimator.metrics import format_levels, level_errors
    from itire.estimator.pipeline import estimate_record
    from itire.layout import DEFAULT_LAYOUT
    from itire.tire import load_tire

    if args.out is not None and args.out.suffix.lower() not in OUTPUTS:
        raise InputError(f"{args.out}: unsupported output type (expected {' or '.join(OUTPUTS)})")
    tire = load_tire(args.tire)
    truth = None
    if args.truth is not None:
        from itire.simulator.generate import read_truth_csv

        truth = read_truth_csv(args.truth)
    inputs = load_input(args.input, args)
    config = None
    if getattr(args, "config", None):
        from itire.config import load_config

        config = load_config(args.config)
    rows: list[Estimate] = []
    for wheel, record in inputs:
        # A configured wheel brings its own tire file and rosette layout; --tire overrides the tire.
        wheel_tire, layout = tire, DEFAULT_LAYOUT
        if config is not None and any(w.name == wheel for w in config.wheels):
            wc = config.wheel(wheel)
            layout = wc.layout
            if args.tire is None:
                wheel_tire = wc.tire
        rows += estimate_record(
            record, wheel_tire, method=args.method, channels=args.channel, smooth=args.smooth,
            layout=layout, strain_model=args.strain_model, segmentation=args.segmentation, wheel=wheel,
        )  # fmt: skip
    if getattr(args, "db", None):
        from itire.storage.api import store_offline_run

        snapshot = {"estimate": {k: v for k, v in vars(args).items() if k != "func"}}
        sid = store_offline_run(
            args.db, args.input, rows, config=snapshot, tire=tire, tire_id=args.tire_id,
            config_file=getattr(args, "config", None),
        )  # fmt: skip
        from itire.redact import redact_url

        print(f"stored session {sid} ({len(rows)} rows) in {redact_url(str(args.db))}", file=sys.stderr)
    if args.out is not None:
        write_estimates(rows, args.out)
        print(f"wrote {len(rows)} rows to {args.out}", file=sys.stderr)
    else:
        print(format_table(rows))
    if truth is not None:
        chans = list(dict.fromkeys(e.channel for e in rows))
        chans.sort(key=lambda c: c == "fused")
        for ch in chans:
            print(
                format_levels(
                    level_errors(rows, truth, ch), f"\n{args.method} {ch}: mean-trend error per level"
                )
            )
    return 0


def format_table(rows: Sequence[Estimate]) -> str:
    """A readable table of estimates."""
    head = (
        f"{'rev':>4} {'wheel':>5} {'channel':>8} {'t_peak_s':>9} {'fz_n':>9} {'fx_n':>9} {'speed':>7} "
        f"{'phi_r':>7} {'resid':>7}  flags"
    )
    lines = [head]
    for e in rows:
        lines.append(
            f"{e.revolution:>4} {e.wheel:>5} {e.channel:>8} {e.t_peak_s:>9.4f} {e.fz_n:>9.2f} {e.fx_n:>9.2f} "
            f"{e.speed_mps:>7.4f} {_f(e.patch_half_angle_rad, 4):>7} {_f(e.residual_ue, 3):>7}  "
            + e.as_row()["flag_names"]
        )
    return "\n".join(lines)


def _f(v: float, digits: int) -> str:
    return f"{v:.{digits}f}" if math.isfinite(v) else "-"


def _json_value(v: object) -> object:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def write_estimates(rows: Sequence[Estimate], path: Path) -> None:
    """Write rows as CSV or JSON (by suffix), atomically."""
    dicts = [e.as_row() for e in rows]
    if path.suffix.lower() == ".json":
        clean = [{k: _json_value(v) for k, v in d.items()} for d in dicts]
        text = json.dumps(clean, indent=1)
    else:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=list(ESTIMATE_COLUMNS), lineterminator="\n")
        w.writeheader()
        w.writerows(dicts)
        text = buf.getvalue()
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(text)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
