"""The job queue against the machine's real Redis and PostgreSQL, with real ``celery worker`` processes."""

from __future__ import annotations

import time

import pytest

from models_store import open_store
from models_store.testing import postgres_available, postgres_schema
from workers.testing import WorkerProcess, redis_available, service_env, settings_from_env

pytestmark = pytest.mark.services


@pytest.fixture
def env():
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    with postgres_schema(prefix="w") as url:
        yield service_env(url, redis_db=5)


@pytest.fixture
def producer(env):
    from workers.app import create_app

    settings = settings_from_env(env)
    store = open_store(settings.database_url, settings=settings, install_default=False)
    app = create_app(settings)
    yield store, app
    app.close()


def wait_job(store, job_id: str, timeout: float = 120.0, until=("succeeded", "failed")):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = store.jobs.get(job_id)
        if job.status in until:
            return job
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} still {store.jobs.get(job_id).status} after {timeout}s")


def test_worker_runs_a_job_and_a_redelivery_is_a_no_op(env, producer, tmp_path):
    from workers.submit import enqueue, submit_job

    store, app = producer
    with WorkerProcess(env, "train", log_dir=tmp_path) as worker:
        job = submit_job(store, "retrain", {"motion": "gait"}, motion="gait", app=app)
        done = wait_job(store, job.id)
        assert done.status == "succeeded", worker.log_tail()
        assert "verified trials" in done.result["skipped"]
        assert done.attempts == 1 and done.started and done.finished
        # the same job sent again (a duplicate delivery) is acknowledged without running twice
        enqueue("retrain", job.id, app=app)
        app.AsyncResult(job.id).get(timeout=60, propagate=False)
        time.sleep(0.5)
        again = store.jobs.get(job.id)
        assert (again.attempts, again.finished, again.result) == (1, done.finished, done.result)


def test_a_job_failing_on_bad_input_is_failed_not_retried(env, producer, tmp_path):
    from workers.submit import submit_job

    store, app = producer
    with WorkerProcess(env, "label", log_dir=tmp_path) as worker:
        job = submit_job(store, "label_trial", {"trial_id": "00000000-0000-0000-0000-000000000000"}, app=app)
        done = wait_job(store, job.id)
        assert done.status == "failed", worker.log_tail()
        assert "no trial" in done.error and done.attempts == 1
        assert app.AsyncResult(job.id).state == "FAILURE"
