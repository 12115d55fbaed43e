"""Labelling tasks (``label`` queue): a whole trial file, or 2D centroids of a few frames.

``label_trial`` job params: ``trial_id`` (a row of ``trials``), optional ``model_version`` (a number or an
alias; default ``production`` of the trial's motion; the API resolves the upload's ``marker_model`` to a
number and records that version's marker model as ``marker_model``), and the labelling options
(:func:`job_options`):
``temporal`` (consolidate over time) with ``tracklets`` and ``gate``, and ``adapt_subject`` (verify
against the trial's own person; None or absent: whenever the model can adapt).
The labelled C3D and the report are written to the trial in the same transaction that marks the job
succeeded, so a redelivered job labels the trial once.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from mocaplabel import cameras, pipeline
from mocaplabel.errors import TrialFormatError
from mocaplabel.labelling import Labeller, LabellingOptions
from models_store.cache import store_model

from .app import app
from .jobs import JobContext, JobTask, run_job, worker_settings

_SUFFIXES = {".c3d", ".trc"}


def job_options(params: dict) -> LabellingOptions:
    """The labelling options a job's params ask for (the same names as the REST upload fields)."""
    return LabellingOptions(adapt_subject=params.get("adapt_subject"), temporal=bool(params.get("temporal")),
                            tracklets=params.get("tracklets") or "auto", gate=params.get("gate"))


def _label_trial(ctx: JobContext) -> dict:
    store = ctx.store
    trial_id = ctx.params["trial_id"]
    trial = store.trials.get(trial_id)
    ctx.on_failure = lambda msg: store.trials.set_failed(trial_id, {"error": msg}, job_id=ctx.job.id)
    ref = ctx.params.get("model_version") or ctx.params.get("version") or "production"
    mv, model = store_model(store, trial.motion, ref)
    labeller = Labeller(model, job_options(ctx.params))
    suffix = Path(trial.original_name).suffix.lower()
    if suffix not in _SUFFIXES:
        suffix = "." + str(ctx.params.get("format", "c3d")).lower().lstrip(".")
    if suffix not in _SUFFIXES:
        raise TrialFormatError(f"{trial.original_name}: only C3D and TRC trials can be labelled")
    ctx.progress(0.02, f"labelling with {trial.motion} v{mv.version}")
    with tempfile.TemporaryDirectory(prefix="mocaplabel-job-") as tmp:
        src, dst = Path(tmp) / f"input{suffix}", Path(tmp) / "labelled.c3d"
        src.write_bytes(store.trials.input_bytes(trial_id))
        labels = pipeline.label_file(src, dst, labeller, progress=lambda f, *m: ctx.progress(0.02 + 0.95 * f))
        labelled = dst.read_bytes()
    report = labels.to_json()
    result = {
        "trial_id": trial_id,
        "motion": trial.motion,
        "model_version": mv.version,
        "marker_model": mv.marker_model,
        "n_frames": report["n_frames"],
        "coverage": float(labels.coverage.mean()) if len(labels.markers) else 0.0,
        **{key: report[key] for key in ("temporal", "subject_adaptation", "explanation")
           if key in report},
    }
    if ctx.params.get("marker_model_choice"):  # the upload named none and its capture chose (upload)
        result["marker_model_choice"] = report["marker_model_choice"] = ctx.params["marker_model_choice"]
    ctx.succeed(
        result,
        also=lambda conn: store.trials.set_labelled(
            trial_id, labelled, report, mv.version, job_id=ctx.job.id, conn=conn
        ),
    )
    return result


@app.task(
    bind=True,
    base=JobTask,
    name="mocaplabel.label_trial",
    soft_time_limit=worker_settings().label_soft_time_limit,
    time_limit=worker_settings().label_time_limit,
)
def label_trial(self, job_id: str) -> dict:
    return run_job(self, job_id, _label_trial)


def _label_frames_2d(ctx: JobContext) -> dict:
    """params: ``motion``, optional ``model_version``, ``calibration`` (``cameras.group_to_dict``) and
    ``frames2d`` (``cameras.frames2d_to_dict``). Result: per frame the reconstructed candidates (mm) and
    their labelling (thesis chapter 3, then chapter 4), in the form of ``POST /v1/label/2d``."""
    motion = ctx.params.get("motion") or ctx.job.motion
    mv, model = store_model(ctx.store, motion, ctx.params.get("model_version") or "production")
    labeller = Labeller(model, job_options(ctx.params))
    group = cameras.group_from_dict(ctx.params["calibration"])
    frames = cameras.frames2d_from_dict(ctx.params["frames2d"])
    rec = cameras.reconstruct(frames, group)
    clouds = [np.asarray(rec[t], dtype=np.float64).reshape(-1, 3) for t in range(len(rec))]
    labels = labeller.label_batch(clouds, int(ctx.params.get("vertical_axis", 2)))
    ctx.progress(1.0)
    out = [{"points": np.round(c, 3).tolist(), **fl.to_json(labeller.markers)}
           for c, fl in zip(clouds, labels, strict=True)]
    return {"motion": motion, "model_version": mv.version, "markers": list(labeller.markers), "frames": out}


@app.task(
    bind=True,
    base=JobTask,
    name="mocaplabel.label_frames_2d",
    soft_time_limit=worker_settings().label_soft_time_limit,
    time_limit=worker_settings().label_time_limit,
)
def label_frames_2d(self, job_id: str) -> dict:
    return run_job(self, job_id, _label_frames_2d)
