"""``itire simulate``: FRTM strain record + truth table from a scenario.

Writes the strain record to ``--out`` (the writer is chosen by the output suffix from
:data:`WRITERS`; ``.csv`` is the strain-CSV contract) and the truth table to
``<out stem>.truth.csv`` beside it. Everything is validated before anything is written;
every file is written atomically.

Extending: another output format is one entry in :data:`WRITERS` mapping a suffix to a
``writer(result, path, args)`` function; extra options go in :data:`EXTRA_ARGUMENTS`
(``callable(parser)``). The CAN-log writers (``.blf/.asc/.log/.mf4``) and the sensor node on a
bus (python-can's bus options, :mod:`itire.cli._bus`; ``--bus INTERFACE:CHANNEL`` as a
shorthand) are registered below: the simulator library takes typed parameters only.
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


# --------------------------------------------------------------------------- the simulated sensor node
def _write_can_log(result, path: Path, args: argparse.Namespace) -> None:
    from itire.simulator.node import node_frames, write_log

    try:
        frames = node_frames(result, node=args.node, fd=getattr(args, "fd", False))
    except ValueError as exc:
        raise InputError(str(exc)) from None
    write_log(frames, path)


def _node_arguments(p: argparse.ArgumentParser) -> None:
    from itire.cli._bus import add_bus_arguments

    g = p.add_argument_group("sensor node (CAN)")
    g.add_argument("--bus", metavar="INTERFACE:CHANNEL",
                   help="publish on a bus: -i INTERFACE -c CHANNEL in one (e.g. socketcan:can0)")  # fmt: skip
    g.add_argument("--as-fast-as-possible", action="store_true",
                   help="do not pace the frames to the sample clock")  # fmt: skip
    g.add_argument("--node", type=int, default=0, help="node id in the CAN ID (default 0)")
    add_bus_arguments(p, "bus arguments (python-can; any of them publishes on the bus; --fd also sends "
                         "ITIRE_STRAIN_FD frames, 3 sample instants of all 9 channels each)")  # fmt: skip


def _publish(result, args: argparse.Namespace) -> None:
    """Publish the node's frames on the bus the options select; one summary line on stderr."""
    import can

    from itire.cli._bus import bus_factory, describe, given, parse_bus_spec
    from itire.simulator.node import node_frames, publish

    if args.bus:
        try:
            spec = parse_bus_spec(args.bus)
        except ValueError as exc:
            raise InputError(str(exc)) from None
        for k, v in spec.items():
            if k not in given(args):
                setattr(args, k, v)
    fd = getattr(args, "fd", False)
    name = describe(args)
    try:
        frames = node_frames(result, node=args.node, fd=fd)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    try:
        bus = bus_factory(args)()
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise InputError(f"bus {name}: cannot open the bus: {exc}") from None
    try:
        stats = publish(bus, frames, paced=not args.as_fast_as_possible)
    except can.CanError as exc:
        raise InputError(f"bus {name}: sending failed: {exc}") from None
    finally:
        bus.shutdown()
    print(f"published {stats.frames - stats.dropped} of {stats.frames} frames on {name} in "
          f"{stats.seconds:.2f} s ({stats.retries} retries on a full transmit buffer, {stats.dropped} lost "
          f"while the interface was down)", file=sys.stderr)  # fmt: skip


def _wants_bus(args: argparse.Namespace) -> bool:
    from itire.cli._bus import given

    return bool(args.bus) or "interface" in args or "channel" in args or "bus_kwargs" in given(args)


for _suffix in (".blf", ".asc", ".log", ".mf4"):  # python-can's writers
    WRITERS[_suffix] = _write_can_log
EXTRA_ARGUMENTS.append(_node_arguments)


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
    if args.out is None and not _wants_bus(args):
        raise InputError("--out is required (or a bus: --bus INTERFACE:CHANNEL, -i/-c)")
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
    if _wants_bus(args):
        _publish(result, args)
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
