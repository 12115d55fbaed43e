"""The Celery application: two queues, ``label`` (short jobs) and ``train`` (long jobs), settings from
``models_store.settings.Settings`` (environment ``MOCAPLABEL_*``).

Delivery guarantees come from the broker and the job table together. A labelling message is acknowledged
only after its task returns (``acks_late``), a message whose worker process died is requeued
(``task_reject_on_worker_lost``), and one whose whole worker vanished is redelivered after the broker's
visibility timeout (label time limit + 1 min). Training-queue tasks (hours long) are acknowledged when
they start instead, so no message stays unacknowledged for hours: the job table is what recovers them,
as it does every job — a running job whose heartbeat stopped for ``job_stale_after`` is sent again by
the beat's sweep every ``recover_interval`` (together under 60 s). Redelivery is harmless because every
task is idempotent by job id (see ``workers.jobs``).

Run a worker with ``mocaplabel worker -Q label`` / ``-Q train`` or
``celery -A workers.app:app worker -Q label,train --concurrency 2``; every program that starts one
(``mocaplabel worker``, ``mocaplabel serve``, the tests) builds that command with ``workers.command``.
"""

from __future__ import annotations

from celery import Celery
from kombu import Queue

from models_store.settings import Settings

TASK_MODULES = (
    "workers.label", "workers.train", "workers.mine", "workers.retrain", "workers.calibrate",
    "workers.recovery", "workers.retention",
)

# task name → which queue (by role) it goes to
ROUTES = {
    "mocaplabel.label_trial": "label",
    "mocaplabel.label_frames_2d": "label",
    "mocaplabel.mine_evaluate": "label",  # short, pure evaluations fanned out by a mining job
    "mocaplabel.train": "train",
    "mocaplabel.mine": "train",
    "mocaplabel.evaluate": "train",
    "mocaplabel.retrain": "train",
    "mocaplabel.calibrate": "train",
    "mocaplabel.recover_jobs": "label",
    "mocaplabel.purge_trials": "label",  # short batches of deletes
    "mocaplabel.compact_broker": "label",
}


def _transport_options(settings: Settings, url: str) -> dict:
    if not url.startswith(("redis://", "rediss://")):
        return {}  # kombu's SQLAlchemy transport passes its options to create_engine
    return {
        "visibility_timeout": settings.visibility_timeout,
        "unacked_restore_interval": settings.broker_restore_interval,
        # Scan for lost messages on every sweep rather than every 10th, so a crash is repaired within
        # visibility_timeout + restore_interval.
        "unacked_restore_throttle": 1,
    }


def create_app(settings: Settings | None = None) -> Celery:
    """A Celery app configured from ``settings`` (default: the environment)."""
    s = settings or Settings()
    s.ensure_home()
    app = Celery("mocaplabel", broker=s.broker_url, backend=s.result_backend, include=list(TASK_MODULES))
    queue_of = {"label": s.label_queue, "train": s.train_queue}
    app.conf.update(
        task_acks_late=True,
        task_reject_on_worker_lost=True,
        task_acks_on_failure_or_timeout=True,
        worker_prefetch_multiplier=1,
        task_track_started=True,
        task_serializer="json",
        result_serializer="json",
        accept_content=["json"],
        result_extended=True,
        result_expires=7 * 24 * 3600,
        task_queues=(Queue(s.label_queue), Queue(s.train_queue)),
        task_default_queue=s.label_queue,
        task_routes={name: {"queue": queue_of[role]} for name, role in ROUTES.items()},
        broker_transport_options=_transport_options(s, s.broker_url),
        result_backend_transport_options=_transport_options(s, s.result_backend),
        broker_connection_retry_on_startup=True,
        worker_cancel_long_running_tasks_on_connection_loss=True,
        worker_send_task_events=False,
        beat_schedule=retrain_schedule(s),
        timezone="UTC",
    )
    app.mocaplabel_settings = s
    return app


def retrain_schedule(settings: Settings) -> dict:
    """One beat entry per motion type: retrain it from its verified trials every ``retrain_interval``;
    and the sweep that sends lost jobs again."""
    schedule = {
        "recover-jobs": {
            "task": "mocaplabel.recover_jobs",
            "schedule": settings.recover_interval,
            "options": {"queue": settings.label_queue, "expires": settings.recover_interval},
        }
    }
    if settings.broker_url.startswith("sqla+"):
        schedule["compact-broker"] = {
            "task": "mocaplabel.compact_broker",
            "schedule": settings.broker_compact_interval,
            "options": {"queue": settings.label_queue, "expires": settings.broker_compact_interval},
        }
    if settings.retention_days > 0 or settings.audit_retention_days > 0:
        schedule["purge-trials"] = {
            "task": "mocaplabel.purge_trials",
            "schedule": settings.retention_interval,
            "options": {"queue": settings.label_queue, "expires": settings.retention_interval},
        }
    return schedule | {
        f"retrain-{motion}": {
            "task": "mocaplabel.retrain",
            "schedule": settings.retrain_interval,
            "kwargs": {"motion": motion},
            "options": {"queue": settings.train_queue},
        }
        for motion in settings.retrain_motions
    }


def queue_for(task_name: str, settings: Settings) -> str:
    role = ROUTES[task_name]
    return settings.label_queue if role == "label" else settings.train_queue


app = create_app()
