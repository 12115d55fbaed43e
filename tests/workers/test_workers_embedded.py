"""The embedded setup: SQLite store, Celery over kombu's SQLAlchemy transport on SQLite — no Redis."""

from __future__ import annotations

import time

import pytest

from models_store import open_store
from tests.conftest import data_path, trained_model_bytes
from tests.support.worker_process import WorkerProcess, settings_from_env


def test_embedded_broker_runs_jobs_without_redis(tmp_path):
    env = {
        "MOCAPLABEL_HOME": str(tmp_path / "home"),
        "MOCAPLABEL_LABEL_QUEUE": "label",
        "MOCAPLABEL_TRAIN_QUEUE": "train",
        "MOCAPLABEL_INSTALL_DEFAULT_MODEL": "false",
    }
    settings = settings_from_env(env)
    assert settings.broker_url.startswith("sqla+sqlite:///") and settings.database_url.startswith(
        "sqlite:///"
    )
    from workers.app import create_app
    from workers.submit import submit_job

    store = open_store(settings=settings, install_default=False)
    app = create_app(settings)
    with WorkerProcess(env, "label,train", log_dir=tmp_path) as worker:
        job = submit_job(store, "retrain", {"motion": "gait"}, motion="gait", app=app)
        deadline = time.monotonic() + 90
        while store.jobs.get(job.id).status not in ("succeeded", "failed") and time.monotonic() < deadline:
            time.sleep(0.3)
        done = store.jobs.get(job.id)
        assert done.status == "succeeded", worker.log_tail()
        assert "skipped" in done.result
    app.close()


def test_embedded_broker_job_survives_a_sigkilled_worker(tmp_path):
    """kombu's SQLAlchemy transport forgets a message its dead worker had taken; the sweep in the beat
    notices the job's heartbeat stopped and sends it again, so nothing is lost without Redis either."""
    pytest.importorskip("mocaplabel.pipeline", reason="mocaplabel.pipeline (core) has not landed")
    from workers.submit import submit_label_trial

    model = trained_model_bytes(("walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d"))
    env = {
        "MOCAPLABEL_HOME": str(tmp_path / "home"),
        "MOCAPLABEL_INSTALL_DEFAULT_MODEL": "false",
        "MOCAPLABEL_JOB_HEARTBEAT_INTERVAL": "1",
        "MOCAPLABEL_JOB_STALE_AFTER": "6",
        "MOCAPLABEL_RECOVER_INTERVAL": "2",
        "MOCAPLABEL_RETRAIN_MOTIONS": "[]",
    }
    settings = settings_from_env(env)
    from workers.app import create_app

    store = open_store(settings=settings, install_default=False)
    store.models.register("gait", model, marker_model="helen-hayes-15", alias="production")
    app = create_app(settings)
    src = data_path("gait-walknorm", "walkNorm_NP1005a05.c3d")
    trial = store.trials.create("gait", src.name, src.read_bytes())
    worker = WorkerProcess(env, "label,train", log_dir=tmp_path, beat=True).start()
    try:
        job = submit_label_trial(store, trial.id, app=app)
        deadline = time.monotonic() + 120
        while not (store.jobs.get(job.id).status == "running" and store.jobs.get(job.id).progress >= 0.1):
            assert store.jobs.get(job.id).status in ("queued", "running") and time.monotonic() < deadline
            time.sleep(0.05)
        worker.kill()
        assert store.jobs.get(job.id).finished is None
        worker.start()
        deadline = time.monotonic() + 180
        while store.jobs.get(job.id).status not in ("succeeded", "failed") and time.monotonic() < deadline:
            time.sleep(0.3)
        done = store.jobs.get(job.id)
        assert done.status == "succeeded", (done.status, done.error, worker.log_tail())
        assert done.attempts == 2 and store.trials.get(trial.id).status == "labelled"
    finally:
        worker.stop()
        app.close()


def test_the_embedded_broker_is_compacted_of_delivered_messages_only(tmp_path):
    """kombu's SQLAlchemy transport keeps every delivered message (invisible) for ever; the compaction the
    beat runs deletes those and leaves a message nobody has taken yet."""
    from datetime import timedelta

    import sqlalchemy as sa

    from workers.app import create_app, retrain_schedule
    from workers.retention import compact_sql_broker
    from workers.submit import submit_job

    env = {
        "MOCAPLABEL_HOME": str(tmp_path / "home"),
        "MOCAPLABEL_INSTALL_DEFAULT_MODEL": "false",
        "MOCAPLABEL_RETRAIN_MOTIONS": "[]",
    }
    settings = settings_from_env(env)
    assert retrain_schedule(settings)["compact-broker"]["task"] == "mocaplabel.compact_broker"
    store = open_store(settings=settings, install_default=False)
    app = create_app(settings)
    with WorkerProcess(env, "label,train", log_dir=tmp_path) as worker:
        jobs = [submit_job(store, "retrain", {"motion": "gait"}, motion="gait", app=app) for _ in range(3)]
        deadline = time.monotonic() + 90
        while any(store.jobs.get(j.id).status != "succeeded" for j in jobs):
            assert time.monotonic() < deadline, worker.log_tail()
            time.sleep(0.3)
    app.send_task("mocaplabel.recover_jobs", queue="nobody-listens")  # stays pending
    app.close()
    broker = sa.create_engine(settings.broker_url.removeprefix("sqla+"))

    def counts() -> dict:
        with broker.connect() as conn:
            rows = conn.exec_driver_sql("SELECT visible, count(*) FROM kombu_message GROUP BY visible").all()
        return {bool(v): n for v, n in rows}

    before = counts()
    assert before[False] >= 3 and before[True] == 1, before
    assert compact_sql_broker(settings.broker_url)["deleted"] == 0  # younger than an hour: kept
    done = compact_sql_broker(settings.broker_url, kept=timedelta(0))
    assert done == {"deleted": before[False], "vacuumed": True}
    assert counts() == {True: 1}
    broker.dispose()
