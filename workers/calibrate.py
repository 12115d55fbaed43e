"""Lab calibration as a job (``train`` queue): a candidate model for one clinic's lab from a shared
version of the motion plus one to three of the clinic's verified trials (issue 16).

``calibrate`` job params: ``clinic`` (whose lab), ``trial_ids`` (1-3 verified trials of that clinic and
motion), ``base_version`` (number or alias; default ``production``), ``marker_model`` (a built-in name,
default the base version's), ``variants`` (synthetic people per real subject, 1-4, default 2) and
``promote`` (ask the evaluation gate to make the candidate ``production``; default no).

It calls :func:`mocaplabel.lab_calibration.calibrate`, the function ``mocaplabel calibrate`` calls: the
base version's own training trials (its meta's list, found in the workers' data folder) plus the
clinic's verified trials, with the base version's own training settings and the variation narrowed to
the lab. The new version is registered once per job id (``source_job_id``) as ``candidate`` with its
lineage (base version, clinic, trial ids) in ``params.lab_calibration`` and ``parent_version`` = the
base; ``production`` only through :func:`models_store.gate.promote`. The result carries the lab's fit
report against the base version's training placement (:func:`mocaplabel.lab_calibration.fit_report`).
"""

from __future__ import annotations

from mocaplabel.errors import MocapError, NotFoundError

from .app import app
from .jobs import JobContext, JobTask, run_job, worker_settings
from .train import promote_through_gate, read_trials, register_and_alias, store_trial_files

MAX_LAB_TRIALS = 3  # as `mocaplabel calibrate`: more trials are a lab model ('train'), not a calibration
MAX_VARIANTS = 4  # each variant is one more copy of the training frames: 4 is already 5x the training


class TrialNotVerifiedError(MocapError):
    """A lab calibration learns only from trials their clinic has verified (REST: 409)."""


class TrialMotionError(MocapError):
    """A trial of another motion than the one calibrated (REST: 422)."""


def check_calibrate_params(params: dict) -> None:
    """Refuse parameters the job cannot honour (the API checks them first; a job queued another way
    fails here at once instead of training)."""
    ids = params.get("trial_ids")
    if not isinstance(ids, list) or not 1 <= len(ids) <= MAX_LAB_TRIALS or len(set(ids)) != len(ids):
        raise MocapError(f"a lab calibration takes 1 to {MAX_LAB_TRIALS} distinct verified trial ids")
    if not params.get("clinic"):
        raise MocapError("a lab calibration needs the clinic whose lab it calibrates")
    variants = params.get("variants", 2)
    if isinstance(variants, bool) or not isinstance(variants, int) or not 1 <= variants <= MAX_VARIANTS:
        raise MocapError(f"variants must be a whole number from 1 to {MAX_VARIANTS}")


def lab_trial_ids(store, clinic: str, motion: str, trial_ids: list[str]) -> None:
    """Each trial must be the clinic's own, of this motion, and verified: another clinic's trial answers
    as a missing one (its existence is not disclosed)."""
    for tid in trial_ids:
        try:
            t = store.trials.get(tid)
        except NotFoundError:
            t = None
        if t is None or t.clinic != clinic:
            raise NotFoundError(f"no trial {tid}")
        if t.motion != motion:
            raise TrialMotionError(f"trial {tid} is a {t.motion} trial, not {motion}")
        if not t.verified:
            raise TrialNotVerifiedError(f"trial {tid} is not verified: POST /v1/trials/{tid}/verify first")


def _calibrate(ctx: JobContext) -> dict:
    from mocaplabel import model_io
    from mocaplabel.lab_calibration import calibrate, shared_trial_paths
    from mocaplabel.markers import builtin_names, load_marker_model
    from models_store import CANDIDATE, PRODUCTION, file_hashes

    p = ctx.params
    check_calibrate_params(p)
    store, motion, clinic, ids = ctx.store, p.get("motion") or ctx.job.motion, p["clinic"], p["trial_ids"]
    lab_trial_ids(store, clinic, motion, ids)  # again: a trial may have been erased since it was queued
    base_mv, base = store.models.load(motion, p.get("base_version") or PRODUCTION)
    marker_name = p.get("marker_model") or base_mv.marker_model or base.marker_model.name
    if marker_name not in builtin_names():  # a job parameter never names a file on the worker
        raise MocapError(f"unknown marker model {marker_name!r}: use one of {', '.join(builtin_names())}")
    marker_model = load_marker_model(marker_name)
    data_dir = worker_settings().data_dir
    shared_paths = shared_trial_paths(base, data_dir)
    with store_trial_files(store, ids) as lab_paths:
        ctx.progress(0.01, f"reading {len(shared_paths)} shared and {len(lab_paths)} lab trials")
        lab = read_trials(lab_paths)
        for tid, t in zip(ids, lab, strict=True):
            try:
                marker_model.extract(t)
            except MocapError as exc:
                raise MocapError(f"trial {tid}: {exc}") from None
        shared = read_trials(shared_paths)
        model = calibrate(
            base,
            shared,
            lab,
            marker_model,
            variants=p.get("variants", 2),
            motion=motion,
            progress=lambda f, *m: ctx.progress(0.05 + 0.9 * f, "training"),
        )
    lineage = model.meta["lab_calibration"]
    lineage.update(
        base_version=base_mv.version,
        clinic=clinic,
        trial_ids=list(ids),
        lab_trials=[f"trial:{t}" for t in ids],
    )  # store ids, not the temp files' names
    hashes = file_hashes(shared_paths, root=data_dir)
    hashes += [{"name": f"trial:{t}", "sha256": store.trials.get(t).input_sha256} for t in ids]
    ctx.check_cancelled()  # a cancelled calibration leaves no version
    params = {
        "lab_calibration": {
            "clinic": clinic,
            "trial_ids": list(ids),
            "base_version": base_mv.version,
            "variants": p.get("variants", 2),
        },
        "n_trials": len(shared_paths) + len(ids),
    }
    registered = register_and_alias(
        ctx,
        motion,
        model_io.dumps(model),
        CANDIDATE,
        marker_model=marker_name,
        params=params,
        training_files=hashes,
        metrics={},
        parent_version=base_mv.version,
        reason={"by": f"job:{ctx.job.id}", "lab_calibration": clinic},
    )
    if p.get("promote"):  # production only through the gate; the candidate alias stays either way
        registered["gate"] = promote_through_gate(ctx, motion, registered["version"])
    return {
        "motion": motion,
        **registered,
        "base_version": base_mv.version,
        "clinic": clinic,
        "trial_ids": list(ids),
        "training": {k: model.meta["training"].get(k) for k in ("frames", "seconds")},
        "fit_before": lineage["fit_before"],
    }


@app.task(
    bind=True,
    base=JobTask,
    name="mocaplabel.calibrate",
    acks_late=False,  # acknowledged on receipt: the job sweep recovers it (workers.app)
    soft_time_limit=worker_settings().train_soft_time_limit,
    time_limit=worker_settings().train_time_limit,
)
def calibrate(self, job_id: str) -> dict:
    return run_job(self, job_id, _calibrate)
