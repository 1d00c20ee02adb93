"""The paper's error metric: per load level, the mean-trend percentage error.

A level is a run of consecutive truth revolutions with the same applied ``(Fz, Fx)``
(the paper's tests change the load every ten revolutions). Each estimate is matched to
the truth revolution holding its patch-passage time ``t_peak_s``. Per level:
``|mean(estimate) - mean(applied)| / |mean(applied)| * 100``; the paper's figure is the
maximum over the levels.

Where the applied Fx is near zero (free rolling: ``|Fx| < FX_NEAR_ZERO * Fz``) a percentage is
meaningless: the level's ``fx_pct`` is NaN (left out of the maximum) and its absolute error
``fx_abs_n`` (N) is reported instead (:func:`max_fx_abs_error` gives the largest). A level
without a finite estimate is not skipped: its errors are ``inf`` (so the maximum is ``inf``)
and ``estimated`` holds NaN; ``nonfinite`` counts the non-finite estimates of every level.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from itire.records import Estimate, TruthRevolution

QUANTITIES = (("fz_pct", "fz_n"), ("fx_pct", "fx_n"), ("speed_pct", "speed_mps"))
FX_NEAR_ZERO = 0.02  # |applied Fx| below this fraction of Fz: absolute error, not percent


@dataclass(frozen=True, slots=True)
class LevelSummary:
    """One load level: revolutions matched (with finite estimates), mean applied and estimated
    values, errors in % (``fx_pct`` NaN near Fx = 0), the absolute Fx error (N) and the count
    of non-finite estimates."""

    level: int
    revolutions: int
    applied: dict[str, float]
    estimated: dict[str, float]
    pct: dict[str, float]
    fx_abs_n: float = math.nan
    nonfinite: int = 0


def truth_levels(truth: Sequence[TruthRevolution]) -> np.ndarray:
    """Level index of each truth revolution (a new level where ``(Fz, Fx)`` changes)."""
    lv = np.zeros(len(truth), int)
    for i in range(1, len(truth)):
        same = math.isclose(truth[i].fz_n, truth[i - 1].fz_n, rel_tol=1e-9, abs_tol=1e-9) and math.isclose(
            truth[i].fx_n, truth[i - 1].fx_n, rel_tol=1e-9, abs_tol=1e-9
        )
        lv[i] = lv[i - 1] + (0 if same else 1)
    return lv


def match_truth(est: Estimate, truth: Sequence[TruthRevolution]) -> int | None:
    """Index of the truth revolution holding the estimate's patch time (None outside)."""
    t = est.t_peak_s if math.isfinite(est.t_peak_s) else 0.5 * (est.t_start_s + est.t_end_s)
    starts = np.array([r.t_start_s for r in truth])
    i = int(np.searchsorted(starts, t, side="right")) - 1
    if i < 0 or t >= truth[i].t_end_s:
        return None
    return i


def level_errors(
    estimates: Sequence[Estimate], truth: Sequence[TruthRevolution], channel: str
) -> list[LevelSummary]:
    """Per-level mean-trend errors of one channel, one summary per truth level (module
    docstring: near-zero Fx, levels without a finite estimate)."""
    lv = truth_levels(truth)
    groups: dict[int, list[tuple[Estimate, TruthRevolution]]] = {int(k): [] for k in np.unique(lv)}
    bad: dict[int, int] = dict.fromkeys(groups, 0)
    for e in estimates:
        if e.channel != channel:
            continue
        i = match_truth(e, truth)
        if i is None:
            continue
        if not (math.isfinite(e.fz_n) and math.isfinite(e.fx_n)):
            bad[int(lv[i])] += 1
            continue
        groups[int(lv[i])].append((e, truth[i]))
    out = []
    for level in sorted(groups):
        pairs = groups[level]
        members = [truth[i] for i in np.flatnonzero(lv == level)]
        if not pairs:
            applied = {f: float(np.mean([getattr(t, f) for t in members])) for _, f in QUANTITIES}
            nan_est = {f: math.nan for _, f in QUANTITIES}
            pct = {k: math.inf for k, _ in QUANTITIES}
            out.append(LevelSummary(level, 0, applied, nan_est, pct, math.inf, bad[level]))
            continue
        applied = {f: float(np.mean([getattr(t, f) for _, t in pairs])) for _, f in QUANTITIES}
        estimated = {f: float(np.mean([getattr(e, f) for e, _ in pairs])) for _, f in QUANTITIES}
        pct = {
            k: abs(estimated[f] - applied[f]) / abs(applied[f]) * 100.0 if applied[f] != 0 else math.nan
            for k, f in QUANTITIES
        }
        if abs(applied["fx_n"]) < FX_NEAR_ZERO * abs(applied["fz_n"]):
            pct["fx_pct"] = math.nan
        fx_abs = abs(estimated["fx_n"] - applied["fx_n"])
        out.append(LevelSummary(level, len(pairs), applied, estimated, pct, fx_abs, bad[level]))
    return out


def max_level_errors(levels: Sequence[LevelSummary]) -> dict[str, float]:
    """The paper's figure: max over levels of each percentage error (NaN levels left out:
    near-zero Fx, see :func:`max_fx_abs_error`); ``inf`` when a level has no finite estimate."""
    out = {}
    for k, _ in QUANTITIES:
        vals = [lv.pct[k] for lv in levels if not math.isnan(lv.pct[k])]
        out[k] = max(vals, default=math.nan)
    return out


def max_fx_abs_error(levels: Sequence[LevelSummary]) -> float:
    """The largest absolute Fx error (N) of the near-zero-Fx levels (NaN when there is none;
    ``inf`` when one has no finite estimate)."""
    near = [lv.fx_abs_n for lv in levels if math.isnan(lv.pct["fx_pct"]) or lv.revolutions == 0]
    return max(near, default=math.nan)


def format_levels(levels: Sequence[LevelSummary], title: str = "") -> str:
    """A readable table of :func:`level_errors`."""
    lines = [title] if title else []
    lines.append(
        f"{'level':>5} {'revs':>4} {'Fz applied':>10} {'Fz est':>10} {'Fz %':>8} "
        f"{'Fx applied':>10} {'Fx est':>10} {'Fx %':>8} {'|dFx| N':>8} {'V %':>8}"
    )
    for lv in levels:
        a, e, p = lv.applied, lv.estimated, lv.pct
        lines.append(
            f"{lv.level:>5} {lv.revolutions:>4} {a['fz_n']:>10.2f} {e['fz_n']:>10.2f} {p['fz_pct']:>8.4f} "
            f"{a['fx_n']:>10.2f} {e['fx_n']:>10.2f} {p['fx_pct']:>8.4f} {lv.fx_abs_n:>8.2f} "
            f"{p['speed_pct']:>8.4f}"
            + ("" if lv.revolutions else f"  no finite estimate ({lv.nonfinite} non-finite)")
        )
    m = max_level_errors(levels)
    fx_abs = max_fx_abs_error(levels)
    lines.append(
        f"max over levels: Fz {m['fz_pct']:.4f} %  Fx {m['fx_pct']:.4f} %  speed {m['speed_pct']:.4f} %"
        + (f"  |dFx| near Fx = 0: {fx_abs:.2f} N" if not math.isnan(fx_abs) else "")
    )
    return "\n".join(lines)
