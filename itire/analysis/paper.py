"""Reproduction of the paper's numerical tests (Section 3): the ``itire paper`` benchmark.

For each built-in test (``paper-test-1``, ``paper-test-2``) and each method:

* ``sbfe`` and ``sbfe-paper`` on the ``paper`` strain model (Eq. 15 as printed) — the only
  model on which the SBFE can work (``docs/physics.md`` section 1);
* ``frtm-fit`` on the ``bending`` model (Eq. 14 applied exactly), the physical default.

The paper's metric: per load level (a scenario segment, ten revolutions), the mean trend
percentage error ``|mean(estimate) - mean(applied)| / |mean(applied)| * 100``; the figure
reported is the maximum over the levels. The paper reports for its SBFE: test 1 Fz 0.1 %,
Fx 0.62 %; test 2 Fz 0.1 %, Fx 1.1 %.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from itire.estimator.metrics import LevelSummary, level_errors, max_level_errors
from itire.estimator.regenerate import Regenerated
from itire.records import Estimate, TruthRevolution

PAPER_TESTS: tuple[str, ...] = ("paper-test-1", "paper-test-2")
# (method, strain model the test data is generated with)
PAPER_RUNS: tuple[tuple[str, str], ...] = (
    ("sbfe", "paper"),
    ("sbfe-paper", "paper"),
    ("frtm-fit", "bending"),
)
# The paper's maximum mean-trend percentage errors (Section 3.1); speed not given as a number.
PAPER_FIGURES: dict[str, dict[str, float]] = {
    "paper-test-1": {"fz_pct": 0.1, "fx_pct": 0.62},
    "paper-test-2": {"fz_pct": 0.1, "fx_pct": 1.1},
}


@dataclass(frozen=True, slots=True)
class PaperRun:
    test: str
    method: str
    strain_model: str
    channel: str
    levels: tuple[LevelSummary, ...]
    estimates: tuple[Estimate, ...]
    truth: tuple[TruthRevolution, ...]
    regenerated: tuple[Regenerated, ...]  # the first estimated revolution of each level

    @property
    def summary(self) -> dict[str, float]:
        return max_level_errors(self.levels)


def run_paper(
    tests: Sequence[str] = PAPER_TESTS,
    runs: Sequence[tuple[str, str]] = PAPER_RUNS,
    channel: str = "r1.circ",
    seed: int = 0,
    progress: bool = False,
) -> list[PaperRun]:
    """Simulate each test with each strain model once, estimate with each method."""
    from itire.estimator.frtm_fit import fit_model
    from itire.estimator.metrics import match_truth, truth_levels
    from itire.estimator.pipeline import run_record
    from itire.estimator.regenerate import regenerate_revolution
    from itire.simulator.generate import simulate
    from itire.simulator.scenario import load_scenario

    results = []
    cache = {}
    for test in tests:
        for method, model in runs:
            if (test, model) not in cache:
                scenario = load_scenario(test, strain_model=model)
                cache[(test, model)] = (scenario, simulate(scenario, seed=seed, progress=progress))
            scenario, sim = cache[(test, model)]
            run = run_record(sim.record, scenario.tire, method=method, channels=[channel], strain_model=model)
            levels = level_errors(run.estimates, sim.truth, channel)
            # Regenerated strain (the paper's Figs. 13 and 21): first revolution of each level.
            fm = fit_model(scenario.tire, model)
            lv_of = truth_levels(sim.truth)
            by_index = {e.revolution: e for e in run.estimates if e.channel == channel}
            regen, seen = [], set()
            for rev in run.revolutions[channel]:
                est = by_index.get(rev.index)
                i = match_truth(est, sim.truth) if est is not None else None
                if i is None or lv_of[i] in seen or not np.isfinite(est.fz_n):
                    continue
                seen.add(lv_of[i])
                regen.append(regenerate_revolution(fm, rev, est, run.fits.get((channel, rev.index))))
            results.append(
                PaperRun(
                    test,
                    method,
                    model,
                    channel,
                    tuple(levels),
                    tuple(run.estimates),
                    tuple(sim.truth),
                    tuple(regen),
                )  # fmt: skip
            )
    return results


def summary_json(results: Sequence[PaperRun]) -> dict[str, dict[str, dict[str, float]]]:
    """``{test: {method: {fz_pct, fx_pct, speed_pct}}}`` (the contract of ``summary.json``)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for r in results:
        out.setdefault(r.test, {})[r.method] = {k: round(v, 6) for k, v in r.summary.items()}
    return out


def format_report(results: Sequence[PaperRun]) -> str:
    """The table ``itire paper`` prints: per level, the paper's figure beside ours."""
    lines = []
    for r in results:
        paper = PAPER_FIGURES.get(r.test, {})
        lines.append(f"{r.test}  method={r.method}  strain model={r.strain_model}  channel={r.channel}")
        lines.append(
            f"  {'level':>5} {'revs':>4} {'Fz applied':>10} {'Fz est':>10} {'Fz %':>7}"
            f" {'Fx applied':>10} {'Fx est':>10} {'Fx %':>7} {'V m/s':>7} {'V %':>7}"
        )
        for lv in r.levels:
            a, e, p = lv.applied, lv.estimated, lv.pct
            lines.append(
                f"  {lv.level:>5} {lv.revolutions:>4}"
                f" {a['fz_n']:>10.2f} {e['fz_n']:>10.2f} {p['fz_pct']:>7.3f}"
                f" {a['fx_n']:>10.2f} {e['fx_n']:>10.2f} {p['fx_pct']:>7.3f}"
                f" {a['speed_mps']:>7.3f} {p['speed_pct']:>7.3f}"
            )
        s = r.summary
        lines.append(
            f"  max mean-trend error: Fz {s['fz_pct']:.3f} % (paper {paper.get('fz_pct', math.nan)} %), "
            f"Fx {s['fx_pct']:.3f} % (paper {paper.get('fx_pct', math.nan)} %), speed {s['speed_pct']:.3f} %"
        )
        lines.append("")
    return "\n".join(lines)


def _save_png(fig, path: Path) -> None:
    from itire.fileio import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=90)


def write_figures(results: Sequence[PaperRun], out_dir: Path) -> list[Path]:
    """Paper-style PNGs per test and method: loads vs applied, mean trend, error, speed."""
    from itire.errors import require

    require("matplotlib", "report", "the paper figures").use("Agg")
    import matplotlib.pyplot as plt

    from itire.analysis.report import readable_speed_axis

    written = []
    for r in results:
        est = [e for e in r.estimates if e.channel == r.channel and math.isfinite(e.fz_n)]
        t = np.array([e.t_peak_s for e in est])
        starts = np.array([tr.t_start_s for tr in r.truth])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(r.truth) - 1)
        fig, axes = plt.subplots(2, 3, figsize=(15, 7.5))
        for row, (field, label) in enumerate((("fz_n", "normal load Fz"), ("fx_n", "longitudinal force Fx"))):
            applied = np.array([getattr(r.truth[i], field) for i in idx])
            ax = axes[row, 0]
            ax.plot(t, applied, "k-", drawstyle="steps-mid", label="applied")
            ax.plot(t, [getattr(e, field) for e in est], "o", ms=3, label="estimated")
            ax.set(xlabel="time [s]", ylabel=f"{label} [N]", title=f"{label}: estimated vs applied")
            ax.legend()
            ax = axes[row, 1]
            lv = np.arange(len(r.levels))
            ax.plot(lv, [x.applied[field] for x in r.levels], "ks-", label="applied mean")
            ax.plot(lv, [x.estimated[field] for x in r.levels], "o--", label="estimated mean")
            ax.set(xlabel="load level", ylabel=f"{label} [N]", title="mean trend", xticks=lv)
            ax.legend()
            ax = axes[row, 2]
            key = "fz_pct" if field == "fz_n" else "fx_pct"
            ax.bar(lv, [x.pct[key] for x in r.levels])
            ax.set(xlabel="load level", ylabel="mean error [%]", title="mean percentage error", xticks=lv)
        fig.suptitle(f"{r.test}: {r.method} on the {r.strain_model} strain model ({r.channel})")
        fig.tight_layout()
        path = out_dir / f"{r.test}_{r.method}_loads.png"
        _save_png(fig, path)
        plt.close(fig)
        written.append(path)

        if r.regenerated:
            fig, axes2 = plt.subplots(
                1, len(r.regenerated), figsize=(4 * len(r.regenerated), 3.6), squeeze=False
            )
            for ax, g, lv in zip(axes2[0], r.regenerated, r.levels, strict=False):
                deg = np.degrees(g.theta_rad)
                ax.plot(deg, g.measured_ue, "k-", lw=1.5, label="simulated")
                ax.plot(deg, g.regenerated_ue, "r--", lw=1.2, label="regenerated")
                ax.set(
                    xlabel="angle from the patch centre [°]", ylabel="strain [µε]",
                    title=f"Fz {lv.applied['fz_n']:.0f} N, Fx {lv.applied['fx_n']:.0f} N, R2 {g.r2:.4f}",
                )  # fmt: skip
                ax.legend(fontsize=8)
            fig.suptitle(f"{r.test}: strain regenerated from the {r.method} estimates")
            fig.tight_layout()
            path = out_dir / f"{r.test}_{r.method}_regenerated.png"
            _save_png(fig, path)
            plt.close(fig)
            written.append(path)

        fig, ax = plt.subplots(figsize=(7, 4))
        ax.plot(t, [e.speed_mps * 3.6 for e in est], "o", ms=3, label="estimated (Eq. 22)")
        ax.plot(t, [r.truth[i].speed_mps * 3.6 for i in idx], "k-", label="applied")
        ax.set(xlabel="time [s]", ylabel="speed [km/h]", title=f"{r.test}: {r.method} speed")
        readable_speed_axis(ax)
        ax.legend()
        fig.tight_layout()
        path = out_dir / f"{r.test}_{r.method}_speed.png"
        _save_png(fig, path)
        plt.close(fig)
        written.append(path)
    return written
