"""Lateral force and aligning moment from the rosette pair: the error table of issue 13.

Strain: the combined-slip patch of ``itire.physics.lateral`` (Fz, Fx = 0.1 Fz, slip angle),
its in-plane FRTM strain plus the band's lateral bending at each rosette's offset (r1 +30 mm,
r2 -30 mm, r3 on the centreline; ``tests/lateral_sim.py``), white noise, an angle reference,
a random start phase per case. Estimation: ``itire.estimator.pipeline.run_record`` (FRTM-fit,
the lateral pass) with the correct tire file. Per case and quantity:

* ``trend``: the mean estimate's error against the applied value, % (Fy: N where |Fy| < 50 N);
* ``rms``: per-revolution rms error (N, N m);
* ``sd``: the mean reported 1-sigma; ``crb``: the Cramer-Rao bound of Fy / Mz for this noise
  from the lateral model's Jacobian with the patch (phi_r, centre) known (the difference's
  noise is sqrt(2) x the channel's): ``sqrt(diag((J^T J)^-1)) sqrt(2) sigma``, a lower bound;
* ``cover``: the share of revolutions with the truth within 2 sd (all cases together at the end).

Run: ``.venv/bin/python bench/bench_lateral.py [--revs N] [--quick]``; ``--coupling`` prints the
in-plane Fz/Fx error of each rosette with the lateral bending left in and removed instead;
``--regimes`` per case (30 revolutions: a coverage per regime needs them) the 2-sigma
coverage, the reported sd and the rms error with the case's noise and without noise (what is
noise and what is the fit's resolution);
``--validation`` the table of strain with other physics than the fit's own (another band, other
bristles, offsets and cross-sections other than configured, noise), whose bounds
``tests/test_est_lateral.py::test_validation_against_other_physics`` asserts.
Figures depend only on the seed; timing (ms per revolution of the lateral pass) is noisy on a loaded machine.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from lateral_sim import simulate_corner  # noqa: E402

from itire.estimator import lateral_fit  # noqa: E402
from itire.estimator.pipeline import run_record  # noqa: E402
from itire.physics import lateral as lat  # noqa: E402
from itire.tire import TireParams  # noqa: E402

TIRE = TireParams()
BASE = dict(fz=800.0, alpha_deg=2.0, speed_kmh=60.0, rate_hz=1000.0, noise_ue=1.0)


def cases(quick: bool) -> list[tuple[str, dict]]:
    out = []
    for a in (0.5, 1.0, 2.0, 4.0, 8.0):
        out.append((f"alpha {a:g} deg", {**BASE, "alpha_deg": a}))
    for fz in (300.0, 1500.0):
        out.append((f"Fz {fz:g} N", {**BASE, "fz": fz}))
    for v in (20.0, 120.0):
        out.append((f"{v:g} km/h", {**BASE, "speed_kmh": v}))
    out.append(("2 kHz", {**BASE, "rate_hz": 2000.0}))
    out.append(("5 ue", {**BASE, "noise_ue": 5.0}))
    out.append(("120 km/h 5 ue", {**BASE, "speed_kmh": 120.0, "noise_ue": 5.0}))
    return out[:4] if quick else out


def crb(fz: float, fx: float, alpha: float, rate_hz: float, speed_kmh: float, noise_ue: float):
    """Cramer-Rao bound of (Fy, Mz) with the patch known, over one revolution's samples."""
    V = speed_kmh / 3.6
    patch = lat.lateral_patch(TIRE, fz, fx, alpha, speed_mps=V)
    n = int(round(2 * math.pi * TIRE.R / V * rate_hz))
    phi = -math.pi + 2 * math.pi * (np.arange(n) + 0.37) / n
    model = lateral_fit.lateral_model(TIRE)
    A, w_fy, w_mz, w_u = model.design(phi, patch.phi_r_rad, 0.06)
    J = A
    cov = np.linalg.inv(J.T @ J) * 2.0 * noise_ue**2
    wf = np.append(w_fy, 0.0)
    wm = np.append(w_mz - fx * w_u, 0.0)
    return math.sqrt(wf @ cov @ wf), math.sqrt(wm @ cov @ wm)


def run_case(c: dict, revs: int, seed: int):
    a = math.radians(c["alpha_deg"])
    fx = 0.1 * c["fz"]
    rec, truth = simulate_corner(
        TIRE, c["fz"], fx, a, speed_kmh=c["speed_kmh"], rate_hz=c["rate_hz"], noise_ue=c["noise_ue"],
        revolutions=revs + 2, seed=seed,
    )  # fmt: skip
    t0 = time.perf_counter()
    res = run_record(rec, TIRE)
    dt = time.perf_counter() - t0
    rows = [e for e in res.estimates if e.channel == "fused" and math.isfinite(e.fy_n)]
    fy = np.array([e.fy_n for e in rows])
    fy_sd = np.array([e.fy_sd_n for e in rows])
    mz = np.array([e.mz_nm for e in rows])
    mz_sd = np.array([e.mz_sd_nm for e in rows])
    al = np.array([e.slip_angle_rad for e in rows])
    fz = np.array([e.fz_n for e in rows])
    fxe = np.array([e.fx_n for e in rows])
    return truth, dict(fy=fy, fy_sd=fy_sd, mz=mz, mz_sd=mz_sd, alpha=al, fz=fz, fx=fxe), dt, len(rows)


def pct(err: float, ref: float) -> str:
    return f"{100 * err / ref:+.2f} %" if abs(ref) > 1e-9 else "n/a"


def coupling(revs: int) -> None:
    """The in-plane rows of the pair with the lateral bending left in (a layout without the
    offsets) and removed (the lateral pass): mean Fz and Fx error per rosette, %."""
    from itire.layout import DEFAULT_LAYOUT, Rosette, SensorLayout

    blind = SensorLayout(tuple(Rosette(r.name, r.mount_angle_rad) for r in DEFAULT_LAYOUT.rosettes))
    cols = ("Fz left in", "Fx left in", "Fz removed", "Fx removed")
    print(f"{'alpha':>6} {'rosette':>8} " + " ".join(f"{c:>11}" for c in cols))
    for i, a in enumerate((1.0, 4.0)):
        rec, _ = simulate_corner(TIRE, 800.0, 80.0, math.radians(a), speed_kmh=60.0, noise_ue=1.0,
                                 revolutions=revs + 2, seed=200 + i)  # fmt: skip
        runs = [run_record(rec, TIRE, layout=blind), run_record(rec, TIRE)]
        for ch in ("r1.circ", "r2.circ", "r3.circ", "fused"):
            cells = []
            for res in runs:
                es = [e for e in res.estimates if e.channel == ch and math.isfinite(e.fz_n)]
                cells += [
                    100 * (np.mean([e.fz_n for e in es]) / 800 - 1),
                    100 * (np.mean([e.fx_n for e in es]) / 80 - 1),
                ]
            print(f"{a:>5g}° {ch:>8} " + " ".join(f"{c:>+10.2f}%" for c in cells))


#: (label, tire-parameter changes of the strain's tire, simulate_corner keywords): 800 N, 2 deg,
#: Fx 80 N, 60 km/h, 1 ue unless the keywords say otherwise; estimated with TIRE and the default layout
VALIDATION = (
    ("the tire file's tire", {}, {}),
    ("ky +20 %", {"ky": 2.4e5}, {}),
    ("ky -20 %", {"ky": 1.6e5}, {}),
    ("EIy +20 %", {"EIy": 276.0}, {}),
    ("kby +20 %", {"kby": 4.8e6}, {}),
    ("offsets +-33 mm (conf. +-30)", {}, {"offsets_m": {"r1": 0.033, "r2": -0.033, "r3": 0.0}}),
    ("offsets +30/-27 mm", {}, {"offsets_m": {"r1": 0.030, "r2": -0.027, "r3": 0.0}}),
    ("r2 0.5 deg off r1's section", {}, {"mounts_rad": {"r1": 0.0, "r2": math.radians(0.5), "r3": 2.16}}),
    ("r2 1 deg off r1's section", {}, {"mounts_rad": {"r1": 0.0, "r2": math.radians(1.0), "r3": 2.16}}),
    ("noise 5 ue", {}, {"noise_ue": 5.0}),
)


def regimes(revs: int) -> None:
    """Per case: the rms error and mean sd of Fy and Mz with the case's noise, the rms error of
    the same revolutions without noise (the fit's resolution), and the 2-sigma coverage."""
    cols = ("rms", "sd", "rms@0", "cover")
    print(f"{'case':<16} {'n':>3} " + " ".join(f"{'Fy ' + c:>9}" for c in cols) + " "
          + " ".join(f"{'Mz ' + c:>9}" for c in cols))  # fmt: skip
    for i, (name, c) in enumerate(cases(False)):
        truth, r, _, n = run_case(c, revs, seed=100 + i)
        _, r0, _, _ = run_case({**c, "noise_ue": 0.0}, revs, seed=100 + i)
        cells = []
        for q, ref in (("fy", truth.fy_n), ("mz", truth.mz_nm)):
            e, e0 = r[q] - ref, r0[q] - ref
            cover = 100 * np.mean(np.abs(e) <= 2 * r[q + "_sd"])
            cells += [np.sqrt(np.mean(e**2)), np.mean(r[q + "_sd"]), np.sqrt(np.mean(e0**2)), cover]
        fy_s = " ".join(f"{v:>9.3f}" for v in cells[:3]) + f" {cells[3]:>8.0f}%"
        mz_s = " ".join(f"{v:>9.4f}" for v in cells[4:7]) + f" {cells[7]:>8.0f}%"
        print(f"{name:<16} {n:>3} {fy_s} {mz_s}")


def validation(revs: int) -> None:
    """Fy and Mz error of the lateral pass's own fits (poor or not) against the applied values,
    the share of lateral fits flagged poor, of the pair-mean in-plane fits flagged poor, and of
    r1's pipeline rows that report Fy (a poor lateral fit leaves them NaN)."""
    from itire.estimator.segmentation import SegmenterParams
    from itire.layout import DEFAULT_LAYOUT
    from itire.records import FLAG_POOR_FIT

    pairs = lateral_fit.cross_section_pairs(DEFAULT_LAYOUT, ["r1.circ", "r2.circ", "r3.circ"])
    params = SegmenterParams(mode="auto", radius_m=TIRE.R)
    cols = ("Fy err", "Mz err", "lat poor", "mean poor", "Fy shown")
    print(f"{'strain of':<30} {'n':>3} " + " ".join(f"{c:>9}" for c in cols))
    for label, sim, kw in VALIDATION:
        kw = {"speed_kmh": 60.0, "noise_ue": 1.0, **kw}
        tire = TIRE.with_(**sim) if sim else TIRE
        rec, truth = simulate_corner(tire, 800.0, 80.0, math.radians(2.0), revolutions=revs + 2, seed=3, **kw)
        lp = lateral_fit.lateral_pass(rec, TIRE, pairs, DEFAULT_LAYOUT, params, slip_angle=False)
        fits = [p.fit for p in lp.revolutions if p.fit is not None]
        fy = 100 * (np.mean([f.fy_n for f in fits]) / truth.fy_n - 1)
        mz = 100 * (np.mean([f.mz_nm for f in fits]) / truth.mz_nm - 1)
        poor = 100 * np.mean([f.poor_fit for f in fits])
        mean_poor = 100 * np.mean([bool(p.inplane_flags & FLAG_POOR_FIT) for p in lp.revolutions])
        res = run_record(rec, TIRE)
        r1 = [e for e in res.estimates if e.channel == "r1.circ" and math.isfinite(e.fz_n)]
        shown = 100 * np.mean([math.isfinite(e.fy_n) for e in r1])
        print(
            f"{label:<30} {len(fits):>3} {fy:>+8.2f}% {mz:>+8.1f}% {poor:>8.0f}% "
            f"{mean_poor:>8.0f}% {shown:>8.0f}%"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--revs", type=int, default=None, help="revolutions per case (8; --validation 4, --regimes 30)"
    )
    ap.add_argument("--quick", action="store_true", help="the first four cases only")
    ap.add_argument("--coupling", action="store_true", help="the in-plane coupling table instead")
    ap.add_argument("--validation", action="store_true", help="the validation table instead")
    ap.add_argument("--regimes", action="store_true", help="per-case coverage, noisy and noise-free error")
    args = ap.parse_args(argv)
    if args.regimes:
        regimes(args.revs or 30)  # a coverage per regime needs more than 8 revolutions
        return 0
    if args.validation:
        validation(args.revs or 4)
        return 0
    args.revs = args.revs or 8
    if args.coupling:
        coupling(args.revs)
        return 0
    head = (
        f"{'case':<16} {'n':>3} {'Fy N':>8} {'trend':>9} {'rms N':>6} {'sd N':>6} {'crb N':>6} "
        f"{'Mz Nm':>7} {'trend':>9} {'rms':>6} {'sd':>6} {'crb':>6} {'alpha':>7} {'Fz %':>6} {'Fx %':>6}"
    )
    print(head)
    cover_fy, cover_mz, total, t_all, n_all = 0, 0, 0, 0.0, 0
    for i, (name, c) in enumerate(cases(args.quick)):
        truth, r, dt, n = run_case(c, args.revs, seed=100 + i)
        fy_trend = float(np.mean(r["fy"]) - truth.fy_n)
        mz_trend = float(np.mean(r["mz"]) - truth.mz_nm)
        fy_t = pct(fy_trend, truth.fy_n) if abs(truth.fy_n) >= 50 else f"{fy_trend:+.2f} N"
        mz_t = pct(mz_trend, truth.mz_nm) if abs(truth.mz_nm) >= 0.2 else f"{mz_trend:+.3f}"
        cf, cm = crb(
            c["fz"], 0.1 * c["fz"], math.radians(c["alpha_deg"]), c["rate_hz"], c["speed_kmh"], c["noise_ue"]
        )
        al = r["alpha"]
        al_s = f"{math.degrees(np.nanmean(al)):.3f}" if np.isfinite(al).any() else "NaN"
        fy_rms = np.sqrt(np.mean((r["fy"] - truth.fy_n) ** 2))
        print(
            f"{name:<16} {n:>3} {truth.fy_n:>8.1f} {fy_t:>9} {fy_rms:>6.2f} "
            f"{np.mean(r['fy_sd']):>6.2f} {cf:>6.2f} {truth.mz_nm:>7.3f} {mz_t:>9} "
            f"{np.sqrt(np.mean((r['mz'] - truth.mz_nm) ** 2)):>6.3f} {np.mean(r['mz_sd']):>6.3f} {cm:>6.3f} "
            f"{al_s:>7} {100 * (np.mean(r['fz']) / c['fz'] - 1):>+6.2f} "
            f"{100 * (np.mean(r['fx']) / (0.1 * c['fz']) - 1):>+6.2f}"
        )
        cover_fy += int(np.sum(np.abs(r["fy"] - truth.fy_n) <= 2 * r["fy_sd"]))
        cover_mz += int(np.sum(np.abs(r["mz"] - truth.mz_nm) <= 2 * r["mz_sd"]))
        total += n
        t_all += dt
        n_all += n
    print(
        f"2-sigma coverage: Fy {100 * cover_fy / total:.1f} %, Mz {100 * cover_mz / total:.1f} % of {total}"
    )
    print(
        f"pipeline time (FRTM-fit of 3 channels + lateral pass): {1e3 * t_all / n_all:.0f} ms per revolution"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
