"""``itire demo``: the whole logger in one minute, without hardware.

Two simulated sensor nodes (front-left, rear-left; three rosettes each, 1 kHz) publish a short
drive on a python-can ``virtual`` bus in this process; the full ``itire run`` pipeline (DAQ,
revolution segmentation, FRTM-fit per rosette, fusion, Kalman smoothing, tire-health alerts,
batching storage) logs it into SQLite (``./itire-demo.db`` by default). Two things go wrong on
purpose so that the alerts show:

* front-left carries an **overload** (950 N on a wheel rated for 800 N) for a few revolutions:
  the ``overload`` alert is raised, then cleared when the load comes back;
* rear-left's sensor node **goes silent** for a few seconds: the DAQ records the gap and the
  silent node, the ``silent_node`` alert is raised and cleared when the node speaks again, and
  the revolutions cut by the gap are not estimated.

The drive has two corners (a left-hand one after the overload, at a slip angle of -4 deg, Fy to
the left; a right-hand one at the end, +3 deg, Fy to the right) on the friction of a slick on dry
asphalt (mu_s 2.0, mu_d 1.8), so the lateral force and the aligning moment show in the summary,
on the dash's ``ITIRE_LATERAL`` frames and in the report.

A status line shows the live loads; the summary compares the estimated loads with the loads the
simulator applied, lists the alerts raised and cleared, and writes a report (PNGs + HTML).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from types import SimpleNamespace

KMH = 1 / 3.6
OVERLOAD_RAISE_N = 800.0
OVERLOAD_CLEAR_N = 700.0

FRONT = {
    "name": "demo-front-left",
    "description": "cruise, accelerate, overload, brake",
    "sample_rate_hz": 1000.0,
    "strain_model": "bending",
    "measurement": {"ideal": False, "noise_ue_rms": 3.0, "offset_ue": 40.0, "offset_spread_ue": 10.0},
    "segments": [
        {**s, "mu_s": 2.0, "mu_d": 1.8}  # a slick on dry asphalt
        for s in (
            {"revolutions": 10, "fz_n": 500.0, "speed_kmh": 15.0, "slip_ratio": 0.0},
            {"revolutions": 10, "fz_n": 600.0, "speed_kmh": 15.0, "slip_ratio": 0.03, "accel_mps2": 0.4},
            {"revolutions": 8, "fz_n": 950.0, "speed_kmh": 20.0, "slip_ratio": 0.01},
            {"revolutions": 8, "fz_n": 650.0, "speed_kmh": 20.0, "slip_angle_deg": -4.0},  # left-hand corner
            {"revolutions": 10, "fz_n": 550.0, "speed_kmh": 20.0, "slip_ratio": -0.04, "accel_mps2": -0.5},
            {"revolutions": 8, "fz_n": 500.0, "speed_kmh": 14.0, "slip_ratio": 0.0},
            {"revolutions": 8, "fz_n": 620.0, "speed_kmh": 14.0, "slip_angle_deg": 3.0},  # right-hand corner
        )
    ],
}
#: front-left load -> rear-left load of the same segment, N
REAR_LOADS_N = {500.0: 420.0, 600.0: 480.0, 950.0: 600.0, 550.0: 450.0, 650.0: 520.0, 620.0: 500.0}
REAR = {
    **FRONT,
    "name": "demo-rear-left",
    "description": "the same drive behind, lighter; the sensor node goes silent for a while",
    "segments": [{**s, "fz_n": REAR_LOADS_N.get(s["fz_n"], s["fz_n"])} for s in FRONT["segments"]],
}
SILENT_AT = (0.30, 0.40)  # fraction of the drive during which rear-left's node is silent


def add_subparser(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="the logger end to end on a simulated bus (one minute, no hardware)",
        description=(
            "Simulate two instrumented wheels on a virtual CAN bus, run the full logger pipeline into "
            "SQLite, show live loads, raise and clear an overload and a silent-sensor alert, then print "
            "a summary and write a report."
        ),
    )
    p.add_argument("--db", type=Path, default=Path("itire-demo.db"), metavar="PATH", help="SQLite file")
    p.add_argument(
        "--seconds", type=float, metavar="N", help="wall time of the drive (default: real time, ~20 s)"
    )
    p.add_argument(
        "--report", type=Path, default=Path("itire-demo-report"), metavar="DIR", help="report folder"
    )
    p.add_argument("--no-report", action="store_true", help="skip the report")
    p.set_defaults(func=run)


def demo_config(db: Path, channel: str = "itire-demo") -> dict:
    return {
        "bus": {"interface": "virtual", "channel": channel},
        "wheels": [{"name": "front-left", "node": 0}, {"name": "rear-left", "node": 1}],
        "daq": {"silence_timeout_s": 0.4},
        "storage": {"database": str(db), "flush_interval_s": 0.05, "raw_strain": True},
        "publish": {"estimates": True},  # ITIRE_ESTIMATE frames for a dash logger on the bus
        "alerts": {
            "overload": {
                "raise": OVERLOAD_RAISE_N,
                "clear": OVERLOAD_CLEAR_N,
                "min_revolutions": 2,
                "clear_revolutions": 2,
            },
        },
    }


class _Progress:
    def __init__(self, service, sim, seconds: float, stream=sys.stderr) -> None:
        self.service, self.sim, self.seconds = service, sim, seconds
        self.stream = stream
        self.tty = stream.isatty()
        self.t0 = time.monotonic()
        self.next = 0.0
        self.width = 0
        self.seen = 0
        self.open: set[tuple[str, str]] = set()

    def line(self) -> str:
        doc = self.service.status()
        parts = [f"[{time.monotonic() - self.t0:5.1f}/{self.seconds:.0f} s]"]
        for name, w in doc["wheels"].items():
            last = w["last"]
            if last and last.get("fz_smooth_n") is not None:
                parts.append(
                    f"{name}: Fz {last['fz_smooth_n']:4.0f} N Fx {last['fx_smooth_n']:+5.0f} N "
                    f"{last['speed_mps'] / KMH:4.1f} km/h"
                )
            else:
                parts.append(f"{name}: -")
        al = doc["alerts"]
        parts.append("alerts: " + (", ".join(f"{a['rule']}({a['wheel']})" for a in al) if al else "none"))
        return "  ".join(parts)

    def __call__(self) -> bool:
        now = time.monotonic()
        log = self.service.alert_log
        while self.seen < len(log):
            a = log[self.seen]
            self.seen += 1
            key = (a.rule, a.wheel)
            if (a.state == "open") != (key in self.open):
                what = "RAISED " if a.state == "open" else "cleared"
                self.open.symmetric_difference_update({key})
                self._print(f"  ! alert {what} ({a.severity}) {a.message}")
                self.next = 0.0
        if now >= self.next:
            text = self.line()
            if self.tty:
                pad = max(0, self.width - len(text))
                self.stream.write("\r" + text + " " * pad)
                self.width = len(text)
                self.stream.flush()
            else:
                self._print(text)
            self.next = now + (0.25 if self.tty else 2.0)
        if self.sim.done.is_set():
            self.sim.check()
            return True
        return False

    def _print(self, text: str) -> None:
        if self.tty and self.width:
            self.stream.write("\r" + " " * self.width + "\r")
            self.width = 0
        self.stream.write(text + "\n")
        self.stream.flush()

    def end(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def run(args: argparse.Namespace) -> int:
    from itire.config import config_from_dict
    from itire.errors import InputError
    from itire.service import LoggerService, ServiceOptions, setup_logging
    from itire.service.sim import NodePlan, SimulatedNodes
    from itire.simulator.scenario import scenario_from_dict

    if args.seconds is not None and not args.seconds > 0:
        raise InputError(f"--seconds: must be > 0, got {args.seconds}")
    t_wall = time.monotonic()
    db = args.db.expanduser().resolve()
    if not db.parent.is_dir():
        raise InputError(f"--db: directory {db.parent} does not exist")
    setup_logging(0, stream=_Quiet(sys.stderr))
    config = config_from_dict(demo_config(db), source="itire demo", base_dir=Path.cwd())
    import can

    front = scenario_from_dict(FRONT, "itire demo: front-left")
    rear = scenario_from_dict(REAR, "itire demo: rear-left")
    from itire.simulator.generate import timeline

    total = float(timeline(rear).seg_t1[-1])
    silent = (SILENT_AT[0] * total, SILENT_AT[1] * total)
    plans = [NodePlan("front-left", front, 0, seed=1), NodePlan("rear-left", rear, 1, seed=2, silent=silent)]
    kwargs = config.bus.bus_kwargs()
    speed = 1.0 if args.seconds is None else total / args.seconds
    sim = SimulatedNodes(can.Bus(**kwargs), plans, speed=speed)
    print(
        f"itire demo: two wheels x 3 rosettes x 3 grids at 1 kHz on a virtual CAN bus; "
        f"{total:.1f} s of driving at {sim.speed:.1f}x real time -> {db.name}",
        file=sys.stderr,
    )
    service = LoggerService(
        config,
        db,
        bus_factory=lambda: can.Bus(**kwargs),
        options=ServiceOptions(status_path=db.with_suffix(".status.json")),
        source="virtual:itire-demo",
    )
    service.install_signal_handlers()
    dash = _Dash(config, can.Bus(**kwargs))  # the car's dash logger, listening on the same bus
    service.start()
    sim.start()
    progress = _Progress(service, sim, total / speed)
    try:
        code = service.run(until=progress)
    finally:
        progress.end()
        sim.stop()
        sim.bus.shutdown()
        dash.stop()
    if code != 0:
        print(f"itire demo: the logger failed: {service.failure}", file=sys.stderr)
        return code
    print_summary(db, service.session_id, sim.results, sys.stdout)
    dash.print_summary(sys.stdout)
    if not args.no_report:
        import importlib.util

        if importlib.util.find_spec("matplotlib") is None:  # the lean install: no figures
            print("report: skipped (no matplotlib); for the figures: pip install 'itire[report]'")
        else:
            from itire.analysis.report import write_report

            truth = {w: r.truth for w, r in sim.results.items()}
            html = write_report(db, service.session_id, args.report, truth=truth)
            print(f"report: {html}")
    print(f"itire demo: done in {time.monotonic() - t_wall:.1f} s (session {service.session_id} in {db})")
    return 0


class _Dash:
    """A dash logger on the bus: decodes the logger's ITIRE_ESTIMATE and ITIRE_LATERAL frames
    (python-can Notifier)."""

    def __init__(self, config, bus) -> None:
        import can

        from itire.daq.publish import EstimateCodec

        self.bus = bus
        self.codec = EstimateCodec(config.contract())
        self.ids = {self.codec.frame_id(w.node): w.name for w in config.wheels}
        lat = self.codec.lateral_message
        self.lateral_ids = {self.codec.frame_id(w.node, lat): w.name for w in config.wheels} if lat else {}
        self.frames: dict[str, int] = {w: 0 for w in self.ids.values()}
        self.lateral_frames: dict[str, int] = {w: 0 for w in self.ids.values()}
        self.last: dict[str, dict] = {}
        self.last_lateral: dict[str, dict] = {}
        self.notifier = can.Notifier(bus, [self._on_message], timeout=0.1)

    def _on_message(self, msg) -> None:
        wheel = self.ids.get(msg.arbitration_id)
        if wheel is not None:
            self.frames[wheel] += 1
            self.last[wheel] = self.codec.decode(msg.data)
            return
        wheel = self.lateral_ids.get(msg.arbitration_id)
        if wheel is not None:
            self.lateral_frames[wheel] += 1
            got = self.codec.decode_lateral(msg.data)
            if math.isfinite(got["fy_n"]):
                self.last_lateral[wheel] = got

    def stop(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()

    def print_summary(self, out) -> None:
        print("\ndash logger on the bus (ITIRE_ESTIMATE frames, one per revolution):", file=out)
        for wheel, n in self.frames.items():
            last = self.last.get(wheel)
            tail = "" if last is None else (
                f", last: revolution {last['revolution']}, Fz {last['fz_n']:.1f} N, Fx {last['fx_n']:.1f} N, "
                f"{last['speed_mps']:.2f} m/s"
            )  # fmt: skip
            print(f"  {wheel:<11} {n:>4} frames{tail}", file=out)
        print("dash logger on the bus (ITIRE_LATERAL frames, after each ITIRE_ESTIMATE):", file=out)
        for wheel, n in self.lateral_frames.items():
            last = self.last_lateral.get(wheel)
            tail = ", no lateral estimate yet (sent as not available)" if last is None else (
                f", last with Fy: revolution {last['revolution']}, Fy {last['fy_n']:+.1f} N, "
                f"Mz {last['mz_nm']:+.2f} N m"
            )  # fmt: skip
            print(f"  {wheel:<11} {n:>4} frames{tail}", file=out)
        out.flush()


class _Quiet:
    """Log stream for the demo: only errors reach the terminal (the progress shows the alerts)."""

    def __init__(self, stream) -> None:
        self.stream = stream

    def write(self, text: str) -> int:
        if "level=error" not in text and "level=critical" not in text:
            return len(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


def print_summary(db: Path, session: int, results: dict, out) -> None:
    """Per-wheel loads (estimated vs applied) and the alerts of the session."""
    from itire.storage.db import open_database
    from itire.storage.query import list_alerts, list_revolutions

    engine = open_database(db, create=False)
    try:
        rows = [SimpleNamespace(**r) for r in list_revolutions(engine, session=session, channel="fused")]
        alerts = sorted(
            (SimpleNamespace(**a) for a in list_alerts(engine, session=session)), key=lambda a: a.first_seen_s
        )
    finally:
        engine.dispose()
    t0 = min((r.t_start_s for r in rows), default=0.0)
    print(
        f"\nsession {session}: per-wheel loads (fused over the rosettes; applied = simulator truth)", file=out
    )
    hdr = (
        f"{'wheel':<11} {'revs':>4} {'Fz mean':>8} {'Fz max':>7} {'Fx min':>7} {'Fx max':>7} "
        f"{'|dFz| mean':>10} {'|dFx| mean':>10} {'Fy min':>7} {'Fy max':>7} {'|dFy| mean':>10}"
    )
    print(hdr, file=out)
    for wheel, res in results.items():
        mine = [r for r in rows if r.wheel == wheel and r.fz_n is not None]
        if not mine:
            print(f"{wheel:<11} {0:>4}", file=out)
            continue
        truth = {t.revolution: t for t in res.truth}
        fz = [r.fz_n for r in mine]
        fx = [r.fx_n for r in mine]
        dfz = [abs(r.fz_n - truth[r.revolution].fz_n) for r in mine if r.revolution in truth]
        dfx = [abs(r.fx_n - truth[r.revolution].fx_n) for r in mine if r.revolution in truth]
        lat = [r for r in mine if r.fy_n is not None]  # revolutions with a lateral estimate
        fy = [r.fy_n for r in lat]
        dfy = [abs(r.fy_n - truth[r.revolution].fy_n) for r in lat if r.revolution in truth]
        mean = lambda xs: sum(xs) / len(xs) if xs else math.nan  # noqa: E731
        fy_cols = f" {'-':>7} {'-':>7} {'-':>10}"
        if fy:
            fy_cols = f" {min(fy):>6.0f}N {max(fy):>6.0f}N {mean(dfy):>9.1f}N"
        print(
            f"{wheel:<11} {len(mine):>4} {mean(fz):>7.0f}N {max(fz):>6.0f}N {min(fx):>6.0f}N "
            f"{max(fx):>6.0f}N {mean(dfz):>9.1f}N {mean(dfx):>9.1f}N" + fy_cols,
            file=out,
        )
    print("\nalerts:", file=out)
    if not alerts:
        print("  (none)", file=out)
    for a in alerts:
        cleared = f"cleared at +{a.cleared_s - t0:.1f} s" if a.cleared_s is not None else "still open"
        print(
            f"  {a.severity:<8} {a.rule:<14} {a.wheel:<11} raised at +{a.first_seen_s - t0:.1f} s, {cleared}"
            f" ({a.count} obs.): {a.message}",
            file=out,
        )
    out.flush()
