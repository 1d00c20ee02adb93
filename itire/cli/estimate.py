"""``itire estimate``: per-revolution Fz, Fx and speed from a strain record.

Input loading is one function, :func:`load_input`, dispatching on the file suffix (a double
one such as ``.asc.gz`` first) through :data:`LOADERS` (``suffix -> loader(path, args) ->
[(wheel, StrainRecord), ...]``); extra options go in :data:`EXTRA_ARGUMENTS`
(``callable(parser)``). CAN captures (every format python-can's ``LogReader`` reads, gzip
too, + ``--config``) are registered below.

Output: ``--out FILE.csv`` or ``FILE.json`` (atomic: never a half-written file; nothing is
written when anything fails), otherwise stdout in ``--format table|csv|json`` (the table shows
the main columns, CSV and JSON all of :data:`~itire.records.ESTIMATE_COLUMNS`; the same writers
as ``itire query``). ``--truth`` adds the paper's error summary per load level (after the
table; on stderr with ``--format csv|json`` so that stdout stays machine-readable).
"""

from __future__ import annotations

import argparse
import io
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from itire.cli import _progress
from itire.cli._output import FORMAT_HELP, FORMATS, write_rows
from itire.cli._output import format_table as _format_table
from itire.errors import InputError
from itire.fileio import write_atomic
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


# CAN captures (every format python-can's LogReader reads, gzip too) + --config: decoded through
# the DAQ's live decode path (itire.daq.replay); a .csv stays the strain CSV
def _load_capture(path: Path, args: argparse.Namespace) -> list[tuple[str, StrainRecord]]:
    from itire.config import load_config
    from itire.daq.replay import capture_segments, capture_suffix

    if capture_suffix(path) is None:  # pragma: no cover (load_input picked the loader by suffix)
        raise InputError(f"{path}: unsupported input type {''.join(path.suffixes[-2:])!r}")
    if not getattr(args, "config", None):
        raise InputError(f"{path}: a CAN log needs --config (the wheels, node ids and bridge parameters)")
    return capture_segments(path, load_config(args.config))


def _capture_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="ITIRE.yaml",
                   help="itire configuration (wheels, nodes, bridges) to decode a CAN-log input")  # fmt: skip


def _register_captures() -> None:
    from itire.daq.replay import capture_suffixes

    for suffix in capture_suffixes():
        LOADERS.setdefault(suffix, _load_capture)
    EXTRA_ARGUMENTS.append(_capture_arguments)


_register_captures()


def load_input(path: str | Path, args: argparse.Namespace) -> list[tuple[str, StrainRecord]]:
    """``[(wheel, record), ...]`` from an input file, by its suffix (:data:`LOADERS`)."""
    p = Path(path)
    sfx = [x.lower() for x in p.suffixes]
    loader = LOADERS.get("".join(sfx[-2:])) if len(sfx) >= 2 else None  # e.g. .asc.gz
    loader = loader or LOADERS.get(p.suffix.lower())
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
    p.add_argument(
        "--out", metavar="OUT.csv|OUT.json", type=Path,
        help="write the rows here, CSV or JSON by the suffix (else print them, see --format)",
    )  # fmt: skip
    p.add_argument(
        "--format", choices=FORMATS,
        help=FORMAT_HELP + "; with --out the file's suffix decides (.csv, .json)",
    )  # fmt: skip
    p.add_argument(
        "--truth", metavar="FILE.truth.csv", type=Path, help="truth table: print the error summary"
    )
    p.add_argument(
        "--db", metavar="PATH|URL", help="also store the run as a session (SQLite path or SQLAlchemy URL)"
    )
    p.add_argument("--tire-id", metavar="ID", help="tire identity stored with the session (with --db)")
    p.add_argument(
        "--rosettes", metavar="ROSETTES.yaml", type=Path,
        help="the rosettes of the input's wheel (a YAML file of 'rosettes:' entries as in the "
        "configuration's wheels, lateral_offset_mm included, and an optional 'side: left|right'); "
        "default: the configured wheel's with --config, else the paper's prototype",
    )  # fmt: skip
    p.add_argument(
        "--pressure-bar", type=float, metavar="BAR",
        help="inflation pressure (gauge, bar) for the fit, overriding the tire file's p0",
    )  # fmt: skip
    _progress.add_argument(p)
    for hook in EXTRA_ARGUMENTS:
        hook(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.daq.bridge import BridgeParams, rails_ue
    from itire.estimator.metrics import format_levels, level_errors
    from itire.estimator.pipeline import estimate_record, revolution_progress
    from itire.layout import DEFAULT_LAYOUT
    from itire.tire import load_tire

    if args.out is not None and args.out.suffix.lower() not in OUTPUTS:
        raise InputError(f"{args.out}: unsupported output type (expected {' or '.join(OUTPUTS)})")
    if args.out is not None and args.format not in (None, args.out.suffix.lower().lstrip(".")):
        raise InputError(f"--format {args.format} but --out {args.out}: the suffix gives the file's format")
    fmt = args.format or "table"
    if args.out is not None:
        from itire.cli._paths import check_output_file

        check_output_file(args.out)  # before estimating, and before --db stores anything
    tire = load_tire(args.tire)
    rosettes = None
    if getattr(args, "rosettes", None) is not None:
        from itire.config import load_rosettes

        rosettes = load_rosettes(args.rosettes)  # before any work: a bad file is one line, exit 2
    pb = getattr(args, "pressure_bar", None)
    if pb is not None and not (math.isfinite(pb) and pb >= 0):
        raise InputError(f"--pressure-bar: expected a gauge pressure >= 0 bar, got {pb!r}")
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
    with _progress.bar(args, "estimate", "rev") as bar, revolution_progress(bar):
        for wheel, record in inputs:
            # A configured wheel brings its own tire file and rosette layout; --tire overrides the tire.
            # side: which side of the car (mirrors the lateral offsets) for the lateral fit
            wheel_tire, layout, side = tire, DEFAULT_LAYOUT, "left"
            rails = rails_ue(BridgeParams())  # samples at the ADC rails flag their revolution
            if config is not None and any(w.name == wheel for w in config.wheels):
                wc = config.wheel(wheel)
                layout, side = wc.layout, wc.side
                rails = rails_ue(wc.bridges[0])
                if args.tire is None:
                    wheel_tire = wc.tire
            if rosettes is not None:  # --rosettes overrides the layout (and the side)
                layout, side = rosettes.layout, rosettes.side
            if getattr(args, "pressure_bar", None) is not None:
                wheel_tire = wheel_tire.with_(p0=args.pressure_bar * 1e5)
            bar.describe(f"estimate {wheel}")
            rows += estimate_record(
                record, wheel_tire, method=args.method, channels=args.channel, smooth=args.smooth,
                layout=layout, strain_model=args.strain_model, segmentation=args.segmentation, wheel=wheel,
                rails_ue=rails, side=side,
            )  # fmt: skip
    if getattr(args, "db", None):
        from itire.health import AlertEngine, parse_alert_config
        from itire.storage.api import store_offline_run

        # the tire-health rules of the configuration (defaults without one), before the DB is touched
        rules = parse_alert_config(
            dict(config.alerts) if config is not None else {}, source=getattr(args, "config", None) or ""
        )
        snapshot = {"estimate": {k: v for k, v in vars(args).items() if k != "func"}}
        sid = store_offline_run(
            args.db, args.input, rows, config=snapshot, tire=tire, tire_id=args.tire_id,
            config_file=getattr(args, "config", None), alerts=AlertEngine(rules).run(rows, []),
        )  # fmt: skip
        from itire.redact import redact_url

        print(f"stored session {sid} ({len(rows)} rows) in {redact_url(str(args.db))}", file=sys.stderr)
    if args.out is not None:
        write_estimates(rows, args.out)
        print(f"wrote {len(rows)} rows to {args.out}", file=sys.stderr)
    elif fmt == "table":
        print(format_table(rows))
    else:
        write_rows((e.as_row() for e in rows), fmt, sys.stdout, ESTIMATE_COLUMNS)
    if truth is not None:
        summary_out = sys.stdout if args.out is None and fmt == "table" else sys.stderr
        chans = list(dict.fromkeys(e.channel for e in rows))
        chans.sort(key=lambda c: c == "fused")
        for ch in chans:
            print(
                format_levels(
                    level_errors(rows, truth, ch), f"\n{args.method} {ch}: mean-trend error per level"
                ),
                file=summary_out,
            )
    return 0


#: the columns of the printed table (CSV and JSON have all of ESTIMATE_COLUMNS); a column with
#: no value in any row (e.g. fz_sd_n before the estimator fills it) is left out
TABLE_COLUMNS = (
    "revolution", "wheel", "channel", "t_peak_s", "fz_n", "fz_sd_n", "fx_n", "fx_sd_n", "speed_mps",
    "patch_half_angle_rad", "residual_ue", "misfit", "flag_names",
)  # fmt: skip


def format_table(rows: Sequence[Estimate]) -> str:
    """The estimates as the shared table (:mod:`itire.cli._output`): data column names, numbers
    right-aligned."""
    dicts = [e.as_row() for e in rows]
    cols = [c for c in TABLE_COLUMNS if any(not _missing(d.get(c)) for d in dicts)]
    return _format_table(dicts, cols)


def _missing(v: object) -> bool:
    return v is None or v == "" or (isinstance(v, float) and not math.isfinite(v))


def write_estimates(rows: Sequence[Estimate], path: Path) -> None:
    """Write rows as CSV or JSON (by suffix), atomically."""
    buf = io.StringIO()
    write_rows((e.as_row() for e in rows), "json" if path.suffix.lower() == ".json" else "csv", buf,
               ESTIMATE_COLUMNS)  # fmt: skip
    write_atomic(path, buf.getvalue())
