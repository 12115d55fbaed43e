"""Jobs can be cancelled: ``cancelled`` joins the allowed job states.

Revision ID: 0004_job_cancelled
Revises: 0003_security
Create Date: 2026-12-21
"""

from __future__ import annotations

from alembic import op

revision = "0004_job_cancelled"
down_revision = "0003_security"
branch_labels = None
depends_on = None

_OLD = "status IN ('queued', 'running', 'succeeded', 'failed')"
_NEW = "status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')"


def upgrade() -> None:
    with op.batch_alter_table("jobs") as batch:
        batch.drop_constraint("ck_jobs_status", type_="check")
        batch.create_check_constraint("ck_jobs_status", _NEW)


def downgrade() -> None:
    op.execute("UPDATE jobs SET status = 'failed' WHERE status = 'cancelled'")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_constraint("ck_jobs_status", type_="check")
        batch.create_check_constraint("ck_jobs_status", _OLD)
