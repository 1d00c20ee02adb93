"""Per-revolution uncertainty, noise, misfit, pressure and temperature columns on revolutions.

``fz_sd_n``, ``fx_sd_n``: 1-sigma uncertainty of the forces, N (for ``fused`` the
inverse-variance fused sd, for smoothed rows the smoother's posterior sd); ``noise_ue``:
the strain noise level measured from the data, microstrain rms; ``misfit``: the reduced
chi-square of the fit residual against that noise; ``pressure_pa``: the inflation pressure
the estimate used, Pa (gauge); ``temperature_c``: the node temperature beside it, degrees
Celsius. All nullable (rows of older revisions have none).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

COLUMNS = ("fz_sd_n", "fx_sd_n", "noise_ue", "misfit", "pressure_pa", "temperature_c")


def upgrade() -> None:
    # Plain ADD COLUMN (nullable, no default): supported in place by SQLite and PostgreSQL.
    for name in COLUMNS:
        op.add_column("revolutions", sa.Column(name, sa.Float))


def downgrade() -> None:
    with op.batch_alter_table("revolutions") as batch:
        for name in reversed(COLUMNS):
            batch.drop_column(name)
