"""The report's lateral figures, tested by what they plot: Fy and Mz per revolution with their
2-sigma band and the applied values, and the g-g diagram inside the friction circle mu Fz."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from itire.records import Estimate, TruthRevolution

T0 = 5.0
N = 16


def _fy(k):
    return -1100.0 * math.sin(math.pi * k / N) if k % 5 != 4 else math.nan  # every 5th: no lateral fit


def _session(tmp_path, config=None):
    from itire.storage.api import store_offline_run

    est, truth = [], []
    for k in range(N):
        t = T0 + 0.2 * k
        fz, fx, fy, mz = 700.0 + 10 * k, -150.0 + 20 * k, _fy(k), 4.0 + 0.1 * k
        truth.append(
            TruthRevolution(k, t, t + 0.2, fz, fx, 11.0, 0.15, 0.05, -1100.0 * math.sin(math.pi * k / N), mz)
        )
        for j, ch in enumerate(("r1.circ", "r2.circ", "fused")):
            lat = dict(fy_n=fy + j, fy_sd_n=6.0 + j, mz_nm=mz, mz_sd_nm=0.5) if ch != "r2.circ" else {}
            est.append(Estimate(k, ch, t, t + 0.2, fz + j, fx, 11.0, "frtm-fit", wheel="FL", t_peak_s=t + 0.1,
                                fz_sd_n=3.0, fx_sd_n=2.0, **lat))  # fmt: skip
    db = tmp_path / "lat.db"
    sid = store_offline_run(db, "skid.csv", est, config=config)
    return db, sid, truth


def _figures(tmp_path, config=None):
    from itire.analysis.report import build_figures, load_session

    db, sid, truth = _session(tmp_path, config)
    return build_figures(load_session(db, sid, {"FL": truth})), truth


def _line(ax, label):
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)


def test_lateral_figure_plots_fy_and_mz_with_band_and_applied(tmp_path):
    figs, truth = _figures(tmp_path)
    fy_ax, mz_ax = figs["lateral.png"].axes[:2]
    assert fy_ax.get_ylabel() == "Fy (+ left) [N]" and mz_ax.get_ylabel() == "Mz (+ ccw from above) [N m]"
    t, y = _line(fy_ax, "fused")
    fused = np.array([_fy(k) + 2 for k in range(N)])
    assert np.allclose(y[np.isfinite(y)], fused[np.isfinite(fused)])
    assert np.allclose(t[np.isfinite(t)][:N], 0.1 + 0.2 * np.arange(N))
    # the 2-sigma band where Fy and its sd are finite: +-2 x 8 N around the fused value
    (band,) = fy_ax.collections
    xy = np.concatenate([p.vertices for p in band.get_paths()])
    for k in (0, 3, 10):
        ys = xy[np.isclose(xy[:, 0], 0.1 + 0.2 * k), 1]
        assert ys.min() == pytest.approx(_fy(k) + 2 - 16.0) and ys.max() == pytest.approx(_fy(k) + 2 + 16.0)
    assert not np.isclose(xy[:, 0], 0.1 + 0.2 * 4).any()  # no lateral estimate at revolution 4
    _, applied = _line(fy_ax, "applied")
    assert np.allclose(applied, [tr.fy_n for tr in truth])
    _, mz = _line(mz_ax, "fused")
    assert np.allclose(mz, 4.0 + 0.1 * np.arange(N))
    # r2.circ carries no lateral estimate: no dots for it; r1.circ has them
    labels = [ln.get_label() for ln in fy_ax.get_lines()]
    assert "r1.circ" in labels and "r2.circ" not in labels


def test_gg_diagram_is_the_force_vector_inside_the_friction_circle(tmp_path):
    figs, _ = _figures(tmp_path, config={"alerts": {"lateral_grip": {"mu": 1.6}}})
    ax = figs["gg.png"].axes[0]
    assert ax.get_xlabel() == "Fy [N] (+ left)" and ax.get_ylabel() == "Fx [N] (+ traction)"
    (pts,) = ax.collections
    off = np.asarray(pts.get_offsets())
    ks = [k for k in range(N) if math.isfinite(_fy(k))]
    assert np.allclose(off[:, 0], [_fy(k) + 2 for k in ks]) and np.allclose(
        off[:, 1], [-150.0 + 20 * k for k in ks]
    )
    fz = np.array([700.0 + 10 * k + 2 for k in ks])
    for label, level in (("median", np.median(fz)), ("largest", fz.max())):
        (name,) = [ln.get_label() for ln in ax.get_lines() if label in ln.get_label()]
        x, y = _line(ax, name)
        assert np.allclose(np.hypot(x, y), 1.6 * level)  # a circle of radius mu Fz
        assert "μ 1.6" in name
    assert ax.get_aspect() == 1.0  # a circle looks like one


def test_report_page_has_the_lateral_figures_and_fy_columns(tmp_path):
    from itire.analysis.report import write_report

    db, sid, truth = _session(tmp_path)
    page = write_report(db, sid, tmp_path / "out", truth={"FL": truth})
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert {"lateral.png", "gg.png", "loads.png"} <= set(names)
    text = page.read_text()
    assert "<th>Fy min [N]</th><th>Fy max [N]</th>" in text
    fy = [_fy(k) + 2 for k in range(N) if math.isfinite(_fy(k))]
    assert re.search(rf"<td>{min(fy):.0f}</td><td>{max(fy):.0f}</td>", text)


def test_without_a_lateral_estimate_there_are_no_lateral_figures(tmp_path):
    from itire.analysis.report import build_figures, load_session
    from itire.storage.api import store_offline_run

    est = [
        Estimate(k, "fused", 0.1 * k, 0.1 * k + 0.1, 700.0, 0.0, 10.0, "frtm-fit", wheel="w1")
        for k in range(5)
    ]
    db = tmp_path / "plain.db"
    sid = store_offline_run(db, "plain.csv", est)
    assert not {"lateral.png", "gg.png"} & set(build_figures(load_session(db, sid)))
