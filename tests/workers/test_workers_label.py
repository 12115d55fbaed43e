"""Labelling through the queue with real Redis, PostgreSQL and ``celery worker`` processes: a trial goes
queue → worker → labelled C3D → store, and survives its worker being SIGKILLed in the middle."""

from __future__ import annotations

import os
import signal
import time

import pytest

from tests.conftest import data_path, trained_model_bytes, walknorm_trial
from tests.support.store_schema import postgres_available
from tests.support.worker_process import ServiceStack, WorkerProcess, redis_available

pytestmark = pytest.mark.services

TRAIN = ("walkNorm_NP1001a16.c3d", "walkNorm_NP1002a07.c3d", "walkNorm_NP1003a09.c3d")
LABEL = "walkNorm_NP1005a05.c3d"  # another subject, the largest walkNorm trial (a few seconds to label)


@pytest.fixture(scope="module")
def model_bytes():
    pytest.importorskip("mocaplabel.pipeline", reason="mocaplabel.pipeline (core) has not landed")
    return trained_model_bytes(TRAIN)


@pytest.fixture
def stack(model_bytes):
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    with ServiceStack() as s:
        s.store.models.register("gait", model_bytes, marker_model="helen-hayes-15", alias="production")
        yield s


def _upload(stack):
    from workers.submit import submit_label_trial

    path = data_path("gait-walknorm", LABEL)
    trial = stack.store.trials.create("gait", LABEL, path.read_bytes())
    return trial, submit_label_trial(stack.store, trial.id, app=stack.app)


def _check_labelled(stack, trial, job, tmp_path):
    from mocaplabel.io import read_trial

    stored = stack.store.trials.get(trial.id)
    assert (stored.status, stored.model_version, stored.job_id) == ("labelled", 1, job.id)
    out = tmp_path / "labelled.c3d"
    out.write_bytes(stack.store.trials.labelled_bytes(trial.id))
    labelled = read_trial(out)
    src = walknorm_trial(LABEL)
    assert labelled.labels[:15] == (
        "LASI",
        "RASI",
        "SACR",
        "LTHI",
        "RTHI",
        "LKNE",
        "RKNE",
        "LTIB",
        "RTIB",
        "LANK",
        "RANK",
        "LHEE",
        "RHEE",
        "LTOE",
        "RTOE",
    )
    assert (labelled.n_frames, labelled.rate) == (src.n_frames, src.rate)
    report = stored.report
    assert report["markers"][0] == "LASI" and report["rate"] == src.rate
    assert len(report["assignment"]) == src.n_frames and len(report["assignment"][0]) == 15
    assert set(report["coverage"]) == set(report["markers"])


def test_trial_goes_queue_worker_labelled_c3d_store(stack, tmp_path):
    with WorkerProcess(stack.env, "label", log_dir=tmp_path) as worker:
        trial, job = _upload(stack)
        assert stack.store.jobs.get(job.id).status == "queued"
        done = stack.wait(job.id, timeout=180)
        assert done.status == "succeeded", (done.error, worker.log_tail())
        assert stack.app.AsyncResult(job.id).get(timeout=30)["trial_id"] == trial.id
    assert done.attempts == 1 and done.progress == 1.0
    assert done.result["model_version"] == 1 and done.result["n_frames"] > 0
    _check_labelled(stack, trial, done, tmp_path)
    # the raw export holds far more points than the model's 15 markers: the job result and the stored
    # report say so with the same sentences, computed once by the Labeller
    why = done.result["explanation"]
    assert any("points while the model knows 15 markers" in s for s in why), why
    assert stack.store.trials.get(trial.id).report["explanation"] == why


def _wait_mid_job(stack, job_id: str, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = stack.store.jobs.get(job_id)
        if job.status == "running" and 0.1 <= job.progress < 0.8:
            return job
        assert job.status in ("queued", "running"), f"job ended before it could be killed: {job}"
        time.sleep(0.05)
    raise AssertionError("the job never got under way")


@pytest.mark.parametrize("victim", ["whole-worker", "pool-process"])
def test_sigkill_mid_labelling_then_it_completes_exactly_once(stack, tmp_path, victim):
    worker = WorkerProcess(stack.env, "label", log_dir=tmp_path).start()
    try:
        trial, job = _upload(stack)
        _wait_mid_job(stack, job.id)
        if victim == "whole-worker":
            worker.kill()  # SIGKILL to the main process and its pool: the message stays unacknowledged
            killed = stack.store.jobs.get(job.id)
            assert killed.status == "running" and killed.finished is None
            assert stack.store.trials.labelled_bytes(trial.id) is None  # nothing half-written
            worker.start()  # the restarted worker gets the message back after the visibility timeout
        else:
            (child,) = worker.pool_pids()
            os.kill(child, signal.SIGKILL)  # the worker sees its process lost and requeues the message
        done = stack.wait(job.id, timeout=180)
        assert done.status == "succeeded", (done.error, worker.log_tail())
        assert done.attempts == 2  # delivered twice, completed once
        time.sleep(3)  # no third delivery sneaks in afterwards
        assert stack.store.jobs.get(job.id).attempts == 2
        assert stack.store.jobs.get(job.id).finished == done.finished
    finally:
        worker.stop()
    _check_labelled(stack, trial, done, tmp_path)


def test_a_job_over_its_soft_time_limit_fails_with_a_clear_error(model_bytes, tmp_path):
    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    with ServiceStack(label_soft_time_limit=1, label_time_limit=30) as stack:
        stack.store.models.register("gait", model_bytes, marker_model="helen-hayes-15", alias="production")
        with WorkerProcess(stack.env, "label", log_dir=tmp_path) as worker:
            trial, job = _upload(stack)
            done = stack.wait(job.id, timeout=120)
            assert done.status == "failed", worker.log_tail()
        assert "time limit (1.0 s)" in done.error and done.attempts == 1
        stored = stack.store.trials.get(trial.id)
        assert stored.status == "failed" and stack.store.trials.labelled_bytes(trial.id) is None


def _need_services_and_shipped_model() -> None:
    from models_store.default import default_model_files

    if not (postgres_available() and redis_available()):
        pytest.skip("needs PostgreSQL on 127.0.0.1:5432 and Redis on 127.0.0.1:6379")
    if default_model_files("gait") is None:
        pytest.skip("mocaplabel/data/gait-helen-hayes-15.model (the core's shipped gait model) is not built")


def test_a_stop_raised_inside_a_numba_kernel_is_still_recognised() -> None:
    """CPython hands an exception raised into native code back as SystemError with it as the cause
    (CI: the 1 s soft limit above failed once as "internal error: SystemError: CPUDispatcher(...)
    returned a result with an exception set"); the job runner looks through it."""
    from celery.exceptions import SoftTimeLimitExceeded

    from workers.jobs import JobCancelled, raised_into_native_code

    for stop in (SoftTimeLimitExceeded(), JobCancelled()):
        try:
            try:
                raise stop
            except type(stop) as inner:
                raise SystemError("CPUDispatcher(<function search_many>) returned a result with an "
                                  "exception set") from inner
        except SystemError as wrapped:
            assert raised_into_native_code(wrapped) is stop
    plain = SystemError("a real internal error")
    assert raised_into_native_code(plain) is plain


def test_2d_centroids_are_triangulated_and_labelled_by_a_worker(tmp_path):
    from models_store.default import default_model_files

    _need_services_and_shipped_model()
    with ServiceStack() as stack:
        stack.store.models.register(
            "gait",
            default_model_files("gait")[0].read_bytes(),
            marker_model="helen-hayes-15",
            alias="production",
        )
        _label_2d(stack, tmp_path)


def _label_2d(stack, tmp_path):
    import numpy as np

    from mocaplabel import cameras
    from mocaplabel.markers import load_marker_model
    from workers.submit import submit_job

    trial = walknorm_trial(LABEL)
    mm = load_marker_model("helen-hayes-15")
    points, vertical = mm.extract(trial)
    points = points[100:110]
    group = cameras.rig_for_trial(points, vertical_axis=vertical)
    frames = cameras.simulate_capture(points, group, cameras.CaptureNoise(spurious=0.0), rate=trial.rate)
    params = {
        "calibration": cameras.group_to_dict(group),
        "frames2d": cameras.frames2d_to_dict(frames),
        "vertical_axis": vertical,
    }
    with WorkerProcess(stack.env, "label", log_dir=tmp_path) as worker:
        job = submit_job(stack.store, "label_frames_2d", params, motion="gait", app=stack.app)
        done = stack.wait(job.id, timeout=180)
        assert done.status == "succeeded", (done.error, worker.log_tail())
    out = done.result["frames"]
    assert len(out) == 10 and done.result["model_version"] == 1
    right = wrong = 0
    assert done.result["markers"] == list(mm.markers)
    for t, frame in enumerate(out):  # the frame form of POST /v1/label/2d (FrameLabels.to_json)
        cand = np.asarray(frame["points"]).reshape(-1, 3)
        assert list(frame["labels"]) == list(mm.markers) and len(frame["confidence"]) == len(mm.markers)
        assert [-1 if c is None else c for c in frame["labels"].values()] == frame["assignment"]
        for label, c in frame["labels"].items():
            if c is None:
                continue
            nearest = mm.markers[int(np.nanargmin(np.linalg.norm(points[t] - cand[c], axis=1)))]
            right, wrong = right + (nearest == label), wrong + (nearest != label)
    assert right > 0 and wrong <= 0.05 * (right + wrong), (right, wrong)


def test_the_shipped_gait_model_labels_a_held_out_subject_through_the_queue(tmp_path):
    from models_store import open_store

    _need_services_and_shipped_model()
    with ServiceStack() as stack:
        store = open_store(stack.settings.database_url, settings=stack.settings, install_default=True)
        assert store.models.resolve("gait").note.startswith("shipped default")  # installed on first use
        with WorkerProcess(stack.env, "label", log_dir=tmp_path) as worker:
            trial, job = _upload_anonymous(stack, tmp_path)  # NP1005: not among the model's training subjects
            done = stack.wait(job.id, timeout=180)
            assert done.status == "succeeded", (done.error, worker.log_tail())
        coverage = stack.store.trials.get(trial.id).report["coverage"]
        assert min(coverage.values()) > 0.8, coverage


def _upload_anonymous(stack, tmp_path):
    """An unlabelled Helen Hayes capture: the 15 markers of a walkNorm trial, shuffled, named ``*k``."""
    import numpy as np

    from mocaplabel.io import write_labelled_c3d
    from mocaplabel.markers import load_marker_model
    from workers.submit import submit_label_trial

    src = walknorm_trial(LABEL)
    points, vertical = load_marker_model("helen-hayes-15").extract(src)
    shuffled = points[:, np.random.default_rng(5).permutation(points.shape[1])]
    path = write_labelled_c3d(
        tmp_path / "anonymous.c3d",
        marker_names=[],
        labelled=np.zeros((len(points), 0, 3)),
        extra=shuffled,
        rate=src.rate,
        vertical_axis=vertical,
    )
    trial = stack.store.trials.create("gait", "anonymous.c3d", path.read_bytes())
    return trial, submit_label_trial(stack.store, trial.id, app=stack.app)
