"""The job queue against the machine's real Redis and PostgreSQL, with real ``celery worker`` processes."""

from __future__ import annotations

import time

import pytest

from tests.support.store_schema import postgres_available
from tests.support.worker_process import ServiceStack, WorkerProcess, redis_available

pytestmark = pytest.mark.services


@pytest.fixture
def stack():
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    with ServiceStack() as s:
        yield s


def test_worker_runs_a_job_and_a_redelivery_is_a_no_op(stack, tmp_path):
    from workers.submit import enqueue, submit_job

    store, app = stack.store, stack.app
    with WorkerProcess(stack.env, "train", log_dir=tmp_path) as worker:
        job = submit_job(store, "retrain", {"motion": "gait"}, motion="gait", app=app)
        done = stack.wait(job.id)
        assert done.status == "succeeded", worker.log_tail()
        assert "verified trials" in done.result["skipped"]
        assert done.attempts == 1 and done.started and done.finished
        # the same job sent again (a duplicate delivery) is acknowledged without running twice
        enqueue("retrain", job.id, app=app)
        app.AsyncResult(job.id).get(timeout=60, propagate=False)
        time.sleep(0.5)
        again = store.jobs.get(job.id)
        assert (again.attempts, again.finished, again.result) == (1, done.finished, done.result)


def test_a_job_failing_on_bad_input_is_failed_not_retried(stack, tmp_path):
    from workers.submit import submit_job

    store, app = stack.store, stack.app
    with WorkerProcess(stack.env, "label", log_dir=tmp_path) as worker:
        job = submit_job(store, "label_trial", {"trial_id": "00000000-0000-0000-0000-000000000000"}, app=app)
        # The worker marks the job failed in the database, then raises, and only then does Celery store
        # FAILURE: wait for Celery's final state (the later of the two writes), never poll the earlier one
        # and read the other while the worker may still be between them.
        celery_result = app.AsyncResult(job.id)
        celery_result.get(timeout=120, propagate=False)
        assert celery_result.state == "FAILURE", worker.log_tail()
        done = store.jobs.get(job.id)
        assert done.status == "failed", worker.log_tail()
        assert "no trial" in done.error and done.attempts == 1
