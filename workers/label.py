"""Labelling tasks (``label`` queue): a whole trial file, or 2D centroids of a few frames.

``label_trial`` job params: ``trial_id`` (a row of ``trials``), optional ``model_version`` (a number or an
alias; default ``production`` of the trial's motion), ``temporal`` (consolidate over time) and
``adapt_subject`` (verify against the trial's own person; None or absent: the model's rules decide).
The labelled C3D and the report are written to the trial in the same transaction that marks the job
succeeded, so a redelivered job labels the trial once.
"""

from __future__ import annotations

import struct
import tempfile
import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from mocaplabel.errors import TrialFormatError

from .app import app
from .jobs import JobContext, JobTask, _settings, run_job

_SUFFIXES = {".c3d", ".trc"}
_models: OrderedDict[tuple[str, int, str], object] = OrderedDict()
_models_lock = threading.Lock()


def cached_model(store, motion: str, ref: int | str):
    """(version, model) of ``ref``; a version is immutable, so its loaded model is kept per process."""
    mv = store.models.resolve(motion, ref)
    key = (motion, mv.version, mv.artifact_sha256)
    with _models_lock:
        model = _models.get(key)
    if model is None:
        mv, model = store.models.load(motion, mv.version)
        with _models_lock:
            _models[key] = model
            while len(_models) > 4:
                _models.popitem(last=False)
    return mv, model


def c3d_rate(data: bytes) -> float:
    """The frame rate in a C3D header (float32 at byte 20; little-endian as our own writer emits), or 0."""
    if len(data) < 512 or data[1] != 0x50:
        return 0.0
    try:
        proc = data[(data[0] - 1) * 512 + 3]
        rate = struct.unpack("<f" if proc == 84 else ">f", data[20:24])[0]
    except (IndexError, struct.error):
        return 0.0
    return float(rate) if np.isfinite(rate) and rate > 0 else 0.0


def trial_report(labels, rate: float = 0.0) -> dict:
    """The report stored with a trial: per-frame assignment and confidence, per-marker summary.

    ``labels`` is the core's ``TrialLabels``; the per-frame arrays are (T, n_markers).
    """
    markers = [str(m) for m in labels.markers]
    assignment = np.asarray(labels.assignment, dtype=np.int64).reshape(-1, len(markers))
    confidence = np.asarray(labels.confidence, dtype=np.float64).reshape(-1, len(markers))
    n_frames = int(assignment.shape[0])
    seen = assignment >= 0
    coverage = seen.mean(axis=0) if n_frames else np.zeros(len(markers))
    counts = seen.sum(axis=0)
    conf_mean = np.where(seen, confidence, 0.0).sum(axis=0) / np.maximum(counts, 1)
    report = {
        "markers": markers,
        "rate": float(getattr(labels, "rate", 0.0) or rate),
        "n_frames": n_frames,
        "assignment": assignment.tolist(),
        "confidence": np.round(confidence, 4).tolist(),
        "coverage": {m: float(c) for m, c in zip(markers, coverage, strict=True)},
        "mean_confidence": {m: float(c) for m, c in zip(markers, conf_mean, strict=True)},
    }
    filled, removed = getattr(labels, "temporal", None), getattr(labels, "removed", None)
    if filled is not None and removed is not None:  # temporal consolidation: what it filled and withdrew
        report["temporal"] = {
            "filled": dict(zip(markers, np.asarray(filled).sum(axis=0).astype(int).tolist(), strict=True)),
            "removed": dict(zip(markers, np.asarray(removed).sum(axis=0).astype(int).tolist(), strict=True)),
        }
    report["explanation"] = list(getattr(labels, "explanation", ()))  # why coverage is low, if it is
    subject = getattr(labels, "subject", None)
    if subject is not None:  # subject adaptation: frames profiled (0: too few, not applied), features
        report["subject_adaptation"] = dict(subject)
    return report


def _label_trial(ctx: JobContext) -> dict:
    store = ctx.store
    trial_id = ctx.params["trial_id"]
    trial = store.trials.get(trial_id)
    ctx.on_failure = lambda msg: store.trials.set_failed(trial_id, {"error": msg}, job_id=ctx.job.id)
    ref = ctx.params.get("model_version") or ctx.params.get("version") or "production"
    mv, model = cached_model(store, trial.motion, ref)
    suffix = Path(trial.original_name).suffix.lower()
    if suffix not in _SUFFIXES:
        suffix = "." + str(ctx.params.get("format", "c3d")).lower().lstrip(".")
    if suffix not in _SUFFIXES:
        raise TrialFormatError(f"{trial.original_name}: only C3D and TRC trials can be labelled")
    from mocaplabel import pipeline

    ctx.progress(0.02, f"labelling with {trial.motion} v{mv.version}")
    with tempfile.TemporaryDirectory(prefix="mocaplabel-job-") as tmp:
        src, dst = Path(tmp) / f"input{suffix}", Path(tmp) / "labelled.c3d"
        src.write_bytes(store.trials.input_bytes(trial_id))
        labels = pipeline.label_file(src, dst, model, progress=lambda f, *m: ctx.progress(0.02 + 0.95 * f),
                                     temporal=bool(ctx.params.get("temporal", False)),
                                     adapt_subject=ctx.params.get("adapt_subject"))
        labelled = dst.read_bytes()
    report = trial_report(labels, c3d_rate(labelled))
    result = {
        "trial_id": trial_id,
        "motion": trial.motion,
        "model_version": mv.version,
        "n_frames": report["n_frames"],
        "coverage": float(np.mean(list(report["coverage"].values()))) if report["coverage"] else 0.0,
        **{key: report[key] for key in ("temporal", "subject_adaptation", "explanation") if key in report},
    }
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
    soft_time_limit=_settings().label_soft_time_limit,
    time_limit=_settings().label_time_limit,
)
def label_trial(self, job_id: str) -> dict:
    return run_job(self, job_id, _label_trial)


def label_cloud(model, cloud: np.ndarray, vertical_axis: int = 2) -> dict:
    """One frame's labelling as JSON: the marker of each candidate (None: ghost) and per-marker confidence."""
    fl = model.label(cloud, vertical_axis)
    names = list(model.markers)
    per_candidate = fl.marker_of_candidates(len(cloud))
    return {
        "candidates": np.round(cloud, 3).tolist(),
        "labels": [names[m] if m >= 0 else None for m in per_candidate],
        "confidence": {n: float(c) for n, c in zip(names, fl.confidence, strict=True)},
        "occluded": [n for n, a in zip(names, fl.assignment, strict=True) if a < 0],
    }


def _label_frames_2d(ctx: JobContext) -> dict:
    """params: ``motion``, optional ``model_version``, ``calibration`` (``cameras.group_to_dict``) and
    ``frames2d`` (``cameras.frames2d_to_dict``). Result: per frame the reconstructed candidates (mm) and
    their labelling (thesis chapter 3, then chapter 4)."""
    from mocaplabel import cameras

    motion = ctx.params.get("motion") or ctx.job.motion
    mv, model = cached_model(ctx.store, motion, ctx.params.get("model_version") or "production")
    group = cameras.group_from_dict(ctx.params["calibration"])
    frames = cameras.frames2d_from_dict(ctx.params["frames2d"])
    rec = cameras.reconstruct(frames, group)
    out = []
    for t in range(len(rec)):
        cloud = np.asarray(rec[t], dtype=np.float64).reshape(-1, 3)
        out.append(label_cloud(model, cloud, int(ctx.params.get("vertical_axis", 2))))
        ctx.progress((t + 1) / max(1, len(rec)))
    return {"motion": motion, "model_version": mv.version, "frames": out}


@app.task(
    bind=True,
    base=JobTask,
    name="mocaplabel.label_frames_2d",
    soft_time_limit=_settings().label_soft_time_limit,
    time_limit=_settings().label_time_limit,
)
def label_frames_2d(self, job_id: str) -> dict:
    return run_job(self, job_id, _label_frames_2d)
