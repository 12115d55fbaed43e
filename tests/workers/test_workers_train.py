"""Training through the queue: a real worker trains on real walkNorm trials and registers a version."""

from __future__ import annotations

import pytest

from tests.conftest import data_path, trained_model_bytes
from tests.support.store_schema import postgres_available
from tests.support.worker_process import ServiceStack, WorkerProcess, redis_available

pytestmark = pytest.mark.services

FILES = [
    "gait-walknorm/walkNorm_NP1001a16.c3d",
    "gait-walknorm/walkNorm_NP1002a07.c3d",
    "gait-walknorm/walkNorm_NP1003a09.c3d",
]


@pytest.fixture
def stack():
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    with ServiceStack() as s:
        yield s


def test_train_job_registers_one_version_with_lineage(stack, tmp_path):
    pytest.importorskip("mocaplabel.training", reason="mocaplabel.training (core) has not landed")
    pytest.importorskip("mocaplabel.model_io", reason="mocaplabel.model_io (core) has not landed")
    for f in FILES:
        data_path(*f.split("/"))
    from workers.submit import enqueue, submit_job

    store, app = stack.store, stack.app
    with WorkerProcess(stack.env, "train", log_dir=tmp_path) as worker:
        job = submit_job(
            store, "train", {"files": FILES, "config": "fast", "alias": "candidate"}, motion="gait", app=app
        )
        done = stack.wait(job.id, timeout=300)
        assert done.status == "succeeded", (done.error, worker.log_tail())
        enqueue("train", job.id, app=app)  # a duplicate delivery must not train or register again
        app.AsyncResult(job.id).get(timeout=60, propagate=False)
    (mv,) = store.models.list_versions("gait")
    assert (mv.version, mv.aliases, mv.source_job_id) == (done.result["version"], ("candidate",), job.id)
    assert [f["name"] for f in mv.training_files] == sorted(FILES)
    assert all(len(f["sha256"]) == 64 for f in mv.training_files)
    assert mv.params["config"] == "fast" and mv.code_version
    _, model = store.models.load("gait", "candidate")  # checksum-verified and loadable by the core
    assert model.markers[:2] == ("LASI", "RASI")
    assert store.jobs.get(job.id).attempts == 1


def test_evaluate_job_measures_a_version_on_held_out_trials(stack, tmp_path):
    pytest.importorskip("mocaplabel.evaluation", reason="mocaplabel.evaluation (core) has not landed")
    from workers.submit import submit_job

    model = trained_model_bytes(tuple(f.split("/")[1] for f in FILES[:2]))
    stack.store.models.register("gait", model, marker_model="helen-hayes-15", alias="production")
    with WorkerProcess(stack.env, "train", log_dir=tmp_path) as worker:
        job = submit_job(stack.store, "evaluate", {"files": FILES[2:]}, motion="gait", app=stack.app)
        done = stack.wait(job.id, timeout=300)
        assert done.status == "succeeded", (done.error, worker.log_tail())
    m = done.result["metrics"]
    assert done.result["version"] == 1 and 0.0 <= m["fa"] <= 1.0 and 0.0 <= m["fo"] <= 1.0
    assert m["frames"] > 0 and m["occlusions"] == 4
