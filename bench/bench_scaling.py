"""How the logger's cost grows: wheels x sample rate x frame type, FRTM-fit time x samples per revolution.

    python bench/bench_scaling.py                 # both tables (~8 min)
    python bench/bench_scaling.py --seconds 20 --only logger|fit|workers

1. **CPU per second of driving.** For 1, 2, 4 wheels x 1, 2 kHz x classical (3 rosette frames
   per sample) / CAN FD frames (one 64-byte frame per 3 instants), the simulated nodes of
   ``bench_e2e.py`` (a varied drive, 10-30 km/h, 400-900 N) publish ``--seconds`` of driving in
   real time on a python-can virtual bus and the whole ``itire run`` pipeline
   (:class:`itire.service.LoggerService`) logs it. After ``--warm`` seconds, the CPU of the
   logger (the main process without the publisher thread, plus the estimator process) per
   second of driving, in % of one core; beside it the DAQ alone (the reader's receive and worker
   threads) and the estimator process alone; per wheel and per 1000 frames.
2. **FRTM-fit time against samples per revolution**: the fit of ``FrtmFitter.estimate`` on
   simulated revolutions (damped Table 2 tire, 2 ue noise, angle reference) at 1 and 2 kHz
   and 10-120 km/h; ms per fit and us per sample.
3. **estimator.workers 0, 1, 2, 4** (in a thread of the main process, one child process, the
   wheels shared out over 2 or 4), 4 wheels, 1 kHz, classical, at 10-30 and at 90-130 km/h: CPU
   of each process, revolutions estimated, the fused rows' latency (p50/p99) and frames lost.

The machine is shared: absolute CPU figures are noisy; compare rows of one run.
"""

from __future__ import annotations

import argparse
import math
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can  # noqa: E402
from bench_e2e import Publisher, merged_frames, pid_cpu_s, process_cpu_s, thread_cpu_s, threads_cpu_s  # noqa: E402

from itire.config import config_from_dict  # noqa: E402
from itire.service import LoggerService, ServiceOptions  # noqa: E402

DAQ_THREADS = ("itire-daq-rx", "itire-daq-worker")


def run_logger(
    wheels: int,
    fs: float,
    fd: bool,
    seconds: float,
    warm: float,
    workers: int = 1,
    speed_kmh: tuple[float, float] = (10.0, 30.0),
) -> dict:
    """One real-time run of the logger; CPU over the window after the warm-up, and the latency of
    the fused rows of that window (last sample -> the commit of the row returned)."""
    frames = merged_frames((seconds + 2.0) / 60.0, wheels, fs, fd, speed_kmh)
    tmp = tempfile.mkdtemp(prefix="itire-scaling-")
    ch = f"itire-scaling-{wheels}-{fs:.0f}-{int(fd)}-{workers}-{time.monotonic_ns()}"
    bus = {"interface": "virtual", "channel": ch}
    if fd:
        bus["fd"] = True
    cfg = config_from_dict(
        {
            "bus": bus,
            "wheels": [{"name": f"w{i + 1}", "node": i, "sample_rate_hz": fs} for i in range(wheels)],
            "storage": {"database": str(Path(tmp) / "bench.db")},
            "daq": {"batch_interval_s": 0.025, "reorder_window": 8},
            "estimator": {"workers": workers},
        },
        source="bench_scaling",
    )
    kwargs = cfg.bus.bus_kwargs()
    svc = LoggerService(cfg, bus_factory=lambda: can.Bus(**kwargs),
                        options=ServiceOptions(status_path=Path(tmp) / "status.json"))  # fmt: skip
    svc.start()
    commit_done: dict[int, float] = {}  # batch seq -> host time after its COMMIT returned
    svc.writer.on_commit = lambda seq, _n: commit_done.__setitem__(seq, time.time())
    pub = Publisher(can.Bus(**kwargs), frames)
    children = svc.backend.pids if getattr(svc.backend, "process", False) else []
    marks: dict[str, tuple] = {}

    def mark(name: str, now: float) -> None:
        th = threads_cpu_s()
        daq = sum(th.get(n, 0.0) for n in DAQ_THREADS)
        marks[name] = (now, process_cpu_s(), thread_cpu_s(pub.tid), sum(pid_cpu_s(c) for c in children), daq,
                       svc.results, time.time())  # fmt: skip

    t_start = time.perf_counter()

    def until() -> bool:
        now = time.perf_counter()
        if "warm" not in marks and now - t_start >= warm:
            mark("warm", now)
        if not pub.done.is_set() and now - t_start <= warm + seconds:
            mark("last", now)
        return pub.done.is_set() or now - t_start > warm + seconds + 1.0

    pub.start()
    pub.started.wait()
    code = svc.run(until=until)
    pub.bus.shutdown()
    if pub.error:
        raise pub.error
    c = svc.reader.counters()
    w0, w1 = marks["warm"], marks["last"]
    span = w1[0] - w0[0]
    proc = (w1[1] - w0[1]) / span
    pubc = (w1[2] - w0[2]) / span
    est = (w1[3] - w0[3]) / span
    daq = (w1[4] - w0[4]) / span
    main = proc - pubc
    n_frames = len(frames) / (float(frames.t[-1] - frames.t[0]) or 1.0)
    con = sqlite3.connect(Path(tmp) / "bench.db")
    rows = con.execute("SELECT t_end_s, batch FROM revolutions WHERE session_id = ? AND channel = 'fused'",
                       (svc.session_id,)).fetchall()  # fmt: skip
    con.close()
    lat = [commit_done[b] - t for t, b in rows if b in commit_done and w0[6] <= t <= w1[6]]
    p50, p99 = (1000 * np.percentile(lat, [50, 99])) if lat else (math.nan, math.nan)
    return dict(
        p50=p50, p99=p99,
        code=code, span=span, main=100 * main, est=100 * est, daq=100 * daq, logger=100 * (main + est),
        frames_s=n_frames, lost=c.get("queue_dropped", 0) + sum(v for k, v in c.items() if k.endswith(".missing_samples")),  # noqa: E501
        revs_s=(w1[5] - w0[5]) / span,
    )  # fmt: skip


def logger_table(seconds: float, warm: float) -> None:
    print(f"1. CPU per second of driving (% of one core), {seconds:g} s after {warm:g} s warm-up, real time, "
          "virtual bus; batch_interval_s 0.025, reorder_window 8, estimator.workers 1")  # fmt: skip
    print("| wheels | rate | frames | frames/s | logger | per wheel | DAQ (rx + worker) "
          "| DAQ per 1000 frames/s | estimator process | revolutions/s | lost |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for fd in (False, True):
        for fs in (1000.0, 2000.0):
            for wheels in (1, 2, 4):
                r = run_logger(wheels, fs, fd, seconds, warm)
                kind = "FD" if fd else "classical"
                print(f"| {wheels} | {fs / 1000:g} kHz | {kind} | {r['frames_s']:,.0f} | "
                      f"{r['logger']:.1f} % | {r['logger'] / wheels:.1f} % | {r['daq']:.1f} % | "
                      f"{1000 * r['daq'] / r['frames_s']:.2f} % | {r['est']:.1f} % | {r['revs_s']:.1f} | "
                      f"{r['lost']} |", flush=True)  # fmt: skip


def fit_table() -> None:
    from bench_estimator_speed import TIRE, scenario

    from itire.estimator.frtm_fit import FrtmFitter
    from itire.estimator.segmentation import segment_record
    from itire.simulator.generate import simulate
    from itire.simulator.scenario import KMH

    print("2. FRTM-fit time against samples per revolution (FrtmFitter.estimate, r1.circ, damped Table 2 "
          "tire, 2 ue noise; median of 48 revolutions; one process, noisy machine)")  # fmt: skip
    print("| rate | km/h | samples/rev | ms per fit | us per sample |")
    print("|---|---|---|---|---|")
    for fs in (1000.0, 2000.0):
        for v in (120, 90, 60, 30, 10):
            sim = simulate(scenario(v, fs, 2.0), seed=0)
            revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
            fitter = FrtmFitter(TIRE)
            fitter.model.speed(2 * math.pi * v * KMH / TIRE.R)  # the speed node first (not timed)
            dts = []
            for r in revs:
                t0 = time.perf_counter()
                fitter.estimate(r)
                dts.append(time.perf_counter() - t0)
            n = int(np.median([len(r.strain_ue) for r in revs]))
            ms = 1e3 * float(np.median(dts[1:]))
            print(f"| {fs / 1000:g} kHz | {v} | {n} | {ms:.2f} | {1e3 * ms / n:.1f} |", flush=True)


def workers_table(seconds: float, warm: float) -> None:
    print(
        "3. estimator.workers, 4 wheels, 1 kHz, classical (% of one core; fused rows' latency, last sample "
        "-> committed), at the e2e drive's 10-30 km/h and at 90-130 km/h (5-6x the revolutions)"
    )  # noqa: E501
    print("| drive | estimator.workers | main process | estimator processes | logger | DAQ | revolutions/s "
          "| latency p50 / p99 | lost |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for speed in ((10.0, 30.0), (90.0, 130.0)):
        for workers in (0, 1, 2, 4):
            r = run_logger(4, 1000.0, False, seconds, warm, workers, speed)
            where = "thread" if workers == 0 else "child process" + ("es" if workers > 1 else "")
            print(f"| {speed[0]:.0f}-{speed[1]:.0f} km/h | {workers} ({where}) | {r['main']:.1f} % | "
                  f"{r['est']:.1f} % | {r['logger']:.1f} % | {r['daq']:.1f} % | {r['revs_s']:.1f} | "
                  f"{r['p50']:.0f} / {r['p99']:.0f} ms | {r['lost']} |", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds per run (default 20)")
    ap.add_argument("--warm", type=float, default=6.0, help="warm-up seconds before measuring (default 6)")
    ap.add_argument("--only", choices=("logger", "fit", "workers"))
    args = ap.parse_args()
    if args.only in (None, "logger"):
        logger_table(args.seconds, args.warm)
    if args.only in (None, "fit"):
        fit_table()
    if args.only in (None, "workers"):
        workers_table(args.seconds, args.warm)


if __name__ == "__main__":
    main()
