"""Jobs, trials, API keys and locks in the store (SQLite and the real PostgreSQL)."""

from __future__ import annotations

import threading
import uuid

import pytest

from models_store import LockHeldError, NotFoundError, StoreError, open_store
from models_store.errors import TrialBusyError


def test_job_lifecycle_is_idempotent(store):
    job = store.jobs.create("label_trial", {"trial_id": "t"}, motion="gait")
    assert (job.status, job.progress, job.attempts, job.started) == ("queued", 0.0, 0, None)
    first = store.jobs.start(job.id, worker="w1")
    assert (first.status, first.attempts, first.worker) == ("running", 1, "w1")
    store.jobs.update_progress(job.id, 0.5, "half")
    assert (store.jobs.get(job.id).progress, store.jobs.get(job.id).message) == (0.5, "half")
    again = store.jobs.start(job.id, worker="w2")  # a redelivery after a crash
    assert again.attempts == 2 and again.started == first.started
    assert store.jobs.succeed(job.id, {"ok": 1}) is True
    assert store.jobs.succeed(job.id, {"ok": 2}) is False  # the first outcome stays
    assert store.jobs.fail(job.id, "late failure") is False
    done = store.jobs.get(job.id)
    assert (done.status, done.result, done.progress, done.error) == ("succeeded", {"ok": 1}, 1.0, None)
    assert done.finished is not None and done.done
    assert store.jobs.start(job.id) is None  # finished: a worker must not run it again
    store.jobs.update_progress(job.id, 0.1)
    assert store.jobs.get(job.id).progress == 1.0
    with pytest.raises(NotFoundError):
        store.jobs.get(str(uuid.uuid4()))
    with pytest.raises(NotFoundError):
        store.jobs.start(str(uuid.uuid4()))


def test_job_failure_and_chosen_id(store):
    jid = str(uuid.uuid4())
    job = store.jobs.create("train", {"motion": "gait"}, job_id=jid)
    assert job.id == jid and store.jobs.create("train", {}, job_id=jid).params == {"motion": "gait"}
    store.jobs.start(jid)
    assert store.jobs.fail(jid, "trial lacks markers RASI") is True
    assert store.jobs.succeed(jid, {}) is False
    job = store.jobs.get(jid)
    assert (job.status, job.error) == ("failed", "trial lacks markers RASI")
    assert [j.id for j in store.jobs.list(status="failed")] == [jid]


def test_concurrent_finishers_record_one_outcome(store):
    job = store.jobs.create("label_trial", {})
    store.jobs.start(job.id)
    wins = []
    threads = [
        threading.Thread(target=lambda i=i: wins.append(store.jobs.succeed(job.id, {"by": i})))
        for i in range(8)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(wins) == [False] * 7 + [True]


def test_checkpoints_never_move_backwards(store):
    job = store.jobs.create("mine", {})
    assert store.jobs.load_checkpoint(job.id) is None
    store.jobs.save_checkpoint(job.id, 1, {"population": [1, 2]})
    store.jobs.save_checkpoint(job.id, 2, {"population": [3]})
    store.jobs.save_checkpoint(job.id, 1, {"population": ["stale"]})  # a late, stale writer
    assert store.jobs.load_checkpoint(job.id) == (2, {"population": [3]})


def test_trials_upload_label_verify(store):
    t = store.trials.create("gait", "walk 01.c3d", b"C3D-bytes")
    assert (t.status, t.verified, t.has_labelled, t.original_name) == (
        "uploaded",
        False,
        False,
        "walk 01.c3d",
    )
    assert store.trials.input_bytes(t.id) == b"C3D-bytes"
    assert store.trials.labelled_bytes(t.id) is None
    with pytest.raises(StoreError, match="not labelled yet"):
        store.trials.verify(t.id)
    store.trials.set_labelled(t.id, b"labelled", {"markers": ["A"]}, model_version=None, job_id=None)
    t2 = store.trials.create("gait", "walk 02.c3d", b"other")
    store.trials.create("running", "run.trc", b"trc")
    v = store.trials.verify(t.id)
    assert v.verified and not v.corrected and v.verified_at is not None
    store.trials.verify(t2.id, corrected_c3d=b"fixed by the clinic")
    assert [x.id for x in store.trials.list_verified("gait")] == [t.id, t2.id]
    assert store.trials.list_verified("running") == []
    assert store.trials.ground_truth_bytes(t.id) == b"labelled"
    assert store.trials.ground_truth_bytes(t2.id) == b"fixed by the clinic"
    assert store.trials.get(t2.id).corrected
    assert store.trials.get(t.id).report == {"markers": ["A"]}
    with pytest.raises(NotFoundError):
        store.trials.get(str(uuid.uuid4()))


def test_verify_with_a_report_is_refused_while_labelling_or_after_a_change(store):
    """The report recording a clinic's file is written with the file, never under a label job that would
    overwrite it, and never over a trial that changed since the report was built from it."""
    t = store.trials.create("gait", "walk 03.c3d", b"C3D-bytes")
    job = store.jobs.create("label", {"trial_id": t.id}, motion="gait")
    store.trials.set_failed(t.id, {"error": "first try"}, job_id=job.id)  # a retry is queued on it
    report = {"error": "first try", "corrected_files": [{"file": "fixed.c3d"}]}
    with pytest.raises(TrialBusyError, match="being labelled"):
        store.trials.verify(t.id, b"fixed", report, expect_status="failed")
    assert not store.trials.get(t.id).verified and store.trials.ground_truth_bytes(t.id) is None
    assert store.jobs.fail(job.id, "crashed")
    with pytest.raises(TrialBusyError, match="now failed"):
        store.trials.verify(t.id, b"fixed", report, expect_status="uploaded")
    v = store.trials.verify(t.id, b"fixed", report, expect_status="failed")
    assert v.verified and v.corrected and v.report == report
    assert store.trials.ground_truth_bytes(t.id) == b"fixed"


def test_api_keys_hashed_verified_revoked(store):
    rec, key = store.api_keys.create("clinic A", clinic="clinic-a")
    assert key.startswith("mcl_") and len(key) > 40
    assert store.api_keys.verify(key).name == "clinic A"
    assert (store.api_keys.verify(key).clinic, store.api_keys.verify(key).is_admin) == ("clinic-a", False)
    assert store.api_keys.verify(key + "x") is None and store.api_keys.verify("") is None
    from models_store.schema import api_keys

    with store.engine.connect() as conn:
        stored = conn.execute(api_keys.select()).first()
    assert key not in str(tuple(stored))  # only the hash is kept
    store.api_keys.revoke(rec.id)
    assert store.api_keys.verify(key) is None
    with pytest.raises(NotFoundError):
        store.api_keys.revoke(999)


def test_locks_exclusive_and_expiring(store):
    token = store.locks.acquire("retrain:gait", ttl=60)
    assert token and store.locks.acquire("retrain:gait", ttl=60) is None
    with pytest.raises(LockHeldError), store.locks.hold("retrain:gait", ttl=60):
        pass
    assert store.locks.acquire("retrain:running", ttl=60)  # other names are independent
    store.locks.release("retrain:gait", token)
    with store.locks.hold("retrain:gait", ttl=60):
        assert store.locks.holder("retrain:gait")
    assert store.locks.holder("retrain:gait") is None
    stale = store.locks.acquire("retrain:squat", ttl=-1)  # a holder that crashed long ago
    assert stale and store.locks.acquire("retrain:squat", ttl=60) not in (None, stale)


def test_stale_jobs_are_claimed_once(store):
    fresh = store.jobs.create("label_trial", {})
    lost = store.jobs.create("label_trial", {})
    store.jobs.start(lost.id)
    done = store.jobs.create("label_trial", {})
    store.jobs.start(done.id)
    store.jobs.succeed(done.id, {})
    from models_store.schema import jobs

    old = lost.created.replace(year=lost.created.year - 1)
    with store.engine.begin() as conn:
        conn.execute(jobs.update().where(jobs.c.id.in_([lost.id, done.id])).values(heartbeat=old))
    (claimed,) = store.jobs.claim_stale(older_than=60)
    assert (claimed.id, claimed.status, claimed.attempts) == (lost.id, "queued", 1)
    assert store.jobs.start(lost.id, stale_after=60).attempts == 2  # the next delivery takes it at once
    assert store.jobs.claim_stale(older_than=60) == []  # not sent twice in one period
    assert store.jobs.get(fresh.id).heartbeat is not None


def test_upgrade_from_the_first_revision_keeps_jobs(tmp_path):
    from alembic import command

    from models_store.db import alembic_config, create_engine, current_revision, head_revision, migrate

    engine = create_engine(f"sqlite:///{tmp_path / 'old.db'}")
    with engine.begin() as conn:
        command.upgrade(alembic_config(conn), "0001")
        conn.exec_driver_sql(
            "INSERT INTO jobs (id, kind, status, params, created, attempts) "
            "VALUES ('11111111-1111-1111-1111-111111111111', 'train', 'queued', '{}', "
            "'2025-01-01 00:00:00', 0)"
        )
    assert current_revision(engine) == "0001"
    migrate(engine)
    assert current_revision(engine) == head_revision() != "0001"
    store = open_store(str(engine.url), install_default=False)
    job = store.jobs.get("11111111-1111-1111-1111-111111111111")
    assert job.status == "queued" and job.heartbeat == job.created


def test_a_live_running_job_is_not_taken_over(store):
    from models_store import JobBusyError
    from models_store.schema import jobs

    job = store.jobs.create("label_trial", {})
    store.jobs.start(job.id, worker="a", stale_after=60)
    with pytest.raises(JobBusyError, match="running on a"):
        store.jobs.start(job.id, worker="b", stale_after=60)  # a duplicate message while "a" is alive
    with store.engine.begin() as conn:  # "a" died: its heartbeat stops
        conn.execute(jobs.update().values(heartbeat=job.created.replace(year=job.created.year - 1)))
    taken = store.jobs.start(job.id, worker="b", stale_after=60)
    assert (taken.worker, taken.attempts) == ("b", 2)
