"""Retention on a real server: trials older than the retention period are erased by the sweep the beat
sends (run here by the stack's real Celery worker), each erasure audit-logged, and the database does not
grow from one retention cycle to the next."""

from __future__ import annotations

import time
from datetime import timedelta

import pytest
import sqlalchemy as sa

from models_store.db import utcnow
from models_store.schema import trials
from tests.security.conftest import problem, upload_and_wait

pytestmark = pytest.mark.services


def _backdate(stack, trial_ids: list[str], days: float) -> None:
    with stack.store.engine.begin() as conn:
        conn.execute(trials.update().where(trials.c.id.in_(trial_ids))
                     .values(created=utcnow() - timedelta(days=days)))


def _sweep(stack, days: float, gone: list[str], timeout: float = 60) -> None:
    """Send the beat's task to the stack's worker and wait until ``gone`` are erased."""
    from workers.app import create_app

    app = create_app(stack.settings)
    try:
        app.send_task("mocaplabel.purge_trials", kwargs={"older_than_days": days},
                      queue=stack.settings.label_queue)
        deadline = time.monotonic() + timeout
        while True:
            with stack.store.engine.connect() as conn:
                left = conn.execute(sa.select(sa.func.count()).where(trials.c.id.in_(gone))).scalar()
            if left == 0:
                return
            assert time.monotonic() < deadline, f"{left} expired trials still stored:\n{stack.log('worker')}"
            time.sleep(0.3)
    finally:
        app.close()


def _store_bytes(stack) -> int:
    with stack.store.engine.connect() as conn:
        return sum(
            conn.execute(sa.text(f"SELECT pg_total_relation_size('{t}')")).scalar()
            for t in ("trials", "jobs", "audit_log")
        )


def test_the_beat_schedules_the_sweep_only_with_a_retention_period(stack):
    from workers.app import retrain_schedule

    keep_all = stack.settings.model_copy(update={"retention_days": 0.0, "audit_retention_days": 0.0})
    assert "purge-trials" not in retrain_schedule(keep_all)  # both periods 0: keep for ever
    assert stack.settings.audit_retention_days == 6 * 365.0  # the audit log is bounded by default
    for update in ({"retention_days": 30.0}, {"retention_days": 0.0, "audit_retention_days": 400.0}):
        on = stack.settings.model_copy(update={**update, "retention_interval": 600.0})
        entry = retrain_schedule(on)["purge-trials"]
        assert entry["task"] == "mocaplabel.purge_trials" and entry["schedule"] == 600.0


def test_audit_entries_older_than_their_period_are_deleted_by_the_sweep(stack, clinic_a, capture):
    from models_store.schema import audit_log

    tid = upload_and_wait(stack, clinic_a, capture)["result"]["trial_id"]
    with stack.store.engine.begin() as conn:
        ids = conn.execute(sa.select(audit_log.c.id).where(audit_log.c.target == tid)).scalars().all()
        assert ids, "the upload was audit-logged"
        conn.execute(audit_log.update().where(audit_log.c.id.in_(ids))
                     .values(created=utcnow() - timedelta(days=800)))
    from models_store import retention
    from models_store.audit import SYSTEM_PRINCIPAL

    stack.store.audit.record(SYSTEM_PRINCIPAL, "trial.checked", tid)  # a recent entry on the same trial
    done = retention.purge(stack.store, 0, audit_days=730)
    assert done["audit_deleted"] >= len(ids) and done["erased"] == 0
    with stack.store.engine.connect() as conn:
        assert conn.execute(sa.select(sa.func.count()).where(audit_log.c.id.in_(ids))).scalar() == 0
        left = conn.execute(sa.select(audit_log.c.action).where(audit_log.c.target == tid)).scalars().all()
    assert left == ["trial.checked"]
    assert clinic_a.get(f"/v1/trials/{tid}").status_code == 200  # the trial itself is kept
    assert retention.purge(stack.store, 0, audit_days=0)["audit_deleted"] == 0  # 0: keep for ever


def test_expired_trials_are_erased_audited_and_the_database_stays_bounded(stack, clinic_a, capture):
    sizes = []
    for _cycle in range(2):
        old = [upload_and_wait(stack, clinic_a, capture)["result"]["trial_id"] for _ in range(4)]
        _backdate(stack, old, days=45)
        fresh = upload_and_wait(stack, clinic_a, capture)["result"]["trial_id"]
        _sweep(stack, 30, old)
        for tid in old:
            problem(clinic_a.get(f"/v1/trials/{tid}"), 404)
        assert clinic_a.get(f"/v1/trials/{fresh}/labelled.c3d").status_code == 200
        entries = stack.admin.get("/v1/audit", params={"action": "trial.purge"}).json()
        purged = {e["target"]: e for e in entries}
        for tid in old:
            assert purged[tid]["key_name"] == "system" and purged[tid]["detail"]["clinic"] == "clinic-a"
        _backdate(stack, [fresh], days=45)
        _sweep(stack, 30, [fresh])
        sizes.append(_store_bytes(stack))
    # the freed space is reused: a second cycle of the same load does not grow the tables
    assert sizes[1] <= sizes[0] * 1.25 + 256 * 1024, sizes
