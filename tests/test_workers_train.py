"""Training through the queue: a real worker trains on real walkNorm trials and registers a version."""

from __future__ import annotations

import pytest

from models_store.testing import postgres_available
from tests.conftest import data_path
from workers.testing import ServiceStack, WorkerProcess, redis_available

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
