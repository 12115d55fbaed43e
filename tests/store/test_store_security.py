"""The store's side of clinics, roles, erasure and the audit log, on SQLite and the machine's PostgreSQL."""

from __future__ import annotations

import uuid
from datetime import timedelta

import pytest
import sqlalchemy as sa

from models_store import open_store
from models_store.audit import Principal
from models_store.db import utcnow
from models_store.errors import InvalidNameError
from models_store.schema import jobs, trials


def test_a_key_is_a_clinic_key_or_an_admin_key(store):
    with pytest.raises(InvalidNameError):
        store.api_keys.create("nobody")  # no rights by default
    with pytest.raises(InvalidNameError):
        store.api_keys.create("both", clinic="a", admin=True)
    with pytest.raises(InvalidNameError):
        store.api_keys.create("bad", clinic="Clinic A; DROP")
    _rec, key = store.api_keys.create("ops", admin=True)
    who = store.api_keys.verify(key)
    assert who.is_admin and who.clinic is None and who.role == "admin"
    assert [k.role for k in store.api_keys.list()] == ["admin"]


def test_erasing_a_trial_removes_its_bytes_and_jobs_and_nothing_else(store):
    a = store.trials.create("gait", "a.c3d", b"A" * 1000, clinic="clinic-a")
    b = store.trials.create("gait", "b.c3d", b"B" * 1000, clinic="clinic-b")
    job = store.jobs.create("label_trial", {"trial_id": a.id}, clinic="clinic-a")
    store.trials.set_labelled(a.id, b"L" * 10, {"markers": []}, None, job_id=job.id)
    assert store.trials.delete(a.id) is True
    assert store.trials.delete(a.id) is False
    with store.engine.connect() as conn:
        assert conn.execute(sa.select(trials.c.id)).scalars().all() == [b.id]
        assert conn.execute(sa.select(jobs.c.id).where(jobs.c.id == job.id)).first() is None
    assert store.trials.get(b.id).clinic == "clinic-b"


def test_older_than_lists_only_expired_trials(store):
    old = store.trials.create("gait", "old.c3d", b"x", clinic="c")
    new = store.trials.create("gait", "new.c3d", b"y", clinic="c")
    with store.engine.begin() as conn:
        forty_days_ago = utcnow() - timedelta(days=40)
        conn.execute(trials.update().where(trials.c.id == old.id).values(created=forty_days_ago))
    got = store.trials.older_than(utcnow() - timedelta(days=30))
    assert [t[0] for t in got] == [old.id] and new.id not in {t[0] for t in got}


def test_audit_log_records_who_did_what(store):
    who = Principal("front-desk", "clinic-a", False)
    store.audit.record(who, "trial.delete", "t1", {"job": "j1"})
    store.audit.record(Principal("ops", None, True), "model.promote", "gait/v2")
    entries = store.audit.list()
    assert [e.action for e in entries] == ["model.promote", "trial.delete"]  # newest first
    assert (entries[1].key_name, entries[1].clinic, entries[1].target) == ("front-desk", "clinic-a", "t1")
    assert [e.action for e in store.audit.list(action="trial.")] == ["trial.delete"]
    assert [e.target for e in store.audit.list(clinic="clinic-a")] == ["t1"]
    assert store.audit.list(before_id=entries[1].id) == []


def test_audit_purge_deletes_only_old_entries_in_batches(store):
    from models_store.schema import audit_log

    who = Principal("ops", None, True)
    for i in range(7):
        store.audit.record(who, "trial.upload", f"t{i}")
    with store.engine.begin() as conn:
        conn.execute(audit_log.update().where(audit_log.c.target.in_([f"t{i}" for i in range(5)]))
                     .values(created=utcnow() - timedelta(days=400)))
    assert store.audit.purge(0) == 0  # 0: keep for ever
    assert store.audit.purge(365, batch=2) == 5  # three batches: 2 + 2 + 1
    assert sorted(e.target for e in store.audit.list()) == ["t5", "t6"]


def test_upgrade_from_0002_gives_old_keys_and_records_the_default_clinic(tmp_path):
    """A database made before clinics existed: its keys keep working, as keys of clinic 'default' (never
    admin), and keep seeing the trials and jobs they stored."""
    from alembic import command

    from models_store.apikeys import _hash
    from models_store.db import alembic_config, create_engine, current_revision, head_revision, migrate

    engine = create_engine(f"sqlite:///{tmp_path / 'old.db'}")
    tid, jid = str(uuid.uuid4()), str(uuid.uuid4())
    with engine.begin() as conn:
        command.upgrade(alembic_config(conn), "0002")
        conn.exec_driver_sql(
            "INSERT INTO api_keys (name, key_sha256, created, revoked) "
            f"VALUES ('old', '{_hash('mcl_old')}', '2025-01-01 00:00:00', 0)"
        )
        conn.exec_driver_sql("INSERT INTO motion_types (name, description, created) VALUES ('gait', '', "
                             "'2025-01-01 00:00:00')")
        conn.exec_driver_sql(
            "INSERT INTO trials (id, motion, original_name, input_data, input_sha256, status, verified, "
            f"corrected, created) VALUES ('{tid}', 'gait', 'x.c3d', X'00', '0', 'uploaded', 0, 0, "
            "'2025-01-01 00:00:00')"
        )
        conn.exec_driver_sql(
            "INSERT INTO jobs (id, kind, status, params, created, attempts) "
            f"VALUES ('{jid}', 'label_trial', 'queued', '{{}}', '2025-01-01 00:00:00', 0)"
        )
    migrate(engine)
    assert current_revision(engine) == head_revision()
    store = open_store(str(engine.url), install_default=False)
    key = store.api_keys.verify("mcl_old")
    assert (key.name, key.clinic, key.is_admin) == ("old", "default", False)
    assert store.trials.get(tid).clinic == "default" and store.jobs.get(jid).clinic == "default"


def test_purge_erases_expired_trials_audits_each_and_compacts(store):
    from models_store import retention

    old = [store.trials.create("gait", f"old{i}.c3d", bytes(200_000), clinic="c").id for i in range(5)]
    keep = store.trials.create("gait", "new.c3d", b"y", clinic="c").id
    with store.engine.begin() as conn:
        conn.execute(trials.update().where(trials.c.id.in_(old)).values(created=utcnow() - timedelta(days=9)))
    assert retention.purge(store, 0) == {"erased": 0, "audit_deleted": 0, "compacted": False}  # 0: keep
    assert retention.purge(store, 10)["erased"] == 0
    size = _file_size(store)
    res = retention.purge(store, 7, batch=2)  # three batches
    assert res == {"erased": 5, "audit_deleted": 0, "compacted": True}
    assert [t.id for t in store.trials.list()] == [keep]
    purged = store.audit.list(action="trial.purge")
    assert sorted(e.target for e in purged) == sorted(old) and {e.key_name for e in purged} == {"system"}
    if size is not None:
        assert _file_size(store) < size - 500_000  # SQLite gave the pages back


def _file_size(store) -> int | None:
    if store.engine.dialect.name != "sqlite":
        return None
    from pathlib import Path

    db = Path(store.engine.url.database)
    wal = db.with_name(db.name + "-wal")
    return db.stat().st_size + (wal.stat().st_size if wal.exists() else 0)  # the issue: 290 MB + 135 MB WAL
