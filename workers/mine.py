"""Ensemble mining (thesis §4.5.3, genetic search) as a resumable job whose candidate evaluations fan
out over the queue.

The ``mine`` job (``train`` queue) runs :class:`mocaplabel.mining.GeneticSearch` with an evaluator that
sends each generation's new candidates as a Celery group of ``mine_evaluate`` tasks (``label`` queue:
short, pure, run by as many worker processes as there are), waits for them, and after every generation
saves the search state (seeded generator included) as the job's checkpoint. A redelivered job resumes
from the last checkpoint, and as the search is deterministic the result is the one an uninterrupted run
gives. Evaluation task ids are derived from (job, settings, subset), so results a killed run already
computed are picked up from the result backend rather than computed again.

The ensemble (``select_ensemble``) is assembled onto the full solver of ``base_version`` (default: the
motion's production version) and registered as a new version, once (``source_job_id``).

Job params: ``files`` (relative to ``data_dir``), ``marker_model``, ``step``, ``held_subjects`` (default:
the last third of the subjects), ``settings`` (MiningSettings fields), ``target`` (hit rate, default
0.95), ``population``, ``generations``, ``max_evaluations``, ``seed``, ``min_size``, ``init_sizes``,
``per_marker``, ``base_version``, ``alias``.
"""

from __future__ import annotations

import json
import math
import uuid
from pathlib import Path

from celery import group

from mocaplabel.errors import MocapError

from .app import app, queue_for
from .jobs import JobContext, JobTask, run_job, worker_settings
from .limits import check_params
from .train import DEFAULT_MARKER_MODEL, read_trials, register_and_alias, resolve_files

SEARCH_PARAMS = ("population", "generations", "max_evaluations", "seed", "min_size", "init_sizes")


def local_spec(spec: dict) -> dict:
    """The data spec with this node's absolute paths (jobs carry paths relative to ``data_dir``)."""
    return {**spec, "files": [str(p) for p in resolve_files(spec["files"])]}


@app.task(
    name="mocaplabel.mine_evaluate",
    acks_late=True,
    reject_on_worker_lost=True,
    soft_time_limit=worker_settings().label_soft_time_limit,
    time_limit=worker_settings().label_time_limit,
)
def mine_evaluate(subset: list[int], spec: dict, settings: dict) -> dict:
    """One candidate of a mining job: pure, so running it twice (after a crash) is harmless."""
    from mocaplabel.mining import evaluate_candidate

    return evaluate_candidate(tuple(subset), local_spec(spec), settings).to_dict()


def _task_id(job_id: str, settings: dict, subset) -> str:
    key = json.dumps([job_id, settings, sorted(int(m) for m in subset)], sort_keys=True)
    return str(uuid.uuid5(uuid.NAMESPACE_OID, key))


def queue_evaluator(ctx: JobContext, spec: dict, settings: dict):
    """A mining Evaluator that maps ``mine_evaluate`` over the workers of the label queue."""
    from mocaplabel.mining import CandidateResult

    s = worker_settings()
    queue = queue_for("mocaplabel.mine_evaluate", s)

    def run(subsets):
        sigs = [
            mine_evaluate.si(list(sub), spec, settings).set(
                queue=queue, task_id=_task_id(ctx.job.id, settings, sub)
            )
            for sub in subsets
        ]
        res = group(sigs).apply_async()
        out = res.get(timeout=s.train_soft_time_limit, disable_sync_subtasks=False, propagate=True)
        return [CandidateResult.from_dict(d) for d in out]

    return run


def default_held_subjects(paths: list[Path]) -> list[str]:
    from mocaplabel.dataset import subject_id

    subjects = sorted({subject_id(t) for t in read_trials(paths)})
    if len(subjects) < 2:
        raise MocapError("mining needs trials of at least two subjects (fit and held-out)")
    return subjects[-max(1, math.ceil(len(subjects) / 3)) :]


def _mine(ctx: JobContext) -> dict:
    from mocaplabel import model_io
    from mocaplabel.markers import load_marker_model
    from mocaplabel.mining import GeneticSearch, MiningSettings, assemble_model, select_ensemble
    from models_store import file_hashes

    p = ctx.params
    check_params("mine", p)
    store = ctx.store
    motion = p.get("motion") or ctx.job.motion
    if not motion or not p.get("files"):
        raise MocapError("a mining job needs a motion and 'files' (labelled trials under data_dir)")
    paths = resolve_files(p["files"])
    marker_name = p.get("marker_model", DEFAULT_MARKER_MODEL)
    n_model = load_marker_model(marker_name).n
    base, full_model = store.models.load(motion, p.get("base_version") or "production")
    spec = {
        "files": list(p["files"]),
        "marker_model": marker_name,
        "step": int(p.get("step", 4)),
        "held_subjects": p.get("held_subjects") or default_held_subjects(paths),
        "held_step": int(p.get("held_step", 1)),
    }
    settings = MiningSettings(**(p.get("settings") or {})).to_dict()
    target = p.get("target", 0.95)
    evaluate = queue_evaluator(ctx, spec, settings)

    saved = store.jobs.load_checkpoint(ctx.job.id)
    if saved is not None:
        resumed_from, state = saved
        search = GeneticSearch.from_state(state, evaluate)
        ctx.progress(0.05, f"resuming after generation {resumed_from}")
    else:
        resumed_from = 0
        kw = {k: p[k] for k in SEARCH_PARAMS if k in p}
        if "init_sizes" in kw:
            kw["init_sizes"] = tuple(kw["init_sizes"])
        search = GeneticSearch(n_model, target, evaluate, **kw)
    while not search.done():
        search.step()
        store.jobs.save_checkpoint(ctx.job.id, search.generation, search.state_dict())
        last = search.history[-1]
        ctx.progress(
            0.05 + 0.8 * search.generation / max(1, search.generations),
            f"generation {search.generation}/{search.generations}: {last['evaluations']} evaluated, "
            f"{last['archive']} in the ensemble",
        )

    chosen = select_ensemble(search.results.values(), target, n_model, per_marker=int(p.get("per_marker", 3)))
    if not chosen:
        raise MocapError("mining found no partial solver worth keeping; lower 'target' or mine longer")
    ctx.progress(0.87, f"fitting {len(chosen)} chosen partial solvers")
    keep = {**settings, "keep_solver": True}
    fitted = queue_evaluator(ctx, spec, keep)([r.markers for r in chosen])
    model = assemble_model(full_model, fitted, local_spec(spec), settings)
    mining_meta = {
        "target": target,
        "generations": search.generation,
        "evaluations": search.history[-1]["evaluations"],
        "ensemble": [list(r.markers) for r in chosen],
        "held_subjects": spec["held_subjects"],
        "resumed_from": resumed_from,
    }
    ctx.check_cancelled()  # a cancelled mining leaves no version
    registered = register_and_alias(
        ctx,
        motion,
        model_io.dumps(model),
        p.get("alias"),
        marker_model=marker_name,
        params={"mining": {k: v for k, v in p.items() if k != "files"}, "settings": settings},
        training_files=file_hashes(paths, root=worker_settings().data_dir),
        metrics={"partial_solver_hit_rates": {",".join(map(str, r.markers)): r.hit_rates for r in fitted}},
        parent_version=base.version,
        reason={"by": f"mine:{ctx.job.id}"},
        note=f"mined ensemble of {len(chosen)} partial solvers on v{base.version}",
    )
    return {"motion": motion, **registered, **mining_meta, "history": search.history}


@app.task(
    bind=True,
    base=JobTask,
    name="mocaplabel.mine",
    acks_late=False,  # acknowledged on receipt: the job sweep recovers it (workers.app)
    soft_time_limit=worker_settings().train_soft_time_limit,
    time_limit=worker_settings().train_time_limit,
)
def mine(self, job_id: str) -> dict:
    return run_job(self, job_id, _mine)
