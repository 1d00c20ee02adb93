"""The lateral inversion (estimator/lateral_fit.py) and its wiring in the offline pipeline:
zero at zero slip, accuracy, the in-plane coupling removed, the slip angle where identifiable,
a right wheel, the 2-sigma coverage of Fy and Mz, and validation against other physics than the
fit's own (docs/lateral.md, "Validation"). Strain from tests/lateral_sim.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lateral_sim import simulate_corner

from itire.estimator import lateral_fit
from itire.estimator.pipeline import run_record
from itire.estimator.segmentation import SegmenterParams
from itire.layout import DEFAULT_LAYOUT, Rosette, SensorLayout
from itire.records import FLAG_POOR_FIT
from itire.tire import TireParams

TIRE = TireParams()


def rows(res, channel):
    return [e for e in res.estimates if e.channel == channel]


def corner(alpha_deg, fz=800.0, fx=80.0, tire=TIRE, **kw):
    kw.setdefault("revolutions", 6)
    return simulate_corner(tire, fz, fx, math.radians(alpha_deg), **kw)


def test_zero_slip_gives_zero_with_an_uncertainty_not_nan():
    rec, truth = corner(0.0, speed_kmh=50.0, noise_ue=2.0, seed=1)
    assert truth.fy_n == 0.0
    res = run_record(rec, TIRE)
    for ch in ("r1.circ", "r2.circ", "fused"):
        rs = rows(res, ch)
        assert len(rs) >= 4
        for e in rs:
            assert math.isfinite(e.fy_sd_n) and 0 < e.fy_sd_n < 1.0
            assert abs(e.fy_n) <= 4 * e.fy_sd_n + 0.05
            assert abs(e.mz_nm) <= 4 * e.mz_sd_nm + 0.005
            assert abs(e.slip_angle_rad) < math.radians(0.01)
            assert not e.flags & FLAG_POOR_FIT
    assert all(math.isnan(e.fy_n) for e in rows(res, "r3.circ"))  # r3 is no pair's member


@pytest.mark.parametrize("alpha_deg", [1.0, -3.0])
def test_fy_mz_and_slip_angle_on_a_correct_tire_file(alpha_deg):
    rec, truth = corner(alpha_deg, speed_kmh=60.0, noise_ue=1.0, seed=2)
    res = run_record(rec, TIRE)
    fused = [e for e in rows(res, "fused") if math.isfinite(e.fy_n)]
    assert len(fused) >= 4
    fy = np.mean([e.fy_n for e in fused])
    mz = np.mean([e.mz_nm for e in fused])
    assert np.sign(truth.fy_n) == -np.sign(alpha_deg)  # ISO: alpha > 0 pushes the tire right
    assert fy == pytest.approx(truth.fy_n, rel=0.01)
    assert mz == pytest.approx(truth.mz_nm, rel=0.05)
    alphas = [e.slip_angle_rad for e in fused]
    if abs(alpha_deg) <= 1.0:  # adhesion still carries the patch: identifiable
        assert np.all(np.isfinite(alphas))
        assert np.mean(alphas) == pytest.approx(math.radians(alpha_deg), abs=math.radians(0.05))


@pytest.mark.parametrize("alpha_deg, fx", [(10.0, 0.0), (8.0, 80.0)])
def test_full_sliding_slip_angle_is_not_identifiable(alpha_deg, fx):
    """All slides (10 deg, Fy = mu_d Fz), or nearly with Fx (8 deg: |Fy(alpha)| has fallen back
    from its peak and creeps up again, an Fy there has several slip angles): NaN."""
    rec, truth = corner(alpha_deg, fx=fx, speed_kmh=60.0, noise_ue=1.0, seed=3)
    res = run_record(rec, TIRE)
    fused = [e for e in rows(res, "fused") if math.isfinite(e.fy_n)]
    assert len(fused) >= 4
    assert np.mean([e.fy_n for e in fused]) == pytest.approx(truth.fy_n, rel=0.01)
    assert all(math.isnan(e.slip_angle_rad) for e in fused)


def test_in_plane_coupling_removed_at_4_deg():
    """Without the lateral pass (a layout that does not know the offsets) the pair's in-plane rows
    carry the lateral bending: Fz 5-10 % off and Fx several times off; with it, Fz within 0.5 %
    and Fx within 5 %."""
    rec, truth = corner(4.0, fz=800.0, fx=80.0, speed_kmh=60.0, noise_ue=1.0, seed=4)
    blind = SensorLayout(tuple(Rosette(r.name, r.mount_angle_rad) for r in DEFAULT_LAYOUT.rosettes))
    coupled = run_record(rec, TIRE, layout=blind)
    fixed = run_record(rec, TIRE)
    for ch in ("r1.circ", "r2.circ"):
        bad = np.mean([e.fz_n for e in rows(coupled, ch)])
        assert abs(bad / 800.0 - 1) > 0.05
        good = [e for e in rows(fixed, ch) if math.isfinite(e.fz_n)]
        assert len(good) >= 4
        assert np.mean([e.fz_n for e in good]) == pytest.approx(800.0, rel=5e-3)
        assert np.mean([e.fx_n for e in good]) == pytest.approx(80.0, rel=0.05)


def test_right_wheel_mirrors_the_outboard_offsets():
    """On a right wheel outboard is -y: r1 (+30 mm outboard) sits at y = -30 mm."""
    rec, truth = corner(
        -2.0, speed_kmh=40.0, noise_ue=1.0, seed=5, offsets_m={"r1": -0.03, "r2": 0.03, "r3": 0.0}
    )
    right = run_record(rec, TIRE, side="right")
    wrong = run_record(rec, TIRE, side="left")
    fy_r = np.mean([e.fy_n for e in rows(right, "fused") if math.isfinite(e.fy_n)])
    fy_l = np.mean([e.fy_n for e in rows(wrong, "fused") if math.isfinite(e.fy_n)])
    assert truth.fy_n > 0
    assert fy_r == pytest.approx(truth.fy_n, rel=0.01)
    assert fy_l == pytest.approx(-truth.fy_n, rel=0.01)


def test_fy_and_mz_two_sigma_coverage_is_calibrated():
    """Seeded, over the benchmark's axes (bench/bench_lateral.py): |slip angle| 0.5-8 deg either
    sign, load 300-1500 N, Fx within +-10 % of Fz, 20-120 km/h, 1 and 2 kHz, 1 and 5 ue: the
    applied Fy and Mz lie within 2 sd of the fused estimate for 90-98 % of revolutions each
    (Fy 97.2 %, Mz 96.5 % of 141; without the next-term truncation estimate Fy is at 77 %)."""
    rng = np.random.default_rng(13)
    hit_fy = hit_mz = total = 0
    for k in range(30):
        alpha = float(rng.uniform(0.5, 8.0)) * float(rng.choice([-1.0, 1.0]))
        fz = float(rng.uniform(300, 1500))
        rec, truth = corner(
            alpha,
            fz=fz,
            fx=float(rng.uniform(-0.1, 0.1)) * fz,
            speed_kmh=float(rng.uniform(20, 120)),
            rate_hz=float(rng.choice([1000.0, 2000.0])),
            noise_ue=float(rng.choice([1.0, 5.0])),
            seed=100 + k,
        )
        res = run_record(rec, TIRE)
        for e in rows(res, "fused"):
            if math.isfinite(e.fy_n):
                total += 1
                hit_fy += abs(e.fy_n - truth.fy_n) <= 2 * e.fy_sd_n
                hit_mz += abs(e.mz_nm - truth.mz_nm) <= 2 * e.mz_sd_nm
    assert total >= 120  # 30 cases of 4-5 finite revolutions: a level without estimates fails
    assert 0.90 <= hit_fy / total <= 0.98, f"Fy {hit_fy}/{total}"
    assert 0.90 <= hit_mz / total <= 0.98, f"Mz {hit_mz}/{total}"


def coverage_over(cases):
    hit_fy = hit_mz = total = 0
    for seed, c in cases:
        rec, truth = corner(
            c["alpha"], fz=c["fz"], fx=0.1 * c["fz"], speed_kmh=c["speed"], rate_hz=c["rate"],
            noise_ue=c["noise"], revolutions=10, seed=seed,
        )  # fmt: skip
        for e in rows(run_record(rec, TIRE), "fused"):
            if math.isfinite(e.fy_n):
                total += 1
                hit_fy += abs(e.fy_n - truth.fy_n) <= 2 * e.fy_sd_n
                hit_mz += abs(e.mz_nm - truth.mz_nm) <= 2 * e.mz_sd_nm
    return hit_fy, hit_mz, total


def test_coverage_on_the_benchmark_table_is_calibrated():
    """The cases of ``bench/bench_lateral.py``'s table (one axis at a time from 800 N, 2 deg,
    60 km/h, 1 kHz, 1 ue; its seeds): 2-sigma coverage of Fy and Mz within 90-98 % together
    (Fy 93.4 %, Mz 95.3 % of 106). Fails with the noise part from RSS / dof (Fy 98.1 %), without
    the truncation estimate (Fy 86.8 %) or without the patch centre's sd (Mz 86.8 %, measured
    with the old floor); with the in-plane fit's centre sd instead of the pair's pooled centres
    Mz is 94.3 % (the per-regime test below is the one that needs the pool)."""
    base = dict(fz=800.0, alpha=2.0, speed=60.0, rate=1000.0, noise=1.0)
    grid = [dict(base, alpha=a) for a in (0.5, 1.0, 2.0, 4.0, 8.0)]
    grid += [dict(base, fz=300.0), dict(base, fz=1500.0), dict(base, speed=20.0), dict(base, speed=120.0)]
    grid += [dict(base, rate=2000.0), dict(base, noise=5.0), dict(base, speed=120.0, noise=5.0)]
    hit_fy, hit_mz, total = coverage_over([(100 + i, c) for i, c in enumerate(grid)])
    assert total >= 100
    assert 0.90 <= hit_fy / total <= 0.98, f"Fy {hit_fy}/{total}"
    assert 0.90 <= hit_mz / total <= 0.98, f"Mz {hit_mz}/{total}"


def test_mz_sd_follows_the_error_in_every_regime_of_the_table():
    """Per case of the benchmark table (``bench/bench_lateral.py --regimes``, its seeds, 24-25
    revolutions each): the robust scale (median |z| / 0.6745) of Mz's normalised error
    z = error / sd lies within 0.6-1.6, and the 2-sigma coverage is at least 80 %. Now 0.78-1.37
    and 83-100 %. It fails with the old Mz sd (an empirical floor of 1e-4 rad, the in-plane fit's
    own centre sd): at 1 deg the scale is 0.53 (and 1500 N had 55 % coverage in the bench)."""
    base = dict(fz=800.0, alpha=2.0, speed=60.0, rate=1000.0, noise=1.0)
    grid = [dict(base, alpha=a) for a in (0.5, 1.0, 2.0, 4.0, 8.0)]
    grid += [dict(base, fz=300.0), dict(base, fz=1500.0), dict(base, speed=20.0), dict(base, speed=120.0)]
    grid += [dict(base, rate=2000.0), dict(base, noise=5.0), dict(base, speed=120.0, noise=5.0)]
    for i, c in enumerate(grid):
        rec, truth = corner(
            c["alpha"], fz=c["fz"], fx=0.1 * c["fz"], speed_kmh=c["speed"], rate_hz=c["rate"],
            noise_ue=c["noise"], revolutions=26, seed=100 + i,
        )  # fmt: skip
        es = [e for e in rows(run_record(rec, TIRE), "fused") if math.isfinite(e.mz_nm)]
        assert len(es) >= 20, c
        err = np.array([e.mz_nm - truth.mz_nm for e in es])
        sd = np.array([e.mz_sd_nm for e in es])
        # the robust scale of z (1 if calibrated: one wrong-centre revolution at 8 deg, z = -6.7,
        # would decide an rms); the tails are the coverage's business
        ratio = float(np.median(np.abs(err / sd)) / 0.6745)
        cover = float(np.mean(np.abs(err) <= 2 * sd))
        print(f"{c}: scale(err/sd) {ratio:.2f}, 2-sigma coverage {100 * cover:.0f} % of {len(es)}")
        assert 0.6 <= ratio <= 1.6 and cover >= 0.80, (c, ratio, cover)


@pytest.mark.parametrize(
    "label, sim, kw, fy_bound, flagged",
    [
        # the strain of another band: Fy 7-9 % off, and the misfit test sees it on every revolution
        ("ky +20 %", {"ky": 2.4e5}, {}, (-0.10, -0.04), True),
        ("ky -20 %", {"ky": 1.6e5}, {}, (0.04, 0.12), True),
        ("EIy +20 %", {"EIy": 276.0}, {}, (-0.10, -0.04), True),
        # the bristles only enter the slip angle: Fy and Mz unaffected
        ("kby +20 %", {"kby": 4.8e6}, {}, (-0.005, 0.005), False),
        # both offsets 10 % larger than configured: Fy 10 % high and nothing can tell (a scale)
        ("offsets +-33 mm", {}, {"offsets_m": {"r1": 0.033, "r2": -0.033, "r3": 0.0}}, (0.09, 0.11), False),
        # one offset off: Fy 5 % low; the lateral fit still matches (not flagged), but the pair's
        # offset-weighted mean keeps lateral strain: its in-plane fit is poor (inplane_flags)
        ("offsets +30/-27", {}, {"offsets_m": {"r1": 0.030, "r2": -0.027, "r3": 0.0}}, (-0.08, 0.0), False),
        # r2 0.5 deg out of r1's cross-section: the difference carries in-plane strain: flagged
        (
            "r2 0.5 deg off",
            {},
            {"mounts_rad": {"r1": 0.0, "r2": math.radians(0.5), "r3": 2.16}},
            (-0.01, 0.01),
            True,
        ),
        (
            "r2 1 deg off",
            {},
            {"mounts_rad": {"r1": 0.0, "r2": math.radians(1.0), "r3": 2.16}},
            (-0.01, 0.01),
            True,
        ),
        # noise alone: no bias, not flagged
        ("noise 5 ue", {}, {"noise_ue": 5.0}, (-0.01, 0.01), False),
    ],
)
def test_validation_against_other_physics(label, sim, kw, fy_bound, flagged):
    """The table of ``bench/bench_lateral.py --validation`` (docs/lateral.md). The lateral
    pass's own fits (poor or not) give the bias; in the pipeline's rows a poor
    lateral fit leaves the pair's lateral fields NaN."""
    kw = {"speed_kmh": 60.0, "noise_ue": 1.0, **kw}  # the cases of bench_lateral.py --validation
    rec, truth = corner(2.0, tire=TIRE.with_(**sim) if sim else TIRE, seed=3, **kw)
    pairs = lateral_fit.cross_section_pairs(DEFAULT_LAYOUT, ["r1.circ", "r2.circ", "r3.circ"])
    params = SegmenterParams(mode="auto", radius_m=TIRE.R)
    lp = lateral_fit.lateral_pass(rec, TIRE, pairs, DEFAULT_LAYOUT, params, slip_angle=False)
    fits = [p.fit for p in lp.revolutions if p.fit is not None]
    assert len(fits) >= 4
    fy_b = np.mean([f.fy_n for f in fits]) / truth.fy_n - 1
    assert fy_bound[0] <= fy_b <= fy_bound[1], f"{label}: Fy {100 * fy_b:+.2f} %"
    poor = np.mean([f.poor_fit for f in fits])
    assert poor >= 0.9 if flagged else poor <= 0.05, f"{label}: poor_fit on {100 * poor:.0f} %"
    res = run_record(rec, TIRE)
    r1 = [e for e in rows(res, "r1.circ") if math.isfinite(e.fz_n)]
    share = np.mean([math.isfinite(e.fy_n) for e in r1])
    assert share <= 0.1 if flagged else share >= 0.9
    if label == "offsets +30/-27":
        assert np.mean([bool(p.inplane_flags & FLAG_POOR_FIT) for p in lp.revolutions]) >= 0.9


def test_pairs_need_one_cross_section_and_a_lateral_lever():
    lay = SensorLayout(
        (
            Rosette("a", 0.0, lateral_offset_m=0.02),
            Rosette("b", 0.0, lateral_offset_m=0.0205),  # 0.5 mm: no lever
            Rosette("c", 0.0, lateral_offset_m=-0.02),
            Rosette("d", 1.0, lateral_offset_m=0.0),
        )
    )
    pairs = lateral_fit.cross_section_pairs(lay, ["a.circ", "b.circ", "c.circ", "d.circ"], "right")
    assert [(p.a.name, p.b.name) for p in pairs] == [("a", "c")]
    assert pairs[0].z_a == -0.02 and pairs[0].dz_m == pytest.approx(-0.04)


def test_noise_free_zero_slip_fuses_to_zero_not_nan():
    """Ideal data: the pair's difference is exactly 0, sd 0; the fused row says 0 +- 0."""
    rec, _ = corner(0.0, speed_kmh=30.0, noise_ue=0.0, seed=6)
    res = run_record(rec, TIRE)
    fused = rows(res, "fused")
    assert len(fused) >= 4
    assert all(e.fy_n == 0.0 and e.fy_sd_n == 0.0 and e.mz_nm == 0.0 for e in fused)
    assert lateral_fit.fuse_lateral([(1.0, 0.5), (3.0, 0.5)]) == pytest.approx((2.0, 0.5 / math.sqrt(2)))
