"""SQLAlchemy 2 declarative models: the schema at the Alembic head revision.

Times are float seconds. ``sessions.started_s``/``ended_s`` are UNIX epoch seconds (UTC);
the per-revolution and per-event times (``t_*_s``, ``time_s``) are on the session's own
time axis (what the records carry: bus time for a live run, the file's time for an
imported file); ``sessions.time_origin_s`` is the epoch of that axis' zero (0.0 when the
axis already is epoch time), so an absolute time T maps to ``T - time_origin_s``.

Forces in N (``fz_n > 0`` load, ``fx_n > 0`` traction, ``fy_n > 0`` to the left, ISO 8855),
aligning moment ``mz_nm`` in N m (> 0 counter-clockwise seen from above), speed in m/s, angles
in rad, lengths in m, residual and noise in microstrain, pressure in Pa, temperature in
degrees Celsius, ``*_sd_n`` (``*_sd_nm``, ``*_sd_rad``) the 1-sigma uncertainty of a force
in N (of a moment, an angle), flags the :mod:`itire.records` bit mask.

Migrations in :mod:`itire.storage.migrations` create this schema; a test checks that the head
revision and these models agree.
"""

from __future__ import annotations

import uuid as _uuid
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Text,
    text,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

# BIGINT primary keys on PostgreSQL; INTEGER (the rowid alias, autoincrementing) on SQLite.
BigId = BigInteger().with_variant(Integer(), "sqlite")

NAMING = {
    "ix": "ix_%(table_name)s_%(column_0_N_name)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}

SESSION_STATUSES = ("open", "closed", "aborted")
SESSION_SOURCES = ("live", "file")
ALERT_STATES = ("open", "cleared")


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)
    type_annotation_map = {dict[str, Any]: JSON}


class Session(Base):
    """A run: a live acquisition or an imported file."""

    __tablename__ = "sessions"
    __table_args__ = (Index("uq_sessions_uuid", "uuid", unique=True),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    # revision 4: the session's identity across databases (``itire sync``), RFC 4122 v4 text
    uuid: Mapped[str | None] = mapped_column(String(36), default=lambda: str(_uuid.uuid4()))
    started_s: Mapped[float] = mapped_column(Float, index=True)  # epoch s
    ended_s: Mapped[float | None] = mapped_column(Float)  # epoch s, None while open
    time_origin_s: Mapped[float] = mapped_column(Float, default=0.0, server_default=text("0"))
    source_kind: Mapped[str] = mapped_column(String(8))  # "live" | "file"
    source: Mapped[str] = mapped_column(Text)  # bus description or file path
    status: Mapped[str] = mapped_column(String(8), default="open", server_default="open")
    software_version: Mapped[str] = mapped_column(String(64))
    tire_id: Mapped[str | None] = mapped_column(String(128), index=True)
    config: Mapped[dict[str, Any] | None] = mapped_column(JSON)  # configuration snapshot
    tire_params: Mapped[dict[str, Any] | None] = mapped_column(JSON)  # FRTM ring parameters
    notes: Mapped[str | None] = mapped_column(Text)


class Wheel(Base):
    """A wheel of a session with its tire and sensor node identities."""

    __tablename__ = "wheels"
    __table_args__ = (Index("uq_wheels_session_id_name", "session_id", "name", unique=True),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(32))  # "w1", "FL", ...
    tire_id: Mapped[str | None] = mapped_column(String(128), index=True)
    sensor_id: Mapped[str | None] = mapped_column(String(128))  # node / serial
    channels: Mapped[dict[str, Any] | None] = mapped_column(JSON)  # {"channels": [...], "layout": ...}


class WriteBatch(Base):
    """One committed writer batch: its sequence and how many rows it carried.

    Written in the same transaction as its rows, so a batch row exists iff all its rows do.
    """

    __tablename__ = "write_batches"
    __table_args__ = (Index("uq_write_batches_session_id_seq", "session_id", "seq", unique=True),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    seq: Mapped[int] = mapped_column(Integer)
    revolutions: Mapped[int] = mapped_column(Integer)
    events: Mapped[int] = mapped_column(Integer)
    alerts: Mapped[int] = mapped_column(Integer)
    committed_s: Mapped[float] = mapped_column(Float)  # epoch s


class RevolutionRow(Base):
    """A per-revolution estimate of one channel (or ``fused``) of one wheel."""

    __tablename__ = "revolutions"
    __table_args__ = (
        # revision 3: covering index of the summaries (was session_id, channel, wheel, t_start_s)
        Index(
            "ix_revolutions_summary",
            "session_id",
            "channel",
            "wheel",
            "t_start_s",
            "t_end_s",
            "fz_n",
            "fx_n",
            "fy_n",  # revision 6
            "speed_mps",
            "residual_ue",
            "contact_length_m",
            "flags",
        ),
        Index("ix_revolutions_session_wheel_rev", "session_id", "wheel", "revolution"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    batch: Mapped[int | None] = mapped_column(Integer)  # write_batches.seq, None outside the writer
    wheel: Mapped[str] = mapped_column(String(32))
    channel: Mapped[str] = mapped_column(String(32))
    revolution: Mapped[int] = mapped_column(Integer)
    method: Mapped[str] = mapped_column(String(16))
    t_start_s: Mapped[float] = mapped_column(Float)
    t_end_s: Mapped[float] = mapped_column(Float)
    t_peak_s: Mapped[float | None] = mapped_column(Float)
    fz_n: Mapped[float | None] = mapped_column(Float)
    fx_n: Mapped[float | None] = mapped_column(Float)
    speed_mps: Mapped[float | None] = mapped_column(Float)
    patch_half_angle_rad: Mapped[float | None] = mapped_column(Float)
    contact_length_m: Mapped[float | None] = mapped_column(Float)
    residual_ue: Mapped[float | None] = mapped_column(Float)
    flags: Mapped[int] = mapped_column(Integer, default=0)
    # revision 2
    fz_smooth_n: Mapped[float | None] = mapped_column(Float)
    fx_smooth_n: Mapped[float | None] = mapped_column(Float)
    # revision 4
    fz_sd_n: Mapped[float | None] = mapped_column(Float)  # 1-sigma of fz_n, N
    fx_sd_n: Mapped[float | None] = mapped_column(Float)  # 1-sigma of fx_n, N
    noise_ue: Mapped[float | None] = mapped_column(Float)  # strain noise from the data, microstrain rms
    misfit: Mapped[float | None] = mapped_column(Float)  # reduced chi-square against noise_ue
    pressure_pa: Mapped[float | None] = mapped_column(Float)  # pressure the estimate used, Pa (gauge)
    temperature_c: Mapped[float | None] = mapped_column(Float)  # node temperature beside it, degrees Celsius
    # revision 6: lateral (ISO 8855: x forward, y left, z up)
    fy_n: Mapped[float | None] = mapped_column(Float)  # lateral force, N, > 0 to the left
    fy_sd_n: Mapped[float | None] = mapped_column(Float)  # 1-sigma of fy_n, N
    mz_nm: Mapped[float | None] = mapped_column(Float)  # aligning moment, N m, > 0 ccw seen from above
    mz_sd_nm: Mapped[float | None] = mapped_column(Float)  # 1-sigma of mz_nm, N m
    slip_angle_rad: Mapped[float | None] = mapped_column(Float)  # ISO slip angle, rad (NULL: unidentifiable)
    slip_angle_sd_rad: Mapped[float | None] = mapped_column(Float)  # 1-sigma of slip_angle_rad, rad


class AlertRow(Base):
    """A tire-health (or storage/DAQ) alert: one open row per session, wheel and rule."""

    __tablename__ = "alerts"
    __table_args__ = (
        Index(
            "uq_alerts_open",
            "session_id",
            "wheel",
            "rule",
            unique=True,
            sqlite_where=text("state = 'open'"),
            postgresql_where=text("state = 'open'"),
        ),
        Index("ix_alerts_session_first_seen", "session_id", "first_seen_s"),
        Index("ix_alerts_first_seen", "first_seen_s"),
    )

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    rule: Mapped[str] = mapped_column(String(32))
    wheel: Mapped[str] = mapped_column(String(32))
    severity: Mapped[str] = mapped_column(String(8))
    state: Mapped[str] = mapped_column(String(8))  # "open" | "cleared"
    first_seen_s: Mapped[float] = mapped_column(Float)
    last_seen_s: Mapped[float] = mapped_column(Float)
    count: Mapped[int] = mapped_column(Integer)
    value: Mapped[float | None] = mapped_column(Float)
    message: Mapped[str] = mapped_column(Text)
    cleared_s: Mapped[float | None] = mapped_column(Float)
    extra: Mapped[dict[str, Any] | None] = mapped_column(JSON)


class DaqEventRow(Base):
    """A DAQ event: gap, bus error, reconnect, saturation, ..."""

    __tablename__ = "daq_events"
    __table_args__ = (Index("ix_daq_events_session_time", "session_id", "time_s"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    time_s: Mapped[float] = mapped_column(Float)
    kind: Mapped[str] = mapped_column(String(32))
    wheel: Mapped[str | None] = mapped_column(String(32))
    count: Mapped[int] = mapped_column(Integer, default=1)
    detail: Mapped[str] = mapped_column(Text, default="")


class Recording(Base):
    """A reference to a raw recording (a CAN log or strain CSV kept on disk)."""

    __tablename__ = "recordings"

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"), index=True)
    path: Mapped[str] = mapped_column(Text)
    format: Mapped[str] = mapped_column(String(16))  # "blf", "asc", "log", "csv", "mf4", ...
    started_s: Mapped[float | None] = mapped_column(Float)
    ended_s: Mapped[float | None] = mapped_column(Float)
    size_bytes: Mapped[int | None] = mapped_column(BigInteger)
    sha256: Mapped[str | None] = mapped_column(String(64))


class RawStrain(Base):
    """The raw strain of one revolution and channel as little-endian float32 (revision 2)."""

    __tablename__ = "raw_strain"
    __table_args__ = (Index("ix_raw_strain_session_wheel_rev", "session_id", "wheel", "revolution"),)

    id: Mapped[int] = mapped_column(BigId, primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("sessions.id", ondelete="CASCADE"))
    wheel: Mapped[str] = mapped_column(String(32))
    channel: Mapped[str] = mapped_column(String(32))
    revolution: Mapped[int] = mapped_column(Integer)
    t_start_s: Mapped[float] = mapped_column(Float)
    sample_rate_hz: Mapped[float] = mapped_column(Float)
    n_samples: Mapped[int] = mapped_column(Integer)
    strain_f32: Mapped[bytes] = mapped_column(LargeBinary)  # n_samples * 4 bytes, microstrain


REVOLUTION_COLUMNS = tuple(
    c.name for c in RevolutionRow.__table__.columns if c.name not in ("id", "session_id", "batch")
)
