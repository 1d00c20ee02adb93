"""A stable identity per session (``sessions.uuid``) for ``itire sync``.

Session ids are local to a database (the car's SQLite numbers from 1, and so does every other
car's), so a copy into the team's PostgreSQL needs a key that survives the copy: a random UUID
(RFC 4122 version 4, 36-character text), generated when the session is created. Existing
sessions get one here.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16
"""

from __future__ import annotations

import uuid

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("sessions", sa.Column("uuid", sa.String(36)))
    conn = op.get_bind()
    sessions = sa.table("sessions", sa.column("id", sa.Integer), sa.column("uuid", sa.String))
    ids = conn.execute(sa.select(sessions.c.id).where(sessions.c.uuid.is_(None))).scalars().all()
    for sid in ids:
        conn.execute(sa.update(sessions).where(sessions.c.id == sid).values(uuid=str(uuid.uuid4())))
    # Nullable at the SQL level: making it NOT NULL would rebuild the table on SQLite (batch
    # mode), and dropping the old ``sessions`` there cascades to every child row. Sessions made
    # through :func:`itire.storage.api.start_session` always get one (the model's default);
    # ``itire sync`` gives one to a session inserted by hand without it.
    op.create_index("uq_sessions_uuid", "sessions", ["uuid"], unique=True)


def downgrade() -> None:
    op.drop_index("uq_sessions_uuid", table_name="sessions")
    op.drop_column("sessions", "uuid")  # SQLite >= 3.35: in place (no table rebuild)
