"""The database schema of the whole service (SQLAlchemy Core tables).

The tables are created by the Alembic history in ``migrations/``; this module describes the same tables so
queries can be written against them. Change both together: a new migration, then the table here.

Timestamps are UTC. Ids of jobs and trials are UUID strings (portable across SQLite and PostgreSQL).
"""

from __future__ import annotations

import sqlalchemy as sa

metadata = sa.MetaData(
    naming_convention={
        "ix": "ix_%(column_0_label)s",
        "uq": "uq_%(table_name)s_%(column_0_name)s",
        "ck": "ck_%(table_name)s_%(constraint_name)s",
        "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
        "pk": "pk_%(table_name)s",
    }
)

motion_types = sa.Table(
    "motion_types",
    metadata,
    sa.Column("name", sa.String(64), primary_key=True),
    sa.Column("description", sa.Text, nullable=False, server_default=""),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False),
)

# Content-addressed: one row per distinct artifact. ``data`` is NULL when the bytes live in the shared
# artifact directory (``location`` is then the path relative to it).
artifacts = sa.Table(
    "artifacts",
    metadata,
    sa.Column("sha256", sa.String(64), primary_key=True),
    sa.Column("size", sa.BigInteger, nullable=False),
    sa.Column("data", sa.LargeBinary, nullable=True),
    sa.Column("location", sa.String(512), nullable=True),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False),
)

# Immutable once inserted. (motion, version) is unique: two concurrent registrations cannot both get
# the same number; the loser retries with the next one. ``source_job_id`` is unique too, so a training
# job delivered twice registers once.
model_versions = sa.Table(
    "model_versions",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("motion", sa.String(64), sa.ForeignKey("motion_types.name"), nullable=False),
    sa.Column("version", sa.Integer, nullable=False),
    sa.Column("marker_model", sa.String(128), nullable=False),
    sa.Column("params", sa.JSON, nullable=False),
    sa.Column("training_files", sa.JSON, nullable=False),
    sa.Column("code_version", sa.String(64), nullable=False),
    sa.Column("metrics", sa.JSON, nullable=False),
    sa.Column("parent_version", sa.Integer, nullable=True),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False),
    sa.Column("artifact_sha256", sa.String(64), sa.ForeignKey("artifacts.sha256"), nullable=False),
    sa.Column("artifact_size", sa.BigInteger, nullable=False),
    sa.Column("source_job_id", sa.String(36), nullable=True, unique=True),
    sa.Column("note", sa.Text, nullable=False, server_default=""),
    sa.UniqueConstraint("motion", "version", name="uq_model_versions_motion_version"),
)

aliases = sa.Table(
    "aliases",
    metadata,
    sa.Column("motion", sa.String(64), primary_key=True),
    sa.Column("name", sa.String(32), primary_key=True),
    sa.Column("version", sa.Integer, nullable=False),
    sa.Column("updated", sa.DateTime(timezone=True), nullable=False),
    sa.ForeignKeyConstraint(
        ["motion", "version"],
        ["model_versions.motion", "model_versions.version"],
        name="fk_aliases_motion_version_model_versions",
    ),
)

# Append-only history of alias moves: what rollback walks back, and the audit trail of why.
alias_events = sa.Table(
    "alias_events",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("motion", sa.String(64), nullable=False, index=True),
    sa.Column("name", sa.String(32), nullable=False),
    sa.Column("action", sa.String(16), nullable=False),  # promote | rollback
    sa.Column("from_version", sa.Integer, nullable=True),
    sa.Column("to_version", sa.Integer, nullable=False),
    sa.Column("reason", sa.JSON, nullable=False),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False),
)

jobs = sa.Table(
    "jobs",
    metadata,
    sa.Column("id", sa.String(36), primary_key=True),
    sa.Column("kind", sa.String(32), nullable=False),
    sa.Column("status", sa.String(16), nullable=False, index=True),
    sa.Column("progress", sa.Float, nullable=False, server_default="0"),
    sa.Column("message", sa.Text, nullable=False, server_default=""),
    sa.Column("motion", sa.String(64), nullable=True),
    sa.Column("params", sa.JSON, nullable=False),
    sa.Column("result", sa.JSON, nullable=True),
    sa.Column("error", sa.Text, nullable=True),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False),
    sa.Column("started", sa.DateTime(timezone=True), nullable=True),
    sa.Column("finished", sa.DateTime(timezone=True), nullable=True),
    sa.Column("attempts", sa.Integer, nullable=False, server_default="0"),
    sa.Column("worker", sa.String(255), nullable=True),
    sa.Column("heartbeat", sa.DateTime(timezone=True), nullable=True),  # migration 0002
    sa.Column("clinic", sa.String(64), nullable=True),  # owner (0003); NULL: an admin's or the system's
    sa.CheckConstraint("status IN ('queued', 'running', 'succeeded', 'failed', 'cancelled')", name="status"),
    sa.Index("ix_jobs_status_heartbeat", "status", "heartbeat"),
)

# One row per long job that can resume: the state after its last completed step (a GA generation).
job_checkpoints = sa.Table(
    "job_checkpoints",
    metadata,
    sa.Column("job_id", sa.String(36), sa.ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True),
    sa.Column("step", sa.Integer, nullable=False),
    sa.Column("state", sa.LargeBinary, nullable=False),
    sa.Column("updated", sa.DateTime(timezone=True), nullable=False),
)

trials = sa.Table(
    "trials",
    metadata,
    sa.Column("id", sa.String(36), primary_key=True),
    sa.Column("motion", sa.String(64), sa.ForeignKey("motion_types.name"), nullable=False, index=True),
    sa.Column("original_name", sa.String(255), nullable=False),
    sa.Column("input_data", sa.LargeBinary, nullable=False),
    sa.Column("input_sha256", sa.String(64), nullable=False),
    sa.Column("labelled_c3d", sa.LargeBinary, nullable=True),
    sa.Column("corrected_c3d", sa.LargeBinary, nullable=True),
    sa.Column("report", sa.JSON, nullable=True),
    sa.Column("status", sa.String(16), nullable=False),  # uploaded | labelled | failed
    sa.Column("model_version", sa.Integer, nullable=True),
    sa.Column("marker_model", sa.String(128), nullable=True),  # 0005: the version's marker model
    sa.Column("job_id", sa.String(36), nullable=True),
    sa.Column("verified", sa.Boolean, nullable=False, server_default=sa.false()),
    sa.Column("corrected", sa.Boolean, nullable=False, server_default=sa.false()),
    sa.Column("verified_at", sa.DateTime(timezone=True), nullable=True),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False, index=True),
    sa.Column("clinic", sa.String(64), nullable=True),  # owner (0003); NULL: uploaded with an admin key
    sa.Index("ix_trials_clinic_created", "clinic", "created"),
)

api_keys = sa.Table(
    "api_keys",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("name", sa.String(128), nullable=False),
    sa.Column("key_sha256", sa.String(64), nullable=False, unique=True),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False),
    sa.Column("revoked", sa.Boolean, nullable=False, server_default=sa.false()),
    sa.Column("clinic", sa.String(64), nullable=True),  # 0003: the clinic a key acts for (None: admin)
    sa.Column("is_admin", sa.Boolean, nullable=False, server_default=sa.false()),
)

# The evaluation gate (0003): a candidate's FA/FO/missed on the held validation set beside production's,
# on the same corrupted frames; a promotion to production needs one that passed, or an admin's recorded force.
evaluations = sa.Table(
    "evaluations",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("motion", sa.String(64), nullable=False),
    sa.Column("version", sa.Integer, nullable=False),
    sa.Column("production_version", sa.Integer, nullable=True),
    sa.Column("validation", sa.JSON, nullable=False),  # files, their sha256, frames, corruption
    sa.Column("candidate_metrics", sa.JSON, nullable=False),
    sa.Column("production_metrics", sa.JSON, nullable=True),
    sa.Column("passed", sa.Boolean, nullable=False),
    sa.Column("rule", sa.Text, nullable=False),
    sa.Column("forced", sa.Boolean, nullable=False, server_default=sa.false()),
    sa.Column("by", sa.String(160), nullable=False),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False),
    sa.Index("ix_evaluations_motion_version", "motion", "version"),
)

# Who did what to models and trials (0003). Append-only; readable by admins (GET /v1/audit).
audit_log = sa.Table(
    "audit_log",
    metadata,
    sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
    sa.Column("created", sa.DateTime(timezone=True), nullable=False, index=True),
    sa.Column("key_name", sa.String(128), nullable=False),
    sa.Column("clinic", sa.String(64), nullable=True),
    sa.Column("is_admin", sa.Boolean, nullable=False, server_default=sa.false()),
    sa.Column("action", sa.String(64), nullable=False),
    sa.Column("target", sa.String(160), nullable=False),
    sa.Column("detail", sa.JSON, nullable=False),
)

# Leases: a named lock held until released or until ``expires`` passes (so a crashed holder frees it).
locks = sa.Table(
    "locks",
    metadata,
    sa.Column("name", sa.String(128), primary_key=True),
    sa.Column("holder", sa.String(128), nullable=False),
    sa.Column("acquired", sa.DateTime(timezone=True), nullable=False),
    sa.Column("expires", sa.DateTime(timezone=True), nullable=False),
)
