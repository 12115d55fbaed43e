"""Bounded and cancellable jobs against real API and worker processes on PostgreSQL and Redis: oversized
training and mining parameters are refused before anything is queued (422 problem); DELETE /v1/jobs/{id}
cancels a queued job (it never runs) and a running training (it stops, leaves no model version, and the
worker is free again)."""

from __future__ import annotations

import time

import pytest

from tests.conftest import TRAIN_TRIALS, data_path
from tests.support.api_stack import ApiStack, unlabelled_capture
from tests.support.store_schema import postgres_available
from tests.support.worker_process import redis_available

pytestmark = pytest.mark.services
PROBLEM = "application/problem+json"
FILES = [f"gait-walknorm/{n}" for n in TRAIN_TRIALS]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    env = {"MOCAPLABEL_DATA": str(data_path())}
    with ApiStack(tmp_path_factory.mktemp("jobs"), worker_queues=("label", "train"), extra_env=env) as s:
        yield s


def _count_jobs(stack: ApiStack) -> int:
    return len(stack.store.jobs.list(limit=10_000))


@pytest.mark.parametrize(
    ("route", "params", "locs"),
    [
        ("train", {"files": FILES, "config": {"solver": {"mining_rounds": 100_000, "n_negatives": 10**7}}},
         {"config.solver.mining_rounds", "config.solver.n_negatives"}),
        ("train", {"files": FILES, "config": {"hit_rate_frames": 10**9, "solver": {"no_such_knob": 1}}},
         {"config.hit_rate_frames", "config.solver.no_such_knob"}),
        ("train", {"files": FILES * 30}, {"files"}),
        ("mine", {"files": FILES, "population": 100_000, "generations": 100_000,
                  "settings": {"n_frames": float("1e12"), "solver": {"mining_rounds": 1000}}},
         {"population", "generations", "settings.n_frames", "settings.solver.mining_rounds"}),
        ("mine", {"files": FILES, "population": 200, "generations": 10_000}, {"max_evaluations"}),
    ],
)  # fmt: skip
def test_oversized_training_and_mining_params_are_422_and_queue_nothing(stack, route, params, locs):
    before = _count_jobs(stack)
    r = stack.admin.post(f"/v1/models/gait/{route}", json={"params": params})
    assert r.status_code == 422, r.text
    assert r.headers["content-type"] == PROBLEM
    body = r.json()
    assert body["type"].endswith("job-params")
    assert {e["loc"] for e in body["errors"]} == locs
    assert _count_jobs(stack) == before


def _job(stack: ApiStack, location: str) -> dict:
    return stack.admin.get(location).json()


def test_cancel_a_queued_and_a_running_training(stack, tmp_path):
    versions = len(stack.store.models.list_versions("gait"))
    train = "/v1/models/gait/train"
    running = stack.admin.post(train, json={"params": {"files": FILES, "config": "default"}})
    queued = stack.admin.post(train, json={"params": {"files": FILES, "config": "fast"}})
    assert running.status_code == queued.status_code == 202, (running.text, queued.text)
    a, b = running.headers["Location"], queued.headers["Location"]
    deadline = time.monotonic() + 120
    while _job(stack, a)["status"] != "running" or _job(stack, a)["progress"] < 0.02:
        assert time.monotonic() < deadline, stack.log("worker")
        time.sleep(0.2)
    assert _job(stack, b)["status"] == "queued"  # one worker process: it waits behind the training

    r = stack.admin.delete(b)
    assert r.status_code == 200 and r.json()["status"] == "cancelled", r.text
    t0 = time.monotonic()
    r = stack.admin.delete(a)
    assert r.status_code == 200 and r.json()["status"] == "cancelled", r.text
    again = stack.admin.delete(a)
    assert again.status_code == 409 and again.headers["content-type"] == PROBLEM
    assert stack.admin.delete("/v1/jobs/00000000-0000-0000-0000-000000000000").status_code == 404

    # the worker is free again: a labelling job (same single process) runs to the end
    capture = unlabelled_capture(data_path("gait-walknorm", "walkNorm_NP1022a05.c3d"), tmp_path / "c.c3d",
                                 n_frames=150)  # fmt: skip
    up = stack.upload(capture)
    assert up.status_code == 202, up.text
    label = stack.wait(up.headers["Location"], timeout=240)
    freed = time.monotonic() - t0
    assert label["status"] == "succeeded", label
    job_b = stack.store.jobs.get(b.rsplit("/", 1)[1])
    assert job_b.status == "cancelled" and job_b.attempts == 0 and job_b.started is None
    job_a = stack.store.jobs.get(a.rsplit("/", 1)[1])
    assert job_a.status == "cancelled" and job_a.attempts == 1
    time.sleep(3)
    assert len(stack.store.models.list_versions("gait")) == versions  # no half-written model version
    print(f"\ncancelled a running training; the worker labelled the next trial {freed:.1f} s later")
