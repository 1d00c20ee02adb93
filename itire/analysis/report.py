"""A session report: paper-style figures as PNGs and one self-contained HTML page.

:func:`write_report` reads one session from the database (read-only) and writes to ``out``:

* ``loads.png``: Fz and Fx per revolution and wheel: every rosette's estimate (dots), the
  fused value (line), the causal Kalman-smoothed value, and the applied loads when known
  (a simulator truth table);
* ``trend.png``: the mean trend: with applied loads, the mean estimate per applied load level
  against the applied value (the paper's Figs. 14/22) and the error per revolution; without,
  a rolling mean of Fz over ten revolutions;
* ``strain.png``: measured vs regenerated strain of one revolution per wheel, when the raw
  strain was stored (``storage.raw_strain: true``): the FRTM strain regenerated from the
  stored estimate (uniform tangential stress, mean matched, angle from the revolution's
  timing) over the measured one;
* ``speed.png``: peripheral speed per revolution;
* ``alerts.png``: the alert timeline (one bar per wheel and rule from raise to clear,
  coloured by severity) with the DAQ's gap/silence events as marks;

and ``report.html`` with the images inlined as base64 ``data:`` URIs, a per-wheel table and the
alert list. Files are written to temporary names and renamed (no half-written report).
Times on the x axes are seconds since the session's first revolution.
"""

from __future__ import annotations

import base64
import html
import io
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from itire.errors import InputError

SEVERITY_COLOURS = {"info": "#4c8fd6", "warning": "#e6a23c", "critical": "#d64c4c"}
SENSOR_CHANNELS_EXCLUDED = ("fused", "smoothed")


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


def _series(rows, wheel: str, channel: str) -> dict[str, np.ndarray]:
    sel = [r for r in rows if r.wheel == wheel and r.channel == channel]
    f = lambda v: np.nan if v is None else float(v)  # noqa: E731
    return {
        "rev": np.array([r.revolution for r in sel], float),
        "t": np.array([f(r.t_peak_s) if r.t_peak_s is not None else f(r.t_end_s) for r in sel]),
        "fz": np.array([f(r.fz_n) for r in sel]),
        "fx": np.array([f(r.fx_n) for r in sel]),
        "speed": np.array([f(r.speed_mps) for r in sel]),
    }


def _png(fig, path: Path) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    data = buf.getvalue()
    _atomic_write(path, data)
    return data


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_report(
    db: str | Path,
    session: int,
    out: str | Path,
    truth: Mapping[str, Sequence[Any]] | None = None,
) -> Path:
    """Write the report of ``session`` into folder ``out``; returns the HTML page's path.

    Parameters
    ----------
    db : SQLite path or SQLAlchemy URL.
    truth : applied loads per wheel (:class:`~itire.records.TruthRevolution` sequences, indexed by
        revolution), e.g. from a simulator truth CSV; None when unknown.
    """
    from itire.errors import require

    require("matplotlib", "report", "the report's figures").use("Agg")
    import matplotlib.pyplot as plt

    data = _load(db, session)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    revs = data["revs"]
    wheels = data["wheels"] or sorted({r.wheel for r in revs})
    t0 = min((r.t_start_s for r in revs), default=float(data["session"].started_s))
    truth = {w: {t.revolution: t for t in ts} for w, ts in (truth or {}).items()}
    images: list[tuple[str, str, bytes]] = []
    nw = max(1, len(wheels))

    # ---- loads per revolution
    fig, axes = plt.subplots(nw, 2, figsize=(13, 3.2 * nw), squeeze=False)
    for i, w in enumerate(wheels):
        for j, (key, label) in enumerate((("fz", "Fz (N)"), ("fx", "Fx (N)"))):
            ax = axes[i][j]
            sensors = sorted(
                {r.channel for r in revs if r.wheel == w and r.channel not in SENSOR_CHANNELS_EXCLUDED}
            )
            for ch in sensors:
                s = _series(revs, w, ch)
                ax.plot(s["rev"], s[key], ".", ms=3, alpha=0.5, label=ch)
            fu = _series(revs, w, "fused")
            ax.plot(fu["rev"], fu[key], "-", lw=1.2, color="k", label="fused")
            sm = _series(revs, w, "smoothed")
            if sm["rev"].size:
                ax.plot(sm["rev"], sm[key], "-", lw=1.0, color="tab:orange", label="smoothed (Kalman)")
            if w in truth:
                k = sorted(truth[w])
                ax.step(k, [getattr(truth[w][x], f"{key}_n") for x in k], where="mid", color="tab:green",
                        lw=1.0, ls="--", label="applied")  # fmt: skip
            ax.set_title(f"{w}: {label} per revolution")
            ax.set_xlabel("revolution")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    images.append(("loads.png", "Loads per revolution", _png(fig, out / "loads.png")))
    plt.close(fig)

    # ---- mean trend / error
    fig, axes = plt.subplots(1, 2, figsize=(13, 3.8), squeeze=False)
    ax, ax2 = axes[0]
    for w in wheels:
        fu = _series(revs, w, "fused")
        if w in truth and fu["rev"].size:
            ap = np.array([truth[w][int(k)].fz_n if int(k) in truth[w] else np.nan for k in fu["rev"]])
            ok = np.isfinite(ap) & np.isfinite(fu["fz"])
            levels = np.unique(ap[ok])
            means = [np.mean(fu["fz"][ok][ap[ok] == lv]) for lv in levels]
            stds = [np.std(fu["fz"][ok][ap[ok] == lv]) for lv in levels]
            ax.errorbar(levels, means, yerr=stds, fmt="o", capsize=3, label=w)
            ax2.plot(fu["rev"][ok], fu["fz"][ok] - ap[ok], ".-", ms=3, lw=0.6, label=f"{w} Fz")
            apx = np.array([truth[w][int(k)].fx_n if int(k) in truth[w] else np.nan for k in fu["rev"]])
            okx = np.isfinite(apx) & np.isfinite(fu["fx"])
            ax2.plot(fu["rev"][okx], fu["fx"][okx] - apx[okx], "x-", ms=3, lw=0.6, label=f"{w} Fx")
        elif fu["rev"].size:
            n = min(10, fu["fz"].size)
            roll = np.convolve(np.nan_to_num(fu["fz"]), np.ones(n) / n, mode="valid")
            ax.plot(fu["rev"][n - 1 :], roll, label=f"{w} (rolling mean of {n})")
    if truth:
        lo, hi = ax.get_xlim()
        ax.plot([lo, hi], [lo, hi], "k:", lw=0.8, label="estimate = applied")
        ax.set_xlabel("applied Fz (N)")
        ax.set_ylabel("mean estimated Fz (N)")
        ax.set_title("Mean trend: estimated vs applied Fz (mean +- sd per level)")
        ax2.set_title("Error per revolution (fused - applied)")
        ax2.set_xlabel("revolution")
        ax2.set_ylabel("error (N)")
        ax2.axhline(0, color="k", lw=0.6)
        ax2.legend(fontsize=7)
    else:
        ax.set_xlabel("revolution")
        ax.set_ylabel("Fz (N)")
        ax.set_title("Mean trend of Fz")
        ax2.set_axis_off()
        ax2.text(0.5, 0.5, "applied loads unknown (no truth table)", ha="center", va="center")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    images.append(("trend.png", "Mean trend and error", _png(fig, out / "trend.png")))
    plt.close(fig)

    # ---- regenerated vs measured strain
    raw = data["raw"]
    if raw:
        fig = _strain_figure(plt, data, wheels)
        images.append(("strain.png", "Measured vs regenerated strain", _png(fig, out / "strain.png")))
        plt.close(fig)

    # ---- speed
    fig, ax = plt.subplots(figsize=(13, 3.2))
    for w in wheels:
        fu = _series(revs, w, "fused")
        ax.plot(fu["t"] - t0, fu["speed"] * 3.6, ".-", ms=3, lw=0.8, label=w)
        if w in truth and truth[w]:
            tt = sorted(truth[w].values(), key=lambda x: x.revolution)
            ax.plot([(x.t_start_s + x.t_end_s) / 2 for x in tt], [x.speed_mps * 3.6 for x in tt], ":",
                    lw=0.8, label=f"{w} applied (drive time)")  # fmt: skip
    ax.set_xlabel("time (s)")
    ax.set_ylabel("speed (km/h)")
    ax.set_title("Peripheral speed per revolution")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    images.append(("speed.png", "Speed", _png(fig, out / "speed.png")))
    plt.close(fig)

    # ---- alert timeline
    alerts = data["alerts"]
    keys = sorted({(a.wheel, a.rule) for a in alerts})
    t_end = max([r.t_end_s for r in revs] + [t0]) - t0
    fig, ax = plt.subplots(figsize=(13, 1.2 + 0.45 * max(1, len(keys) + len(wheels))))
    labels = [f"{w} {r}" for w, r in keys]
    for y, key in enumerate(keys):
        for a in alerts:
            if (a.wheel, a.rule) != key:
                continue
            end = (a.cleared_s if a.cleared_s is not None else t0 + t_end) - t0
            start = a.first_seen_s - t0
            ax.barh(y, max(end - start, t_end * 0.004), left=start, height=0.6,
                    color=SEVERITY_COLOURS.get(a.severity, "grey"))  # fmt: skip
    base = len(keys)
    for y, w in enumerate(wheels):
        ev = [
            e for e in data["events"] if e.wheel == w and e.kind in ("gap", "silent", "resumed", "saturated")
        ]
        labels.append(f"{w} DAQ events")
        for kind, mk in (("gap", "|"), ("silent", "v"), ("resumed", "^"), ("saturated", "x")):
            xs = [e.time_s - t0 for e in ev if e.kind == kind]
            if xs:
                ax.plot(xs, [base + y] * len(xs), mk, color="k", ms=7, label=kind if y == 0 else None)
    ax.set_yticks(range(len(labels)), labels)
    ax.set_xlim(0, max(t_end, 1.0))
    ax.set_xlabel("time (s)")
    ax.set_title("Alert timeline (bar: raised -> cleared; colour: severity) and DAQ events")
    ax.grid(alpha=0.3, axis="x")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    images.append(("alerts.png", "Alerts", _png(fig, out / "alerts.png")))
    plt.close(fig)

    page = _html(data, wheels, images, truth, t0)
    path = out / "report.html"
    _atomic_write(path, page.encode("utf-8"))
    return path


def _strain_figure(plt, data, wheels):
    from itire.estimator.frtm_fit import fit_model
    from itire.estimator.regenerate import default_phi_r, regenerate_strain
    from itire.tire import TireParams

    tp = data["session"].tire_params or {}
    try:
        tire = TireParams(**tp) if tp else TireParams()
    except (TypeError, ValueError):
        tire = TireParams()
    model = fit_model(tire, "bending", None, 5)
    est = {(r.wheel, r.channel, r.revolution): r for r in data["revs"]}
    fig, axes = plt.subplots(1, len(wheels), figsize=(6.5 * len(wheels), 3.6), squeeze=False)
    for i, w in enumerate(wheels):
        ax = axes[0][i]
        mine = [r for r in data["raw"] if r.wheel == w and (w, r.channel, r.revolution) in est]
        if not mine:
            ax.set_axis_off()
            continue
        r = mine[len(mine) // 2]  # a revolution from the middle of the run
        e = est[(w, r.channel, r.revolution)]
        meas = np.frombuffer(r.strain_f32, dtype="<f4").astype(float)
        theta = np.linspace(-math.pi, math.pi, meas.size, endpoint=False)
        if e.fz_n is None:
            continue
        phi_r = e.patch_half_angle_rad if e.patch_half_angle_rad is not None else default_phi_r(e.fz_n)
        reg = regenerate_strain(model, theta, e.fz_n, e.fx_n or 0.0, phi_r)
        reg = reg + (meas.mean() - reg.mean())
        rms = float(np.sqrt(np.mean((meas - reg) ** 2)))
        ax.plot(np.degrees(theta), meas, lw=1.0, label="measured")
        ax.plot(
            np.degrees(theta), reg, "--", lw=1.0, label=f"regenerated (Fz {e.fz_n:.0f} N, Fx {e.fx_n:.0f} N)"
        )
        ax.set_title(f"{w} {r.channel} revolution {r.revolution}: rms difference {rms:.1f} ue")
        ax.set_xlabel("angle from the patch centre (deg, from timing)")
        ax.set_ylabel("strain (ue)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _b64(png: bytes) -> str:
    return base64.b64encode(png).decode("ascii")


def _html(data, wheels, images, truth, t0) -> str:
    s = data["session"]
    esc = html.escape
    rows = []
    for w in wheels:
        fu = _series(data["revs"], w, "fused")
        fz, fx = fu["fz"][np.isfinite(fu["fz"])], fu["fx"][np.isfinite(fu["fx"])]
        err = ""
        if w in truth and fu["rev"].size:
            d = [abs(z - truth[w][int(k)].fz_n) for k, z in zip(fu["rev"], fu["fz"], strict=True)
                 if int(k) in truth[w] and math.isfinite(z)]  # fmt: skip
            err = f"{np.mean(d):.1f}" if d else ""
        rows.append(
            f"<tr><td>{esc(w)}</td><td>{fu['rev'].size}</td>"
            + "".join(
                f"<td>{v:.0f}</td>" if fz.size else "<td></td>"
                for v in ((fz.mean(), fz.max(), fx.min(), fx.max()) if fz.size else (0, 0, 0, 0))
            )
            + f"<td>{err}</td></tr>"
        )
    al = []
    for a in data["alerts"]:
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
software {esc(str(s.software_version))}; {len(data["revs"])} revolution rows,
{len(data["events"])} DAQ events, {len(data["alerts"])} alerts.</p>
<table><tr><th>wheel</th><th>revolutions</th><th>Fz mean (N)</th><th>Fz max (N)</th><th>Fx min (N)</th>
<th>Fx max (N)</th><th>mean |Fz - applied| (N)</th></tr>
{"".join(rows)}</table>
<h2>Alerts</h2>
<table><tr><th>severity</th><th>rule</th><th>wheel</th><th>raised</th><th>cleared</th><th>count</th><th>message</th></tr>
{"".join(al) or "<tr><td colspan=7>none</td></tr>"}</table>
{imgs}
</body></html>
"""
