"""Simulator throughput: simulated seconds per wall-clock second.

Three rosettes (9 channels) at 1 kHz, 10 km/h, bending model, 400 modes, measurement
chain on (5 ue noise, 100 ue offset, quarter bridge, 16-bit ADC). Two cases: loads that
change every 10 revolutions (like the paper's tests) and loads that change every
revolution (one strain-Fourier evaluation per revolution, the worst case). Target >= 500x.

    python bench/bench_simulator.py [--seconds 600]
"""

from __future__ import annotations

import argparse
import math
import time

from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, Scenario, Segment
from itire.tire import TireParams


def scenario(seconds: float, revs_per_segment: int) -> Scenario:
    v = 10 / 3.6
    t_rev = 2 * math.pi * TireParams().R / v
    n_rev = max(1, int(seconds / t_rev))
    segs = tuple(
        Segment(revolutions=revs_per_segment, fz_n=250.0 + 750.0 * ((k * 37) % 100) / 100, speed_mps=v,
                slip_ratio=0.02, mu_d=0.55)
        for k in range(max(1, n_rev // revs_per_segment))
    )  # fmt: skip
    return Scenario(
        name=f"bench-{revs_per_segment}",
        segments=segs,
        strain_model="bending",
        n_modes=400,
        measurement=MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="simulated duration per case")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    for revs in (10, 1):
        sc = scenario(args.seconds, revs)
        simulate(sc, seed=0)  # warm up (imports, caches)
        best = math.inf
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            res = simulate(sc, seed=0)
            best = min(best, time.perf_counter() - t0)
        sim_s = float(res.record.time_s[-1])
        n, c = res.record.strain_ue.shape
        print(
            f"loads change every {revs:2d} revolution(s): {sim_s:.1f} s simulated ({n} x {c} samples, "
            f"{len(res.truth)} revolutions, {len(sc.segments)} segments) in {best * 1e3:.1f} ms wall "
            f"-> {sim_s / best:,.0f}x real time"
        )


if __name__ == "__main__":
    main()
