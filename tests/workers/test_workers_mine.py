"""GA ensemble mining through the queue: candidate evaluations fan out as a Celery group to real worker
processes, the search checkpoints each generation, and a SIGKILL of every worker mid-search is survived:
after restart the beat's sweep sends the silent job again, it resumes from its checkpoint and completes
once, with the result an uninterrupted run gives."""

from __future__ import annotations

import time

import pytest

from tests.conftest import trained_model_bytes
from tests.support.store_schema import postgres_available
from tests.support.worker_process import ServiceStack, WorkerProcess, redis_available

pytestmark = pytest.mark.services

FILES = [
    "gait-walknorm/walkNorm_NP1001a16.c3d",
    "gait-walknorm/walkNorm_NP1002a07.c3d",
    "gait-walknorm/walkNorm_NP1003a09.c3d",
]
# Candidate solvers fitted with small settings: these tests check the fan-out, the checkpoints and the
# resume, not what the mined solvers are worth (mocaplabel.mining's FAST_SOLVER took 34 s of CPU for
# this search in one process, these 22 s; the same 13 candidates are evaluated and an ensemble is found)
SOLVER = {"max_per_kind": 100, "n_negatives": 1000, "mining_rounds": 2, "mining_frames": 100}
PARAMS = {
    "files": FILES, "step": 8, "settings": {"n_frames": 200, "solver": SOLVER}, "target": 0.95,
    "per_marker": 1, "population": 5, "generations": 5, "seed": 3, "min_size": 3, "init_sizes": [4, 6],
}


@pytest.fixture(scope="module")
def base_model():
    pytest.importorskip("mocaplabel.mining", reason="mocaplabel.mining (core) has not landed")
    return trained_model_bytes(tuple(f.split("/")[1] for f in FILES))


@pytest.fixture
def stack(base_model):
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    with ServiceStack() as s:
        s.store.models.register("gait", base_model, marker_model="helen-hayes-15", alias="production")
        yield s


def _replay(state: dict) -> list:
    """The same search run without interruption, answering from the evaluations the job recorded: any
    divergence asks for a subset the job never evaluated and fails."""
    from mocaplabel.mining import CandidateResult, GeneticSearch

    cache = {tuple(d["markers"]): CandidateResult.from_dict(d) for d in state["results"]}
    p = {k: PARAMS[k] for k in ("population", "generations", "seed", "min_size")}
    search = GeneticSearch(
        15,
        PARAMS["target"],
        lambda subs: [cache[tuple(s)] for s in subs],
        init_sizes=tuple(PARAMS["init_sizes"]),
        **p,
    )
    search.run()
    return search.history


def _check_done(stack, job_id):
    done = stack.store.jobs.get(job_id)
    versions = stack.store.models.list_versions("gait")
    assert [v.version for v in versions] == [1, 2]  # exactly one mined version
    mined = versions[1]
    assert (mined.source_job_id, mined.parent_version) == (job_id, 1)
    step, state = stack.store.jobs.load_checkpoint(job_id)
    assert step == PARAMS["generations"] == done.result["generations"]
    assert _replay(state) == state["history"] == done.result["history"]
    _, model = stack.store.models.load("gait", mined.version)
    assert [list(s.markers_) for s in model.solvers[1:]] == done.result["ensemble"]
    return done


def test_mining_fans_out_and_registers_the_ensemble(stack, tmp_path):
    from workers.submit import submit_job

    with (
        WorkerProcess(stack.env, "train", log_dir=tmp_path) as orchestrator,
        WorkerProcess(stack.env, "label", concurrency=2, log_dir=tmp_path) as evaluators,
    ):
        job = submit_job(stack.store, "mine", PARAMS, motion="gait", app=stack.app)
        done = stack.wait(job.id, timeout=400)
        assert done.status == "succeeded", (done.error, orchestrator.log_tail(), evaluators.log_tail())
    assert done.attempts == 1 and done.result["resumed_from"] == 0
    assert done.result["ensemble"], "an ensemble of partial solvers"
    _check_done(stack, job.id)


def test_sigkill_mid_mining_resumes_from_checkpoint_and_completes_once(stack, tmp_path):
    from workers.submit import submit_job

    orchestrator = WorkerProcess(stack.env, "train", log_dir=tmp_path).start()
    # the mining message is acknowledged on receipt (workers.app): after the kill it is the beat's job
    # sweep that sends the job again, as in a deployment, so the beat runs here too
    evaluators = WorkerProcess(stack.env, "label", concurrency=1, log_dir=tmp_path, beat=True).start()
    try:
        job = submit_job(stack.store, "mine", PARAMS, motion="gait", app=stack.app)
        deadline = time.monotonic() + 300
        while True:
            saved = stack.store.jobs.load_checkpoint(job.id)
            if saved is not None and saved[0] >= 2:
                break
            assert stack.store.jobs.get(job.id).status in ("queued", "running")
            assert time.monotonic() < deadline, orchestrator.log_tail()
            time.sleep(0.05)
        orchestrator.kill()  # SIGKILL: the mining job and its in-flight evaluations die together
        evaluators.kill()
        killed_at = stack.store.jobs.load_checkpoint(job.id)[0]
        assert killed_at < PARAMS["generations"], "the search was still running when killed"
        assert stack.store.jobs.get(job.id).status == "running"
        assert len(stack.store.models.list_versions("gait")) == 1  # nothing registered half-way
        evaluators.start()
        orchestrator.start()
        done = stack.wait(job.id, timeout=400)
        assert done.status == "succeeded", (done.error, orchestrator.log_tail(), evaluators.log_tail())
    finally:
        orchestrator.stop()
        evaluators.stop()
    assert done.attempts == 2
    assert done.result["resumed_from"] >= killed_at >= 2  # resumed, not started over
    _check_done(stack, job.id)
