"""Queries: sessions, revolutions, alerts, events, and the rows of the summary and the compare.

Every function takes an engine (see :func:`itire.storage.db.open_database` with ``create=False``)
and returns plain rows (lists of dicts) or a nested dict (``summary``), ready for table, CSV
or JSON output. User input reaches SQL only as bound parameters. Bad input (an unknown
session or wheel, a malformed time) raises :class:`QueryError` (an ``InputError``: exit 2).

Times (``since``/``until``): an ISO-8601 string (absolute; UTC unless it carries a zone) or a
number of seconds. For revolutions, events, alerts and summaries a number is a time on the
session's own axis (what the stored records carry), an ISO time is converted with the
session's ``time_origin_s``; for ``sessions`` both are compared with the start time, a number
being UNIX epoch seconds.

The summary's rows (:func:`fetch_summary`, :func:`fetch_compare`): counts, extremes and means
from SQL (an index-only scan of the covering summary index), then the wheel's columns of that
session once (DBAPI cursor, into numpy) as :class:`WheelRows`. The figures computed from them
(distance, time above thresholds, load spectrum, percentiles, friction histogram, misfit
trend) are analysis, in :mod:`itire.analysis.summary`: storage fetches, it does not analyse.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import Engine, and_, case, func, or_, select
from sqlalchemy.sql import ColumnElement

from itire.errors import InputError
from itire.records import flag_names
from itire.storage import models as m

R = m.RevolutionRow
S = m.Session
A = m.AlertRow
E = m.DaqEventRow
W = m.Wheel


class QueryError(InputError):
    """A query that cannot be answered from its input: unknown session/wheel, bad time."""


@dataclass(frozen=True, slots=True)
class TimeBound:
    """A parsed ``--since``/``--until``: absolute epoch seconds or seconds on the session axis."""

    value: float
    absolute: bool

    def on_axis(self, time_origin_s: float) -> float:
        return self.value - time_origin_s if self.absolute else self.value


def parse_time(text: str | float | None, name: str = "time") -> TimeBound | None:
    """Parse an ISO-8601 time (UTC unless zoned) or a number of seconds; None passes through."""
    if text is None:
        return None
    if isinstance(text, int | float) and not isinstance(text, bool):
        if not math.isfinite(text):
            raise QueryError(f"{name}: must be finite, got {text!r}")
        return TimeBound(float(text), absolute=False)
    s = str(text).strip()
    try:
        v = float(s)
    except ValueError:
        pass
    else:
        if not math.isfinite(v):
            raise QueryError(f"{name}: must be finite, got {s!r}")
        return TimeBound(v, absolute=False)
    try:
        dt = datetime.fromisoformat(s.replace("Z", "+00:00") if s.endswith("Z") else s)
    except ValueError:
        raise QueryError(f"{name}: {s!r} is not an ISO-8601 time or a number of seconds") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return TimeBound(dt.timestamp(), absolute=True)


def iso(epoch_s: float | None) -> str | None:
    if epoch_s is None or not math.isfinite(epoch_s):
        return None
    return datetime.fromtimestamp(epoch_s, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


# --------------------------------------------------------------------------- validation helpers
def _session(conn, session: int) -> Any:
    if isinstance(session, bool) or not isinstance(session, int):
        raise QueryError(f"session: expected an integer id, got {session!r}")
    row = conn.execute(select(S).where(S.id == session)).first()
    if row is None:
        raise QueryError(f"session {session}: no such session")
    return row


def _session_wheels(conn, session: int) -> list[str]:
    names = set(conn.execute(select(W.name).where(W.session_id == session)).scalars())
    if not names:  # rows written without wheel records
        names = set(conn.execute(select(R.wheel).where(R.session_id == session).distinct()).scalars())
    return sorted(names)


def _check_wheel(conn, wheel: str | None, session: int | None) -> None:
    if wheel is None:
        return
    if session is not None:
        wheels = _session_wheels(conn, session)
        if wheel not in wheels:
            have = ", ".join(wheels) or "none"
            raise QueryError(f"wheel {wheel!r}: not in session {session} (wheels: {have})")
        return
    found = conn.execute(select(W.id).where(W.name == wheel).limit(1)).first()
    if found is None:
        found = conn.execute(select(R.id).where(R.wheel == wheel).limit(1)).first()
    if found is None:
        raise QueryError(f"wheel {wheel!r}: no such wheel in any session")


def _time_conds(
    col, since: TimeBound | None, until: TimeBound | None, origin: float | None
) -> list[ColumnElement[bool]]:
    """Conditions on a per-session time column; ``origin`` None: join-free only for relative bounds."""
    conds: list[ColumnElement[bool]] = []
    for bound, op in ((since, "ge"), (until, "le")):
        if bound is None:
            continue
        if origin is not None:
            v = bound.on_axis(origin)
            conds.append(col >= v if op == "ge" else col <= v)
        elif bound.absolute:
            expr = col + S.time_origin_s
            conds.append(expr >= bound.value if op == "ge" else expr <= bound.value)
        else:
            conds.append(col >= bound.value if op == "ge" else col <= bound.value)
    return conds


def _bounds(since, until) -> tuple[TimeBound | None, TimeBound | None]:
    s = since if isinstance(since, TimeBound) or since is None else parse_time(since, "since")
    u = until if isinstance(until, TimeBound) or until is None else parse_time(until, "until")
    return s, u


# --------------------------------------------------------------------------- lists
def _scoped(conn, model, q, session: int | None, wheel: str | None, s, u):
    """Restrict ``q`` over ``model`` to a session (or join sessions for absolute times) and a wheel.

    Returns the query and the session's time origin (None without a session).
    """
    origin = _session(conn, session).time_origin_s if session is not None else None
    _check_wheel(conn, wheel, session)
    if session is not None:
        q = q.where(model.session_id == session)
    elif s is not None and s.absolute or u is not None and u.absolute:
        q = q.join(S, S.id == model.session_id)
    if wheel is not None:
        q = q.where(model.wheel == wheel)
    return q, origin


def _limited(conn, q, limit: int | None) -> list[Any]:
    if limit is not None:
        q = q.limit(int(limit))
    return conn.execute(q).all()


def list_sessions(
    engine: Engine,
    *,
    session: int | None = None,
    tire: str | None = None,
    wheel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
) -> list[dict[str, Any]]:
    """Sessions (newest first) with their wheels and alert counts."""
    s, u = _bounds(since, until)
    with engine.connect() as conn:
        if session is not None:
            _session(conn, session)
        _check_wheel(conn, wheel, session)
        q = select(S).order_by(S.started_s.desc(), S.id.desc())
        if session is not None:
            q = q.where(S.id == session)
        if tire is not None:
            q = q.where(or_(S.tire_id == tire, S.id.in_(select(W.session_id).where(W.tire_id == tire))))
        if wheel is not None:
            q = q.where(S.id.in_(select(W.session_id).where(W.name == wheel)))
        if s is not None:
            q = q.where(S.started_s >= s.value)
        if u is not None:
            q = q.where(S.started_s <= u.value)
        rows = conn.execute(q).all()
        ids = [r.id for r in rows]
        wheels: dict[int, list[str]] = {}
        alerts: dict[int, int] = {}
        if ids:
            for sid, name in conn.execute(select(W.session_id, W.name).where(W.session_id.in_(ids))):
                wheels.setdefault(sid, []).append(name)
            alerts = dict(
                conn.execute(
                    select(A.session_id, func.count()).where(A.session_id.in_(ids)).group_by(A.session_id)
                ).all()
            )
    return [
        {
            "session": r.id,
            "started": iso(r.started_s),
            "ended": iso(r.ended_s),
            "duration_s": None if r.ended_s is None else round(r.ended_s - r.started_s, 3),
            "status": r.status,
            "source_kind": r.source_kind,
            "source": r.source,
            "tire_id": r.tire_id,
            "wheels": ",".join(sorted(wheels.get(r.id, []))),
            "alerts": int(alerts.get(r.id, 0)),
            "software_version": r.software_version,
        }
        for r in rows
    ]


def list_revolutions(
    engine: Engine,
    *,
    session: int | None = None,
    wheel: str | None = None,
    channel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
    limit: int | None = None,
) -> list[dict[str, Any]]:
    """Per-revolution rows in time order (all channels unless ``channel``)."""
    return list(
        iter_revolutions(
            engine, session=session, wheel=wheel, channel=channel, since=since, until=until, limit=limit
        )
    )


def iter_revolutions(
    engine: Engine,
    *,
    session: int | None = None,
    wheel: str | None = None,
    channel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
    limit: int | None = None,
    batch: int = 1000,
) -> Iterator[dict[str, Any]]:
    """:func:`list_revolutions` streamed: fetched ``batch`` rows at a time (a server-side cursor
    on PostgreSQL), so memory stays flat for a season. Holds a connection until exhausted or
    closed; an unknown session or wheel raises at the first ``next()``."""
    s, u = _bounds(since, until)
    cols = [c for c in R.__table__.columns.keys() if c not in ("id", "batch")]
    with engine.connect() as conn:
        q = select(R).order_by(R.session_id, R.t_start_s, R.wheel, R.channel)
        q, origin = _scoped(conn, R, q, session, wheel, s, u)
        if channel is not None:
            q = q.where(R.channel == channel)
        q = q.where(*_time_conds(R.t_start_s, s, u, origin))
        if limit is not None:
            q = q.limit(int(limit))
        for r in conn.execution_options(yield_per=batch).execute(q):
            d = {("session" if c == "session_id" else c): getattr(r, c) for c in cols}
            d["flag_names"] = flag_names(r.flags or 0)
            yield d


def latest_session(engine: Engine) -> int | None:
    """The id of the newest session (by start time, as :func:`list_sessions` orders), None if none."""
    with engine.connect() as conn:
        return conn.execute(select(S.id).order_by(S.started_s.desc(), S.id.desc()).limit(1)).scalar()


def list_alerts(
    engine: Engine,
    *,
    session: int | None = None,
    wheel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
    state: str | None = None,
    limit: int | None = None,
) -> list[dict[str, Any]]:
    """Alerts overlapping [since, until] (newest first)."""
    s, u = _bounds(since, until)
    if state is not None and state not in m.ALERT_STATES:
        raise QueryError(f"state: expected one of {', '.join(m.ALERT_STATES)}, got {state!r}")
    with engine.connect() as conn:
        q = select(A).order_by(A.first_seen_s.desc(), A.id.desc())
        q, origin = _scoped(conn, A, q, session, wheel, s, u)
        if state is not None:
            q = q.where(A.state == state)
        q = q.where(
            *_time_conds(A.last_seen_s, s, None, origin), *_time_conds(A.first_seen_s, None, u, origin)
        )
        rows = _limited(conn, q, limit)
    return [
        {
            "id": r.id,
            "session": r.session_id,
            "rule": r.rule,
            "wheel": r.wheel,
            "severity": r.severity,
            "state": r.state,
            "first_seen_s": r.first_seen_s,
            "last_seen_s": r.last_seen_s,
            "cleared_s": r.cleared_s,
            "count": r.count,
            "value": r.value,
            "message": r.message,
        }
        for r in rows
    ]


def list_events(
    engine: Engine,
    *,
    session: int | None = None,
    wheel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
    kind: str | None = None,
    limit: int | None = None,
) -> list[dict[str, Any]]:
    """DAQ events in time order."""
    s, u = _bounds(since, until)
    with engine.connect() as conn:
        q = select(E).order_by(E.session_id, E.time_s, E.id)
        q, origin = _scoped(conn, E, q, session, wheel, s, u)
        if kind is not None:
            q = q.where(E.kind == kind)
        rows = _limited(conn, q.where(*_time_conds(E.time_s, s, u, origin)), limit)
    return [
        {
            "session": r.session_id,
            "time_s": r.time_s,
            "kind": r.kind,
            "wheel": r.wheel,
            "count": r.count,
            "detail": r.detail,
        }
        for r in rows
    ]


# --------------------------------------------------------------------------- summary fetch
SUMMARY_COLUMNS = (
    "t_start_s", "t_end_s", "fz_n", "fx_n", "speed_mps", "residual_ue", "contact_length_m", "fy_n",
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class SessionInfo:
    """The session row a summary needs (times epoch s; ``config``/``tire_params`` the JSON snapshots)."""

    id: int
    started_s: float
    source: str
    status: str
    tire_id: str | None
    time_origin_s: float
    config: Any
    tire_params: Any


@dataclass(frozen=True, slots=True)
class WheelRows:
    """One wheel's revolutions of one session and channel, fetched for the summary's analysis.

    ``aggregates`` come from SQL (an index-only scan of the covering summary index): ``n``,
    ``t0``/``t1`` (s, session axis), ``fz_min/mean/max``, ``fx_min/mean/max``, ``fy_min/mean/max``
    (N; ``fy_n`` counts the revolutions with a lateral estimate),
    ``speed_mean/max`` (m/s), ``residual_mean`` (microstrain), ``contact_length_mean`` (m),
    ``flagged`` (revolutions with flags); None where SQL has no value. ``columns`` is
    ``(n, 8)`` float in :data:`SUMMARY_COLUMNS` order, sorted by ``t_start_s`` (NULL -> NaN).
    ``alerts`` counts the wheel's alerts per rule.
    """

    wheel: str
    channel: str | None
    tire_id: str | None
    aggregates: dict[str, Any]
    columns: np.ndarray
    alerts: dict[str, int]

    def column(self, name: str) -> np.ndarray:
        return self.columns[:, SUMMARY_COLUMNS.index(name)]


def _pick_channel(conn, session: int, wheel: str, channel: str | None) -> str | None:
    if channel is not None:
        return channel
    chans = sorted(
        conn.execute(select(R.channel).where(R.session_id == session, R.wheel == wheel).distinct()).scalars()
    )
    if not chans:
        return None
    return "fused" if "fused" in chans else chans[0]


def _session_info(conn, session: int) -> SessionInfo:
    r = _session(conn, session)
    return SessionInfo(
        int(r.id), r.started_s, r.source, r.status, r.tire_id, r.time_origin_s, r.config, r.tire_params
    )


def _fetch_array(conn, stmt, ncols: int) -> np.ndarray:
    """(N, ncols) float array of a numeric SELECT (NULL -> NaN), fetched on the DBAPI cursor.

    The statement is compiled by SQLAlchemy with bound parameters (no user text in the SQL);
    the plain DBAPI cursor skips the per-row Result objects, about twice as fast for a column
    fetch of tens of thousands of rows.
    """
    compiled = stmt.compile(dialect=conn.dialect)
    params: Any = compiled.params
    if compiled.positional:
        params = tuple(params[k] for k in compiled.positiontup)
    cur = conn.connection.driver_connection.cursor()
    try:
        cur.execute(str(compiled), params)
        data = cur.fetchall()
    finally:
        cur.close()
    return np.array(data, dtype=float).reshape(-1, ncols)


def _wheel_rows(conn, info: SessionInfo, wheel: str, channel: str | None, s, u) -> WheelRows:
    sid = info.id
    tire_id = conn.execute(select(W.tire_id).where(W.session_id == sid, W.name == wheel)).scalar()
    tire_id = tire_id or info.tire_id
    empty = WheelRows(wheel, channel, tire_id, {"n": 0}, np.empty((0, len(SUMMARY_COLUMNS))), {})
    if channel is None:
        return empty
    where = and_(
        R.session_id == sid,
        R.channel == channel,
        R.wheel == wheel,
        *_time_conds(R.t_start_s, s, u, info.time_origin_s),
    )
    agg = (
        conn.execute(
            select(
                func.count().label("n"),
                func.min(R.t_start_s).label("t0"),
                func.max(R.t_end_s).label("t1"),
                func.min(R.fz_n).label("fz_min"),
                func.avg(R.fz_n).label("fz_mean"),
                func.max(R.fz_n).label("fz_max"),
                func.min(R.fx_n).label("fx_min"),
                func.avg(R.fx_n).label("fx_mean"),
                func.max(R.fx_n).label("fx_max"),
                func.count(R.fy_n).label("fy_n"),
                func.min(R.fy_n).label("fy_min"),
                func.avg(R.fy_n).label("fy_mean"),
                func.max(R.fy_n).label("fy_max"),
                func.avg(R.speed_mps).label("speed_mean"),
                func.max(R.speed_mps).label("speed_max"),
                func.avg(R.residual_ue).label("residual_mean"),
                func.avg(R.contact_length_m).label("contact_length_mean"),
                func.sum(case((R.flags != 0, 1), else_=0)).label("flagged"),
            ).where(where)
        )
        .mappings()
        .one()
    )
    aggregates = {
        k: (None if v is None else (int(v) if k in ("n", "flagged", "fy_n") else float(v)))
        for k, v in agg.items()
    }
    aggregates["n"] = aggregates["n"] or 0
    if aggregates["n"] == 0:
        return WheelRows(wheel, channel, tire_id, aggregates, empty.columns, {})
    # the session's columns into numpy (one index range, DBAPI cursor) for the analysis:
    # faster than one GROUP BY scan per histogram (bench/bench_storage_query.py)
    cols = _fetch_array(
        conn,
        select(*(R.__table__.c[c] for c in SUMMARY_COLUMNS)).where(where).order_by(R.t_start_s),
        len(SUMMARY_COLUMNS),
    )
    alerts = {
        rule: int(c)
        for rule, c in conn.execute(
            select(A.rule, func.count())
            .where(A.session_id == sid, A.wheel == wheel)
            .group_by(A.rule)
            .order_by(A.rule)
        )
    }
    return WheelRows(wheel, channel, tire_id, aggregates, cols, alerts)


def fetch_summary(
    engine: Engine,
    session: int,
    *,
    wheel: str | None = None,
    channel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
) -> tuple[SessionInfo, list[WheelRows]]:
    """The rows of one session's summary, per wheel (the analysis: :mod:`itire.analysis.summary`).

    Per wheel, the ``fused`` channel when the wheel has one, else its first channel, or
    ``channel``.
    """
    s, u = _bounds(since, until)
    with engine.connect() as conn:
        info = _session_info(conn, session)
        _check_wheel(conn, wheel, session)
        wheels = [wheel] if wheel is not None else _session_wheels(conn, session)
        rows = [_wheel_rows(conn, info, w, _pick_channel(conn, session, w, channel), s, u) for w in wheels]
    return info, rows


# --------------------------------------------------------------------------- compare fetch
def fetch_compare(
    engine: Engine,
    *,
    tire: str | None = None,
    sessions: Sequence[int] | None = None,
    wheel: str | None = None,
    channel: str | None = None,
    since: str | float | TimeBound | None = None,
    until: str | float | TimeBound | None = None,
) -> list[tuple[SessionInfo, WheelRows]]:
    """The rows of every (session, wheel) of one tire (or of ``sessions``), oldest first.

    Absolute (ISO) ``since``/``until`` select sessions by start time; relative ones (seconds)
    restrict each session's revolutions on its own axis.
    """
    s, u = _bounds(since, until)
    with engine.connect() as conn:
        pairs: list[tuple[int, str]] = []
        if sessions:
            for sid in sessions:
                _session(conn, sid)
            for sid in sessions:
                names = _session_wheels(conn, sid)
                if wheel is not None:
                    _check_wheel(conn, wheel, sid)
                    names = [wheel]
                pairs += [(sid, w) for w in names]
        elif tire is not None:
            q = (
                select(W.session_id, W.name)
                .join(S, S.id == W.session_id)
                .where(or_(W.tire_id == tire, and_(W.tire_id.is_(None), S.tire_id == tire)))
                .order_by(S.started_s, S.id, W.name)
            )
            if wheel is not None:
                q = q.where(W.name == wheel)
            if s is not None and s.absolute:
                q = q.where(S.started_s >= s.value)
            if u is not None and u.absolute:
                q = q.where(S.started_s <= u.value)
            pairs = [(int(a), str(b)) for a, b in conn.execute(q).all()]
            if not pairs:
                raise QueryError(
                    f"tire {tire!r}: no session of this tire" + (f" on wheel {wheel!r}" if wheel else "")
                )
        else:
            raise QueryError("compare: give a tire (--tire) or sessions (--session)")
        rel_s = s if s is not None and not s.absolute else None
        rel_u = u if u is not None and not u.absolute else None
        out = []
        for sid, w in pairs:
            info = _session_info(conn, sid)
            out.append((info, _wheel_rows(conn, info, w, _pick_channel(conn, sid, w, channel), rel_s, rel_u)))
    return out
