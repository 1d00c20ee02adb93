"""``itire run``: the logger service (what runs in the car, and under systemd).

``itire run --config FILE [--db PATH|URL] [--status FILE]`` opens the configured bus, logs every
configured wheel into a new database session and runs until SIGTERM/SIGINT (exit 0 after a
graceful stop), or until a worker thread dies (exit 1: systemd restarts the service). With
python-can's bus options (``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``,
``--data-bitrate``, ``--bus-kwargs``) override the configuration's ``bus:`` section. With
``--simulate SCENARIO`` the simulator publishes a sensor node per wheel on a second bus of the
same channel in this process (a bench setup without hardware: e.g. the ``virtual`` interface);
``--until-done`` then stops once the simulated drive has been sent.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the logger service (DAQ -> estimation -> alerts -> database)",
        description=(
            "Run the logger: acquire the configured wheels from the CAN bus, estimate the loads of "
            "every revolution, evaluate the tire-health alerts and store everything in a new session. "
            "SIGTERM/SIGINT stop it gracefully (exit 0). systemd: Type=notify, WatchdogSec supported."
        ),
    )
    p.add_argument("--config", required=True, type=Path, metavar="FILE", help="configuration YAML")
    p.add_argument(
        "--db", metavar="PATH|URL", help="SQLite path or SQLAlchemy URL (default: storage.database)"
    )
    p.add_argument("--status", type=Path, metavar="FILE", help="status file for itire monitor")
    p.add_argument("--simulate", metavar="SCENARIO", help="also simulate a node per wheel")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="simulation speed, x real time")
    p.add_argument("--until-done", action="store_true", help="stop when the simulated drive was sent")
    p.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds of acquisition (start-up excluded)"
    )
    from itire.cli._bus import add_bus_arguments

    add_bus_arguments(p, "bus arguments (python-can; override the configuration's bus: section)")
    p.set_defaults(func=run)


def make_bus_factory(config, args: argparse.Namespace | None = None):
    """Buses of the configuration's ``bus:`` section (with :func:`itire.cli._bus.with_bus_options`
    the command line's bus options are already in it; ``--timing`` is added here)."""
    from itire.cli._bus import bus_factory

    return bus_factory(args if args is not None else argparse.Namespace(), config.bus.bus_kwargs())


def run(args: argparse.Namespace) -> int:
    from itire.config import load_config
    from itire.errors import InputError
    from itire.service import LoggerService, ServiceOptions, setup_logging

    setup_logging(getattr(args, "verbose", 0))
    from itire.cli._bus import with_bus_options

    config = with_bus_options(load_config(args.config), args)  # -i/-c/-b/... override bus:
    if args.speed <= 0:
        raise InputError(f"--speed: must be > 0, got {args.speed}")
    if args.until_done and not args.simulate:
        raise InputError("--until-done needs --simulate")
    opts = ServiceOptions(status_path=args.status)
    factory = make_bus_factory(config, args)
    service = LoggerService(config, args.db, bus_factory=factory, options=opts)
    sim = None
    if args.simulate:
        sim = start_simulation(config, args.simulate, args.speed, factory)
    service.install_signal_handlers()
    try:
        service.start()
    except BaseException:
        if sim is not None:
            sim.stop()
        raise
    if sim is not None:
        sim.start()
    t0 = time.monotonic()  # --duration counts acquisition, not the start-up before it

    def until() -> bool:
        if args.duration is not None and time.monotonic() - t0 >= args.duration:
            return True
        if sim is not None and args.until_done and sim.done.is_set():
            sim.check()
            return True
        return False

    try:
        code = service.run(until=until)
    finally:
        if sim is not None:
            sim.stop()
            sim.bus.shutdown()
    return code


def start_simulation(config, scenario: str, speed: float, bus_factory):
    """Simulated nodes (one per configured wheel, seed = wheel index, the wheel's side) on a bus of
    their own."""
    from dataclasses import replace

    from itire.service.sim import NodePlan, SimulatedNodes
    from itire.simulator.scenario import load_scenario

    sc = load_scenario(scenario)
    # each wheel's own side: the lateral strain of its rosettes is mirrored on a right wheel
    plans = [NodePlan(w.name, replace(sc, side=w.side), w.node, seed=i) for i, w in enumerate(config.wheels)]
    return SimulatedNodes(bus_factory(), plans, speed=speed)
