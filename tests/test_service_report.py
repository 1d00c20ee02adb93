"""``itire report``: figures tested by what they plot, and a self-contained HTML page."""

from __future__ import annotations

import base64
import re

import numpy as np
import pytest

from itire.cli import main
from itire.records import Alert, DaqEvent, Estimate, TruthRevolution

T0 = 10.0  # the first revolution starts here on the session's time axis


def _session(tmp_path, *, alerts=True, speed_noise_mps=0.0):
    from itire.storage.api import store_offline_run, store_raw_strain
    from itire.storage.db import open_database

    est, truth = [], []
    for k in range(12):
        fz = 500.0 if k < 6 else 900.0
        t = T0 + 0.3 * k
        v = 5.0 + speed_noise_mps * (-1) ** k
        truth.append(TruthRevolution(k, t, t + 0.3, fz, 20.0, 5.0, 0.15))
        for j, ch in enumerate(("r1.circ", "r2.circ", "fused")):
            est.append(Estimate(k, ch, t, t + 0.3, fz + j, 20.0 + j, v, "frtm-fit", 0.15, 0.07, 2.0,
                                wheel="w1", t_peak_s=t + 0.15, fz_sd_n=3.0 + j, fx_sd_n=1.0))  # fmt: skip
    al = [
        Alert("overload", "w1", "critical", "open", 11.8, 11.8, 1, 900.0, "overload on w1"),
        Alert("overload", "w1", "critical", "cleared", 11.8, 13.0, 4, 500.0, "overload cleared"),
    ]
    events = [DaqEvent(12.0, "gap", "w1", 5, "counter 1..5 missing")]
    db = tmp_path / "r.db"
    sid = store_offline_run(
        db, "synthetic", est, events if alerts else [], alerts=al if alerts else [], time_origin_s=0.0
    )
    eng = open_database(db)
    theta = np.linspace(-np.pi, np.pi, 300, endpoint=False)
    store_raw_strain(eng, sid, "w1", "r1.circ", 6, 11.8, 1000.0, 2000.0 * np.exp(-((theta / 0.1) ** 2)))
    eng.dispose()
    return db, sid, truth


def _figures(tmp_path, **kw):
    from itire.analysis.report import build_figures, load_session

    db, sid, truth = _session(tmp_path, **kw)
    return build_figures(load_session(db, sid, {"w1": truth}))


def _line(ax, label):
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)


def _rendered(fig):
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return canvas.get_renderer()


def test_report_writes_every_figure_and_a_self_contained_page(tmp_path):
    from itire.analysis.report import write_report

    db, sid, truth = _session(tmp_path)
    page = write_report(db, sid, tmp_path / "out", truth={"w1": truth})
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["alerts.png", "loads.png", "report.html", "speed.png", "strain.png", "trend.png"]
    text = page.read_text()
    srcs = re.findall(r"src='([^']*)'", text)
    assert len(srcs) == 5 and all(s.startswith("data:image/png;base64,") for s in srcs)  # nothing external
    assert base64.b64decode(srcs[0].split(",", 1)[1]) == (tmp_path / "out" / "loads.png").read_bytes()
    assert "overload" in text and "cleared" in text and "<td>w1</td><td>12</td>" in text


@pytest.mark.parametrize("noise", [0.0, 1e-10])
def test_speed_is_plain_km_h_with_a_minimum_span(tmp_path, noise):
    from itire.analysis.report import MIN_SPEED_SPAN_KMH

    fig = _figures(tmp_path, speed_noise_mps=noise)["speed.png"]
    (ax,) = fig.axes
    t, v = _line(ax, "w1")
    assert np.allclose(t, 0.15 + 0.3 * np.arange(12))
    assert np.allclose(v, 18.0, atol=1e-6)  # 5 m/s in km/h
    _, applied = _line(ax, "w1 applied")
    assert np.allclose(applied, 18.0)
    lo, hi = ax.get_ylim()
    assert hi - lo >= MIN_SPEED_SPAN_KMH * (1 - 1e-12) and lo < 18.0 < hi
    _rendered(fig)
    assert ax.yaxis.get_offset_text().get_text() == ""  # no "1e-9+1.8e1"
    labels = [t.get_text() for t in ax.get_yticklabels() if t.get_text()]
    assert labels and all(len(s) <= 5 for s in labels)  # "17.6", "18.0": not 10 significant digits
    assert ax.get_ylabel() == "speed [km/h]"


def test_loads_and_alerts_share_one_time_axis(tmp_path):
    figs = _figures(tmp_path)
    loads = figs["loads.png"].axes
    fz = loads[0]
    t, y = _line(fz, "fused")
    assert np.allclose(t, 0.15 + 0.3 * np.arange(12))  # t_peak - first revolution start
    assert np.allclose(y, [502.0] * 6 + [902.0] * 6)
    ta, ya = _line(fz, "applied")
    assert np.allclose(ta, t) and np.allclose(ya, [500.0] * 6 + [900.0] * 6)
    top, timeline = figs["alerts.png"].axes[:2]
    assert np.allclose(_line(top, "w1")[0], t)
    xlims = {tuple(np.round(ax.get_xlim(), 9)) for ax in [*loads, top, timeline, figs["speed.png"].axes[0]]}
    assert xlims == {(0.0, 3.6)}  # the last revolution ends 3.6 s after the first starts
    bars = sorted((p.get_x(), p.get_width()) for p in timeline.patches)
    # the stored alert (its cleared state supersedes the open one): raised at 11.8 s, cleared at 13.0 s
    assert np.allclose(bars, [(1.8, 1.2)])


def test_alert_timeline_has_a_legend_for_colours_and_marks(tmp_path):
    from itire.analysis.report import SEVERITY_COLOURS

    timeline = _figures(tmp_path)["alerts.png"].axes[1]
    rows = [t.get_text() for t in timeline.get_yticklabels()]
    assert rows == ["w1 overload", "w1 DAQ events"]
    legend = timeline.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["critical (raised → cleared)", "DAQ gap"]
    (gap,) = [ln for ln in timeline.get_lines() if ln.get_marker() == "|"]
    assert np.allclose(gap.get_xdata(), [2.0]) and np.allclose(gap.get_ydata(), [1])
    colours = {tuple(np.round(p.get_facecolor()[:3], 3)) for p in timeline.patches}
    from matplotlib.colors import to_rgb

    assert colours == {tuple(np.round(to_rgb(SEVERITY_COLOURS["critical"]), 3))}


def test_without_alerts_the_timeline_says_so_and_no_label_is_clipped(tmp_path):
    fig = _figures(tmp_path, alerts=False)["alerts.png"]
    timeline = fig.axes[1]
    assert not timeline.patches and timeline.get_legend() is None
    assert any("no alerts" in t.get_text() for t in timeline.texts)
    renderer = _rendered(fig)
    lo, hi = sorted(timeline.get_ylim())
    assert all(lo < y < hi for y in timeline.get_yticks())
    box = fig.bbox
    for label in timeline.get_yticklabels():
        ext = label.get_window_extent(renderer)
        assert box.x0 <= ext.x0 and ext.x1 <= box.x1 and box.y0 <= ext.y0 and ext.y1 <= box.y1, label


def test_units_one_style_microstrain_and_km_h(tmp_path):
    figs = _figures(tmp_path)
    texts = []
    for fig in figs.values():
        for ax in fig.axes:
            texts += [ax.get_xlabel(), ax.get_ylabel(), ax.get_title()]
    texts = [t for t in texts if t]
    assert not [t for t in texts if re.search(r"\bue\b|\((N|s|km/h|deg|m/s)\)|m/s", t)]
    for fig in figs.values():
        for ax in fig.axes:
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                assert not label or re.search(r"\[[^\]]+\]$", label) or label == "revolution", label
    strain = figs["strain.png"].axes[0]
    assert strain.get_ylabel() == "strain [µε]" and "µε" in strain.get_title()
    meas = _line(strain, "measured")[1]
    assert meas.max() == pytest.approx(2000.0, rel=1e-3)  # the stored raw strain, in µε


def test_report_cli_and_unknown_session(tmp_path, capsys):
    db, sid, _ = _session(tmp_path)
    assert main(["report", "--db", str(db), "--session", str(sid), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "report.html").is_file()
    assert main(["report", "--db", str(db), "--session", "99", "--out", str(tmp_path / "p")]) == 2
    assert "no session 99" in capsys.readouterr().err


def test_the_uncertainty_band_comes_from_the_sd_columns():
    from itire.analysis.report import sd_band

    s = {
        "rev": np.array([0.0, 1.0, 2.0, 3.0]),
        "fz": np.array([500.0, 510.0, np.nan, 505.0]),
        "fz_sd": np.array([5.0, np.nan, 4.0, 2.5]),
    }
    rev, lo, hi = sd_band(s, "fz")
    assert rev.tolist() == [0.0, 3.0]
    assert lo.tolist() == [490.0, 500.0] and hi.tolist() == [510.0, 510.0]


def test_the_loads_figure_draws_the_2_sigma_band_on_the_time_axis():
    from types import SimpleNamespace

    from itire.analysis.report import SessionData, loads_figure

    def row(k, channel, sd):
        t = T0 + 0.3 * k
        return SimpleNamespace(wheel="w1", channel=channel, revolution=k, t_start_s=t, t_end_s=t + 0.3,
                               t_peak_s=t + 0.15, fz_n=500.0 + k, fx_n=20.0, speed_mps=5.0,
                               fz_sd_n=sd, fx_sd_n=None)  # fmt: skip

    revs = [row(k, "fused", 4.0 if k != 2 else None) for k in range(5)]
    d = SessionData(None, revs, [], [], [], ("w1",), {}, T0, 1.5)
    fz_ax, fx_ax = loads_figure(d).axes[:2]
    (band,) = fz_ax.collections
    xy = np.concatenate([p.vertices for p in band.get_paths()])
    # revolution 2 has no sd: the band is drawn at the other revolutions' times only
    times = 0.15 + 0.3 * np.array([0, 1, 3, 4])
    assert set(np.round(xy[:, 0], 9)) == set(np.round(times, 9))
    for t, fz in zip(times, [500.0, 501.0, 503.0, 504.0], strict=True):
        ys = xy[np.isclose(xy[:, 0], t), 1]
        assert ys.min() == pytest.approx(fz - 8.0) and ys.max() == pytest.approx(fz + 8.0)
    assert "fused ± 2σ" in [t.get_text() for t in fz_ax.get_legend().get_texts()]
    assert not fx_ax.collections  # no fx_sd_n: no band
