"""Trials record the marker model they were labelled for (the upload's ``marker_model`` field, issue 15).

Revision ID: 0005_trial_marker_model
Revises: 0004_job_cancelled
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005_trial_marker_model"
down_revision = "0004_job_cancelled"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # NULL for trials uploaded before: their version's own marker model is the one they used
    with op.batch_alter_table("trials") as batch:
        batch.add_column(sa.Column("marker_model", sa.String(128), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("trials") as batch:
        batch.drop_column("marker_model")
