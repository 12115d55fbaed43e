"""The evaluation gate: no model version becomes ``production`` without an evaluation recorded here.

A promotion evaluates the candidate and the production of its own marker model (the motion's production
when it is that marker model's, else the version serving that marker model's uploads; none: the candidate
is judged on its own) on the same held validation set
(``Settings.gate_validation``: labelled trials of subjects kept out of training), the same frames and the
same fixed corruption (``gate_occlusions`` hidden markers and ``gate_ghosts`` ghosts per frame, seed
``gate_seed``), and records both FA/FO/missed (thesis chapter 5) in ``evaluations``. A candidate worse than
that (:func:`not_worse`), one trained on a validation trial, or one that would move production to another
marker model (production labels every upload and gRPC frame naming none) is refused; an admin may force it,
and the forcing is recorded in the evaluation, the alias event and the audit log. Every way into
production goes through :func:`promote`: the REST and CLI promote, training jobs asking for
``alias: production``, and scheduled retraining. Two moves do not: the shipped defaults installed
into a motion with no version (there is no production to compare them with), and a rollback, which
returns to the version production named before (one that already served).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import sqlalchemy as sa

from .audit import Principal
from .db import as_utc, utcnow
from .errors import AliasNotSetError, StoreError
from .registry import PRODUCTION, ModelVersion, file_hashes
from .schema import evaluations

# The rule: the candidate may not make more false assignments (the dangerous error: a wrong label looks
# right) nor, beyond a small slack, miss more of the present markers than production, on the same
# corrupted frames. Missed (present but unassigned / present), not the thesis' FO (present but unassigned
# / unassigned): with nothing hidden, every unassigned marker is a false occlusion, so a model that labels
# nothing and one that leaves one marker out both have FO 100 %.
FA_SLACK = 0.001
MISSED_SLACK = 0.01


class GateError(StoreError):
    """The gate cannot evaluate: no validation set for the motion, or its files are missing."""


class GateRefusedError(StoreError):
    """The candidate is worse than the production of its marker model on the validation set, was
    trained on it, or would move production to another marker model."""

    def __init__(self, message: str, evaluation: Evaluation) -> None:
        super().__init__(message)
        self.evaluation = evaluation


@dataclass(frozen=True)
class Evaluation:
    id: int
    motion: str
    version: int
    production_version: int | None
    validation: dict
    candidate: dict
    production: dict | None
    passed: bool
    rule: str
    forced: bool
    by: str
    created: datetime

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "motion": self.motion,
            "version": self.version,
            "production_version": self.production_version,
            "validation": self.validation,
            "candidate": self.candidate,
            "production": self.production,
            "passed": self.passed,
            "rule": self.rule,
            "forced": self.forced,
            "by": self.by,
            "created": self.created.isoformat(),
        }


def not_worse(new: dict, old: dict | None) -> tuple[bool, str]:
    """(promote?, the rule and its numbers as text). With no production yet, a new version is accepted."""
    if not old:
        return True, "no production version: accept"
    if not all(k in new and k in old for k in ("fa", "missed")):
        return False, "FA/missed missing from an evaluation: keep production"
    ok_fa = new["fa"] <= old["fa"] + FA_SLACK
    ok_missed = new["missed"] <= old["missed"] + MISSED_SLACK
    rule = (
        f"FA new {new['fa']:.4%} <= production {old['fa']:.4%} + {FA_SLACK:.2%}: {ok_fa}; "
        f"missed new {new['missed']:.4%} <= production {old['missed']:.4%} + {MISSED_SLACK:.2%}: {ok_missed}"
    )
    return ok_fa and ok_missed, rule


_TRIALS: dict[tuple[str, int, int], object] = {}  # (path, sha256) → Trial: validation files are read once
_TRIALS_LOCK = threading.Lock()


def validation_set(settings, motion: str) -> tuple[list[Path], dict]:
    """(paths, description) of ``motion``'s held validation set; GateError when none is usable."""
    names = (settings.gate_validation or {}).get(motion) or []
    if not names:
        raise GateError(
            f"no validation set for motion {motion!r}: set MOCAPLABEL_GATE_VALIDATION (a JSON object "
            "motion → labelled trials under the data folder) before promoting"
        )
    root = Path(settings.data_dir).resolve()
    paths = []
    for name in names:
        p = (root / name).resolve()
        if not p.is_relative_to(root) or not p.is_file():
            # the data folder is the server's: name only the configured file, not where it was looked for
            raise GateError(f"validation trial {name} of {motion!r} is not in the data folder")
        paths.append(p)
    files = file_hashes(paths, root=root)
    return paths, {
        "files": files,
        "frames": settings.gate_frames,
        "step": settings.gate_step,
        "occlusions": settings.gate_occlusions,
        "ghosts": settings.gate_ghosts,
        "seed": settings.gate_seed,
    }


def _trials(paths: list[Path]) -> list:
    from mocaplabel.io import read_trial

    out = []
    for p in paths:
        st = p.stat()
        key = (str(p), st.st_mtime_ns, st.st_size)
        with _TRIALS_LOCK:
            trial = _TRIALS.get(key)
        if trial is None:
            trial = read_trial(p)
            with _TRIALS_LOCK:
                _TRIALS[key] = trial
        out.append(trial)
    return out


def measure(model, trials: list, validation: dict) -> dict:
    """FA/FO per frame of ``model`` on the validation frames under the fixed corruption."""
    import numpy as np

    from mocaplabel.dataset import labelled_frames
    from mocaplabel.evaluation import evaluate

    frames, _ = labelled_frames(trials, model.marker_model, validation["step"])
    frames = frames[np.isfinite(frames).all(axis=(1, 2))][: validation["frames"]]
    if len(frames) == 0:
        raise GateError("the validation trials have no complete frame of this model's markers")
    report = evaluate(
        model,
        frames,
        occlusions=validation["occlusions"],
        ghosts=validation["ghosts"],
        n_frames=None,
        seed=validation["seed"],
    )
    rates = report["rates"]
    return {
        "fa": float(rates["fa"]),
        "fo": float(rates["fo"]),
        "missed": float(rates["missed"]),
        "frames": int(report["frames"]),
    }


def _contaminated(mv: ModelVersion, validation: dict) -> list[str]:
    held = {f["sha256"] for f in validation["files"]}
    return sorted(f.get("name", "?") for f in mv.training_files if f.get("sha256") in held)


def _production_of(store, motion: str, candidate: ModelVersion) -> ModelVersion | None:
    """What the candidate is compared with: the production of its own marker model (the motion's
    production when it is that marker model's, the candidate itself when it is production, else the
    version that serves that marker model's uploads: ``ModelRegistry.production_for``), None when that
    marker model has none. Another marker model's figures are on other markers: no comparison."""
    try:
        prod = store.models.resolve(motion, PRODUCTION)
    except AliasNotSetError:
        prod = None
    if prod is not None and prod.version == candidate.version:
        return prod
    return store.models.production_for(motion, candidate.marker_model, excluding=candidate.version)


def evaluate_for_production(store, motion: str, version: int, by: Principal) -> Evaluation:
    """Evaluate ``version`` beside the production of its marker model (:func:`_production_of`) on the
    validation set and record it; with none, it passes on its own (a model trained on the validation
    set is still refused)."""
    store.models.get(motion, version)  # an unknown motion or version is NotFound before anything else
    paths, validation = validation_set(store.settings, motion)
    candidate_mv, candidate = store.models.load(motion, version)
    prod_mv = _production_of(store, motion, candidate_mv)
    trials = _trials(paths)
    new = measure(candidate, trials, validation)
    old = None
    if prod_mv is not None:
        old = new if prod_mv.version == version else \
            measure(store.models.load(motion, prod_mv.version)[1], trials, validation)
    passed, rule = not_worse(new, old)
    if old is None:
        rule = f"no production version for marker model {candidate_mv.marker_model}: accept"
    leaked = _contaminated(candidate_mv, validation)
    if leaked:
        passed, rule = False, f"trained on validation trials {', '.join(leaked)}: its figures mean nothing"
    values = {
        "motion": motion,
        "version": version,
        "production_version": prod_mv.version if prod_mv else None,
        "validation": validation,
        "candidate_metrics": new,
        "production_metrics": old,
        "passed": passed,
        "rule": rule,
        "forced": False,
        "by": who(by),
        "created": utcnow(),
    }
    with store.engine.begin() as conn:
        eid = conn.execute(evaluations.insert().values(**values).returning(evaluations.c.id)).scalar_one()
    return get_evaluation(store, eid)


def who(p: Principal) -> str:
    return f"{p.key_name} ({'admin' if p.is_admin else 'clinic ' + str(p.clinic)})"[:160]


def get_evaluation(store, evaluation_id: int) -> Evaluation:
    with store.engine.connect() as conn:
        r = conn.execute(sa.select(evaluations).where(evaluations.c.id == evaluation_id)).one()
    return Evaluation(
        r.id,
        r.motion,
        r.version,
        r.production_version,
        r.validation,
        r.candidate_metrics,
        r.production_metrics,
        bool(r.passed),
        r.rule,
        bool(r.forced),
        r.by,
        as_utc(r.created),
    )


def list_evaluations(store, motion: str, version: int | None = None) -> list[Evaluation]:
    q = sa.select(evaluations.c.id).where(evaluations.c.motion == motion).order_by(evaluations.c.id)
    if version is not None:
        q = q.where(evaluations.c.version == version)
    with store.engine.connect() as conn:
        ids = conn.execute(q).scalars().all()
    return [get_evaluation(store, i) for i in ids]


def promote(
    store, motion: str, version: int, by: Principal, *, force: bool = False, reason: dict | None = None
) -> tuple[ModelVersion, Evaluation]:
    """Make ``version`` production through the gate: evaluated and recorded first; refused
    (GateRefusedError) when worse than the production of its marker model, or when it would move
    production to another marker model, unless ``force`` by an admin (recorded)."""
    if force and not by.is_admin:
        raise StoreError("only an admin key may force a promotion past the evaluation gate")
    ev = evaluate_for_production(store, motion, version, by)
    if not ev.passed and not force:
        raise GateRefusedError(
            f"{motion} v{version} is not promoted: {ev.rule} (evaluation {ev.id}; an admin may force it)", ev
        )
    # The evaluation judged the candidate among models of its own marker model, but production labels
    # every upload and gRPC frame that names none: moving it to another marker model is a decision the
    # figures cannot make (they are on other markers), so it takes an admin's force, recorded.
    try:
        current = store.models.resolve(motion, PRODUCTION)
    except AliasNotSetError:
        current = None
    candidate_mm = store.models.get(motion, version).marker_model
    switch = current is not None and current.version != version and current.marker_model != candidate_mm
    if switch and not force:
        raise GateRefusedError(
            f"{motion} v{version} is not promoted: production is v{current.version} of marker model "
            f"{current.marker_model}, and promoting this {candidate_mm} model would make it label every "
            f"upload and gRPC frame that names no marker model (evaluation {ev.id}: {ev.rule}; uploads "
            f"naming marker_model={candidate_mm} get it without a promotion; an admin may force it)", ev
        )
    forced = force and (switch or not ev.passed)
    with store.engine.begin() as conn:
        if forced:
            conn.execute(evaluations.update().where(evaluations.c.id == ev.id).values(forced=True))
        store.audit.record(
            by,
            "model.promote.forced" if forced else "model.promote",
            f"{motion}/v{version}",
            {"evaluation": ev.id, "rule": ev.rule, "from": current.version if current else None,
             "compared_with": ev.production_version,
             **({"marker_model": f"{current.marker_model} -> {candidate_mm}"} if switch else {})},
            conn=conn,
        )
    mv = store.models.promote(
        motion,
        version,
        PRODUCTION,
        reason={**(reason or {}), "by": who(by), "evaluation": ev.id, "forced": forced},
    )
    return mv, get_evaluation(store, ev.id)
