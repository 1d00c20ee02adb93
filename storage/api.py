"""Session life cycle and the one-call offline import.

The service (live runs) calls :func:`start_session`, feeds a
:class:`~itire.storage.writer.StorageWriter`, and ends with :func:`end_session`; ``itire estimate
--db`` calls :func:`store_offline_run`. Records are mapped to rows here and in the writer only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine, delete, func, insert, select, update

from itire import __version__
from itire.errors import InputError
from itire.records import FLAG_SMOOTHED, Alert, DaqEvent, Estimate
from itire.redact import redact_mapping, redact_url
from itire.storage import models as m
from itire.storage.db import open_database


def _num(x: float | None) -> float | None:
    """NaN/inf -> None (NULL): SQLite turns NaN into NULL anyway; PostgreSQL would keep NaN."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def estimate_row(e: Estimate, session_id: int, batch: int | None = None) -> dict[str, Any]:
    """The ``revolutions`` row of an estimate. A smoothed estimate also fills the ``*_smooth_n`` columns."""
    smoothed = bool(e.flags & FLAG_SMOOTHED)
    fz = _num(e.fz_n)
    fx = _num(e.fx_n)
    return {
        "session_id": session_id,
        "batch": batch,
        "wheel": e.wheel,
        "channel": e.channel,
        "revolution": int(e.revolution),
        "method": e.method,
        "t_start_s": float(e.t_start_s),
        "t_end_s": float(e.t_end_s),
        "t_peak_s": _num(e.t_peak_s),
        "fz_n": fz,
        "fx_n": fx,
        "speed_mps": _num(e.speed_mps),
        "patch_half_angle_rad": _num(e.patch_half_angle_rad),
        "contact_length_m": _num(e.contact_length_m),
        "residual_ue": _num(e.residual_ue),
        "flags": int(e.flags),
        "fz_smooth_n": fz if smoothed else None,
        "fx_smooth_n": fx if smoothed else None,
        "fz_sd_n": _num(e.fz_sd_n),
        "fx_sd_n": _num(e.fx_sd_n),
        "noise_ue": _num(e.noise_ue),
        "misfit": _num(e.misfit),
        "pressure_pa": _num(e.pressure_pa),
        "temperature_c": _num(e.temperature_c),
        "fy_n": _num(e.fy_n),
        "fy_sd_n": _num(e.fy_sd_n),
        "mz_nm": _num(e.mz_nm),
        "mz_sd_nm": _num(e.mz_sd_nm),
        "slip_angle_rad": _num(e.slip_angle_rad),
        "slip_angle_sd_rad": _num(e.slip_angle_sd_rad),
    }


REVOLUTION_INSERT_COLUMNS = (
    "session_id",
    "batch",
    "wheel",
    "channel",
    "revolution",
    "method",
    "t_start_s",
    "t_end_s",
    "t_peak_s",
    "fz_n",
    "fx_n",
    "speed_mps",
    "patch_half_angle_rad",
    "contact_length_m",
    "residual_ue",
    "flags",
    "fz_smooth_n",
    "fx_smooth_n",
    "fz_sd_n",
    "fx_sd_n",
    "noise_ue",
    "misfit",
    "pressure_pa",
    "temperature_c",
    "fy_n",
    "fy_sd_n",
    "mz_nm",
    "mz_sd_nm",
    "slip_angle_rad",
    "slip_angle_sd_rad",
)
_INF = (math.inf, -math.inf)


def estimate_tuple(e: Estimate, session_id: int, batch: int | None = None) -> tuple:
    """:func:`estimate_row` as a tuple in :data:`REVOLUTION_INSERT_COLUMNS` order (the writer's fast path)."""
    fz, fx = e.fz_n, e.fx_n
    fz = None if fz != fz or fz in _INF else float(fz)
    fx = None if fx != fx or fx in _INF else float(fx)
    smoothed = e.flags & FLAG_SMOOTHED
    return (
        session_id,
        batch,
        e.wheel,
        e.channel,
        int(e.revolution),
        e.method,
        float(e.t_start_s),
        float(e.t_end_s),
        _num(e.t_peak_s),
        fz,
        fx,
        _num(e.speed_mps),
        _num(e.patch_half_angle_rad),
        _num(e.contact_length_m),
        _num(e.residual_ue),
        int(e.flags),
        fz if smoothed else None,
        fx if smoothed else None,
        _num(e.fz_sd_n),
        _num(e.fx_sd_n),
        _num(e.noise_ue),
        _num(e.misfit),
        _num(e.pressure_pa),
        _num(e.temperature_c),
        _num(e.fy_n),
        _num(e.fy_sd_n),
        _num(e.mz_nm),
        _num(e.mz_sd_nm),
        _num(e.slip_angle_rad),
        _num(e.slip_angle_sd_rad),
    )


def insert_sql(conn, table: str, columns: Sequence[str]) -> str:
    """A positional INSERT for ``conn``'s DBAPI paramstyle (trusted table/column names only)."""
    style = conn.dialect.paramstyle
    if style == "qmark":
        marks = ["?"] * len(columns)
    elif style in ("format", "pyformat"):
        marks = ["%s"] * len(columns)
    elif style == "numeric":
        marks = [f":{i + 1}" for i in range(len(columns))]
    else:  # pragma: no cover
        raise NotImplementedError(f"paramstyle {style}")
    return f"INSERT INTO {table} ({', '.join(columns)}) VALUES ({', '.join(marks)})"


def event_row(ev: DaqEvent, session_id: int) -> dict[str, Any]:
    return {
        "session_id": session_id,
        "time_s": float(ev.time_s),
        "kind": ev.kind,
        "wheel": ev.wheel,
        "count": int(ev.count),
        "detail": ev.detail,
    }


def apply_alert(conn, session_id: int, a: Alert) -> None:
    """Upsert one alert state change: update the open row of (session, wheel, rule) or insert one."""
    values = {
        "severity": a.severity,
        "last_seen_s": float(a.last_seen_s),
        "count": int(a.count),
        "value": _num(a.value),
        "message": a.message,
        "extra": {k: _num(v) for k, v in a.extra.items()} or None,
    }
    if a.state == "cleared":
        values["state"] = "cleared"
        values["cleared_s"] = float(a.last_seen_s)
    match = (
        (m.AlertRow.session_id == session_id)
        & (m.AlertRow.wheel == a.wheel)
        & (m.AlertRow.rule == a.rule)
        & (m.AlertRow.state == "open")
    )
    res = conn.execute(update(m.AlertRow).where(match).values(**values))
    if res.rowcount:
        return
    values.update(
        session_id=session_id,
        rule=a.rule,
        wheel=a.wheel,
        state=a.state,
        first_seen_s=float(a.first_seen_s),
    )
    conn.execute(insert(m.AlertRow).values(**values))


def start_session(
    engine: Engine,
    *,
    source: str,
    source_kind: str = "live",
    config: Mapping[str, Any] | None = None,
    tire: Any = None,
    tire_id: str | None = None,
    wheels: Mapping[str, Mapping[str, Any]] | Sequence[str] = (),
    started_s: float | None = None,
    time_origin_s: float = 0.0,
    software_version: str = __version__,
    notes: str | None = None,
) -> int:
    """Create a session (status ``open``) and its wheels; returns the session id.

    Parameters
    ----------
    source : bus description (``socketcan:can0``) or file path.
    source_kind : ``"live"`` or ``"file"``.
    config : configuration snapshot (JSON-able mapping); stored with its secrets masked
        (:func:`itire.redact.redact_mapping`: URL passwords, ``password``/``token``/... keys).
    tire : a :class:`itire.tire.TireParams` (stored as JSON) or None.
    tire_id : the tire's identity (serial, DOT code) for ``compare``.
    wheels : wheel names, or ``{name: {"tire_id": ..., "sensor_id": ..., "channels": [...]}}``.
        A wheel without its own ``tire_id`` gets the session's.
    started_s : epoch seconds (now when None).
    time_origin_s : epoch seconds of the records' time zero (0 when records carry epoch time).
    """
    if source_kind not in m.SESSION_SOURCES:
        raise InputError(f"source_kind: expected one of {m.SESSION_SOURCES}, got {source_kind!r}")
    wheel_map: dict[str, Mapping[str, Any]] = (
        {str(k): dict(v) for k, v in wheels.items()}
        if isinstance(wheels, Mapping)
        else {str(w): {} for w in wheels}
    )
    tire_params = asdict(tire) if tire is not None else None
    with engine.begin() as conn:
        sid = conn.execute(
            insert(m.Session)
            .values(
                started_s=float(time.time() if started_s is None else started_s),
                time_origin_s=float(time_origin_s),
                source_kind=source_kind,
                source=redact_url(str(source)),
                status="open",
                software_version=software_version,
                tire_id=tire_id,
                config=redact_mapping(_jsonable(config)) if config is not None else None,
                tire_params=tire_params,
                notes=notes,
            )
            .returning(m.Session.id)
        ).scalar_one()
        for name, info in wheel_map.items():
            _add_wheel(conn, sid, name, info, tire_id)
    return int(sid)


def _add_wheel(conn, sid: int, name: str, info: Mapping[str, Any], tire_id: str | None) -> None:
    channels = info.get("channels")
    conn.execute(
        insert(m.Wheel).values(
            session_id=sid,
            name=name,
            tire_id=info.get("tire_id", tire_id),
            sensor_id=None if info.get("sensor_id") is None else str(info.get("sensor_id")),
            channels={"channels": list(channels)} if channels is not None else None,
        )
    )


def ensure_wheels(engine: Engine, session_id: int, names: Iterable[str]) -> None:
    """Add the wheels of ``names`` that the session does not have yet (with the session's tire id)."""
    with engine.begin() as conn:
        have = set(conn.execute(select(m.Wheel.name).where(m.Wheel.session_id == session_id)).scalars())
        tire_id = conn.execute(select(m.Session.tire_id).where(m.Session.id == session_id)).scalar_one()
        for name in sorted(set(names) - have):
            _add_wheel(conn, session_id, name, {}, tire_id)


def name_width_problems(wheels: Mapping[str, Iterable[str]]) -> list[str]:
    """The wheel and channel names (``{wheel: channels}``) too long for their ``String(N)`` columns.

    PostgreSQL refuses a longer value (every batch would fail for good); SQLite would store it.
    Checked at start-up so that a long rosette name is a configuration error, not lost rows.
    """
    widths = {
        "wheel": min(t.c.wheel.type.length for t in (m.RevolutionRow.__table__, m.AlertRow.__table__,
                                                      m.DaqEventRow.__table__, m.RawStrain.__table__)),
        "channel": min(t.c.channel.type.length for t in (m.RevolutionRow.__table__, m.RawStrain.__table__)),
    }  # fmt: skip
    widths["wheel"] = min(widths["wheel"], m.Wheel.__table__.c.name.type.length)
    problems = []
    for wheel, channels in wheels.items():
        if len(wheel) > widths["wheel"]:
            n = len(wheel)
            problems.append(f"wheel name {wheel!r} is {n} characters long (at most {widths['wheel']})")
        for ch in channels:
            if len(ch) > widths["channel"]:
                problems.append(
                    f"wheel {wheel}: channel name {ch!r} is {len(ch)} characters long"
                    f" (at most {widths['channel']}: shorten the rosette name)"
                )
    return problems


def discard_session(engine: Engine, session_id: int) -> bool:
    """After a failed start: delete the session when nothing was committed into it (no
    ``write_batches`` row), else mark it ``aborted``. Returns True when the session was kept."""
    with engine.begin() as conn:
        n = conn.execute(
            select(func.count()).select_from(m.WriteBatch).where(m.WriteBatch.session_id == session_id)
        ).scalar_one()
        if n:
            aborted = {"status": "aborted", "ended_s": time.time()}
            conn.execute(update(m.Session).where(m.Session.id == session_id).values(**aborted))
            return True
        for table in (m.Wheel, m.AlertRow, m.DaqEventRow, m.Recording, m.RawStrain, m.RevolutionRow):
            conn.execute(delete(table).where(table.session_id == session_id))
        conn.execute(delete(m.Session).where(m.Session.id == session_id))
    return False


def end_session(
    engine: Engine, session_id: int, *, status: str = "closed", ended_s: float | None = None
) -> None:
    """Close a session (``closed`` or ``aborted``)."""
    if status not in m.SESSION_STATUSES:
        raise InputError(f"status: expected one of {m.SESSION_STATUSES}, got {status!r}")
    with engine.begin() as conn:
        conn.execute(
            update(m.Session)
            .where(m.Session.id == session_id)
            .values(status=status, ended_s=float(time.time() if ended_s is None else ended_s))
        )


def add_recording(
    engine: Engine,
    session_id: int,
    path: str | Path,
    *,
    format: str | None = None,
    started_s: float | None = None,
    ended_s: float | None = None,
) -> int:
    """Reference a raw recording (CAN log, strain CSV) of the session; size taken from the file if present."""
    p = Path(path)
    fmt = format or p.suffix.lstrip(".").lower() or "unknown"
    size = p.stat().st_size if p.is_file() else None
    with engine.begin() as conn:
        rid = conn.execute(
            insert(m.Recording)
            .values(
                session_id=session_id,
                path=str(p),
                format=fmt[:16],
                started_s=started_s,
                ended_s=ended_s,
                size_bytes=size,
            )
            .returning(m.Recording.id)
        ).scalar_one()
    return int(rid)


def store_raw_strain(
    conn_or_engine,
    session_id: int,
    wheel: str,
    channel: str,
    revolution: int,
    t_start_s: float,
    sample_rate_hz: float,
    strain_ue: np.ndarray,
) -> None:
    """Store one revolution's raw strain as a little-endian float32 BLOB (4 bytes per sample)."""
    data = np.ascontiguousarray(strain_ue, dtype="<f4")
    row = {
        "session_id": session_id,
        "wheel": wheel,
        "channel": channel,
        "revolution": int(revolution),
        "t_start_s": float(t_start_s),
        "sample_rate_hz": float(sample_rate_hz),
        "n_samples": int(data.size),
        "strain_f32": data.tobytes(),
    }
    if isinstance(conn_or_engine, Engine):
        with conn_or_engine.begin() as conn:
            conn.execute(insert(m.RawStrain), [row])
    else:
        conn_or_engine.execute(insert(m.RawStrain), [row])


def load_raw_strain(engine: Engine, session_id: int, wheel: str, channel: str, revolution: int) -> np.ndarray:
    """The raw strain of one revolution (float32 microstrain); empty when none was stored."""
    with engine.connect() as conn:
        blob = conn.execute(
            select(m.RawStrain.strain_f32).where(
                (m.RawStrain.session_id == session_id)
                & (m.RawStrain.wheel == wheel)
                & (m.RawStrain.channel == channel)
                & (m.RawStrain.revolution == revolution)
            )
        ).scalar()
    return np.frombuffer(blob, dtype="<f4") if blob else np.empty(0, dtype="<f4")


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, str | int | bool) or obj is None:
        return obj
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, Path):
        return str(obj)
    if hasattr(obj, "__dataclass_fields__"):
        return _jsonable(asdict(obj))
    return str(obj)


def _load_yaml_mapping(path: str | Path) -> dict[str, Any]:
    import yaml

    from itire.errors import ConfigError

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {str(exc).splitlines()[0]}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def store_offline_run(
    db: str | Path | Engine,
    source: str | Path,
    estimates: Iterable[Estimate],
    events: Iterable[DaqEvent] = (),
    config: Mapping[str, Any] | None = None,
    tire: Any = None,
    *,
    tire_id: str | None = None,
    alerts: Iterable[Alert] = (),
    time_origin_s: float | None = None,
    config_file: str | Path | None = None,
) -> int:
    """Store an offline run (a recorded file's estimates) as a closed session; returns its id.

    Parameters
    ----------
    db : SQLite path, SQLAlchemy URL, or an engine.
    source : the input file (kept as the session's source and as a recording reference).
    estimates : the per-revolution estimates (any channels, incl. ``fused``).
    events : DAQ events of the run.
    config : configuration snapshot (JSON-able mapping).
    tire : :class:`itire.tire.TireParams` used for the estimates.
    alerts : the alert state changes of the run, as the caller's rules produced them (e.g.
        ``itire.health.AlertEngine(rules).run(estimates, events)``): storage stores them and
        evaluates nothing.
    config_file : a YAML configuration file (e.g. ``itire.yaml``): merged under ``config`` (whose
        keys win) into the snapshot.
    time_origin_s : epoch of the file's time zero (default: the file's modification time
        minus its last estimate time, i.e. the file ends when it was written; 0 if unknown).

    All rows are written in one transaction: the run is stored whole, or its session is left
    ``aborted`` with no rows.
    """
    est = list(estimates)
    evs = list(events)
    if config_file is not None:
        config = {**_load_yaml_mapping(config_file), **(dict(config) if config else {})}
    alerts = list(alerts)
    engine = db if isinstance(db, Engine) else open_database(db)
    try:
        t_last = max((e.t_end_s for e in est), default=0.0)
        t_first = min((e.t_start_s for e in est), default=0.0)
        if time_origin_s is None:
            p = Path(source)
            time_origin_s = (p.stat().st_mtime - t_last) if p.is_file() else 0.0
        wheels = sorted({e.wheel for e in est} | {ev.wheel for ev in evs if ev.wheel})
        sid = start_session(
            engine,
            source=str(source),
            source_kind="file",
            config=config,
            tire=tire,
            tire_id=tire_id,
            wheels=wheels,
            started_s=time_origin_s + t_first,
            time_origin_s=time_origin_s,
        )
        try:
            with engine.begin() as conn:
                if est:
                    conn.execute(insert(m.RevolutionRow), [estimate_row(e, sid) for e in est])
                if evs:
                    conn.execute(insert(m.DaqEventRow), [event_row(ev, sid) for ev in evs])
                for a in alerts:
                    apply_alert(conn, sid, a)
                conn.execute(
                    update(m.Session)
                    .where(m.Session.id == sid)
                    .values(status="closed", ended_s=time_origin_s + t_last)
                )
            p = Path(source)
            if p.is_file():
                add_recording(engine, sid, p)
        except BaseException:
            end_session(engine, sid, status="aborted")
            raise
        return sid
    finally:
        if not isinstance(db, Engine):
            engine.dispose()
