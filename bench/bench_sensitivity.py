"""Sensitivity of FRTM-fit to a wrong tire file: Fz and Fx error per 0.1 bar of pressure, per 10 % of
kw, kv, EI and y, and per 5 degrees of rosette mounting.

    python bench/bench_sensitivity.py

The strain is simulated with the true tire perturbed one parameter at a time (Table 2 otherwise;
the rosette r1 mounted off its configured angle for the mounting row) and estimated with the
unperturbed Table 2 file: r1.circ, FRTM-fit, loads 500 and 1000 N at slip +0.02 (Fx ~ 130-260 N),
30 km/h, 1 kHz, ideal measurement (no noise: the table is the bias alone). The figure is the mean
error over the revolutions, in % of the applied force, for the perturbation up and down.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from itire.estimator.metrics import match_truth
from itire.estimator.pipeline import estimate_record
from itire.layout import DEFAULT_LAYOUT, SensorLayout
from itire.simulator.generate import simulate
from itire.simulator.scenario import Segment, load_scenario
from itire.tire import TireParams

NOMINAL = TireParams()
SEGMENTS = tuple(Segment(6, fz, 30 / 3.6, 0.02) for fz in (500.0, 1000.0))


def errors(tire: TireParams, mount_deg: float = 0.0) -> tuple[float, float]:
    """Mean Fz and Fx errors (%) of FRTM-fit with the nominal file on strain of ``tire``."""
    layout = DEFAULT_LAYOUT
    if mount_deg:
        ros = tuple(
            replace(r, mount_angle_rad=r.mount_angle_rad + math.radians(mount_deg)) if r.name == "r1" else r
            for r in DEFAULT_LAYOUT.rosettes
        )
        layout = SensorLayout(ros)
    sim = simulate(load_scenario("paper-test-1", tire=tire, segments=SEGMENTS, layout=layout), seed=0)
    ests = estimate_record(sim.record, NOMINAL, channels=["r1.circ"])
    dz, dx = [], []
    for e in ests:
        i = match_truth(e, sim.truth)
        if i is None or not math.isfinite(e.fz_n):
            continue
        t = sim.truth[i]
        dz.append((e.fz_n - t.fz_n) / t.fz_n)
        dx.append((e.fx_n - t.fx_n) / t.fx_n)
    if len(dz) < 6:
        raise SystemExit(f"only {len(dz)} finite estimates")
    return 100 * float(np.mean(dz)), 100 * float(np.mean(dx))


def main() -> None:
    t0 = time.perf_counter()
    z0, x0 = errors(NOMINAL)
    rows = [("none (matching file)", (z0, x0), (z0, x0))]
    n = NOMINAL
    for label, up, down in [
        ("p0 +-0.1 bar", n.with_(p0=n.p0 + 1e4), n.with_(p0=n.p0 - 1e4)),
        ("kw +-10 %", n.with_(kw=n.kw * 1.1), n.with_(kw=n.kw * 0.9)),
        ("kv +-10 %", n.with_(kv=n.kv * 1.1), n.with_(kv=n.kv * 0.9)),
        ("EI +-10 %", n.with_(EI=n.EI * 1.1), n.with_(EI=n.EI * 0.9)),
        ("y +-10 %", n.with_(y=n.y * 1.1), n.with_(y=n.y * 0.9)),
    ]:
        rows.append((label, errors(up), errors(down)))
    rows.append(("mounting +-5 deg", errors(n, 5.0), errors(n, -5.0)))
    print("true tire differs from the file by (file: Table 2)   Fz error (+ / -)     Fx error (+ / -)")
    for label, (zu, xu), (zd, xd) in rows:
        print(f"{label:<50} {zu:>+7.2f} / {zd:>+7.2f} %   {xu:>+7.2f} / {xd:>+7.2f} %")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
