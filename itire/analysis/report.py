"""A session report: paper-style figures as PNGs and one self-contained HTML page.

:func:`write_report` reads one session from the database (read-only) and writes to ``out``:

* ``loads.png``: Fz and Fx per revolution and wheel: every rosette's estimate (dots), the
  fused value (line) with its 2-sigma band (from the stored ``fz_sd_n``/``fx_sd_n``, when
  the estimator gave them), the causal Kalman-smoothed value, and the applied loads when known
  (a simulator truth table, matched by revolution number);
* ``lateral.png`` (when the session has a lateral estimate): Fy and Mz per revolution and
  wheel as ``loads.png`` draws Fz and Fx (ISO 8855: Fy > 0 to the left, Mz > 0 counter-clockwise
  seen from above), with the 2-sigma band from ``fy_sd_n``/``mz_sd_nm``;
* ``gg.png`` (the same condition): a g-g style diagram per wheel, the fused force vector Fx
  against Fy of every revolution inside the friction circle ``mu Fz`` (``mu`` of the session's
  ``lateral_grip`` rule, Fz the wheel's median and largest fused load), coloured by time;
* ``trend.png``: the mean trend: with applied loads, the mean estimate per applied load level
  against the applied value (the paper's Figs. 14/22) and the error per revolution; without,
  a rolling mean of Fz over ten revolutions;
* ``strain.png``: measured vs regenerated strain of one revolution per wheel, when the raw
  strain was stored (``storage.raw_strain: true``): the FRTM strain regenerated from the
  stored estimate (uniform tangential stress, mean matched, angle from the revolution's
  timing) over the measured one;
* ``speed.png``: peripheral speed per revolution (km/h, no offset notation: a span of at least
  :data:`MIN_SPEED_SPAN_KMH` so that estimator noise is not blown up to fill the plot);
* ``alerts.png``: the fused Fz per wheel above the alert timeline (one bar per wheel and rule
  from raise to clear, coloured by severity) and the DAQ's gap/silence events as marks, on one
  shared time axis, with a legend for the colours and marks;

and ``report.html`` with the images inlined as base64 ``data:`` URIs, a per-wheel table and the
alert list. Files are written atomically (:mod:`itire.fileio`: no half-written report).

Every time axis is seconds since the session's first revolution, the same in all figures, so
loads, speed and alerts line up; units are in square brackets (``Fz [N]``, ``strain [µε]``,
speed in km/h throughout). One function per figure (:func:`loads_figure`, ...) takes the
:class:`SessionData` and returns a :class:`matplotlib.figure.Figure` (no pyplot state);
:func:`build_figures` makes them all, which is what the tests inspect.
"""

from __future__ import annotations

import base64
import html
import io
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from itire.errors import InputError
from itire.fileio import write_atomic

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from itire.records import TruthRevolution

SEVERITY_COLOURS = {"info": "#4c8fd6", "warning": "#e6a23c", "critical": "#d64c4c"}
SENSOR_CHANNELS_EXCLUDED = ("fused", "smoothed")
#: DAQ event kinds drawn on the alert timeline, with their matplotlib marker
EVENT_MARKERS = {"gap": "|", "silent": "v", "resumed": "^", "saturated": "x"}
KMH_PER_MPS = 3.6
#: the speed axis spans at least this much (km/h), centred on the data
MIN_SPEED_SPAN_KMH = 1.0
TIME_LABEL = "time since the first revolution [s]"


def _load(db, session: int) -> dict[str, Any]:
    from sqlalchemy import select

    from itire.storage import models as m
    from itire.storage.db import open_database

    engine = open_database(db, create=False)
    try:
        with engine.connect() as conn:
            srow = conn.execute(select(m.Session.__table__).where(m.Session.id == session)).first()
            if srow is None:
                raise InputError(f"{db}: no session {session}")
            revs = conn.execute(
                select(m.RevolutionRow.__table__)
                .where(m.RevolutionRow.session_id == session)
                .order_by(m.RevolutionRow.wheel, m.RevolutionRow.revolution)
            ).all()
            alerts = conn.execute(
                select(m.AlertRow.__table__)
                .where(m.AlertRow.session_id == session)
                .order_by(m.AlertRow.first_seen_s)
            ).all()
            events = conn.execute(
                select(m.DaqEventRow.__table__)
                .where(m.DaqEventRow.session_id == session)
                .order_by(m.DaqEventRow.time_s)
            ).all()
            wheels = list(conn.execute(select(m.Wheel.name).where(m.Wheel.session_id == session)).scalars())
            raw = conn.execute(
                select(m.RawStrain.__table__)
                .where(m.RawStrain.session_id == session)
                .order_by(m.RawStrain.id)
            ).all()
    finally:
        engine.dispose()
    return {"session": srow, "revs": revs, "alerts": alerts, "events": events, "wheels": wheels, "raw": raw}


@dataclass(frozen=True, slots=True)
class SessionData:
    """One session as the figures draw it: database rows, the applied loads, the time axis.

    ``t0`` is the time zero of every figure (the first revolution's start, on the session's
    time axis, s); ``t_end`` the last instant drawn, seconds after ``t0`` (>= 1 s).
    ``truth`` maps wheel -> revolution -> what the simulator applied.
    """

    session: Any
    revs: Sequence[Any]
    alerts: Sequence[Any]
    events: Sequence[Any]
    raw: Sequence[Any]
    wheels: tuple[str, ...]
    truth: Mapping[str, Mapping[int, TruthRevolution]]
    t0: float
    t_end: float

    @property
    def xlim(self) -> tuple[float, float]:
        return (0.0, self.t_end)


def load_session(
    db: str | Path, session: int, truth: Mapping[str, Sequence[TruthRevolution]] | None = None
) -> SessionData:
    """Read ``session`` (read-only) into a :class:`SessionData`; ``InputError`` if there is none."""
    d = _load(db, session)
    revs, alerts, events = d["revs"], d["alerts"], d["events"]
    wheels = tuple(d["wheels"] or sorted({r.wheel for r in revs}))
    starts = [r.t_start_s for r in revs] or [a.first_seen_s for a in alerts] + [e.time_s for e in events]
    t0 = float(min(starts, default=float(d["session"].started_s)))
    ends = [r.t_end_s for r in revs] + [e.time_s for e in events]
    ends += [t for a in alerts for t in (a.first_seen_s, a.last_seen_s, a.cleared_s) if t is not None]
    t_end = max(1.0, max(ends, default=t0) - t0)
    by_rev = {w: {t.revolution: t for t in ts} for w, ts in (truth or {}).items()}
    return SessionData(d["session"], revs, alerts, events, d["raw"], wheels, by_rev, t0, t_end)


def _series(rows, wheel: str, channel: str) -> dict[str, np.ndarray]:
    sel = [r for r in rows if r.wheel == wheel and r.channel == channel]
    f = lambda v: np.nan if v is None else float(v)  # noqa: E731
    return {
        "rev": np.array([r.revolution for r in sel], float),
        "t": np.array([f(r.t_peak_s) if r.t_peak_s is not None else f(r.t_end_s) for r in sel]),
        "fz": np.array([f(r.fz_n) for r in sel]),
        "fx": np.array([f(r.fx_n) for r in sel]),
        "speed": np.array([f(r.speed_mps) for r in sel]),
        "fz_sd": np.array([f(getattr(r, "fz_sd_n", None)) for r in sel]),
        "fx_sd": np.array([f(getattr(r, "fx_sd_n", None)) for r in sel]),
        "fy": np.array([f(getattr(r, "fy_n", None)) for r in sel]),
        "fy_sd": np.array([f(getattr(r, "fy_sd_n", None)) for r in sel]),
        "mz": np.array([f(getattr(r, "mz_nm", None)) for r in sel]),
        "mz_sd": np.array([f(getattr(r, "mz_sd_nm", None)) for r in sel]),
    }


def sd_band(
    series: dict[str, np.ndarray], key: str, k: float = 2.0, x: str = "rev"
) -> tuple[np.ndarray, ...]:
    """``(x, lo, hi)``: the ``k``-sigma band of ``series[key]`` (``fz``/``fx``/``fy``, N; ``mz``,
    N m) from its ``*_sd`` column, over the revolutions where both are finite (empty without uncertainties);
    ``x`` names the abscissa column (``rev``, or ``t``)."""
    v, sd = series[key], series[f"{key}_sd"]
    ok = np.isfinite(v) & np.isfinite(sd)
    return series[x][ok], v[ok] - k * sd[ok], v[ok] + k * sd[ok]


_TRUTH_FIELDS = {"fz": "fz_n", "fx": "fx_n", "speed": "speed_mps", "fy": "fy_n", "mz": "mz_nm"}


def _applied(d: SessionData, wheel: str, revolutions: np.ndarray, key: str) -> np.ndarray:
    """The applied ``key`` (fz, fx, fy, mz, speed; SI) for each revolution number, NaN where unknown."""
    tr = d.truth.get(wheel, {})
    name = _TRUTH_FIELDS[key]
    return np.array([getattr(tr[int(k)], name) if int(k) in tr else np.nan for k in revolutions], float)


def _broken(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` with a NaN after every step longer than 2.5 median steps, so that a line plot
    does not bridge a silent sensor or a gap in the data."""
    if t.size < 3:
        return t, y
    dt = np.diff(t)
    cut = np.flatnonzero(dt > 2.5 * np.median(dt)) + 1
    return np.insert(t, cut, np.nan), np.insert(y, cut, np.nan)


def _no_data(ax: Axes, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _figure(width: float, height: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _per_revolution_figure(d: SessionData, quantities: Sequence[tuple[str, str, str]], what: str) -> Figure:
    """One row per wheel, one column per ``(key, name, unit)``: every rosette's estimate (dots),
    fused (line) with its 2-sigma band, smoothed, and the applied value when known."""
    nw = max(1, len(d.wheels))
    fig = _figure(13, 3.2 * nw)
    axes = fig.subplots(nw, len(quantities), squeeze=False, sharex=True)
    for i, w in enumerate(d.wheels):
        sensors = sorted(
            {r.channel for r in d.revs if r.wheel == w and r.channel not in SENSOR_CHANNELS_EXCLUDED}
        )
        fu = _series(d.revs, w, "fused")
        sm = _series(d.revs, w, "smoothed")
        for j, (key, name, unit) in enumerate(quantities):
            ax = axes[i][j]
            for ch in sensors:
                s = _series(d.revs, w, ch)
                if np.isfinite(s[key]).any():
                    ax.plot(s["t"] - d.t0, s[key], ".", ms=3, alpha=0.5, label=ch)
            ax.plot(*_broken(fu["t"] - d.t0, fu[key]), "-", lw=1.2, color="k", label="fused")
            t_band, lo, hi = sd_band(fu, key, x="t")
            if t_band.size:
                ax.fill_between(t_band - d.t0, lo, hi, color="k", alpha=0.15, lw=0, label="fused ± 2σ")
            if sm["rev"].size:
                ax.plot(*_broken(sm["t"] - d.t0, sm[key]), "-", lw=1.0, color="tab:orange",
                        label="smoothed (Kalman)")  # fmt: skip
            if w in d.truth:
                ax.step(fu["t"] - d.t0, _applied(d, w, fu["rev"], key), where="mid", color="tab:green",
                        lw=1.0, ls="--", label="applied")  # fmt: skip
            ax.set(title=f"{w}: {name} per revolution", ylabel=f"{name} [{unit}]", xlim=d.xlim)
            if i == nw - 1:
                ax.set_xlabel(TIME_LABEL)
            ax.grid(alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(fontsize=7, ncol=2)
    if not d.wheels:
        for ax in axes[0]:
            ax.set_xlabel(TIME_LABEL)
            _no_data(ax, f"no {what} in this session")
    return fig


def loads_figure(d: SessionData) -> Figure:
    """Fz and Fx against time, one row per wheel: rosettes (dots), fused, smoothed, applied."""
    return _per_revolution_figure(d, (("fz", "Fz", "N"), ("fx", "Fx", "N")), "revolutions")


def has_lateral(d: SessionData) -> bool:
    """True when some revolution of the session has a lateral force estimate."""
    return any(getattr(r, "fy_n", None) is not None and math.isfinite(r.fy_n) for r in d.revs)


def lateral_figure(d: SessionData) -> Figure:
    """Fy (+ left) and Mz (+ counter-clockwise from above) against time, as :func:`loads_figure`."""
    quantities = (("fy", "Fy (+ left)", "N"), ("mz", "Mz (+ ccw from above)", "N m"))
    return _per_revolution_figure(d, quantities, "lateral estimates")


def friction_mu(d: SessionData) -> float:
    """The friction coefficient of the friction circle: the session's ``lateral_grip`` ``mu``."""
    from itire.health import parse_alert_config

    cfg = d.session.config if isinstance(d.session.config, dict) else {}
    try:
        return float(parse_alert_config(cfg.get("alerts") or {}).rules["lateral_grip"].mu)
    except InputError:
        return float(parse_alert_config({}).rules["lateral_grip"].mu)


def gg_figure(d: SessionData) -> Figure:
    """The fused force vector per wheel: Fx against Fy (N) of every revolution, coloured by time,
    inside the friction circles ``mu Fz`` of the wheel's median and largest load."""
    mu = friction_mu(d)
    nw = max(1, len(d.wheels))
    fig = _figure(4.6 * nw + 1.0, 4.6)
    axes = fig.subplots(1, nw, squeeze=False)[0]
    circle = np.linspace(0.0, 2.0 * math.pi, 361)
    for ax, w in zip(axes, d.wheels or ("",), strict=False):
        fu = _series(d.revs, w, "fused")
        ok = np.isfinite(fu["fy"]) & np.isfinite(fu["fx"])
        if not ok.any():
            _no_data(ax, f"{w}: no lateral estimate")
            ax.set_axis_off()
            continue
        sc = ax.scatter(fu["fy"][ok], fu["fx"][ok], c=fu["t"][ok] - d.t0, s=9, cmap="viridis", label="fused")
        fz = fu["fz"][ok & np.isfinite(fu["fz"])]
        for level, style in (
            (np.median(fz) if fz.size else math.nan, "--"),
            (fz.max() if fz.size else math.nan, ":"),
        ):
            if math.isfinite(level) and level > 0:
                r = mu * level
                what = "median" if style == "--" else "largest"
                ax.plot(r * np.cos(circle), r * np.sin(circle), style, color="tab:red", lw=1.0,
                        label=f"μ Fz (μ {mu:g}, {what} Fz {level:.0f} N)")  # fmt: skip
        ax.axhline(0, color="k", lw=0.5)
        ax.axvline(0, color="k", lw=0.5)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set(
            title=f"{w}: force vector per revolution", xlabel="Fy [N] (+ left)", ylabel="Fx [N] (+ traction)"
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        fig.colorbar(sc, ax=ax, label=TIME_LABEL, shrink=0.8)
    return fig


def trend_figure(d: SessionData) -> Figure:
    """Mean estimated vs applied Fz per load level and the error per revolution (with truth);
    else a rolling mean of Fz."""
    fig = _figure(13, 3.8)
    ax, ax2 = fig.subplots(1, 2, squeeze=False)[0]
    for w in d.wheels:
        fu = _series(d.revs, w, "fused")
        if w in d.truth and fu["rev"].size:
            ap = _applied(d, w, fu["rev"], "fz")
            ok = np.isfinite(ap) & np.isfinite(fu["fz"])
            levels = np.unique(ap[ok])
            means = [np.mean(fu["fz"][ok][ap[ok] == lv]) for lv in levels]
            stds = [np.std(fu["fz"][ok][ap[ok] == lv]) for lv in levels]
            ax.errorbar(levels, means, yerr=stds, fmt="o", capsize=3, label=w)
            t = fu["t"] - d.t0
            ax2.plot(t[ok], fu["fz"][ok] - ap[ok], ".-", ms=3, lw=0.6, label=f"{w} Fz")
            apx = _applied(d, w, fu["rev"], "fx")
            okx = np.isfinite(apx) & np.isfinite(fu["fx"])
            ax2.plot(t[okx], fu["fx"][okx] - apx[okx], "x-", ms=3, lw=0.6, label=f"{w} Fx")
        elif fu["rev"].size:
            n = min(10, fu["fz"].size)
            roll = np.convolve(np.nan_to_num(fu["fz"]), np.ones(n) / n, mode="valid")
            ax.plot(fu["t"][n - 1 :] - d.t0, roll, label=f"{w} (rolling mean of {n})")
    if d.truth:
        lo, hi = ax.get_xlim()
        ax.plot([lo, hi], [lo, hi], "k:", lw=0.8, label="estimate = applied")
        ax.set(xlabel="applied Fz [N]", ylabel="mean estimated Fz [N]",
               title="Mean trend: estimated vs applied Fz (mean ± sd per level)")  # fmt: skip
        ax2.set(title="Error per revolution (fused − applied)", xlabel=TIME_LABEL, ylabel="error [N]",
                xlim=d.xlim)  # fmt: skip
        ax2.axhline(0, color="k", lw=0.6)
        if ax2.get_legend_handles_labels()[0]:
            ax2.legend(fontsize=7)
    else:
        ax.set(xlabel=TIME_LABEL, ylabel="Fz [N]", title="Mean trend of Fz", xlim=d.xlim)
        ax2.set_axis_off()
        _no_data(ax2, "applied loads unknown (no truth table)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    else:
        _no_data(ax, "no fused estimates")
    ax2.grid(alpha=0.3)
    return fig


def strain_figure(d: SessionData) -> Figure:
    """Measured vs regenerated strain of one revolution per wheel (needs stored raw strain)."""
    from itire.estimator.frtm_fit import fit_model
    from itire.estimator.regenerate import default_phi_r, regenerate_strain
    from itire.tire import TireParams

    tp = d.session.tire_params or {}
    try:
        tire = TireParams(**tp) if tp else TireParams()
    except (TypeError, ValueError):
        tire = TireParams()
    model = fit_model(tire, "bending", None, 5)
    est = {(r.wheel, r.channel, r.revolution): r for r in d.revs}
    fig = _figure(6.5 * max(1, len(d.wheels)), 3.6)
    axes = fig.subplots(1, max(1, len(d.wheels)), squeeze=False)
    for i, w in enumerate(d.wheels):
        ax = axes[0][i]
        mine = [r for r in d.raw if r.wheel == w and (w, r.channel, r.revolution) in est]
        if not mine:
            ax.set_axis_off()
            _no_data(ax, f"{w}: no raw strain stored")
            continue
        r = mine[len(mine) // 2]  # a revolution from the middle of the run
        e = est[(w, r.channel, r.revolution)]
        if e.fz_n is None:
            ax.set_axis_off()
            _no_data(ax, f"{w} {r.channel} revolution {r.revolution}: no estimate")
            continue
        meas = np.frombuffer(r.strain_f32, dtype="<f4").astype(float)
        theta = np.linspace(-math.pi, math.pi, meas.size, endpoint=False)
        phi_r = e.patch_half_angle_rad if e.patch_half_angle_rad is not None else default_phi_r(e.fz_n)
        reg = regenerate_strain(model, theta, e.fz_n, e.fx_n or 0.0, phi_r)
        reg = reg + (meas.mean() - reg.mean())
        rms = float(np.sqrt(np.mean((meas - reg) ** 2)))
        ax.plot(np.degrees(theta), meas, lw=1.0, label="measured")
        ax.plot(
            np.degrees(theta), reg, "--", lw=1.0, label=f"regenerated (Fz {e.fz_n:.0f} N, Fx {e.fx_n:.0f} N)"
        )
        ax.set(
            title=f"{w} {r.channel} revolution {r.revolution}: rms difference {rms:.1f} µε",
            xlabel="angle from the patch centre, from timing [°]", ylabel="strain [µε]",
        )  # fmt: skip
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def readable_speed_axis(ax: Axes, min_span: float = MIN_SPEED_SPAN_KMH) -> None:
    """Plain tick labels (no ``1e-9+1e1`` offset) and a y span of at least ``min_span``."""
    ax.ticklabel_format(axis="y", style="plain", useOffset=False)
    lo, hi = ax.get_ylim()
    if hi - lo < min_span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * min_span, mid + 0.5 * min_span)


def speed_figure(d: SessionData) -> Figure:
    """Peripheral speed per revolution (km/h) and the applied speed when known."""
    fig = _figure(13, 3.2)
    ax = fig.subplots()
    for w in d.wheels:
        fu = _series(d.revs, w, "fused")
        t = fu["t"] - d.t0
        ax.plot(*_broken(t, fu["speed"] * KMH_PER_MPS), ".-", ms=3, lw=0.8, label=w)
        if w in d.truth:
            ax.plot(t, _applied(d, w, fu["rev"], "speed") * KMH_PER_MPS, ":", lw=1.0, label=f"{w} applied")
    ax.set(xlabel=TIME_LABEL, ylabel="speed [km/h]", title="Peripheral speed per revolution", xlim=d.xlim)
    readable_speed_axis(ax)
    ax.grid(alpha=0.3)
    if d.wheels:
        ax.legend(fontsize=7)
    else:
        _no_data(ax, "no revolutions in this session")
    return fig


def alerts_figure(d: SessionData) -> Figure:
    """Fused Fz per wheel (top) over the alert timeline and DAQ events (bottom), one time axis."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch
    from matplotlib.transforms import blended_transform_factory

    keys = sorted({(a.wheel, a.rule) for a in d.alerts})
    rows = [f"{w} {r}" for w, r in keys] or ["alerts"]
    rows += [f"{w} DAQ events" for w in d.wheels]
    fig = _figure(13, 2.8 + 0.35 * len(rows))
    top, ax = fig.subplots(2, 1, sharex=True, height_ratios=[2.4, max(1.0, 0.35 * len(rows))])
    for w in d.wheels:
        fu = _series(d.revs, w, "fused")
        top.plot(*_broken(fu["t"] - d.t0, fu["fz"]), "-", lw=1.0, label=w)
    top.set(ylabel="Fz (fused) [N]", title="Loads and alerts on one time axis")
    top.grid(alpha=0.3)
    if d.wheels:
        top.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), title="wheel", title_fontsize=7)
    else:
        _no_data(top, "no revolutions in this session")

    for y, key in enumerate(keys):
        for a in d.alerts:
            if (a.wheel, a.rule) != key:
                continue
            start = a.first_seen_s - d.t0
            end = (a.cleared_s - d.t0) if a.cleared_s is not None else d.t_end
            ax.barh(y, max(end - start, d.t_end * 0.004), left=start, height=0.6,
                    color=SEVERITY_COLOURS.get(a.severity, "grey"))  # fmt: skip
    if not keys:
        ax.text(0.5, 0, "no alerts raised in this session", ha="center", va="center", color="0.4",
                transform=blended_transform_factory(ax.transAxes, ax.transData))  # fmt: skip
    base = max(1, len(keys))
    kinds_seen: set[str] = set()
    for y, w in enumerate(d.wheels):
        for kind, mk in EVENT_MARKERS.items():
            xs = [e.time_s - d.t0 for e in d.events if e.wheel == w and e.kind == kind]
            if xs:
                kinds_seen.add(kind)
                ax.plot(xs, [base + y] * len(xs), mk, color="k", ms=7, ls="none")
    ax.set_yticks(range(len(rows)), rows)
    ax.set_ylim(len(rows) - 0.5, -0.5)  # first row on top, every row inside the axes
    ax.set(xlim=d.xlim, xlabel=TIME_LABEL)
    ax.grid(alpha=0.3, axis="x")
    severities = [s for s in SEVERITY_COLOURS if any(a.severity == s for a in d.alerts)]
    severities += sorted({a.severity for a in d.alerts} - set(SEVERITY_COLOURS))
    handles = [
        Patch(color=SEVERITY_COLOURS.get(s, "grey"), label=f"{s} (raised → cleared)") for s in severities
    ]
    handles += [Line2D([], [], marker=EVENT_MARKERS[k], color="k", ls="none", ms=7, label=f"DAQ {k}")
                for k in EVENT_MARKERS if k in kinds_seen]  # fmt: skip
    if handles:
        ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0))
    return fig


#: the report's figures in page order: file name, title, builder, and whether it applies
FIGURES: tuple[tuple[str, str, Callable[[SessionData], Figure], Callable[[SessionData], bool]], ...] = (
    ("loads.png", "Loads per revolution", loads_figure, lambda d: True),
    ("lateral.png", "Lateral force and aligning moment per revolution", lateral_figure, has_lateral),
    ("gg.png", "Force vector and friction circle (g-g)", gg_figure, has_lateral),
    ("trend.png", "Mean trend and error", trend_figure, lambda d: True),
    ("strain.png", "Measured vs regenerated strain", strain_figure, lambda d: bool(d.raw)),
    ("speed.png", "Speed", speed_figure, lambda d: True),
    ("alerts.png", "Loads and alerts", alerts_figure, lambda d: True),
)


def build_figures(d: SessionData) -> dict[str, Figure]:
    """Every figure of the report that applies to ``d``, by file name, in page order."""
    return {name: build(d) for name, _title, build, applies in FIGURES if applies(d)}


def _png(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


def write_report(
    db: str | Path,
    session: int,
    out: str | Path,
    truth: Mapping[str, Sequence[Any]] | None = None,
    progress: Callable[[Iterable[Any]], Iterable[Any]] | None = None,
) -> Path:
    """Write the report of ``session`` into folder ``out``; returns the HTML page's path.

    Parameters
    ----------
    db : SQLite path or SQLAlchemy URL.
    truth : applied loads per wheel (:class:`~itire.records.TruthRevolution` sequences, indexed by
        revolution), e.g. from a simulator truth CSV; None when unknown.
    progress : wraps the iteration over the figures (e.g. a tqdm bar); None for none.
    """
    from itire.errors import require

    require("matplotlib", "report", "the report's figures")
    d = load_session(db, session, truth)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [f for f in FIGURES if f[3](d)]
    images: list[tuple[str, str, bytes]] = []
    for name, title, build, _applies in progress(todo) if progress else todo:
        png = _png(build(d))
        write_atomic(out / name, png)
        images.append((name, title, png))
    path = out / "report.html"
    write_atomic(path, _html(d, images))
    return path


def _b64(png: bytes) -> str:
    return base64.b64encode(png).decode("ascii")


def _html(d: SessionData, images: Sequence[tuple[str, str, bytes]]) -> str:
    s, truth, t0 = d.session, d.truth, d.t0
    esc = html.escape
    rows = []
    for w in d.wheels:
        fu = _series(d.revs, w, "fused")
        fz, fx = fu["fz"][np.isfinite(fu["fz"])], fu["fx"][np.isfinite(fu["fx"])]
        fy = fu["fy"][np.isfinite(fu["fy"])]
        err = ""
        if w in truth and fu["rev"].size:
            dev = [abs(z - truth[w][int(k)].fz_n) for k, z in zip(fu["rev"], fu["fz"], strict=True)
                 if int(k) in truth[w] and math.isfinite(z)]  # fmt: skip
            err = f"{np.mean(dev):.1f}" if dev else ""
        rows.append(
            f"<tr><td>{esc(w)}</td><td>{fu['rev'].size}</td>"
            + "".join(
                f"<td>{v:.0f}</td>" if fz.size else "<td></td>"
                for v in ((fz.mean(), fz.max(), fx.min(), fx.max()) if fz.size else (0, 0, 0, 0))
            )
            + "".join(
                f"<td>{v:.0f}</td>" if fy.size else "<td></td>"
                for v in ((fy.min(), fy.max()) if fy.size else (0, 0))
            )  # fmt: skip
            + f"<td>{err}</td></tr>"
        )
    al = []
    for a in d.alerts:
        cleared = f"+{a.cleared_s - t0:.1f} s" if a.cleared_s is not None else "open"
        al.append(
            f"<tr class='{esc(a.severity)}'><td>{esc(a.severity)}</td><td>{esc(a.rule)}</td>"
            f"<td>{esc(a.wheel)}</td><td>+{a.first_seen_s - t0:.1f} s</td><td>{cleared}</td>"
            f"<td>{a.count}</td><td>{esc(a.message)}</td></tr>"
        )
    imgs = "\n".join(
        f"<h2>{esc(title)}</h2><img alt='{esc(title)}' src='data:image/png;base64,{_b64(png)}'>"
        for _name, title, png in images
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>itire session {s.id}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; color: #222; }}
table {{ border-collapse: collapse; margin: 1em 0; }}
td, th {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }}
td:nth-child(-n+3) {{ text-align: left; }}
tr.critical td {{ background: #fbe3e3; }} tr.warning td {{ background: #fdf1dc; }}
img {{ max-width: 100%; }}
</style></head><body>
<h1>itire session {s.id}</h1>
<p>source <code>{esc(str(s.source))}</code> ({esc(str(s.source_kind))}), status <b>{esc(str(s.status))}</b>,
software {esc(str(s.software_version))}; {len(d.revs)} revolution rows,
{len(d.events)} DAQ events, {len(d.alerts)} alerts.</p>
<table><tr><th>wheel</th><th>revolutions</th><th>Fz mean [N]</th><th>Fz max [N]</th><th>Fx min [N]</th>
<th>Fx max [N]</th><th>Fy min [N]</th><th>Fy max [N]</th><th>mean |Fz − applied| [N]</th></tr>
{"".join(rows)}</table>
<h2>Alerts</h2>
<table><tr><th>severity</th><th>rule</th><th>wheel</th><th>raised</th><th>cleared</th><th>count</th><th>message</th></tr>
{"".join(al) or "<tr><td colspan=7>none</td></tr>"}</table>
{imgs}
</body></html>
"""
