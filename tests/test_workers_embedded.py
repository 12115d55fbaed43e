"""The embedded setup: SQLite store, Celery over kombu's SQLAlchemy transport on SQLite — no Redis."""

from __future__ import annotations

import time

from models_store import open_store
from workers.testing import WorkerProcess, settings_from_env


def test_embedded_broker_runs_jobs_without_redis(tmp_path):
    env = {
        "MOCAPLABEL_HOME": str(tmp_path / "home"),
        "MOCAPLABEL_LABEL_QUEUE": "label",
        "MOCAPLABEL_TRAIN_QUEUE": "train",
        "MOCAPLABEL_INSTALL_DEFAULT_MODEL": "false",
    }
    settings = settings_from_env(env)
    assert settings.broker_url.startswith("sqla+sqlite:///") and settings.database_url.startswith("sqlite:///")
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
