"""Scheduled retraining (thesis §6.3, the semi-supervised loop): verified trials → new version →
``candidate`` → ``production`` only if it is not worse on held-out verified trials, and then only
through the evaluation gate (``models_store.gate``) every promotion passes.

One beat sends ``mocaplabel.retrain(motion=...)`` per motion type every ``retrain_interval`` seconds (see
``workers.app.retrain_schedule``; run exactly one ``celery beat``). A lease ``retrain:<motion>`` in the
database makes a second retraining of the same motion, from any node, skip instead of running alongside.
The rule and both versions' metrics are recorded in the job result, the new version's metrics and the
alias event.
"""

from __future__ import annotations

import hashlib

from mocaplabel.errors import MocapError
from models_store import CANDIDATE, PRODUCTION, AliasNotSetError, LockHeldError, gate
from models_store.audit import SYSTEM, Principal
from models_store.gate import not_worse

from .app import app
from .jobs import JobContext, JobTask, get_store, run_job, worker_settings
from .limits import check_params
from .train import DEFAULT_MARKER_MODEL, evaluate_on, read_trials, store_trial_files, train_config

__all__ = ["not_worse", "retrain", "split_holdout"]  # not_worse: the gate's rule, here on held-out trials


def split_holdout(trial_ids: list[str], fraction: float) -> tuple[list[str], list[str]]:
    """(train, held out): a stable split by hashed trial id, at least one of each."""
    ranked = sorted(trial_ids, key=lambda t: hashlib.sha256(t.encode()).hexdigest())
    n_hold = min(len(ranked) - 1, max(1, round(fraction * len(ranked))))
    return ranked[n_hold:], ranked[:n_hold]


def _retrain(ctx: JobContext) -> dict:
    s = worker_settings()
    store = ctx.store
    check_params("retrain", ctx.params)
    motion = ctx.params["motion"]
    try:
        with store.locks.hold(f"retrain:{motion}", ttl=s.train_time_limit):
            verified = [t.id for t in store.trials.list_verified(motion)]
            if len(verified) < max(2, s.retrain_min_trials):
                return {
                    "motion": motion,
                    "skipped": f"{len(verified)} verified trials, need {s.retrain_min_trials}",
                }
            from mocaplabel import model_io, training
            from mocaplabel.markers import load_marker_model

            train_ids, hold_ids = split_holdout(verified, s.retrain_holdout)
            try:
                prod, prod_model = store.models.load(motion, PRODUCTION)
            except AliasNotSetError:
                prod, prod_model = None, None
            marker_name = prod.marker_model if prod else DEFAULT_MARKER_MODEL
            config = ctx.params.get("config") or s.retrain_config
            with (
                store_trial_files(store, train_ids) as tr_paths,
                store_trial_files(store, hold_ids) as ho_paths,
            ):
                ctx.progress(0.02, f"training on {len(train_ids)} verified trials")
                model = training.train(
                    read_trials(tr_paths),
                    load_marker_model(marker_name),
                    config=train_config(config),
                    progress=lambda f, *m: ctx.progress(0.02 + 0.8 * f, "training"),
                    motion=motion,
                )
                ctx.progress(0.85, f"evaluating on {len(hold_ids)} held-out trials")
                new_metrics = evaluate_on(model, ho_paths)
                old_metrics = evaluate_on(prod_model, ho_paths) if prod_model is not None else None
            promote, rule = not_worse(new_metrics, old_metrics)
            hashes = [{"name": f"trial:{t}", "sha256": store.trials.get(t).input_sha256} for t in train_ids]
            decision = {
                "rule": rule,
                "promoted": promote,
                "holdout_trials": hold_ids,
                "new": new_metrics,
                "production": old_metrics,
                "production_version": prod.version if prod else None,
            }
            ctx.check_cancelled()  # a cancelled retraining leaves no version
            mv = store.models.register(
                motion,
                model_io.dumps(model),
                marker_model=marker_name,
                params={"config": config, "n_trials": len(train_ids), "retrain": True},
                training_files=hashes,
                metrics={**new_metrics, "retrain_decision": decision},
                parent_version=prod.version if prod else None,
                source_job_id=ctx.job.id,
                alias=CANDIDATE,
                reason={"by": f"retrain:{ctx.job.id}", **decision},
            )
            if promote:
                # the held-out verdict is not enough: the gate's validation set must agree too
                who = Principal(f"{SYSTEM}:retrain", None, True)
                try:
                    _mv, ev = gate.promote(store, motion, mv.version, who,
                                           reason={"job": ctx.job.id, **decision})
                    decision["gate"] = ev.to_dict()
                except (gate.GateRefusedError, gate.GateError) as exc:
                    decision["promoted"] = False
                    decision["gate"] = getattr(exc, "evaluation", None) and exc.evaluation.to_dict()
                    decision["gate_refusal"] = str(exc)
            return {"motion": motion, "version": mv.version, **decision}
    except LockHeldError as exc:
        return {"motion": motion, "skipped": str(exc)}


@app.task(
    bind=True,
    base=JobTask,
    name="mocaplabel.retrain",
    acks_late=False,  # acknowledged on receipt: the job sweep recovers it (workers.app)
    soft_time_limit=worker_settings().train_soft_time_limit,
    time_limit=worker_settings().train_time_limit,
)
def retrain(self, job_id: str | None = None, motion: str | None = None) -> dict:
    """From the beat (``motion=``, no job yet: the task id becomes the job id) or from ``submit_job``."""
    if job_id is None:
        if not motion:
            raise MocapError("retrain needs a motion")
        job_id = (
            get_store().jobs.create("retrain", {"motion": motion}, motion=motion, job_id=self.request.id).id
        )
    return run_job(self, job_id, _retrain)
