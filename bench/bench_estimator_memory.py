"""FRTM-fit's unit-response tables: memory (tracemalloc) and float32 against float64.

    python bench/bench_estimator_memory.py

1. Memory: a fresh :class:`~itire.estimator.frtm_fit.FitModel` of the damped Table 2 tire
   (cw = cv = 100 N s/m^2), its speed nodes built as a drive at 10, 60 and 120 km/h needs
   them, measured with tracemalloc (numpy reports its buffers to it): bytes per node, the
   model after each speed, the row blender (a revolution of more than
   ``GATHER_BLEND_SAMPLES`` samples between two nodes), in float32 (the default) and in
   float64 (the tables before).
2. Exactness of float32: the same seeded revolutions fitted with float32 and with float64
   tables (FrtmFitter, warm starts, as in service): the largest difference of Fz and Fx, in N
   and in units of the estimate's own 1-sigma, and of the flags.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np

import itire.estimator.frtm_fit as ff
from itire.estimator.segmentation import segment_record
from itire.simulator.generate import simulate
from itire.simulator.scenario import KMH, MeasurementParams, Scenario, Segment
from itire.tire import TireParams

TIRE = TireParams(cw=100.0, cv=100.0)
MB = 1024.0 * 1024.0


def memory(dtype) -> None:
    ff.TABLE_DTYPE = dtype
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    model = ff.FitModel(TIRE)
    line = [f"{np.dtype(dtype).name:8s}"]
    for v in (10, 60, 120):
        omega = v * KMH / TIRE.R
        model.speed(omega)  # the nodes bracketing omega, built on first use
        line.append(f"{(tracemalloc.get_traced_memory()[0] - base) / MB:7.1f}")
    node = model.node(0)
    lower, upper, a = model.speed(60 * KMH / TIRE.R)
    before = tracemalloc.get_traced_memory()[0]
    b = model.blender()
    b.begin(lower, upper, a)
    blender = (tracemalloc.get_traced_memory()[0] - before) / MB
    peak = (tracemalloc.get_traced_memory()[1] - base) / MB
    tracemalloc.stop()
    line += [f"{node.nbytes / MB:7.1f}", f"{len(model._nodes):>5}", f"{blender:7.1f}", f"{peak:7.1f}"]
    print(" ".join(line))


def cases():
    for v, fs, noise in ((10, 1000.0, 1.0), (60, 1000.0, 2.0), (120, 1000.0, 2.0), (30, 2000.0, 5.0)):
        segs = tuple(
            Segment(revolutions=12, fz_n=fz, speed_mps=v * KMH, slip_ratio=s, mu_s=0.8, mu_d=0.6)
            for fz, s in ((400.0, 0.01), (700.0, 0.02), (1000.0, -0.015), (600.0, 0.0))
        )
        meas = MeasurementParams(ideal=False, noise_ue_rms=noise)
        yield (
            f"{v} km/h, {fs / 1000:.0f} kHz, {noise:.0f} ue",
            Scenario(name="m", segments=segs, sample_rate_hz=fs, tire=TIRE, measurement=meas),
        )


def exactness() -> None:
    print()
    print("float32 against float64 tables, the same revolutions (FrtmFitter, warm starts, seed 0)")
    head = f"{'case':22s} {'revs':>4} | {'max |dFz| N':>11} {'in sd':>6} | "
    print(head + f"{'max |dFx| N':>11} {'in sd':>6} | flags")
    for label, sc in cases():
        sim = simulate(sc, seed=0)
        revs = segment_record(sim.record, ["r1.circ"])["r1.circ"]
        out = {}
        for dtype in (np.float64, np.float32):
            ff.TABLE_DTYPE = dtype
            model = ff.FitModel(TIRE)
            model.speed(2 * math.pi / revs[1].dt_turn_s)
            fitter = ff.FrtmFitter(TIRE, model=model)
            out[dtype] = [fitter.estimate(r) for r in revs]
        a, b = out[np.float64], out[np.float32]
        dz = np.array([abs(x.fz_n - y.fz_n) for x, y in zip(a, b, strict=True)])
        dx = np.array([abs(x.fx_n - y.fx_n) for x, y in zip(a, b, strict=True)])
        sz = np.array([x.fz_sd_n for x in a])
        sx = np.array([x.fx_sd_n for x in a])
        flags = sum(x.flags != y.flags for x, y in zip(a, b, strict=True))
        print(
            f"{label:22s} {len(revs):>4} | {dz.max():>11.2e} {np.max(dz / sz):>6.3f} | "
            f"{dx.max():>11.2e} {np.max(dx / sx):>6.3f} | {flags} differ"
        )
    ff.TABLE_DTYPE = np.float32


if __name__ == "__main__":
    print("tracemalloc, MB: the model after the nodes for 10, 60, 120 km/h; one node; nodes kept;")
    print(f"the row blender; the peak (builds included). MAX_NODES = {ff.MAX_NODES} per model.")
    print(f"{'dtype':8s} {'10':>7} {'60':>7} {'120':>7} {'node':>7} {'kept':>5} {'blender':>7} {'peak':>7}")
    memory(np.float64)
    memory(np.float32)
    exactness()
