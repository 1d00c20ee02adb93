"""Lateral estimate columns on ``revolutions``, and ``fy_n`` in the covering summary index.

``fy_n``, ``fy_sd_n``: the lateral force and its 1-sigma, N (ISO 8855: > 0 to the left);
``mz_nm``, ``mz_sd_nm``: the aligning moment and its 1-sigma, N m (> 0 counter-clockwise seen
from above); ``slip_angle_rad``, ``slip_angle_sd_rad``: the ISO slip angle and its 1-sigma, rad
(NULL where it is not identifiable). All nullable: rows of older revisions, and rows of an
estimator without the lateral fit, have none.

The summary (``query summary``: the Fy spectrum, friction utilisation) reads ``fy_n`` beside
``fz_n``/``fx_n``, so the covering index of revision 3 is rebuilt with it: the summary stays an
index-only scan of one session/channel/wheel range.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-16
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

COLUMNS = ("fy_n", "fy_sd_n", "mz_nm", "mz_sd_nm", "slip_angle_rad", "slip_angle_sd_rad")

SUMMARY_COLUMNS_0003 = [
    "session_id",
    "channel",
    "wheel",
    "t_start_s",
    "t_end_s",
    "fz_n",
    "fx_n",
    "speed_mps",
    "residual_ue",
    "contact_length_m",
    "flags",
]
SUMMARY_COLUMNS = [*SUMMARY_COLUMNS_0003[:7], "fy_n", *SUMMARY_COLUMNS_0003[7:]]


def upgrade() -> None:
    # Plain ADD COLUMN (nullable, no default): in place on SQLite and PostgreSQL.
    for name in COLUMNS:
        op.add_column("revolutions", sa.Column(name, sa.Float))
    op.drop_index("ix_revolutions_summary", table_name="revolutions")
    op.create_index("ix_revolutions_summary", "revolutions", SUMMARY_COLUMNS)


def downgrade() -> None:
    op.drop_index("ix_revolutions_summary", table_name="revolutions")
    op.create_index("ix_revolutions_summary", "revolutions", SUMMARY_COLUMNS_0003)
    for name in reversed(COLUMNS):
        op.drop_column("revolutions", name)  # SQLite >= 3.35: in place (no table rebuild)
