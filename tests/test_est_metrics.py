"""The mean-trend metric: absolute Fx error at free rolling, levels without a finite estimate."""

from __future__ import annotations

import math

from itire.estimator.metrics import format_levels, level_errors, max_fx_abs_error, max_level_errors
from itire.records import Estimate, TruthRevolution


def truth():
    # level 0: 500 N traction 100 N; level 1: free rolling (Fx = 0); level 2: 800 N, -150 N
    out, t = [], 0.0
    for i, (fz, fx) in enumerate([(500, 100)] * 3 + [(600, 0.0)] * 3 + [(800, -150)] * 3):
        out.append(TruthRevolution(i, t, t + 0.1, fz, fx, 10.0, 0.15))
        t += 0.1
    return out


def est(tr: TruthRevolution, fz: float, fx: float) -> Estimate:
    mid = 0.5 * (tr.t_start_s + tr.t_end_s)
    return Estimate(tr.revolution, "r1.circ", tr.t_start_s, tr.t_end_s, fz, fx, 10.0, "x", t_peak_s=mid)


def test_free_rolling_level_reports_absolute_fx_error():
    tr = truth()
    ests = [est(t, t.fz_n * 1.01, t.fx_n + 3.0) for t in tr]
    levels = level_errors(ests, tr, "r1.circ")
    assert [lv.revolutions for lv in levels] == [3, 3, 3]
    assert math.isnan(levels[1].pct["fx_pct"]) and levels[1].fx_abs_n == 3.0
    m = max_level_errors(levels)
    assert max_fx_abs_error(levels) == 3.0
    assert m["fx_pct"] == 3.0  # 3 N of 100 N; the free-rolling level is not a percentage
    assert abs(m["fz_pct"] - 1.0) < 1e-9


def test_level_without_a_finite_estimate_is_an_error():
    tr = truth()
    ests = [est(t, t.fz_n, t.fx_n) if t.revolution < 6 else est(t, math.nan, math.nan) for t in tr]
    levels = level_errors(ests, tr, "r1.circ")
    assert len(levels) == 3 and levels[2].revolutions == 0 and levels[2].nonfinite == 3
    m = max_level_errors(levels)
    assert m["fz_pct"] == math.inf and m["fx_pct"] == math.inf
    assert "no finite estimate" in format_levels(levels)
    # a level with no estimate at all (e.g. a segmentation that never started) too
    levels = level_errors(ests[:6], tr, "r1.circ")
    assert max_level_errors(levels)["fz_pct"] == math.inf
