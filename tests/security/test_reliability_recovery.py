"""kill -9 of a worker mid-job, with the shipped recovery settings (not the shortened ones other queue
tests use), against real Celery worker processes on the machine's PostgreSQL and Redis: the job runs again
within 60 s and is done exactly once; every other job is done once."""

from __future__ import annotations

import time

import pytest

from tests.conftest import data_path
from tests.support.api_stack import unlabelled_capture
from tests.support.store_schema import postgres_available
from tests.support.worker_process import ServiceStack, WorkerProcess, redis_available

pytestmark = pytest.mark.services


@pytest.fixture
def stack():
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    from models_store.settings import Settings

    d = Settings.model_fields
    shipped = {k: d[k].default for k in ("job_heartbeat_interval", "job_stale_after", "recover_interval",
                                         "job_queued_resend_after", "broker_restore_interval")}  # fmt: skip
    with ServiceStack(visibility_timeout=0, **shipped) as s:
        yield s


def test_kill_9_of_a_worker_mid_job_runs_it_again_within_60_s_exactly_once(stack, tmp_path, small_model_path):
    from workers.submit import submit_label_trial

    store, app = stack.store, stack.app
    store.models.register("gait", small_model_path.read_bytes(), marker_model="helen-hayes-15",
                          alias="production")  # fmt: skip
    trials = []
    for i, name in enumerate(("walkNorm_NP1022a05.c3d", "walkNorm_NP1026a11.c3d", "walkNorm_NP1005a05.c3d")):
        path = unlabelled_capture(data_path("gait-walknorm", name), tmp_path / f"c{i}.c3d", seed=i)
        trials.append(store.trials.create("gait", path.name, path.read_bytes()))
    worker = WorkerProcess(stack.env, "label,train", log_dir=tmp_path, beat=True).start()
    try:
        jobs = [submit_label_trial(store, t.id, app=app) for t in trials]
        deadline = time.monotonic() + 180
        while True:
            victim = next((j for j in jobs if store.jobs.get(j.id).status == "running"), None)
            if victim is not None and store.jobs.get(victim.id).progress >= 0.1:
                break
            assert time.monotonic() < deadline, worker.log_tail()
            time.sleep(0.05)
        worker.kill()
        killed_at = time.monotonic()
        assert store.jobs.get(victim.id).finished is None
        worker.start()  # a supervisor restarts the worker; its old message stays with the dead one
        while store.jobs.get(victim.id).attempts < 2:
            assert time.monotonic() - killed_at < 90, worker.log_tail()
            time.sleep(0.2)
        rerun_after = time.monotonic() - killed_at
        deadline = time.monotonic() + 400
        while any(store.jobs.get(j.id).status not in ("succeeded", "failed") for j in jobs):
            assert time.monotonic() < deadline, worker.log_tail()
            time.sleep(0.3)
        done = {j.id: store.jobs.get(j.id) for j in jobs}
        assert all(d.status == "succeeded" for d in done.values()), {k: d.error for k, d in done.items()}
        assert done[victim.id].attempts == 2
        assert all(d.attempts == 1 for k, d in done.items() if k != victim.id)
        for t in trials:  # each trial labelled once, by its own job
            got = store.trials.get(t.id)
            assert got.status == "labelled" and got.job_id in done
        assert rerun_after < 60, rerun_after
        print(f"\nkill -9 mid-job: ran again {rerun_after:.1f} s after the kill; {len(jobs)} of {len(jobs)} "
              "jobs done once (the killed one in its second attempt)")
    finally:
        worker.stop()
