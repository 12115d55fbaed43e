"""Producers' side: create a job row, then send its message. Services import only this module.

    job = submit_job(store, "label_trial", {"trial_id": t.id}, motion="gait")   # → Job (queued)
    enqueue("label_trial", job.id)                                             # for a row made elsewhere

The message carries only the job id (the task id is the job id too, so Celery's task state and the
job row share one key); everything else is in the job's params in the database.
"""

from __future__ import annotations

from celery import Celery

from models_store import Job, Store

from .app import queue_for

KINDS = {
    "label_trial": "mocaplabel.label_trial",
    "label_frames_2d": "mocaplabel.label_frames_2d",
    "train": "mocaplabel.train",
    "mine": "mocaplabel.mine",
    "evaluate": "mocaplabel.evaluate",
    "retrain": "mocaplabel.retrain",
    "calibrate": "mocaplabel.calibrate",
}


def _default_app() -> Celery:
    from .app import app

    return app


def task_name(kind: str) -> str:
    try:
        return KINDS[kind]
    except KeyError:
        raise ValueError(f"unknown job kind {kind!r}; one of {', '.join(KINDS)}") from None


def enqueue(kind: str, job_id: str, *, app: Celery | None = None, countdown: float | None = None) -> None:
    """Send the message of an existing job row (idempotent for the worker: it runs a job id once)."""
    app = app or _default_app()
    name = task_name(kind)
    app.send_task(
        name,
        args=[str(job_id)],
        task_id=str(job_id),
        queue=queue_for(name, app.mocaplabel_settings),
        countdown=countdown,
    )


def submit_job(
    store: Store,
    kind: str,
    params: dict,
    *,
    motion: str | None = None,
    app: Celery | None = None,
    job_id: str | None = None,
) -> Job:
    """Create a queued job of ``kind`` with ``params`` and send it; returns the job record."""
    task_name(kind)
    job = store.jobs.create(kind, params, motion=motion, job_id=job_id)
    enqueue(kind, job.id, app=app)
    return job


def submit_label_trial(
    store: Store, trial_id: str, *, model_version: int | str | None = None, app: Celery | None = None
) -> Job:
    trial = store.trials.get(trial_id)
    params = {"trial_id": trial_id}
    if model_version is not None:
        params["model_version"] = model_version
    return submit_job(store, "label_trial", params, motion=trial.motion, app=app)
