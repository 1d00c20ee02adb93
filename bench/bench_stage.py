"""Where the logger's non-DAQ CPU goes, per wheel revolution: the estimation stage replayed in one thread.

    python bench/bench_stage.py [--minutes 1] [--wheels 4] [--out rows.csv] [--compare rows.csv]
                                [--batched] [--paced]

The drive of ``bench/bench_e2e.py`` (the same seeded scenarios, 4 wheels x 3 rosettes x 3 grids
at 1 kHz) is cut into the blocks the DAQ hands on (one per wheel every ``--block-ms``, 25 ms by
default, as ``daq.batch_interval_s: 0.025``) and replayed, as fast as it goes, through what the
live logger runs after the DAQ:

* the :class:`itire.service.estimation.EstimationStage` (segmentation, the FRTM fits, the
  lateral pass of the r1/r2 pair, fusion, Kalman), its commands and outputs pickled and
  unpickled as the estimator process's pipes do (blocks packed by
  :func:`itire.service.estimation.encode_block`);
* the alert engine (:class:`itire.health.AlertEngine`);
* the storage writer's transaction (:meth:`itire.storage.writer.StorageWriter._write`) on a
  SQLite file, one per command with rows, as the service's wake-up after each command does.

Every part is timed on the thread's CPU clock (``time.thread_time``) by wrapping the functions
named in the table (inclusive times: a row includes the rows indented under it); the table gives
ms of CPU per wheel revolution (a wheel revolution = 3 sensor rows + fused + smoothed). The
machine is shared: the absolute figures move with its load, the shares less. ``--paced``
replays in real time, sleeping between blocks as the live estimator process does: the same work
then costs more CPU (caches and branch predictors gone cold, other processes in between).

``--batched`` hands the blocks on as the live service does: the wheels' blocks of one DAQ batch
(the same block interval) in one command list (``_dispatch_many``, in order), and prints how long
each fused row waited in the stage, from the batch's start to the output list carrying it, on the
thread's CPU clock (the estimation stage's share of the live latency without the pipes, the
machine's run queue and the DAQ: its own work plus the other wheels' work queued before it in
the same batch): the p50/p99 over the drive. Without it each block is its own batch.

``--out FILE`` writes every stored row (``Estimate.as_row``, full precision) to a CSV;
``--compare FILE`` compares this run's rows with such a file (the same rows, values within a
relative 1e-9) and exits 1 when they differ: how a change is checked for "results unchanged".
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import math
import pickle
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_e2e import drive  # noqa: E402

from itire.config import config_from_dict  # noqa: E402
from itire.records import Estimate, SampleBlock  # noqa: E402
from itire.service import estimation as est_mod  # noqa: E402
from itire.simulator.generate import simulate  # noqa: E402
from itire.simulator.scenario import scenario_from_dict  # noqa: E402

ACC: dict[str, float] = defaultdict(float)
CALLS: dict[str, int] = defaultdict(int)


def timed(name: str, fn):
    """``fn`` with its CPU time (inclusive) added to ``ACC[name]``."""

    @functools.wraps(fn)
    def wrapper(*a, **k):
        t0 = time.thread_time()
        try:
            return fn(*a, **k)
        finally:
            ACC[name] += time.thread_time() - t0
            CALLS[name] += 1

    return wrapper


def patch(owner, attr: str, name: str) -> None:
    if hasattr(owner, attr):  # (an older tree may lack a part: its row stays 0)
        setattr(owner, attr, timed(name, getattr(owner, attr)))


def instrument() -> list[tuple[str, int]]:
    """Wrap the parts; returns the table's rows (name, indent)."""
    from itire.estimator import frtm_fit, fusion, lateral_fit, segmentation, smoothing
    from itire.health import AlertEngine

    S = est_mod.EstimationStage
    patch(segmentation.RevolutionSegmenter, "process_block", "segmentation")
    patch(S, "_estimate_one", "sensor estimate (FRTM fit + flags)")
    patch(frtm_fit.FrtmFitter, "fit", "FRTM fits (all)")
    patch(frtm_fit, "misfit_limit", "misfit_limit (F quantile)")
    patch(lateral_fit, "misfit_limit", "misfit_limit (F quantile)")
    patch(lateral_fit, "pair_revolution", "lateral pair (mean fit, lateral fit, decoupling)")
    patch(lateral_fit, "fit_lateral", "lateral fit")
    patch(lateral_fit.LateralModel, "design", "lateral design matrix")
    patch(lateral_fit.LateralModel, "unit_curvature", "lateral grid interpolation")
    patch(lateral_fit, "gauge_strain", "lateral strain removed")
    patch(S, "_finish", "group: fusion + smoothing")
    patch(fusion, "fuse_revolution", "fusion")
    patch(smoothing.ForceSmoother, "step", "Kalman steps")
    patch(AlertEngine, "process_revolution", "alerts")
    return [
        ("segmentation", 1),
        ("sensor estimate (FRTM fit + flags)", 1),
        ("lateral pair (mean fit, lateral fit, decoupling)", 1),
        ("lateral fit", 2),
        ("lateral grid interpolation", 3),
        ("lateral design matrix", 3),
        ("lateral strain removed", 2),
        ("FRTM fits (all)", 1),
        ("misfit_limit (F quantile)", 1),
        ("group: fusion + smoothing", 1),
        ("fusion", 2),
        ("Kalman steps", 2),
    ]


def blocks_of(minutes: float, wheels: int, block_ms: float):
    """The drive's SampleBlocks in time order (one per wheel and block interval)."""
    per_wheel = []
    for w in range(wheels):
        res = simulate(scenario_from_dict(drive(minutes, w), f"bench w{w + 1}"), seed=w)
        rec = res.record
        keep = rec.time_s <= minutes * 60.0
        t, x, ang = rec.time_s[keep], rec.strain_ue[keep], rec.angle_rad[keep]
        step = max(1, round(block_ms * 1e-3 * rec.sample_rate_hz))
        sat = np.zeros((step, x.shape[1]), bool)
        blks = []
        for a in range(0, len(t), step):
            b = min(len(t), a + step)
            blks.append(
                SampleBlock(f"w{w + 1}", tuple(rec.channels), a, t[a:b].copy(), x[a:b].copy(),
                            sat[: b - a].copy(), ang[a:b].copy())
            )  # fmt: skip
        per_wheel.append(blks)
    out = [b for blks in per_wheel for b in blks]
    out.sort(key=lambda b: (float(b.time_s[-1]), b.wheel))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--wheels", type=int, default=4, choices=(1, 2, 3, 4))
    ap.add_argument("--block-ms", type=float, default=25.0)
    ap.add_argument("--no-lateral", action="store_true")
    ap.add_argument("--paced", action="store_true", help="replay in real time (sleeping between blocks)")
    ap.add_argument("--batched", action="store_true", help="the wheels' blocks of one interval as one batch")
    ap.add_argument("--out", type=Path, help="write every stored row to this CSV")
    ap.add_argument("--compare", type=Path, help="compare the rows with this CSV (exit 1 when they differ)")
    args = ap.parse_args()

    from itire.health import AlertEngine
    from itire.service.core import alert_config_for
    from itire.storage.api import start_session
    from itire.storage.db import open_database
    from itire.storage.writer import FlagUpdate, StorageWriter

    rows_order = instrument()
    what = f"{args.minutes:g} min of {args.wheels} wheels, {args.block_ms:g} ms blocks"
    print(f"bench_stage: {what} ...", flush=True)
    blocks = blocks_of(args.minutes, args.wheels, args.block_ms)
    cfg = config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": "bench-stage"},
            "wheels": [{"name": f"w{i + 1}", "node": i} for i in range(args.wheels)],
            **({"estimator": {"lateral": False}} if args.no_lateral else {}),
        },
        source="bench_stage",
    )
    stage = est_mod.EstimationStage(cfg)
    alerts = AlertEngine(alert_config_for(cfg))
    tmp = tempfile.mkdtemp(prefix="itire-bench-stage-")
    engine = open_database(str(Path(tmp) / "stage.db"))
    sid = start_session(engine, source="bench_stage")
    writer = StorageWriter(engine, sid)
    writer._seq = 0
    # the commands as the pipe to the estimator process carries them
    encode = getattr(est_mod, "_encode_command", lambda k, o: (k, o))
    decode = getattr(est_mod, "_decode_command", lambda k, o: (k, o))
    stored: list[Estimate] = []  # the rows as the database holds them
    where: dict[tuple[str, str, int], int] = {}
    commits = 0
    t_wall0, t_data0 = time.perf_counter(), float(blocks[0].time_s[-1])

    def handle(outs) -> int:
        """The outputs of one command: up the pipe, the output thread, one writer transaction."""
        t0 = time.thread_time()
        if outs:  # the child sends nothing up for a command without outputs
            outs = pickle.loads(pickle.dumps(("batch", outs, 0, 0), protocol=pickle.HIGHEST_PROTOCOL))[1]
        ACC["IPC: outputs up (pickle + unpickle)"] += time.thread_time() - t0
        # the service's output thread: alerts, rows for the writer, one transaction per command
        t0 = time.thread_time()
        batch: list = []
        for kind, obj in outs:
            if kind == "estimate":  # main's code before the revolution left the stage whole
                batch.append(obj)
            elif kind == "result":
                if hasattr(obj, "rows"):  # the whole wheel revolution: 5 rows, final flags
                    batch.extend(obj.rows())
                else:  # main's: the group's derived rows, fusion's verdict as UPDATEs
                    batch.extend(obj.derived())
                    ups = obj.flag_updates
                    batch.extend(FlagUpdate(e.wheel, e.channel, e.revolution, e.flags) for e in ups)
                alerts.process_revolution(obj.alert_group())
        ACC["output thread (alerts, rows)"] += time.thread_time() - t0
        if not batch:
            return 0
        t0 = time.thread_time()
        writer._write(batch)
        ACC["writer transaction"] += time.thread_time() - t0
        for b in batch:
            if isinstance(b, Estimate):
                where[(b.wheel, b.channel, b.revolution)] = len(stored)
                stored.append(b)
            elif isinstance(b, FlagUpdate):  # main's code: the row as the UPDATE leaves it
                i = where[(b.wheel, b.channel, b.revolution)]
                stored[i] = dataclasses.replace(stored[i], flags=b.flags)
        return 1

    waited: list[float] = []  # CPU s from the batch's start to each fused row's output list
    if args.batched:  # one batch: every wheel's block of the same interval (the same first sample)
        batches: dict[int, list[SampleBlock]] = defaultdict(list)
        for blk in blocks:
            batches[blk.counter0].append(blk)
        todo = [batches[k] for k in sorted(batches)]
    else:
        todo = [[blk] for blk in blocks]
    for batch in todo:
        if args.paced:  # as live: each block when its last sample is due, the caches gone cold meanwhile
            due = max(float(b.time_s[-1]) for b in batch)
            while (ahead := t_wall0 + due - t_data0 - time.perf_counter()) > 0:
                time.sleep(ahead)
        # commands down the pipe
        t0 = time.thread_time()
        cmds = [decode(*pickle.loads(pickle.dumps(encode("block", blk), protocol=pickle.HIGHEST_PROTOCOL)))
                for blk in batch]  # fmt: skip
        ACC["IPC: block down (pickle + unpickle)"] += time.thread_time() - t0
        lists = est_mod._dispatch_many(stage, cmds)
        spent = 0.0  # CPU in the stage since the batch's start (not the output side's, done meanwhile live)
        while True:
            t0 = time.thread_time()
            outs = next(lists, None)
            spent += time.thread_time() - t0
            ACC["estimation stage (child process)"] += time.thread_time() - t0
            if outs is None:
                break
            waited += [spent for kind, obj in outs if kind == "result" and obj.fused is not None]
            commits += handle(outs)
    t0 = time.thread_time()
    outs = est_mod._dispatch(stage, "flush", None)
    ACC["estimation stage (child process)"] += time.thread_time() - t0
    for kind, obj in outs:
        if kind == "estimate":
            stored.append(obj)
        elif kind == "result":
            stored.extend(obj.rows() if hasattr(obj, "rows") else obj.derived())
    engine.dispose()

    fused = sum(1 for e in stored if e.channel == "fused")
    n = max(fused, 1)
    print(f"  {len(blocks)} blocks, {stage.revolutions} sensor revolutions, {fused} wheel revolutions "
          f"(fused rows), {len(stored)} rows in {commits} transactions; "
          f"estimate errors {stage.estimate_errors}")  # fmt: skip
    print("  CPU per wheel revolution, ms (thread CPU clock; indented rows are parts of the one above):")
    total = 0.0
    top = [
        "IPC: block down (pickle + unpickle)",
        "estimation stage (child process)",
        "IPC: outputs up (pickle + unpickle)",
        "output thread (alerts, rows)",
        "writer transaction",
    ]
    for name in top:
        v = ACC[name] * 1e3 / n
        total += v
        print(f"    {name:<52s} {v:7.3f}")
        if name == "estimation stage (child process)":
            for sub, ind in rows_order:
                print(f"    {'  ' * ind + sub:<52s} {ACC[sub] * 1e3 / n:7.3f}   ({CALLS[sub]} calls)")
        if name == "output thread (alerts, rows)":
            print(f"    {'  alerts':<52s} {ACC['alerts'] * 1e3 / n:7.3f}")
    print(f"    {'total':<52s} {total:7.3f}")
    rate = fused / (args.minutes * 60.0)
    print(f"  at the drive's {rate:.1f} wheel revolutions/s: {total * rate / 10:.1f} % of a core")
    if waited:
        w = np.asarray(waited) * 1e3
        how = "the wheels' blocks of an interval in one batch" if args.batched else "one block a batch"
        print(f"  {how}: a fused row's wait in the stage from its batch's start (CPU ms): "
              f"p50 {np.percentile(w, 50):.2f}, p90 {np.percentile(w, 90):.2f}, "
              f"p99 {np.percentile(w, 99):.2f}, max {w.max():.2f} (n={w.size})")  # fmt: skip

    rows = [e.as_row() for e in stored]
    rows.sort(key=lambda r: (r["wheel"], r["revolution"], r["channel"]))
    if args.out:
        with args.out.open("w", newline="") as f:
            wr = csv.DictWriter(f, fieldnames=list(rows[0]))
            wr.writeheader()
            for r in rows:
                wr.writerow({k: repr(v) if isinstance(v, float) else v for k, v in r.items()})
        print(f"  rows written to {args.out}")
    if args.compare:
        return compare(rows, args.compare)
    return 0


def compare(rows: list[dict], path: Path) -> int:
    with path.open() as f:
        ref = list(csv.DictReader(f))
    if len(ref) != len(rows):
        print(f"  compare: {len(rows)} rows, {path} has {len(ref)}: DIFFERENT")
        return 1
    worst: dict[str, float] = {}
    other: dict[str, int] = defaultdict(int)  # columns that are not floats: rows that differ
    for a, b in zip(rows, ref, strict=True):
        for k, v in a.items():
            w = b[k]
            if isinstance(v, float):
                x = float(w)
                if math.isnan(v) and math.isnan(x):
                    continue
                d = abs(v - x) / max(abs(x), 1e-12) if not (math.isnan(v) or math.isnan(x)) else math.inf
                worst[k] = max(worst.get(k, 0.0), d)
            elif str(v) != w:
                other[k] += 1
                if other[k] <= 5:
                    where = f"{a['wheel']} rev {a['revolution']} {a['channel']} {k}"
                    print(f"  compare: {where}: {v!r} vs {w!r}: DIFFERENT")
    if other:
        diff = ", ".join(f"{k} ({n} rows)" for k, n in other.items())
        print(f"  compare: {len(rows)} rows, DIFFERENT in {diff}")
        return 1
    bad = {k: d for k, d in worst.items() if d > 1e-9}
    top = sorted(worst.items(), key=lambda kv: -kv[1])[:4]
    print("  compare: largest relative differences: " + ", ".join(f"{k} {d:.2g}" for k, d in top))
    same = "identical" if not any(worst.values()) else "the same within 1e-9"
    print(f"  compare: {len(rows)} rows, " + (same if not bad else f"DIFFERENT in {sorted(bad)}"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
