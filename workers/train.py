"""Training and evaluation tasks (``train`` queue).

``train`` job params (all optional but one source of trials):
  ``files``: trial files, relative to ``data_dir`` or absolute; ``trial_ids``: verified trials of the store;
  ``marker_model`` (default ``helen-hayes-15``); ``config``: ``"fast"`` or ``"default"``;
  ``holdout_files`` / ``holdout_trial_ids``: trials to evaluate the new version on (metrics recorded);
  ``parent_version``; ``alias``: move this alias (e.g. ``candidate``) to the new version; ``production``
  only through the evaluation gate (``models_store.gate``: the result says whether it passed).
The version is registered with ``source_job_id`` = the job id, so a redelivered job registers once.

``evaluate`` job params: ``motion``, ``version`` (number or alias), and ``files`` / ``trial_ids``.
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from mocaplabel.errors import MocapError

from .app import app
from .jobs import JobContext, JobTask, run_job, worker_settings
from .limits import check_params

DEFAULT_MARKER_MODEL = "helen-hayes-15"


def resolve_files(files: Sequence[str], data_dir: Path | None = None) -> list[Path]:
    """Absolute paths of trial files named relative to ``data_dir``; all must exist inside it.

    Job parameters come from API clients: a path outside the data folder (absolute, or climbing out
    with ``..``) is refused without saying whether it exists, so no worker file can be read or probed."""
    root = Path(data_dir or worker_settings().data_dir).resolve()
    out = []
    for f in files:
        p = (root / f).resolve()
        # the text goes back to API clients: it names their file, never the server's folders
        if not p.is_relative_to(root):
            raise MocapError(f"training file {f} is outside the data folder; name it relative to that folder")
        if not p.is_file():
            raise MocapError(f"training file {f} not found in the data folder")
        out.append(p)
    return out


@contextmanager
def store_trial_files(store, trial_ids: Sequence[str]) -> Iterator[list[Path]]:
    """The ground truth C3D of stored trials (corrected if the clinic sent a correction), as temp files."""
    with tempfile.TemporaryDirectory(prefix="mocaplabel-trials-") as tmp:
        paths = []
        for tid in trial_ids:
            data = store.trials.ground_truth_bytes(tid)
            if data is None:
                raise MocapError(f"trial {tid} has no labelled or corrected C3D to learn from")
            p = Path(tmp) / f"{tid}.c3d"
            p.write_bytes(data)
            paths.append(p)
        yield paths


def read_trials(paths: Sequence[Path]) -> list:
    from mocaplabel.io import read_trial

    return [read_trial(p) for p in paths]


def train_config(name: str | dict | None):
    from mocaplabel.training import TrainConfig

    if name in (None, "default"):
        return TrainConfig()
    if name == "fast":
        return TrainConfig.fast()
    if isinstance(name, dict):
        return TrainConfig(**name)
    raise MocapError(f"unknown training config {name!r}: use 'fast' or 'default'")


def evaluate_on(model, paths: Sequence[Path]) -> dict:
    if not paths:
        return {}
    from mocaplabel.evaluation import evaluate

    report = evaluate(model, read_trials(paths))
    return metrics_of(report)


def metrics_of(report: dict) -> dict:
    """The version's metrics from an evaluation report (thesis protocol: FA = false assignments /
    assigned, FO = false occlusions / unassigned; both lower is better)."""
    rates = report.get("rates", {})
    keep = ("fa", "fo", "missed", "precision", "recall", "f1")
    return {
        **{k: float(rates[k]) for k in keep if k in rates},
        **{k: report[k] for k in ("frames", "occlusions", "ghosts", "seed") if k in report},
    }


def register_and_alias(ctx: JobContext, motion: str, artifact: bytes, alias: str | None, **register) -> dict:
    """Register the job's version; ``alias`` is moved with it, except ``production``, which only the
    evaluation gate gives (in the name of the admin who asked for the job). {"version", "gate"?}."""
    from models_store import PRODUCTION

    direct = None if alias == PRODUCTION else alias
    mv = ctx.store.models.register(motion, artifact, alias=direct, source_job_id=ctx.job.id, **register)
    out: dict = {"version": mv.version}
    if alias == PRODUCTION:
        out["gate"] = promote_through_gate(ctx, motion, mv.version)
    return out


def promote_through_gate(ctx: JobContext, motion: str, version: int) -> dict:
    """Ask the evaluation gate to make ``version`` production, in the name of the admin who asked for the
    job: {"promoted", the evaluation} or {"promoted": False, "rule": why it could not evaluate}."""
    from models_store import gate
    from models_store.audit import Principal

    who = Principal(str(ctx.params.get("requested_by") or f"job:{ctx.job.id}"), None, True)
    try:
        _mv, ev = gate.promote(ctx.store, motion, version, who, reason={"job": ctx.job.id})
        return {"promoted": True, **ev.to_dict()}
    except gate.GateRefusedError as exc:
        return {"promoted": False, **exc.evaluation.to_dict()}
    except gate.GateError as exc:
        return {"promoted": False, "rule": str(exc)}


@contextmanager
def _trial_paths(ctx: JobContext, files_key: str, ids_key: str) -> Iterator[list[Path]]:
    files = resolve_files(ctx.params.get(files_key) or [])
    with store_trial_files(ctx.store, ctx.params.get(ids_key) or []) as stored:
        yield files + stored


def _train(ctx: JobContext) -> dict:
    from mocaplabel import model_io, training
    from mocaplabel.markers import load_marker_model
    from models_store import file_hashes

    p = ctx.params
    check_params("train", p)
    motion = p.get("motion") or ctx.job.motion
    if not motion:
        raise MocapError("a training job needs a motion")
    marker_name = p.get("marker_model", DEFAULT_MARKER_MODEL)
    marker_model = load_marker_model(marker_name)
    config = train_config(p.get("config"))
    with (
        _trial_paths(ctx, "files", "trial_ids") as paths,
        _trial_paths(ctx, "holdout_files", "holdout_trial_ids") as holdout,
    ):
        if not paths:
            raise MocapError("a training job needs trials: give 'files' or 'trial_ids'")
        ctx.progress(0.01, f"reading {len(paths)} trials")
        trials = read_trials(paths)
        model = training.train(
            trials,
            marker_model,
            config=config,
            progress=lambda f, *m: ctx.progress(0.02 + 0.8 * f, "training"),
            motion=motion,
        )
        ctx.progress(0.85, "evaluating")
        metrics = evaluate_on(model, holdout)
        hashes = file_hashes(resolve_files(p.get("files") or []), root=worker_settings().data_dir)
        hashes += [
            {"name": f"trial:{t}", "sha256": ctx.store.trials.get(t).input_sha256}
            for t in p.get("trial_ids") or []
        ]
    ctx.check_cancelled()  # a cancelled training leaves no version
    registered = register_and_alias(
        ctx,
        motion,
        model_io.dumps(model),
        p.get("alias"),
        marker_model=marker_name,
        params={"config": p.get("config") or "default", "n_trials": len(paths)},
        training_files=hashes,
        metrics=metrics,
        parent_version=p.get("parent_version"),
        reason={"by": f"job:{ctx.job.id}"},
    )
    return {"motion": motion, **registered, "metrics": metrics}


@app.task(
    bind=True,
    base=JobTask,
    name="mocaplabel.train",
    acks_late=False,  # acknowledged on receipt: the job sweep recovers it (workers.app)
    soft_time_limit=worker_settings().train_soft_time_limit,
    time_limit=worker_settings().train_time_limit,
)
def train(self, job_id: str) -> dict:
    return run_job(self, job_id, _train)


def _evaluate(ctx: JobContext) -> dict:
    p = ctx.params
    motion = p.get("motion") or ctx.job.motion
    mv, model = ctx.store.models.load(motion, p.get("version") or "production")
    with _trial_paths(ctx, "files", "trial_ids") as paths:
        if not paths:
            raise MocapError("an evaluation job needs trials: give 'files' or 'trial_ids'")
        metrics = evaluate_on(model, paths)
    return {"motion": motion, "version": mv.version, "metrics": metrics}


@app.task(
    bind=True,
    base=JobTask,
    name="mocaplabel.evaluate",
    acks_late=False,  # acknowledged on receipt: the job sweep recovers it (workers.app)
    soft_time_limit=worker_settings().train_soft_time_limit,
    time_limit=worker_settings().train_time_limit,
)
def evaluate(self, job_id: str) -> dict:
    return run_job(self, job_id, _evaluate)
