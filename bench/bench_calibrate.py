"""Rig calibration demonstration: a simulated drum-rig campaign whose true tire is not Table 2.

    python bench/bench_calibrate.py [--quick] [--lateral]

The true tire differs from the Table 2 starting file in several parameters at once: ``kw``
+20 %, ``kv`` -15 %, ``y`` +10 %, and the rig's pressure reading is 0.1 bar below the true
inflation. Training runs: readings 0.9 / 1.0 / 1.1 bar at 20 / 40 / 30 km/h, loads 400 and
800 N, slip +-0.02 (traction and braking), 1.5 ue rms noise, 100 Hz load cell with 2 N rms
noise. Held-out runs: other loads (600, 1000 N), speeds (30, 50 km/h) and readings (0.95,
1.05 bar). The campaign is written as strain CSVs and load-cell CSVs, then calibrated with the
command line (printed), so the figures are those of ``itire calibrate``: each parameter with
its standard error and correlations, and FRTM-fit's held-out errors before and after.

``--lateral``: the lateral model instead. The true tire has ``ky`` +15 %, ``EIy`` -10 %, ``kby``
+20 % and rosettes 10 % farther from the band centreline than configured (r1 +33 mm, r2 -33 mm
against +-30 mm; the in-plane parameters and the pressure reading are right). Training runs:
readings 0.9 / 1.1 bar at 40 km/h, 500 and 900 N, slip angles +0.5, +1, -1 deg, free rolling,
1 ue rms noise; the load cell logs Fz, Fx, Fy (2 N rms), Mz (0.05 N m rms) and the slip angle
at 100 Hz. Held-out runs: 700 and 1100 N, -0.75 / +1.5 / +2 deg, 60 km/h, 1.0 bar. The command
``itire calibrate --fit ky,EIy,offset_scale,kby`` prints each parameter with its standard
error and correlations, and the estimator's held-out fused Fy and Mz errors before and after.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from itire.cli import main
from itire.estimator.calibrate import load_cell_from_truth, write_load_csv
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, Segment, load_scenario
from itire.strain_csv import write_strain_csv
from itire.tire import TireParams, dump_tire, load_tire

NOMINAL = TireParams()
TRUE = replace(NOMINAL, kw=NOMINAL.kw * 1.20, kv=NOMINAL.kv * 0.85, y=NOMINAL.y * 1.10)
OFFSET_BAR = 0.1  # true inflation - reading
MEAS = MeasurementParams(ideal=False, noise_ue_rms=1.5, offset_ue=50.0)
TRAIN = [(0.9, 20.0, (400.0, 800.0)), (1.0, 40.0, (400.0, 800.0)), (1.1, 30.0, (400.0, 800.0))]
HELD = [(0.95, 30.0, (600.0, 1000.0)), (1.05, 50.0, (600.0, 1000.0))]

LAT_TRUE = replace(NOMINAL, ky=NOMINAL.ky * 1.15, EIy=NOMINAL.EIy * 0.90, kby=NOMINAL.kby * 1.20)
LAT_OFFSET_SCALE = 1.10  # true lateral offsets / configured
LAT_MEAS = MeasurementParams(ideal=False, noise_ue_rms=1.0, offset_ue=50.0)
#: (pressure reading = true, bar; km/h; loads, N; slip angles, deg)
LAT_TRAIN = [(0.9, 40.0, (500.0, 900.0), (0.5, 1.0, -1.0)), (1.1, 40.0, (500.0, 900.0), (0.5, 1.0, -1.0))]
LAT_HELD = [(1.0, 60.0, (700.0, 1100.0), (-0.75, 1.5, 2.0))]


def write_run(d: Path, name: str, reading_bar: float, speed_kmh: float, loads, revs: int, seed: int):
    tire = replace(TRUE, p0=(reading_bar + OFFSET_BAR) * 1e5)
    segs = tuple(Segment(revs, fz, speed_kmh / 3.6, s) for fz in loads for s in (0.02, -0.02))
    sim = simulate(load_scenario("paper-test-1", tire=tire, segments=segs, measurement=MEAS), seed=seed)
    write_strain_csv(sim.record, d / f"{name}.csv")
    cell = load_cell_from_truth(sim.truth, 100.0, 2.0, reading_bar * 1e5, seed=seed)
    write_load_csv(cell, d / f"{name}.loads.csv")
    return d / f"{name}.csv", d / f"{name}.loads.csv"


def write_lateral_run(
    d: Path, name: str, p_bar: float, speed_kmh: float, loads, alphas, revs: int, seed: int
):
    """A lateral rig run of the true tire (its own offsets) and its load-cell CSV with Fy, Mz and
    the slip angle."""
    from itire.estimator.calibrate import scaled_layout
    from itire.layout import DEFAULT_LAYOUT

    tire = replace(LAT_TRUE, p0=p_bar * 1e5)
    segs = tuple(
        Segment(revs, fz, speed_kmh / 3.6, 0.0, slip_angle_rad=math.radians(a))
        for fz in loads
        for a in alphas
    )
    sc = load_scenario(
        "paper-test-1", tire=tire, segments=segs, measurement=LAT_MEAS,
        layout=scaled_layout(DEFAULT_LAYOUT, LAT_OFFSET_SCALE),
    )  # fmt: skip
    sim = simulate(sc, seed=seed)
    write_strain_csv(sim.record, d / f"{name}.csv")
    cell = load_cell_from_truth(sim.truth, 100.0, 2.0, p_bar * 1e5, seed=seed, lateral=True, noise_nm=0.05)
    write_load_csv(cell, d / f"{name}.loads.csv")
    return d / f"{name}.csv", d / f"{name}.loads.csv"


def run_calibration(argv_cal: list[str], tmp: str, out: Path, true, names: tuple[str, ...]):
    """Print the command, run ``itire calibrate`` in-process, print its time (stderr) and each
    named parameter against the true tire; return (exit code, calibrated tire)."""
    print("$ itire " + " ".join(shlex.quote(a).replace(tmp, "$DIR") for a in argv_cal))
    sys.stdout.flush()
    t0 = time.perf_counter()
    rc = main(argv_cal)
    dt = time.perf_counter() - t0
    cal = load_tire(out)
    print(f"calibration took {dt:.0f} s (2 shared cores, noisy)", file=sys.stderr)
    for n in names:
        print(f"{n}: true {getattr(true, n):.6g}, calibrated {getattr(cal, n):.6g} "
              f"({(getattr(cal, n) / getattr(true, n) - 1) * 100:+.2f} % off)")  # fmt: skip
    return rc, cal


def lateral(revs: int) -> int:
    """The lateral campaign through ``itire calibrate`` (module docstring)."""
    import yaml

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        start = d / "table2.yaml"
        dump_tire(NOMINAL, start, "Table 2 (the starting tire file)")
        argv_cal = ["calibrate", "--tire", str(start), "--fit", "ky,EIy,offset_scale,kby",
                    "--out", str(d / "calibrated.yaml"),
                    "--out-rosettes", str(d / "rosettes.yaml")]  # fmt: skip
        for i, (p, v, loads, alphas) in enumerate(LAT_TRAIN):
            run, cell = write_lateral_run(d, f"train{i}", p, v, loads, alphas, revs, seed=i)
            argv_cal += ["--input", str(run), "--loads", str(cell)]
        for i, (p, v, loads, alphas) in enumerate(LAT_HELD):
            run, cell = write_lateral_run(d, f"held{i}", p, v, loads, alphas, revs, seed=100 + i)
            argv_cal += ["--validate", str(run), "--validate-loads", str(cell)]
        print(
            "true tire vs Table 2: ky +15 %, EIy -10 %, kby +20 %, "
            "rosette offsets +10 % (+-33 mm, configured +-30)"
        )
        rc, cal = run_calibration(argv_cal, tmp, d / "calibrated.yaml", LAT_TRUE, ("ky", "EIy", "kby"))
        ros = yaml.safe_load((d / "rosettes.yaml").read_text())["rosettes"]
        offs = ", ".join(f"{r['name']} {r['lateral_offset_mm']:+.2f} mm" for r in ros)
        print(f"rosette offsets: true r1 +33.00 mm, r2 -33.00 mm; calibrated {offs}")
        return rc


def main_(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer revolutions (for a smoke run)")
    ap.add_argument("--lateral", action="store_true", help="the lateral model's campaign instead")
    args = ap.parse_args(argv)
    if args.lateral:
        return lateral(3 if args.quick else 4)
    revs = 4 if args.quick else 6
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        start = d / "table2.yaml"
        dump_tire(NOMINAL, start, "Table 2 (the starting tire file)")
        argv_cal = ["calibrate", "--tire", str(start), "--fit", "y,kw,kv,dp", "--channel", "r1.circ",
                    "--stride", "2", "--out", str(d / "calibrated.yaml")]  # fmt: skip
        for i, (p, v, loads) in enumerate(TRAIN):
            run, cell = write_run(d, f"train{i}", p, v, loads, revs, seed=i)
            argv_cal += ["--input", str(run), "--loads", str(cell)]
        for i, (p, v, loads) in enumerate(HELD):
            run, cell = write_run(d, f"held{i}", p, v, loads, revs, seed=100 + i)
            argv_cal += ["--validate", str(run), "--validate-loads", str(cell)]
        print("true tire vs Table 2: kw +20 %, kv -15 %, y +10 %, pressure reading 0.1 bar low")
        rc, cal = run_calibration(argv_cal, tmp, d / "calibrated.yaml", TRUE, ("y", "kw", "kv"))
        print(f"p0 (reading 1.0 bar + offset): true {(1.0 + OFFSET_BAR):.3f} bar, calibrated "
              f"{cal.p0 / 1e5:.4f} bar")  # fmt: skip
        return rc if math.isfinite(cal.kw) else 1


if __name__ == "__main__":
    raise SystemExit(main_())
