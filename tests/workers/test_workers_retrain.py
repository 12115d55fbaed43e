"""Scheduled retraining from verified trials (thesis §6.3): one beat, a database lock per motion, the new
version becomes candidate and is promoted only when it is not worse than production on held-out trials."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.conftest import data_path, trained_model_bytes
from tests.support.store_schema import postgres_available
from tests.support.worker_process import ROOT, ServiceStack, WorkerProcess, redis_available

pytestmark = pytest.mark.services

PROD_FILES = ("walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d")
VERIFIED = [
    "walkNorm_NP1003a09.c3d",
    "walkNorm_NP1004a05.c3d",
    "walkNorm_NP1005a05.c3d",
    "walkNorm_NP1006a12.c3d",
]


@pytest.fixture
def stack():
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    with ServiceStack(retrain_config="fast", retrain_min_trials=4, retrain_interval=2) as s:
        yield s


def _production(stack):
    pytest.importorskip("mocaplabel.evaluation", reason="mocaplabel.evaluation (core) has not landed")
    model = trained_model_bytes(PROD_FILES)
    stack.store.models.register("gait", model, marker_model="helen-hayes-15", alias="production")


def _verify_trials(stack):
    for name in VERIFIED:
        path = data_path("gait-walknorm", name)
        if not path.exists():
            pytest.skip(f"{name} missing")
        trial = stack.store.trials.create("gait", name, path.read_bytes())
        # the clinic sends its corrected labels: the original, expert-labelled file
        stack.store.trials.verify(trial.id, corrected_c3d=path.read_bytes())


def test_retrain_from_verified_trials_candidate_then_rule(stack, tmp_path):
    from workers.submit import submit_job

    _production(stack)
    _verify_trials(stack)
    with WorkerProcess(stack.env, "train", log_dir=tmp_path) as worker:
        job = submit_job(stack.store, "retrain", {"motion": "gait"}, motion="gait", app=stack.app)
        done = stack.wait(job.id, timeout=400)
        assert done.status == "succeeded", (done.error, worker.log_tail())
    r = done.result
    assert r["version"] == 2 and len(r["holdout_trials"]) == 1
    assert {"fa", "fo"} <= set(r["new"]) and {"fa", "fo"} <= set(r["production"])
    assert "FA new" in r["rule"] and r["production_version"] == 1
    v2 = stack.store.models.get("gait", 2)
    assert "candidate" in v2.aliases and v2.parent_version == 1
    assert v2.metrics["retrain_decision"]["rule"] == r["rule"]
    assert len(v2.training_files) == 3  # the verified trials not held out
    prod = stack.store.models.resolve("gait", "production").version
    assert prod == (2 if r["promoted"] else 1)
    last = stack.store.models.alias_history("gait")[-1]
    if r["promoted"]:
        assert (last.alias, last.to_version, last.reason["rule"]) == ("production", 2, r["rule"])
    else:
        assert (last.alias, last.to_version) == ("candidate", 2)


def test_a_second_retraining_of_a_motion_does_not_run_alongside(stack, tmp_path):
    from workers.submit import submit_job

    token = stack.store.locks.acquire("retrain:gait", ttl=120, holder="another-node:retraining")
    assert token
    with WorkerProcess(stack.env, "train", log_dir=tmp_path) as worker:
        job = submit_job(stack.store, "retrain", {"motion": "gait"}, motion="gait", app=stack.app)
        done = stack.wait(job.id, timeout=120)
        assert done.status == "succeeded", worker.log_tail()
    assert "another-node:retraining" in done.result["skipped"]
    assert stack.store.models.has_motion("gait") is False or not stack.store.models.list_versions("gait")


def test_the_beat_schedules_a_retraining_per_motion(stack, tmp_path):
    from workers.app import retrain_schedule

    # (the audit log's retention sweep is on by default; the Redis broker needs no compaction)
    assert set(retrain_schedule(stack.settings)) == {"recover-jobs", "purge-trials", "retrain-gait"}
    env = {**WorkerProcess(stack.env, "train").env}
    beat = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "celery",
            "-A",
            "workers.app:app",
            "beat",
            "--schedule",
            str(tmp_path / "beat-schedule"),
            "--loglevel",
            "INFO",
        ],
        cwd=ROOT,
        env=env,
        stdout=(tmp_path / "beat.log").open("wb"),
        stderr=subprocess.STDOUT,
    )
    try:
        with WorkerProcess(stack.env, "label,train", log_dir=tmp_path) as worker:
            deadline = time.monotonic() + 60
            while not stack.store.jobs.list(kind="retrain") and time.monotonic() < deadline:
                time.sleep(0.3)
            jobs = stack.store.jobs.list(kind="retrain")
            assert jobs, (tmp_path / "beat.log").read_text() + worker.log_tail()
            done = stack.wait(jobs[-1].id, timeout=60)
            assert done.motion == "gait" and "verified trials" in done.result["skipped"]
    finally:
        beat.terminate()
        beat.wait(timeout=20)
