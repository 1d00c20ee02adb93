"""The estimation stage's small per-block and per-revolution parts, each alone, hot and cold.

    python bench/bench_stage_parts.py [--minutes 0.5] [--repeat 5] [--cold-minutes 0.25]
                                      [--sleep-ms 20]

The drive of ``bench/bench_e2e.py`` (4 wheels x 3 rosettes x 3 grids at 1 kHz), cut into the DAQ's
25 ms blocks as ``bench/bench_stage.py`` cuts it, through the parts around the fits:

* **segmentation**: :meth:`RevolutionSegmenter.process_block` of every block, per call;
  hot (the blocks back to back, best of ``--repeat`` fresh stages) and **cold**: a batch of
  the four wheels' blocks every ``--sleep-ms`` (sleeping between batches as the live estimator
  process does, so caches and branch predictors have gone cold), split into the calls that
  emit a revolution and the quiet ones;
* **alerts**: :meth:`itire.health.AlertEngine.process_revolution` of every group, per wheel
  revolution (hot, best of ``--repeat``);
* **group**: :meth:`EstimationStage._finish` (fusion, the two Kalman steps, the smoothed row)
  replayed on the groups of one run, per wheel revolution (hot, best of ``--repeat``).

Times are the thread's CPU clock (``time.thread_time_ns``); the machine is shared, so the
figures move with its load: compare runs of two trees back to back. The groups come from one
pass of the whole stage (the FRTM fits included), which takes most of the run time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_stage import blocks_of  # noqa: E402

from itire.config import config_from_dict  # noqa: E402
from itire.health import AlertEngine  # noqa: E402
from itire.service import estimation as est_mod  # noqa: E402
from itire.service.core import alert_config_for  # noqa: E402


def _config(wheels: int):
    return config_from_dict(
        {
            "bus": {"interface": "virtual", "channel": "bench-stage-parts"},
            "wheels": [{"name": f"w{i + 1}", "node": i} for i in range(wheels)],
        },
        source="bench_stage_parts",
    )


def segmentation_hot(cfg, blocks, repeat: int) -> float:
    """Best per-call CPU (us) of the segmenters over the blocks, fresh stages."""
    best = float("inf")
    for _ in range(repeat):
        segs = {n: w.segmenter for n, w in est_mod.EstimationStage(cfg).wheels.items()}
        t0 = time.thread_time_ns()
        for b in blocks:
            segs[b.wheel].process_block(b)
        best = min(best, (time.thread_time_ns() - t0) / len(blocks) / 1e3)
    return best


def segmentation_cold(cfg, blocks, wheels: int, sleep_s: float) -> tuple[float, float, int, float, int]:
    """(all, emitting, n emitting, quiet, n quiet) per-call CPU (us), a batch every ``sleep_s``."""
    segs = {n: w.segmenter for n, w in est_mod.EstimationStage(cfg).wheels.items()}
    emit = quiet = 0
    n_emit = n_quiet = 0
    for i in range(0, len(blocks), wheels):
        time.sleep(sleep_s)
        for b in blocks[i : i + wheels]:
            t0 = time.thread_time_ns()
            revs = segs[b.wheel].process_block(b)
            dt = time.thread_time_ns() - t0
            if revs:
                emit, n_emit = emit + dt, n_emit + 1
            else:
                quiet, n_quiet = quiet + dt, n_quiet + 1
    n = max(n_emit + n_quiet, 1)
    per_emit, per_quiet = emit / max(n_emit, 1) / 1e3, quiet / max(n_quiet, 1) / 1e3
    return (emit + quiet) / n / 1e3, per_emit, n_emit, per_quiet, n_quiet


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=0.5, help="drive for the hot figures")
    ap.add_argument("--cold-minutes", type=float, default=0.25, help="drive replayed with sleeps")
    ap.add_argument("--sleep-ms", type=float, default=20.0, help="sleep between the cold batches")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--wheels", type=int, default=4, choices=(1, 2, 3, 4))
    args = ap.parse_args()
    cfg = _config(args.wheels)
    print(f"bench_stage_parts: {args.minutes:g} min of {args.wheels} wheels, 25 ms blocks ...", flush=True)
    blocks = blocks_of(args.minutes, args.wheels, 25.0)

    # one pass of the whole stage: the groups _finish and the alert engine get
    calls = []
    finish = est_mod.EstimationStage._finish

    def spy(self, w, k, sensors):
        calls.append((w.name, k, list(sensors)))
        return finish(self, w, k, sensors)

    est_mod.EstimationStage._finish = spy
    stage = est_mod.EstimationStage(cfg)
    groups = []
    try:
        for b in blocks:
            groups += [obj for kind, obj in est_mod._dispatch(stage, "block", b) if kind == "result"]
    finally:
        est_mod.EstimationStage._finish = finish
    alert_groups = [g.alert_group() for g in groups]

    seg_hot = segmentation_hot(cfg, blocks, args.repeat)
    best_alerts = best_group = float("inf")
    for _ in range(args.repeat):
        engine = AlertEngine(alert_config_for(cfg))
        t0 = time.thread_time_ns()
        for g in alert_groups:
            engine.process_revolution(g)
        best_alerts = min(best_alerts, (time.thread_time_ns() - t0) / len(alert_groups) / 1e3)
        fresh = est_mod.EstimationStage(cfg)
        t0 = time.thread_time_ns()
        for name, k, sensors in calls:
            fresh._finish(fresh.wheels[name], k, sensors)
        best_group = min(best_group, (time.thread_time_ns() - t0) / len(calls) / 1e3)
    cold_blocks = [b for b in blocks if float(b.time_s[-1]) <= args.cold_minutes * 60.0]
    sleep_s = args.sleep_ms * 1e-3
    allc, emit, n_emit, quiet, n_quiet = segmentation_cold(cfg, cold_blocks, args.wheels, sleep_s)

    print(f"  {len(blocks)} blocks, {len(groups)} wheel revolutions (groups), {len(calls)} group calls")
    print("  CPU, us (thread clock):")
    print(f"    segmentation, hot (best of {args.repeat})        {seg_hot:8.1f} per call")
    print(f"    segmentation, cold ({args.sleep_ms:g} ms sleeps)         {allc:8.1f} per call "
          f"(emitting {emit:.1f} x {n_emit}, quiet {quiet:.1f} x {n_quiet})")  # fmt: skip
    print(f"    alerts (process_revolution), hot         {best_alerts:8.1f} per wheel revolution")
    print(f"    group (_finish: fusion, Kalman), hot     {best_group:8.1f} per wheel revolution")
    return 0


if __name__ == "__main__":
    sys.exit(main())
