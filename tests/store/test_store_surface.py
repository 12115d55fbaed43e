"""The public surface other layers build on (REST, gRPC, CLI): changing it is a decision, not an accident."""

from __future__ import annotations

import models_store


def test_models_store_public_names():
    assert set(models_store.__all__) == {
        "CANDIDATE",
        "FAILED",
        "PRODUCTION",
        "QUEUED",
        "RUNNING",
        "STATUSES",
        "SUCCEEDED",
        "AliasEvent",
        "AliasNotSetError",
        "ApiKey",
        "ApiKeyRepository",
        "ArtifactCorruptError",
        "ArtifactStore",
        "InvalidNameError",
        "Job",
        "JobBusyError",
        "JobRepository",
        "LockHeldError",
        "LockRepository",
        "ModelRegistry",
        "ModelVersion",
        "MotionType",
        "NotFoundError",
        "RollbackError",
        "Settings",
        "Store",
        "StoreError",
        "Trial",
        "TrialRepository",
        "VersionInUseError",
        "current_code_version",
        "engine_for",
        "file_hashes",
        "get_settings",
        "install_default",
        "install_defaults",
        "migrate",
        "open_store",
        "sha256_hex",
    }
    for name in models_store.__all__:
        assert getattr(models_store, name) is not None
    assert models_store.STATUSES == ("queued", "running", "succeeded", "failed", "cancelled")


def test_store_errors_are_user_errors():
    from mocaplabel.errors import MocapError, ModelFormatError

    assert issubclass(models_store.StoreError, MocapError)
    assert issubclass(models_store.ArtifactCorruptError, ModelFormatError)
    assert issubclass(models_store.InvalidNameError, ValueError)


def test_job_kinds_and_routes():
    from workers.app import ROUTES, create_app
    from workers.submit import KINDS

    kinds = {"label_trial", "label_frames_2d", "train", "mine", "evaluate", "retrain", "calibrate"}
    assert set(KINDS) == kinds
    assert set(KINDS.values()) <= set(ROUTES)
    app = create_app(models_store.Settings(broker_url="redis://127.0.0.1:6379/5"))
    conf = app.conf
    assert conf.task_acks_late and conf.task_reject_on_worker_lost and conf.worker_prefetch_multiplier == 1
    # a label message is never redelivered while it may still run, and none stays unacknowledged for
    # hours: training-queue tasks are acknowledged on receipt and recovered by the job sweep instead
    s = app.mocaplabel_settings
    assert s.label_time_limit < conf.broker_transport_options["visibility_timeout"] < s.train_time_limit
    app.loader.import_default_modules()
    for name, role in ROUTES.items():
        assert app.tasks[name].acks_late is (role == "label"), name
    # an orphaned job (running, or queued with its message lost) runs again within a minute
    assert max(s.job_stale_after, s.job_queued_resend_after) + s.recover_interval <= 60
    assert {q.name for q in conf.task_queues} == {"label", "train"}
    app.close()


def test_core_never_imports_the_store_or_celery():
    import subprocess
    import sys

    code = (
        "import sys, mocaplabel, mocaplabel.training, mocaplabel.pipeline, mocaplabel.model_io;"
        "edge = ('sqlalchemy', 'celery', 'models_store', 'workers');"
        "bad = [m for m in sys.modules if m.split('.')[0] in edge];"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
