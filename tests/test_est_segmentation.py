"""Revolution segmentation: angle reference and period-tracking peaks (noise, load steps,
bending shape), incremental feeding, gaps, cross-channel revolution index."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pytest

from itire.errors import EstimationError
from itire.estimator.segmentation import RevolutionSegmenter, SegmenterParams, estimate_period, segment_record
from itire.layout import DEFAULT_LAYOUT
from itire.simulator.generate import simulate
from itire.simulator.scenario import MeasurementParams, load_scenario

NOISY = MeasurementParams(ideal=False, noise_ue_rms=5.0, offset_ue=100.0)


@lru_cache(maxsize=8)
def run(test: str, model: str = "bending", noisy: bool = False):
    kw = {"measurement": NOISY} if noisy else {}
    sc = load_scenario(test, strain_model=model, **kw)
    return sc, simulate(sc, seed=0)


def truth_centres(sim) -> np.ndarray:
    return np.array([0.5 * (t.t_start_s + t.t_end_s) for t in sim.truth])


def test_angle_segmentation_is_exact():
    sc, sim = run("paper-test-1")
    revs = segment_record(sim.record, ["r1.circ", "r3.circ"])
    r1 = revs["r1.circ"]
    assert [r.index for r in r1] == list(range(40))
    for r, t in zip(r1, sim.truth, strict=True):
        assert r.angle_referenced
        assert r.t_peak_s == pytest.approx(0.5 * (t.t_start_s + t.t_end_s), abs=1e-9)
        assert r.dt_turn_s == pytest.approx(t.t_end_s - t.t_start_s, rel=1e-9)
        assert r.theta_rad[0] >= -math.pi - 1e-9 and r.theta_rad[-1] < math.pi
    # r3 (123.75 deg ahead) passes the patch earlier in the same turn and gets the same index
    for r in revs["r3.circ"]:
        i = int(np.searchsorted([t.t_start_s for t in sim.truth], r.t_peak_s, side="right")) - 1
        assert r.index == i
    assert len(revs["r3.circ"]) == 39  # its first window starts before the record


@pytest.mark.parametrize(("model", "noisy"), [("bending", False), ("bending", True), ("paper", False)])
def test_timing_segmentation_tracks_every_revolution(model, noisy):
    """No angle: the period-tracking detector finds one peak per revolution through the
    250 -> 1000 N load steps, with 5 ue noise, on both strain shapes."""
    sc, sim = run("paper-test-1", model, noisy)
    revs = segment_record(sim.record, ["r1.circ"], params=SegmenterParams(mode="timing"))["r1.circ"]
    centres = truth_centres(sim)
    assert len(revs) >= 38
    idx = [r.index for r in revs]
    assert idx == list(range(idx[0], idx[0] + len(idx)))  # no revolution missed or doubled
    for r in revs:
        assert not r.angle_referenced
        k = int(np.argmin(np.abs(centres - r.t_peak_s)))
        # the bending peak moves with Fx and the paper model's by -atan(Fx/Fz): allow a few samples
        # (paper model: 11.7 deg at Fx/Fz = 0.25 is 17 samples, hence its own bound below)
        bound = 3.0 if model == "bending" else 20.0
        assert abs(r.t_peak_s - centres[k]) * sc.sample_rate_hz < bound
        T = sim.truth[k].t_end_s - sim.truth[k].t_start_s
        assert r.dt_turn_s == pytest.approx(T, rel=0.01 if noisy else 2e-3)


def test_literal_recipe_uses_integer_windows():
    sc, sim = run("paper-test-1", "paper")
    revs = segment_record(sim.record, ["r1.circ"], params=SegmenterParams(mode="timing", refine=False))
    for r in revs["r1.circ"]:
        n = len(r.strain_ue)
        assert r.dt_turn_s == pytest.approx(n / sc.sample_rate_hz, rel=1e-3)
        assert np.allclose(np.diff(r.theta_rad), 2 * math.pi / n)
        assert r.theta_rad[int(np.argmin(np.abs(r.theta_rad)))] == 0.0  # theta = 0 at the peak sample


@pytest.mark.parametrize("mode", ["angle", "timing"])
def test_incremental_feeding_equals_whole_record(mode):
    sc, sim = run("paper-test-1", "bending", True)
    rec = sim.record
    whole = segment_record(rec, params=SegmenterParams(mode=mode))
    seg = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, SegmenterParams(mode=mode))
    got = []
    for i in range(0, len(rec.time_s), 97):
        sl = slice(i, i + 97)
        got += seg.process(rec.time_s[sl], rec.strain_ue[sl], None if mode == "timing" else rec.angle_rad[sl])
    got += seg.flush()
    for ch in ("r1.circ", "r3.circ"):
        inc = sorted((r for r in got if r.channel == ch), key=lambda r: r.t_peak_s)
        ref = whole[ch]
        if mode == "timing":  # the live detector waits init_s before estimating the period
            ref = [r for r in ref if r.t_peak_s >= inc[0].t_peak_s - 1e-9]
        assert [r.index for r in inc] == [r.index for r in ref]
        for a, b in zip(inc, ref, strict=True):
            assert a.t_peak_s == pytest.approx(b.t_peak_s, abs=1e-9)
            assert np.array_equal(a.strain_ue, b.strain_ue)


@pytest.mark.parametrize("mode", ["angle", "timing"])
def test_a_gap_drops_the_revolution_it_falls_in(mode):
    sc, sim = run("paper-test-1")
    rec = sim.record
    angle = None if mode == "timing" else rec.angle_rad
    seg = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, SegmenterParams(mode=mode), select=["r1.circ"])
    t_gap0, t_gap1 = sim.truth[20].t_start_s + 0.1, sim.truth[20].t_start_s + 0.15  # inside revolution 20
    i0, i1 = np.searchsorted(rec.time_s, [t_gap0, t_gap1])
    revs = seg.process(rec.time_s[:i0], rec.strain_ue[:i0], None if angle is None else angle[:i0])
    after = None if angle is None else angle[i1:]
    revs += seg.process(rec.time_s[i1:], rec.strain_ue[i1:], after, gap_before=True)
    revs += seg.flush()
    idx = [r.index for r in revs]
    assert 20 not in idx
    assert 19 in idx and 22 in idx
    for r in revs:  # indices stay aligned with the truth after the gap
        assert sim.truth[r.index].t_start_s <= r.t_peak_s < sim.truth[r.index].t_end_s
        assert not (r.time_s[0] < t_gap1 and r.time_s[-1] > t_gap0)


def test_period_estimate_does_not_lock_on_a_multiple():
    n = np.arange(6000)
    T = 173.3
    x = np.cos(2 * np.pi * n / T) + 0.9 * np.cos(4 * np.pi * n / T) + 0.3 * np.cos(6 * np.pi * n / T)
    assert estimate_period(x, 20, 2500) == pytest.approx(T, rel=2e-3)


@pytest.mark.parametrize("mode", ["angle", "timing"])
def test_acceleration_and_braking_drive(mode):
    """drive-demo: accelerating at 1 m/s^2 and braking; with timing, the three consecutive
    peaks give a constant-acceleration angle model. Every channel's revolution index names
    the same turn, and the speed holds except next to a speed discontinuity between segments."""
    from itire.estimator.metrics import match_truth
    from itire.estimator.pipeline import estimate_record

    sc = load_scenario("drive-demo")
    sim = simulate(sc, seed=0)
    ests = estimate_record(sim.record, sc.tire, segmentation=mode)
    seg_of = np.repeat(np.arange(len(sc.segments)), [s.revolutions for s in sc.segments])
    by_index: dict[int, set[int]] = {}
    for e in ests:
        i = match_truth(e, sim.truth)
        assert i is not None
        by_index.setdefault(e.revolution, set()).add(i)
        if e.channel not in ("r1.circ", "fused"):
            continue
        inner = 0 < i < len(sim.truth) - 1 and seg_of[i - 1] == seg_of[i] == seg_of[i + 1]
        dv = abs(e.speed_mps / sim.truth[i].speed_mps - 1)
        if inner:
            assert dv < 1e-3, (i, e.channel, dv)
            assert abs(e.fz_n - sim.truth[i].fz_n) < 0.005 * sim.truth[i].fz_n
        else:
            assert dv < 0.02
    assert all(len(v) == 1 for v in by_index.values())  # one turn per index, across channels


@pytest.mark.parametrize("mode", ["angle", "timing"])
def test_standstill_keeps_memory_bounded_and_recovers(mode):
    """A wheel at rest (constant angle, noise only) for 60 s, then rolling again."""
    sc, sim = run("paper-test-1")
    rec = sim.record
    chans = rec.channels
    params = SegmenterParams(mode=mode, max_buffer_s=10.0)
    seg = RevolutionSegmenter(chans, DEFAULT_LAYOUT, params, select=["r1.circ"])
    rng = np.random.default_rng(0)
    t = 0.0
    for _ in range(600):  # 60 s in 0.1 s blocks
        tb = t + np.arange(100) / 1000.0
        x = rng.normal(0.0, 5.0, (100, len(chans)))
        ang = None if mode == "timing" else np.full(100, 1.0)
        assert seg.process(tb, x, ang) == []
        assert seg.buffered <= 10_100  # never more than max_buffer_s of samples
        t += 0.1
    revs = []
    for i in range(0, len(rec.time_s), 250):
        sl = slice(i, i + 250)
        ang = None if mode == "timing" else rec.angle_rad[sl]
        revs += seg.process(rec.time_s[sl] + t, rec.strain_ue[sl], ang)
    revs += seg.flush()
    assert len(revs) >= 34  # rolling again: revolutions are found
    T = sim.truth[0].t_end_s - sim.truth[0].t_start_s
    assert all(r.dt_turn_s == pytest.approx(T, rel=0.01) for r in revs)


def test_timing_on_the_noisy_broad_sinusoid():
    """Printed model (a +-22 ue near-sinusoid) with 5 ue noise: the broad maximum jitters, but
    every turn is found once, on every channel, and the mean period holds."""
    sc, sim = run("paper-test-1", "paper", True)
    revs = segment_record(sim.record, ["r1.circ", "r3.circ"], params=SegmenterParams(mode="timing"))
    starts = np.array([t.t_start_s for t in sim.truth])
    T = sim.truth[0].t_end_s - sim.truth[0].t_start_s
    matched = {}
    for ch, rs in revs.items():
        assert len(rs) >= 37
        a = sc.layout.mount_angle(ch)
        turns = [int(np.searchsorted(starts, r.t_peak_s + a / (2 * np.pi) * T, "right")) - 1 for r in rs]
        assert len(set(turns)) == len(turns)  # no turn twice
        assert np.all(np.diff([r.index for r in rs]) == 1)
        matched[ch] = dict(zip([r.index for r in rs], turns, strict=True))
        assert np.mean([r.dt_turn_s for r in rs]) == pytest.approx(T, rel=5e-3)
    common = set(matched["r1.circ"]) & set(matched["r3.circ"])
    assert len(common) >= 36
    assert all(matched["r1.circ"][k] == matched["r3.circ"][k] for k in common)


@pytest.mark.parametrize("fs", [1000.0, 2000.0])
@pytest.mark.parametrize("speed_kmh", [10, 60, 130])
def test_timing_mode_first_revolution_within_two_revolutions(fs, speed_kmh):
    """Live timing mode (no angle), fed in 50-sample blocks from an arbitrary wheel phase:
    the first revolution comes out once at most ~2 revolutions of data have arrived (the
    autocorrelation needs two periods; the early windows grow by 1/32, one block of latency)."""
    from itire.simulator.scenario import KMH, MeasurementParams, Scenario, Segment

    for start in (-math.pi, -2.0, 0.5, 2.5):
        seg = Segment(revolutions=6, fz_n=600.0, speed_mps=speed_kmh * KMH, slip_ratio=0.01)
        sc = Scenario(
            name="t", segments=(seg,), sample_rate_hz=fs, start_angle_rad=start,
            measurement=MeasurementParams(ideal=False, noise_ue_rms=2.0),
        )  # fmt: skip
        rec = simulate(sc, seed=1).record
        period_s = 2 * math.pi * sc.tire.R / seg.speed_mps
        params = SegmenterParams(mode="timing")
        segm = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, params, select=["r1.circ"])
        fed = None
        for i in range(0, len(rec.time_s), 50):
            if segm.process(rec.time_s[i : i + 50], rec.strain_ue[i : i + 50]):
                fed = (i + 50) / fs
                break
        assert fed is not None
        assert fed <= 2.1 * period_s + 50 / fs, (start, fed / period_s)


def test_two_strategies_behind_one_interface():
    from itire.estimator.segmentation import (
        AngleStrategy,
        SegmentationStrategy,
        TimingStrategy,
        make_strategy,
    )

    chans = [("r1.circ", 0, 0.0)]
    assert isinstance(make_strategy("angle", chans, SegmenterParams()), AngleStrategy)
    assert isinstance(make_strategy("timing", chans, SegmenterParams()), TimingStrategy)
    assert all(issubclass(c, SegmentationStrategy) for c in (AngleStrategy, TimingStrategy))
    with pytest.raises(EstimationError, match="segmentation mode 'peaks': expected auto, angle or timing"):
        RevolutionSegmenter(["r1.circ"], DEFAULT_LAYOUT, SegmenterParams(mode="peaks"))
    sim = simulate(load_scenario("paper-test-1"))
    rec = sim.record
    auto = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT)
    assert auto.mode is None  # chosen by the first block
    auto.process(rec.time_s[:50], rec.strain_ue[:50], rec.angle_rad[:50])
    assert isinstance(auto.strategy, AngleStrategy) and auto.mode == "angle"
    timing = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT)
    timing.process(rec.time_s[:50], rec.strain_ue[:50])
    assert isinstance(timing.strategy, TimingStrategy) and timing.mode == "timing"


def _uniform_turns(theta0: float, step: float, n: int, fs: float = 1000.0):
    """``n`` samples of r1's angle rising by ``step`` a sample from ``theta0`` (unwrapped), and a
    strain column counting the samples (so a revolution's samples can be named)."""
    t = np.arange(n) / fs
    theta = theta0 + step * np.arange(n)
    return t, theta, np.arange(n, dtype=float).reshape(n, 1)


def _wrapped(theta: np.ndarray) -> np.ndarray:
    return (theta + math.pi) % (2 * math.pi) - math.pi


def _angle_segmenter(**kw) -> RevolutionSegmenter:
    return RevolutionSegmenter(["r1.circ"], DEFAULT_LAYOUT, SegmenterParams(mode="angle", **kw))


def test_a_revolution_whose_last_sample_ends_a_block_comes_with_that_block():
    """Angle mode: window 1 is r1's angle in [pi, 3 pi); its last sample (600) lies half a step
    short of 3 pi and ends a block. The next sample, one step on, is past the end by far more
    than the margin: the revolution is emitted with the block, not one block later, with the
    samples and the turn time of the whole-record cut."""
    step = 0.02  # rad a sample: 20 rad/s at 1 kHz (16.6 km/h)
    t, theta, x = _uniform_turns(3 * math.pi - 0.5 * step - 600 * step, step, 1200)
    ang = _wrapped(theta)
    seg = _angle_segmenter()
    got = seg.process(t[:601], x[:601], ang[:601])
    assert [r.index for r in got] == [1]
    rev = got[0]
    assert rev.strain_ue[-1] == 600.0 and rev.theta_rad[-1] < math.pi
    assert rev.dt_turn_s == pytest.approx(2 * math.pi / (step * 1000.0), rel=1e-9)
    whole = _angle_segmenter()
    ref = [r for r in whole.process(t, x, ang) if r.index == 1]
    assert np.array_equal(ref[0].strain_ue, rev.strain_ue)
    assert ref[0].dt_turn_s == pytest.approx(rev.dt_turn_s, rel=1e-12)
    assert seg.samples_outside == 0
    # without the early close (the rule before): it waits for the sample past the end
    late = _angle_segmenter(close_early=False)
    assert late.process(t[:601], x[:601], ang[:601]) == []
    assert [r.index for r in late.process(t[601:626], x[601:626], ang[601:626])] == [1]


def test_a_prediction_within_the_margin_waits_for_the_next_block():
    """The last sample's successor would pass the window's end by less than the margin: the
    window is not closed on it; the next block's first sample (past the end) closes it."""
    from itire.estimator.segmentation import close_margin

    step = 0.02
    margin = close_margin(1e-3, 3 * 9.81 / 0.23)  # 1 kHz, 3 g at the default radius
    assert 2e-4 < margin < 5e-4
    last = 3 * math.pi - step + 0.5 * margin  # the prediction overshoots by half the margin
    t, theta, x = _uniform_turns(last - 600 * step, step, 1200)
    ang = _wrapped(theta)
    seg = _angle_segmenter()
    assert seg.process(t[:601], x[:601], ang[:601]) == []
    got = seg.process(t[601:626], x[601:626], ang[601:626])
    assert [r.index for r in got] == [1] and got[0].strain_ue[-1] == 600.0


def test_a_prediction_just_past_the_margin_closes_with_the_block():
    """The last sample's successor would pass the window's end by 1.5 margins: the window closes
    with this block (the quick per-block test passes over no window that can close)."""
    from itire.estimator.segmentation import close_margin

    step = 0.02
    margin = close_margin(1e-3, 3 * 9.81 / 0.23)
    last = 3 * math.pi - step + 1.5 * margin
    t, theta, x = _uniform_turns(last - 600 * step, step, 1200)
    ang = _wrapped(theta)
    seg = _angle_segmenter()
    assert seg.process(t[:300], x[:300], ang[:300]) == []  # window 1 pending from here on
    got = seg.process(t[300:601], x[300:601], ang[300:601])
    assert [r.index for r in got] == [1] and got[0].strain_ue[-1] == 600.0


def test_a_sample_short_of_a_window_closed_early_belongs_to_no_window():
    """The window closed on its last sample's prediction, then the next sample lands short of
    the end (the angle jumped back a quarter step, as a DAQ angle point can under hard braking):
    that sample is in neither revolution, it is counted, and the whole-record cut is the same."""
    step = 0.02
    t, theta, x = _uniform_turns(3 * math.pi - 0.5 * step - 600 * step, step, 1100)
    theta[601:] -= 0.75 * step  # sample 601 at 3 pi - step / 4: short of window 1's end
    ang = _wrapped(theta)
    live = _angle_segmenter()
    revs = live.process(t[:601], x[:601], ang[:601])
    assert [r.index for r in revs] == [1]
    for a in range(601, 1100, 25):
        revs += live.process(t[a : a + 25], x[a : a + 25], ang[a : a + 25])
    assert [r.index for r in revs] == [1, 2]
    assert revs[0].strain_ue[-1] == 600.0 and revs[1].strain_ue[0] == 602.0  # 601 in neither
    assert revs[1].theta_rad[0] >= -math.pi
    assert live.samples_outside == 1
    whole = _angle_segmenter()
    ref = whole.process(t, x, ang) + whole.flush()
    assert whole.samples_outside == 1
    assert [r.index for r in ref] == [1, 2]
    for a, b in zip(revs, ref, strict=True):
        assert np.array_equal(a.strain_ue, b.strain_ue)
        assert a.dt_turn_s == pytest.approx(b.dt_turn_s, rel=1e-12)


@pytest.mark.parametrize("block", [1, 7, 25])
def test_live_equals_whole_record_on_the_daqs_stepped_angle(block):
    """The DAQ's angle: the node's points every 10 samples (quantised to the frame's bit),
    extrapolated per sample at their OMEGA, on drive-demo (accelerating and braking). Fed in
    blocks of 1, 7 and 25 samples (every sample the last of a block with 1), the live cut is the
    whole-record cut: the same revolutions with the same samples."""
    from itire.simulator.node import angle_frames_data

    sc = load_scenario("drive-demo")
    rec = simulate(sc, seed=0).record
    n = min(len(rec.time_s), 12_000)
    t, x = rec.time_s[:n], rec.strain_ue[:n]
    a, index, omega = angle_frames_data(rec.angle_rad[:n], t)
    i = np.arange(n)
    p = (i // 10) * 10
    theta = 2 * math.pi * index[p] + a[p] + np.round(omega[p], 2) * (t - t[p])
    ang = _wrapped(theta)
    params = SegmenterParams(mode="angle")
    whole = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, params)
    ref = whole.process(t, x, ang) + whole.flush()
    live = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, params)
    got = []
    for k in range(0, n, block):
        got += live.process(t[k : k + block], x[k : k + block], ang[k : k + block])
    got += live.flush()
    assert len(ref) > 100
    key = lambda r: (r.channel, r.index)  # noqa: E731
    assert sorted(map(key, got)) == sorted(map(key, ref))
    by = {key(r): r for r in ref}
    for r in got:
        assert np.array_equal(r.time_s, by[key(r)].time_s)
        assert r.dt_turn_s == pytest.approx(by[key(r)].dt_turn_s, rel=1e-9)
        assert r.t_peak_s == pytest.approx(by[key(r)].t_peak_s, abs=1e-9)
    assert live.samples_outside == whole.samples_outside


def test_sample_buffer_holds_what_concatenation_would():
    """The preallocated buffer (slice writes, a moving start, arrays renewed when full) holds,
    after any sequence of appends and drops, exactly what concatenating and slicing would."""
    from itire.estimator.segmentation import SampleBuffer

    rng = np.random.default_rng(3)
    buf = SampleBuffer(3, capacity=16)
    t_ref, x_ref, s_ref = np.empty(0), np.empty((0, 3)), np.zeros((0, 3), bool)
    dropped = 0
    for _ in range(400):
        n = int(rng.integers(1, 40))
        t, x, s = rng.random(n), rng.random((n, 3)), rng.random((n, 3)) < 0.1
        buf.append(t, x, s)
        t_ref, x_ref, s_ref = (
            np.concatenate([t_ref, t]),
            np.concatenate([x_ref, x]),
            np.concatenate([s_ref, s]),
        )
        k = int(rng.integers(0, len(t_ref) + 1)) if rng.random() < 0.4 else 0
        buf.drop(k)
        t_ref, x_ref, s_ref = t_ref[k:], x_ref[k:], s_ref[k:]
        dropped += k
        assert len(buf) == len(t_ref) and buf.n0 == dropped
        assert (
            np.array_equal(buf.t, t_ref) and np.array_equal(buf.x, x_ref) and np.array_equal(buf.sat, s_ref)
        )


@pytest.mark.parametrize("close_early", [True, False])
@pytest.mark.parametrize("block", [1, 7, 25, 26, "random"])
def test_live_cut_equals_the_whole_record_whatever_the_blocks(block, close_early):
    """Angle mode on drive-demo (speeding up, braking) with saturated samples scattered in: fed
    in blocks of 1, 7, 25, 26 or 1-60 samples (the per-block fast path, the buffer's moving
    start and renewals), the live revolutions are the whole record's, sample for sample, with
    the same flags; the angles and times agree to rounding (the whole record is unwrapped at
    once)."""
    sc = load_scenario("drive-demo")
    rec = simulate(sc, seed=0).record
    n = min(len(rec.time_s), 9000)
    t, x, ang = rec.time_s[:n], rec.strain_ue[:n], rec.angle_rad[:n]
    sat = np.random.default_rng(5).random(x.shape) < 2e-4
    params = SegmenterParams(mode="angle", close_early=close_early)
    whole = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, params)
    ref = whole.process(t, x, ang, sat) + whole.flush()
    live = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, params)
    rng = np.random.default_rng(7)
    got, a = [], 0
    while a < n:
        b = min(n, a + (int(rng.integers(1, 61)) if block == "random" else block))
        got += live.process(t[a:b], x[a:b], ang[a:b], sat[a:b])
        a = b
    got += live.flush()
    assert len(ref) > 60 and any(r.flags for r in ref) and not all(r.flags for r in ref)
    key = lambda r: (r.channel, r.index)  # noqa: E731
    assert sorted(map(key, got)) == sorted(map(key, ref))
    by = {key(r): r for r in ref}
    for r in got:
        w = by[key(r)]
        assert np.array_equal(r.time_s, w.time_s) and np.array_equal(r.strain_ue, w.strain_ue)
        assert r.flags == w.flags
        assert np.allclose(r.theta_rad, w.theta_rad, rtol=0, atol=1e-9)
        assert r.dt_turn_s == pytest.approx(w.dt_turn_s, rel=1e-9)
        assert r.t_peak_s == pytest.approx(w.t_peak_s, abs=1e-9)
    assert live.samples_outside == whole.samples_outside


def test_a_block_ending_on_a_windows_end_closes_it():
    """The block's last sample lies on window 1's end (3 pi, to rounding): the window is complete
    with that block, with the samples before it, as in the whole record."""
    step = 0.02
    t, theta, x = _uniform_turns(3 * math.pi - 600 * step, step, 1200)
    ang = _wrapped(theta)
    for close_early in (True, False):
        seg = _angle_segmenter(close_early=close_early)
        got = seg.process(t[:601], x[:601], ang[:601])
        whole = _angle_segmenter(close_early=close_early)
        ref = [r for r in whole.process(t, x, ang) if r.index == 1]
        if close_early or theta[600] >= 3 * math.pi:  # else sample 600 is its last: it waits
            assert [r.index for r in got] == [1]
            assert np.array_equal(got[0].strain_ue, ref[0].strain_ue)
        got += seg.process(t[601:626], x[601:626], ang[601:626])
        assert np.array_equal([r for r in got if r.index == 1][0].strain_ue, ref[0].strain_ue)


@pytest.mark.parametrize("block", [7, 25])
def test_a_gap_inside_a_window_cuts_as_two_records(block):
    """A block after a gap (``gap_before``) lands inside a revolution: the live cut is that of the
    two pieces segmented apart (what precedes the gap closed as at the end of a record, what
    follows acquired afresh), sample for sample; nothing spans the gap."""
    sc = load_scenario("drive-demo")
    rec = simulate(sc, seed=0).record
    n = min(len(rec.time_s), 8000)
    t, x, ang = rec.time_s[:n], rec.strain_ue[:n], rec.angle_rad[:n]
    g0, g1 = 3001, 3390  # samples lost in the gap (inside a revolution at this speed)
    params = SegmenterParams(mode="angle")

    def cut(a, b):
        s = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, params)
        return s.process(t[a:b], x[a:b], ang[a:b]) + s.flush()

    ref = cut(0, g0) + cut(g1, n)
    live = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, params)
    got = []
    for a, b, gap in [(k, min(k + block, g0), False) for k in range(0, g0, block)] + [
        (k, min(k + block, n), k == g1) for k in range(g1, n, block)
    ]:
        got += live.process(t[a:b], x[a:b], ang[a:b], gap_before=gap)
    got += live.flush()
    key = lambda r: (r.channel, float(r.time_s[0]), float(r.time_s[-1]))  # noqa: E731
    assert len(ref) > 40
    assert sorted(map(key, got)) == sorted(map(key, ref))
    assert not any(r.time_s[0] < t[g1] and r.time_s[-1] > t[g0 - 1] for r in got)


def test_a_block_holding_several_window_ends_emits_them_all():
    """One block spanning three windows' ends emits the three revolutions with it (not one a
    block), and a later block ending short of the next end emits nothing."""
    step = 0.02
    t, theta, x = _uniform_turns(math.pi + 0.25 * step, step, 1600)  # sample 0 just inside window 0
    ang = _wrapped(theta)
    seg = _angle_segmenter()
    got = seg.process(t[:1300], x[:1300], ang[:1300])  # windows 1-3: samples 314-1256
    assert [r.index for r in got] == [1, 2, 3]
    assert seg.process(t[1300:1310], x[1300:1310], ang[1300:1310]) == []
    # window k holds the samples i with 2 pi k - pi <= -pi + step / 4 + step i < 2 pi k + pi
    first = [math.ceil((2 * math.pi * k - 0.25 * step) / step) for k in (1, 2, 3, 4)]
    assert [(r.strain_ue[0], len(r.strain_ue)) for r in got] == [
        (a, b - a) for a, b in zip(first[:-1], first[1:], strict=True)
    ]


def _angle_cut_keys(revs):
    return [
        (
            r.index,
            r.channel,
            r.time_s.tobytes(),
            r.strain_ue.tobytes(),
            r.theta_rad.tobytes(),
            r.t_peak_s,
            r.dt_turn_s,
            r.flags,
        )
        for r in revs
    ]


@pytest.mark.parametrize("jitter", [False, True])
@pytest.mark.parametrize("block", [1, 7, 25, "random"])
def test_quiet_blocks_held_outside_the_buffer_change_nothing(block, jitter):
    """Angle mode holds a block that closes no window outside the buffer (written with the next
    block that may close one): bit for bit the cut of writing every block at once, on drive-demo
    with what breaks the deferral's conditions — the angle stepping back, a standstill longer
    than max_buffer_s (the pending windows abandoned), a gap, blocks without the angle, and an
    angle jittered everywhere."""
    sc = load_scenario("drive-demo")
    rec = simulate(sc, seed=0).record
    n = min(len(rec.time_s), 9000)
    t, x, ang = rec.time_s[:n].copy(), rec.strain_ue[:n], rec.angle_rad[:n].copy()
    ang[2000:2040] -= 1.0  # a step back (across a window bound of some channel)
    if jitter:  # an angle that is nowhere monotonic
        ang = _wrapped(ang + np.random.default_rng(2).normal(0.0, 0.02, n))
    ang[5000:] = _wrapped(np.r_[ang[5000:5600], np.full(n - 5600, ang[5599])])  # still from 5.6 s on
    params = SegmenterParams(mode="angle", max_buffer_s=1.5)
    sat = np.random.default_rng(9).random(x.shape) < 2e-4
    out = []
    for defer in (True, False):
        seg = RevolutionSegmenter(rec.channels, DEFAULT_LAYOUT, params)
        seg.defer_quiet = defer
        rng = np.random.default_rng(4)
        got, a, k, sizes = [], 0, 0, []
        while a < n:
            b = min(n, a + (int(rng.integers(1, 61)) if block == "random" else block))
            no_angle = 3300 <= a < 3330
            got += seg.process(
                t[a:b], x[a:b], None if no_angle else ang[a:b], sat[a:b], gap_before=a == 7000 or k == 0
            )
            sizes.append(seg.buffered)
            a, k = b, k + 1
        got += seg.flush()
        out.append((_angle_cut_keys(got), seg.samples_outside, seg.blocks_without_angle, seg.buffered))
        assert max(sizes) <= 1.5 * 1000 + 100  # bounded by max_buffer_s either way
    assert len(out[0][0]) > 40
    assert out[0] == out[1]
