"""Job heartbeat: the last sign of life of a job (created, started, progress, periodic touch), so jobs
whose worker or message was lost can be found and sent again on any broker.

Revision ID: 0002
Revises: 0001
Create Date: 2025-01-02
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("heartbeat", sa.DateTime(timezone=True), nullable=True))
    op.execute("UPDATE jobs SET heartbeat = COALESCE(started, created)")
    op.create_index("ix_jobs_status_heartbeat", "jobs", ["status", "heartbeat"])


def downgrade() -> None:
    op.drop_index("ix_jobs_status_heartbeat", "jobs")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("heartbeat")
