"""``itire simulate``: FRTM strain record + truth table from a scenario.

Writes the strain record to ``--out`` (the writer is chosen by the output suffix from
:data:`WRITERS`; ``.csv`` is the strain-CSV contract) and the truth table to
``<out stem>.truth.csv`` beside it. Everything is validated before anything is written;
every file is written atomically.

Extending: another output format is one entry in :data:`WRITERS` mapping a suffix to a
``writer(result, path, args)`` function; extra options go in :data:`EXTRA_ARGUMENTS`
(``callable(parser)``), so e.g. a CAN-log writer and ``--bus`` can be added without
touching the rest of this module.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable
from pathlib import Path

from itire.cli import _progress
from itire.errors import InputError

Writer = Callable[[object, Path, argparse.Namespace], None]


def _write_csv(result, path: Path, args: argparse.Namespace) -> None:
    from itire.strain_csv import write_strain_csv

    write_strain_csv(result.record, path)


#: output suffix (lower case) -> writer(result, path, args)
WRITERS: dict[str, Writer] = {".csv": _write_csv}

#: extra argument hooks: each is called with the subparser (e.g. to add ``--bus``)
EXTRA_ARGUMENTS: list[Callable[[argparse.ArgumentParser], None]] = []

# CAN logs (.blf/.asc/.log/.mf4) and --bus/--as-fast-as-possible/--node/--fd: the simulated sensor node
from itire.simulator import node as _can_node  # noqa: E402

_can_node.register_cli(WRITERS, EXTRA_ARGUMENTS)


def truth_path(out: Path) -> Path:
    """``run.csv`` -> ``run.truth.csv`` (any suffix is replaced by ``.truth.csv``)."""
    return out.with_name(out.stem + ".truth.csv")


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate FRTM strain for a scenario (writes the strain CSV and its truth table)",
        description=(
            "Simulate the flexible-ring tire model's strain for a scenario (built-in name or YAML "
            "file) and write the strain record to --out and the applied loads per revolution to "
            "<out>.truth.csv."
        ),
    )
    p.add_argument("--scenario", metavar="NAME|FILE", help="built-in scenario name or scenario YAML file")
    p.add_argument("--out", metavar="FILE", type=Path, help=f"output file ({', '.join(sorted(WRITERS))})")
    p.add_argument("--seed", type=int, default=0, help="seed of the measurement noise (default 0)")
    p.add_argument(
        "--strain-model", choices=("bending", "paper"), help="override the scenario's strain model"
    )
    p.add_argument(
        "--noise-ue",
        type=float,
        metavar="X",
        help="white noise, microstrain rms (turns the measurement chain on)",
    )
    p.add_argument(
        "--offset-ue",
        type=float,
        metavar="X",
        help="strain offset, microstrain (turns the measurement chain on)",
    )
    p.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    p.add_argument("--no-progress", action="store_true", help="never show the progress bar")
    for hook in EXTRA_ARGUMENTS:
        hook(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from itire.simulator.generate import simulate, write_truth_csv
    from itire.simulator.scenario import BUILTIN_SCENARIOS, load_scenario

    if args.list:
        for name in BUILTIN_SCENARIOS:
            sc = load_scenario(name)
            print(f"{name}\t{sc.description}")
        return 0
    if not args.scenario:
        raise InputError("--scenario is required (a built-in name or a YAML file; see --list)")
    if args.out is None and not getattr(args, "bus", None):
        raise InputError("--out is required (or --bus)")
    out: Path | None = args.out
    writer = WRITERS.get(out.suffix.lower()) if out is not None else None
    if out is not None and writer is None:
        raise InputError(
            f"{out}: unsupported output format {out.suffix!r} (expected {', '.join(sorted(WRITERS))})"
        )
    if out is not None:
        from itire.cli._paths import check_output_file

        check_output_file(out)
    overrides: dict[str, object] = {}
    if args.strain_model:
        overrides["strain_model"] = args.strain_model
    scenario = load_scenario(args.scenario, **overrides)
    if args.noise_ue is not None or args.offset_ue is not None:
        if args.noise_ue is not None and not args.noise_ue >= 0:
            raise InputError(f"--noise-ue: must be >= 0, got {args.noise_ue!r}")
        m = dataclasses.replace(scenario.measurement, ideal=False)
        if args.noise_ue is not None:
            m = dataclasses.replace(m, noise_ue_rms=args.noise_ue)
        if args.offset_ue is not None:
            m = dataclasses.replace(m, offset_ue=args.offset_ue)
        scenario = dataclasses.replace(scenario, measurement=m)
    progress = _progress.enabled(args)  # --no-progress, a terminal, not under systemd
    result = simulate(scenario, seed=args.seed, progress=progress)
    if getattr(args, "bus", None):
        _can_node.publish_from_args(result, args)
    if out is None:
        return 0
    writer(result, out, args)
    try:
        write_truth_csv(result.truth, truth_path(out))
    except BaseException:
        out.unlink(missing_ok=True)  # never leave a record without its truth table
        raise
    rec = result.record
    print(
        f"{scenario.name}: {len(rec.time_s)} samples x {len(rec.channels)} channels, "
        f"{len(result.truth)} revolutions, {rec.time_s[-1]:.3f} s -> {out}, {truth_path(out)}",
        file=sys.stderr,
    )
    return 0
