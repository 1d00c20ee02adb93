"""Per-wheel session figures and the cross-session compare, computed from fetched rows.

Storage fetches (:func:`itire.storage.query.fetch_summary`, :func:`~itire.storage.query.fetch_compare`:
SQL aggregates and the wheel's columns as numpy arrays); this module analyses them (numpy) with
the tire-health thresholds of the session's configuration (:mod:`itire.health`). :func:`summary`
and :func:`compare` join the two for ``itire query summary|compare``.

Units: forces N (``Fz > 0`` load, ``Fx > 0`` traction, ``Fy > 0`` to the left, ISO 8855), speed
m/s, times s on the session's axis, distance m, residual microstrain, friction utilisation
``sqrt(Fx**2 + Fy**2) / Fz`` dimensionless (``|Fx| / Fz`` for a revolution without Fy).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import Engine

from itire.errors import InputError
from itire.health import AlertConfig, friction_utilisation, parse_alert_config
from itire.storage.query import (
    SUMMARY_COLUMNS,
    SessionInfo,
    TimeBound,
    WheelRows,
    fetch_compare,
    fetch_summary,
    iso,
)

PERCENTILES = (1, 5, 25, 50, 75, 95, 99)
FRICTION_BIN = 0.05
TREND_BUCKETS = 10
DEFAULT_LOAD_BINS = 20

COMPARE_FIELDS = (
    "session",
    "started",
    "wheel",
    "tire_id",
    "channel",
    "revolutions",
    "duration_s",
    "distance_m",
    "fz_mean_n",
    "fz_p95_n",
    "fz_max_n",
    "fx_p5_n",
    "fx_p95_n",
    "fy_p5_n",
    "fy_p95_n",
    "friction_p95",
    "residual_ue_mean",
    "contact_length_m_mean",
    "contact_coef",
    "alerts",
)


def alert_config(config: Any) -> AlertConfig:
    """The alert thresholds of a stored configuration snapshot (defaults if absent or invalid)."""
    raw = config.get("alerts") if isinstance(config, dict) else None
    try:
        return parse_alert_config(raw or {})
    except InputError:
        return AlertConfig()


def revolution_dt(t_start: np.ndarray, t_end: np.ndarray) -> np.ndarray:
    """Time each revolution stands for, s: until the next revolution starts, at most its own window.

    Revolution windows are centred on the patch passage and may overlap, so their lengths
    would count time twice; across a gap (missing revolutions) only the window is counted.
    ``t_start`` must be sorted.
    """
    win = t_end - t_start
    dt = win.copy()
    if t_start.size > 1:
        dt[:-1] = np.minimum(np.diff(t_start), win[:-1])
    return dt


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {f"p{p}": None for p in PERCENTILES}
    return {f"p{p}": float(v) for p, v in zip(PERCENTILES, np.percentile(x, PERCENTILES), strict=True)}


def _distance_2pir(tire_params: Any, revolutions: int) -> float | None:
    """Revolutions x 2 pi R with the ring radius R of the session's tire (None if unknown)."""
    r = tire_params.get("R") if isinstance(tire_params, dict) else None
    if not isinstance(r, int | float) or not r > 0:
        return None
    return 2.0 * math.pi * float(r) * revolutions


def _spectrum(
    x: np.ndarray, dt: np.ndarray, lo: float, hi: float, bins: int, key: str
) -> list[dict[str, Any]]:
    fin = np.isfinite(x)
    if not fin.any():
        return []
    nbins, span = (bins, (lo, hi)) if hi > lo else (1, (lo, lo + 1.0))
    counts, edges = np.histogram(x[fin], bins=nbins, range=span)
    times, _ = np.histogram(x[fin], bins=edges, weights=dt[fin])
    return [
        {f"{key}_lo_n": float(edges[i]), f"{key}_hi_n": float(edges[i + 1]), "revolutions": int(counts[i]),
         "time_s": float(times[i])}
        for i in range(nbins)
    ]  # fmt: skip


def load_spectrum(fz: np.ndarray, dt: np.ndarray, lo: float, hi: float, bins: int) -> list[dict[str, Any]]:
    """Histogram of Fz over ``[lo, hi]`` (N): revolutions and time (s, weights ``dt``) per bin."""
    return _spectrum(fz, dt, lo, hi, bins, "fz")


def lateral_spectrum(fy: np.ndarray, dt: np.ndarray, lo: float, hi: float, bins: int) -> list[dict[str, Any]]:
    """Histogram of Fy over ``[lo, hi]`` (N, > 0 to the left): revolutions and time (s) per bin.

    Revolutions without a lateral estimate (NaN) are left out; ``[]`` when none has one.
    """
    return _spectrum(fy, dt, lo, hi, bins, "fy")


def friction_histogram(mu: np.ndarray) -> list[dict[str, Any]]:
    """Non-empty bins of ``FRICTION_BIN`` width of the friction utilisation (finite, >= 0)."""
    if mu.size == 0:
        return []
    edges = FRICTION_BIN * np.arange(int(mu.max() / FRICTION_BIN) + 2)
    counts, _ = np.histogram(mu, bins=edges)
    return [
        {"mu_lo": float(edges[i]), "mu_hi": float(edges[i + 1]), "revolutions": int(c)}
        for i, c in enumerate(counts)
        if c
    ]


def wheel_summary(
    rows: WheelRows, session: SessionInfo, *, load_bins: int = DEFAULT_LOAD_BINS, config: AlertConfig
) -> dict[str, Any]:
    """The figures of one wheel (see :func:`summary`)."""
    base: dict[str, Any] = {"wheel": rows.wheel, "channel": rows.channel, "revolutions": 0}
    base["tire_id"] = rows.tire_id
    agg = rows.aggregates
    n = int(agg.get("n") or 0)
    base["revolutions"] = n
    if rows.channel is None or n == 0:
        return base
    t0, t1 = float(agg["t0"]), float(agg["t1"])
    ts, te, fz, fx, speed, resid, length, fy = (rows.column(c) for c in SUMMARY_COLUMNS)
    dt = revolution_dt(ts, te)
    base.update(
        duration_s=t1 - t0,
        t_start_s=t0,
        t_end_s=t1,
        distance_m=float(np.nansum(speed * dt)),
        time_covered_s=float(dt.sum()),
        distance_2pir_m=_distance_2pir(session.tire_params, n),
        speed_mps={"mean": agg["speed_mean"], "max": agg["speed_max"]},
        flagged_revolutions=int(agg.get("flagged") or 0),
        residual_ue_mean=agg["residual_mean"],
        contact_length_m_mean=agg["contact_length_mean"],
    )
    ok = (fz > 0) & (length > 0)
    base["contact_coef"] = float(np.mean(length[ok] / np.sqrt(fz[ok]))) if ok.any() else None
    base["fz_n"] = {"min": agg["fz_min"], "mean": agg["fz_mean"], "max": agg["fz_max"], **_stats(fz)}
    base["fx_n"] = {"min": agg["fx_min"], "mean": agg["fx_mean"], "max": agg["fx_max"], **_stats(fx)}
    base["fy_n"] = {"revolutions": int(agg.get("fy_n") or 0), "min": agg.get("fy_min"),
                    "mean": agg.get("fy_mean"), "max": agg.get("fy_max"), **_stats(fy)}  # fmt: skip
    # time above each alert threshold (NaN compares False: not counted)
    th = {name: spec for name, spec in config.rules.items() if spec.enabled}
    valid_mu = (fz > 0) & np.isfinite(fx)
    has_fy = np.isfinite(fy)
    mu_x = np.full(n, np.nan)
    mu_x[valid_mu] = np.abs(fx[valid_mu]) / fz[valid_mu]
    # the road-plane force where the revolution has Fy, the longitudinal share where it has not
    mu = np.where(has_fy, friction_utilisation(fx, fy, fz), mu_x)
    with np.errstate(invalid="ignore"):
        masks = {
            "overload": fz > th["overload"].raise_at if "overload" in th else None,
            "lift": fz < th["lift"].raise_at if "lift" in th else None,
            "friction": mu_x > th["friction"].raise_at if "friction" in th else None,
            "misfit": resid > th["misfit"].raise_at if "misfit" in th else None,
        }
        if "lateral_grip" in th:
            masks["lateral_grip"] = has_fy & (mu / th["lateral_grip"].mu > th["lateral_grip"].raise_at)
    base["time_above_s"] = {
        k: {"threshold": th[k].raise_at, "direction": th[k].direction, "time_s": float(dt[mask].sum())}
        for k, mask in masks.items()
        if mask is not None
    }
    base["load_spectrum"] = load_spectrum(fz, dt, float(agg["fz_min"] or 0.0), float(agg["fz_max"] or 0.0),
                                          load_bins)  # fmt: skip
    base["lateral_spectrum"] = lateral_spectrum(fy, dt, float(agg.get("fy_min") or 0.0),
                                                float(agg.get("fy_max") or 0.0), load_bins)  # fmt: skip
    mus = mu[valid_mu & np.isfinite(mu)]
    base["friction_utilisation"] = {
        "with_fy": int((valid_mu & has_fy & np.isfinite(mu)).sum()),  # revolutions counted with Fy
        "mean": float(mus.mean()) if mus.size else None,
        **_stats(mus),
        "max": float(mus.max()) if mus.size else None,
        "histogram": friction_histogram(mus),
    }
    # misfit trend: mean residual per time bucket
    span = (t1 - t0) / TREND_BUCKETS if t1 > t0 else 1.0
    kb = np.minimum(((ts - t0) / span).astype(int), TREND_BUCKETS - 1)
    trend = []
    for i in range(TREND_BUCKETS):
        sel = kb == i
        if not sel.any():
            continue
        r = resid[sel]
        r = r[np.isfinite(r)]
        trend.append(
            {
                "t_s": t0 + (i + 0.5) * span,
                "residual_ue_mean": float(r.mean()) if r.size else None,
                "revolutions": int(sel.sum()),
            }
        )
    base["misfit_trend"] = trend
    base["alerts"] = dict(rows.alerts)
    return base


def summary(
    engine: Engine,
    session: int,
    *,
    wheel: str | None = None,
    channel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
    load_bins: int = DEFAULT_LOAD_BINS,
    config: AlertConfig | None = None,
) -> dict[str, Any]:
    """Figures of one session, per wheel: ``{"session": ..., "wheels": [per-wheel dict, ...]}``.

    Per wheel (on the ``fused`` channel when the wheel has one, else its first channel, or
    ``channel``): revolutions, duration_s, distance_m (integral of speed over the revolutions:
    each counts until the next one starts, at most its own window) and
    distance_2pir_m (revolutions x 2 pi R when the session has tire parameters), Fz, Fx
    and Fy min/mean/max and percentiles (N; Fy over the revolutions with a lateral estimate,
    ``fy_n.revolutions`` of them), the load spectrum (histogram of Fz: revolutions and time per
    bin) and the lateral spectrum (the same of Fy, ``lateral_spectrum``), the time above each
    alert threshold (s; the session's configured thresholds unless ``config``), the
    friction-utilisation distribution (sqrt(Fx**2 + Fy**2)/Fz, abs(Fx)/Fz where a revolution
    has no Fy; ``with_fy`` counts those with), the
    misfit (fit residual) trend over the session in ``TREND_BUCKETS`` time buckets, and the
    alerts raised per rule.
    """
    info, wheels = fetch_summary(engine, session, wheel=wheel, channel=channel, since=since, until=until)
    cfg = config or alert_config(info.config)
    return {
        "session": session,
        "started": iso(info.started_s),
        "source": info.source,
        "status": info.status,
        "tire_id": info.tire_id,
        "wheels": [wheel_summary(w, info, load_bins=load_bins, config=cfg) for w in wheels],
    }


def compare(
    engine: Engine,
    *,
    tire: str | None = None,
    sessions: Sequence[int] | None = None,
    wheel: str | None = None,
    channel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
) -> list[dict[str, Any]]:
    """The summary's key figures for every (session, wheel) of one tire (or of ``sessions``), oldest first.

    ``contact_coef`` is the mean of contact length / sqrt(Fz) (m/N^0.5): it grows as the
    inflation pressure drops, so its trend across sessions is a health indicator.
    """
    out = []
    for info, rows in fetch_compare(
        engine, tire=tire, sessions=sessions, wheel=wheel, channel=channel, since=since, until=until
    ):
        ws = wheel_summary(rows, info, load_bins=10, config=alert_config(info.config))
        out.append(
            {
                "session": info.id,
                "started": iso(info.started_s),
                "wheel": rows.wheel,
                "tire_id": ws.get("tire_id"),
                "channel": ws["channel"],
                "revolutions": ws["revolutions"],
                "duration_s": ws.get("duration_s"),
                "distance_m": ws.get("distance_m"),
                "fz_mean_n": ws.get("fz_n", {}).get("mean"),
                "fz_p95_n": ws.get("fz_n", {}).get("p95"),
                "fz_max_n": ws.get("fz_n", {}).get("max"),
                "fx_p5_n": ws.get("fx_n", {}).get("p5"),
                "fx_p95_n": ws.get("fx_n", {}).get("p95"),
                "fy_p5_n": ws.get("fy_n", {}).get("p5"),
                "fy_p95_n": ws.get("fy_n", {}).get("p95"),
                "friction_p95": ws.get("friction_utilisation", {}).get("p95"),
                "residual_ue_mean": ws.get("residual_ue_mean"),
                "contact_length_m_mean": ws.get("contact_length_m_mean"),
                "contact_coef": ws.get("contact_coef"),
                "alerts": sum(ws.get("alerts", {}).values()),
            }
        )
    return out
