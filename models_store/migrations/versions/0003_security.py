"""Clinics, roles, the evaluation gate and the audit log.

- ``api_keys.clinic`` / ``api_keys.is_admin``: a key belongs to one clinic or is an admin key. Keys made
  before this revision had no owner: they become keys of the clinic ``default`` (never admin: an upgrade
  must not widen anyone's rights), and so do the trials and jobs stored before it, so an old key keeps
  seeing exactly what it saw.
- ``trials.clinic`` / ``jobs.clinic``: the owner; NULL for what an admin key or the system created.
- ``evaluations``: every gate evaluation of a candidate beside production on the held validation set.
- ``audit_log``: who (key name, clinic) did what (action) to which target, when.

Revision ID: 0003_security
Revises: 0002
Create Date: 2026-12-21
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003_security"
down_revision = "0002"
branch_labels = None
depends_on = None

TS = sa.DateTime(timezone=True)
LEGACY_CLINIC = "default"


def upgrade() -> None:
    with op.batch_alter_table("api_keys") as batch:
        batch.add_column(sa.Column("clinic", sa.String(64), nullable=True))
        batch.add_column(sa.Column("is_admin", sa.Boolean, nullable=False, server_default=sa.false()))
    with op.batch_alter_table("trials") as batch:
        batch.add_column(sa.Column("clinic", sa.String(64), nullable=True))
        batch.create_index("ix_trials_clinic_created", ["clinic", "created"])
    with op.batch_alter_table("jobs") as batch:
        batch.add_column(sa.Column("clinic", sa.String(64), nullable=True))
    for table in ("api_keys", "trials", "jobs"):
        op.execute(
            sa.text(f"UPDATE {table} SET clinic = :c WHERE clinic IS NULL").bindparams(c=LEGACY_CLINIC)
        )
    op.create_index("ix_trials_created", "trials", ["created"])
    op.create_table(
        "evaluations",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("motion", sa.String(64), nullable=False),
        sa.Column("version", sa.Integer, nullable=False),
        sa.Column("production_version", sa.Integer, nullable=True),
        sa.Column("validation", sa.JSON, nullable=False),
        sa.Column("candidate_metrics", sa.JSON, nullable=False),
        sa.Column("production_metrics", sa.JSON, nullable=True),
        sa.Column("passed", sa.Boolean, nullable=False),
        sa.Column("rule", sa.Text, nullable=False),
        sa.Column("forced", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("by", sa.String(160), nullable=False),
        sa.Column("created", TS, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_evaluations"),
    )
    op.create_index("ix_evaluations_motion_version", "evaluations", ["motion", "version"])
    op.create_table(
        "audit_log",
        sa.Column("id", sa.Integer, autoincrement=True, nullable=False),
        sa.Column("created", TS, nullable=False),
        sa.Column("key_name", sa.String(128), nullable=False),
        sa.Column("clinic", sa.String(64), nullable=True),
        sa.Column("is_admin", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("action", sa.String(64), nullable=False),
        sa.Column("target", sa.String(160), nullable=False),
        sa.Column("detail", sa.JSON, nullable=False),
        sa.PrimaryKeyConstraint("id", name="pk_audit_log"),
    )
    op.create_index("ix_audit_log_created", "audit_log", ["created"])


def downgrade() -> None:
    op.drop_index("ix_audit_log_created", "audit_log")
    op.drop_table("audit_log")
    op.drop_index("ix_evaluations_motion_version", "evaluations")
    op.drop_table("evaluations")
    op.drop_index("ix_trials_created", "trials")
    with op.batch_alter_table("jobs") as batch:
        batch.drop_column("clinic")
    with op.batch_alter_table("trials") as batch:
        batch.drop_index("ix_trials_clinic_created")
        batch.drop_column("clinic")
    with op.batch_alter_table("api_keys") as batch:
        batch.drop_column("is_admin")
        batch.drop_column("clinic")
