"""What the routes need from the model store and the job queue, behind one object.

The tables are ``models_store.schema``'s. The few queries the API needs that the store's own modules
do not offer (a trial and its job created together, a trial's metadata without its blobs) are written
here, on those tables; everything about model versions goes through the store's own functions.
"""

from __future__ import annotations

import hashlib
import logging
import re
import threading
import time
import uuid
from typing import Any

import numpy as np
import sqlalchemy as sa
from fastapi import Request

from models_store import db as store_db
from models_store.schema import jobs, motion_types, trials
from models_store.settings import Settings as StoreSettings
from models_store.store import Store, open_store

from .config import ApiSettings
from .problems import ApiProblem
from .schemas import JobOut, ModelVersionOut, MotionOut, TrialOut
from .uploads import StoredUpload

_ALIAS_TTL = 2.0  # seconds a resolved alias is trusted by the synchronous labeller
_MAX_PLOTS = 64  # rendered report plots kept per API process
_MAX_MODELS = 8  # loaded models kept per API process
_KEY_TTL = 5.0  # seconds a verified API key is trusted without a lookup (a revocation takes this long)
_REF = re.compile(r"^(\d{1,9}|[a-z][a-z0-9_.-]{0,31})$")
# A worker names the temporary copy it parsed; a client only knows the file it sent.
_WORKER_PATH = re.compile(r"\S*mocaplabel-job-[^/\s]+/input\.(?:c3d|trc)")
_TRIAL_META = [c for c in trials.c if c.name not in ("input_data", "labelled_c3d", "corrected_c3d")]

log = logging.getLogger(__name__)


class Backend:
    """Built once per app; thread-safe (routes run in the threadpool)."""

    def __init__(self, api: ApiSettings, store: Store | None = None) -> None:
        self.api = api
        self.store = store or open_store()  # migrates and installs the shipped default model on first use
        self.store_settings: StoreSettings = self.store.settings or StoreSettings()
        self.engine = self.store.engine
        self._models: dict[tuple[str, str], Any] = {}
        self._refs: dict[tuple[str, str], tuple[int, float]] = {}
        self._keys: dict[str, tuple[str, float]] = {}
        self._plots: dict[str, dict[str, str]] = {}
        self._models_lock = threading.Lock()

    # -- API keys -------------------------------------------------------------------------------
    def key_name(self, key: str) -> str | None:
        """The name of a key checked less than ``_KEY_TTL`` seconds ago (no database access), else None."""
        hit = self._keys.get(hashlib.sha256(key.encode()).hexdigest())
        if hit is not None and time.monotonic() - hit[1] < _KEY_TTL:
            return hit[0]
        return None

    def check_key(self, key: str) -> str | None:
        """Look the key up in the store (only its sha256 is kept, here as there)."""
        record = self.store.api_keys.verify(key)
        digest = hashlib.sha256(key.encode()).hexdigest()
        if record is None:
            self._keys.pop(digest, None)
            return None
        if len(self._keys) > 10_000:
            self._keys.clear()
        self._keys[digest] = (record.name, time.monotonic())
        return record.name

    # -- links ------------------------------------------------------------------------------------
    def _base(self, request: Request | None) -> str:
        if self.api.public_url:
            return self.api.public_url.rstrip("/")
        return ""  # relative links: correct behind any proxy that keeps the path

    def job_out(self, job: dict, request: Request | None) -> JobOut:
        base = self._base(request)
        links = {"self": f"{base}/v1/jobs/{job['id']}"}
        result = job.get("result") or None
        trial_id = (job.get("params") or {}).get("trial_id") or (result or {}).get("trial_id")
        if trial_id:
            links["trial"] = f"{base}/v1/trials/{trial_id}"
            if job["status"] == "succeeded":
                links["labelled_c3d"] = f"{base}/v1/trials/{trial_id}/labelled.c3d"
                links["report"] = f"{base}/v1/trials/{trial_id}/report"
                links["report_html"] = f"{base}/v1/trials/{trial_id}/report.html"
        if job.get("motion"):
            links["models"] = f"{base}/v1/models/{job['motion']}/versions"
        return JobOut(
            id=job["id"],
            kind=job["kind"],
            status=job["status"],
            progress=float(job.get("progress") or 0),
            created_at=store_db.as_utc(job.get("created")),
            updated_at=store_db.as_utc(job.get("finished") or job.get("started") or job.get("created")),
            error=_WORKER_PATH.sub("the uploaded file", job["error"]) if job.get("error") else None,
            links=links,
            result=result,
        )

    def trial_out(self, trial: dict, request: Request | None) -> TrialOut:
        base = self._base(request)
        tid = trial["id"]
        links = {"self": f"{base}/v1/trials/{tid}"}
        if trial.get("job_id"):
            links["job"] = f"{base}/v1/jobs/{trial['job_id']}"
        if trial["status"] == "labelled":
            links.update(
                labelled_c3d=f"{base}/v1/trials/{tid}/labelled.c3d",
                report=f"{base}/v1/trials/{tid}/report",
                report_html=f"{base}/v1/trials/{tid}/report.html",
            )
        mv = trial.get("model_version")
        return TrialOut(
            id=tid,
            motion=trial["motion"],
            status=trial["status"],
            original_name=trial.get("original_name"),
            model_version=None if mv is None else str(mv),
            verified=bool(trial.get("verified")),
            job_id=trial.get("job_id"),
            links=links,
        )

    # -- lookups ----------------------------------------------------------------------------------
    def job(self, job_id: str) -> dict:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(jobs).where(jobs.c.id == job_id)).first()
        if row is None:
            raise ApiProblem(404, "job-not-found", f"no job {job_id}")
        return dict(row._mapping)

    def trial(self, trial_id: str) -> dict:
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(*_TRIAL_META).where(trials.c.id == trial_id)).first()
        if row is None:
            raise ApiProblem(404, "trial-not-found", f"no trial {trial_id}")
        return dict(row._mapping)

    def _require_labelled(self, trial: dict) -> None:
        if trial["status"] != "labelled":
            state = "failed" if trial["status"] == "failed" else "not labelled yet"
            raise ApiProblem(
                409,
                "trial-not-labelled",
                f"trial {trial['id']} is {state}; poll its job "
                f"/v1/jobs/{trial.get('job_id')} until 'succeeded'",
            )

    def labelled_c3d(self, trial_id: str) -> bytes:
        trial = self.trial(trial_id)
        self._require_labelled(trial)
        with self.engine.connect() as conn:
            data = conn.execute(sa.select(trials.c.labelled_c3d).where(trials.c.id == trial_id)).scalar()
        if data is None:
            raise ApiProblem(409, "trial-not-labelled", f"trial {trial_id} has no labelled C3D")
        return bytes(data)

    def motion_exists(self, conn: sa.Connection, motion: str) -> bool:
        return (
            conn.execute(sa.select(motion_types.c.name).where(motion_types.c.name == motion)).first()
            is not None
        )

    def _unknown_motion(self, motion: str) -> ApiProblem:
        return ApiProblem(
            404, "motion-not-found", f"no motion type {motion!r}; GET /v1/models lists the known ones"
        )

    # -- report -----------------------------------------------------------------------------------
    def report(self, trial_id: str, request: Request | None) -> tuple[dict, dict]:
        """(report JSON, labels for the plots) of a labelled trial."""
        from . import report as report_mod

        trial = self.trial(trial_id)
        self._require_labelled(trial)
        stored = trial.get("report") or {}
        labels = _labels_from_stored(stored)
        about = {
            "trial_id": trial_id,
            "motion": trial["motion"],
            "original_name": trial["original_name"],
            "model_version": trial.get("model_version"),
            "verified": bool(trial.get("verified")),
        }
        data = report_mod.build_report(
            labels["markers"], labels["assignment"], labels["confidence"], labels["rate"], **about
        )
        # temporal consolidation: what it filled and withdrew; subject adaptation: the person's profile
        for key in ("temporal", "subject_adaptation", "explanation"):
            if key in stored:
                data[key] = stored[key]
        base = self._base(request)
        data["links"] = {
            "trial": f"{base}/v1/trials/{trial_id}",
            "labelled_c3d": f"{base}/v1/trials/{trial_id}/labelled.c3d",
            "report_json": f"{base}/v1/trials/{trial_id}/report",
            "report_html": f"{base}/v1/trials/{trial_id}/report.html",
        }
        return data, labels

    def cached_plots(self, trial_id: str, labels: dict) -> dict[str, str]:
        """The report's SVG plots; a labelled trial's labelling never changes, so they are drawn once
        (matplotlib takes about half a second) and kept for the last ``_MAX_PLOTS`` trials."""
        from . import report as report_mod

        plots = self._plots.get(trial_id)
        if plots is None:
            plots = report_mod.render_plots(
                labels["markers"], labels["assignment"], labels["confidence"], labels["rate"]
            )
            with self._models_lock:
                while len(self._plots) >= _MAX_PLOTS:
                    self._plots.pop(next(iter(self._plots)))
                self._plots[trial_id] = plots
        return plots

    # -- writes -----------------------------------------------------------------------------------
    def submit_trial(self, upload: StoredUpload, motion: str, version: str | None,
                     temporal: bool = False, adapt_subject: bool | None = None) -> dict:
        """Store the upload as a trial, create its labelling job (per frame, or with temporal
        consolidation; adapted to the subject or not, None: as the model's rules say) and queue it.
        Subject adaptation asked of a model version that cannot do it → 409, nothing stored."""
        resolved = self.resolve_version(motion, version)
        if adapt_subject:
            self._require_subject_prior(motion, resolved)
        data = upload.path.read_bytes()
        trial_id, job_id = str(uuid.uuid4()), str(uuid.uuid4())
        now = store_db.utcnow()
        params = {"trial_id": trial_id, "model_version": resolved, "format": upload.kind,
                  "temporal": bool(temporal), "adapt_subject": adapt_subject}
        # The worker picks the reader from the name's suffix: make it agree with the sniffed content.
        name = upload.original_name or f"upload.{upload.kind}"
        if not name.lower().endswith("." + upload.kind):
            name = f"{name}.{upload.kind}"
        with self.engine.begin() as conn:
            conn.execute(
                trials.insert().values(
                    id=trial_id,
                    motion=motion,
                    original_name=name[-255:],
                    input_data=data,
                    input_sha256=upload.sha256,
                    status="uploaded",
                    model_version=resolved,
                    job_id=job_id,
                    verified=False,
                    corrected=False,
                    created=now,
                )
            )
            conn.execute(
                jobs.insert().values(
                    id=job_id,
                    kind="label_trial",
                    status="queued",
                    progress=0.0,
                    message="",
                    motion=motion,
                    params=params,
                    created=now,
                    attempts=0,
                    heartbeat=now,
                )
            )
        self._enqueue("label_trial", job_id)
        return self.job(job_id)

    def _require_subject_prior(self, motion: str, number: int) -> None:
        """409 unless version ``number`` of ``motion`` can adapt to the subject (occlusion search and a
        fitted subject prior), so no job is queued that can only fail. The model is the cached one."""
        hit = self.cached_model(motion, str(number))
        _number, model = hit if hit is not None else self.model(motion, str(number))
        if not model.rules.occlusion_search:
            reason = "it is not an occlusion-search model"
        elif model.subject_prior is None:
            reason = "it has no fitted subject prior"
        else:
            return
        raise ApiProblem(
            409,
            "subject-adaptation-unavailable",
            f"model version {number} of {motion!r} cannot adapt to the subject: {reason} (train one with "
            "`mocaplabel train --occlusion-search` from 2 or more subjects); upload without "
            "adapt_subject, or name a model_version that has one",
            title="Model cannot adapt to the subject",
            model_version=str(number),
        )

    def submit_model_job(self, kind: str, motion: str, params: dict) -> dict:
        with self.engine.connect() as conn:
            if not self.motion_exists(conn, motion):
                raise self._unknown_motion(motion)
        job = self.store.jobs.create(kind, {"motion": motion, **params}, motion=motion)
        self._enqueue(kind, job.id)
        return self.job(job.id)

    def verify(self, trial_id: str, corrected: bytes | None) -> dict:
        trial = self.trial(trial_id)
        if corrected is None:
            self._require_labelled(trial)
        self.store.trials.verify(trial_id, corrected)
        return self.trial(trial_id)

    # -- integration points with models_store / workers (filled in as they land) -----------------
    def _enqueue(self, kind: str, job_id: str) -> None:
        """Send the job to the broker. The job row is already stored: when the broker is down the
        client gets a 503 and the beat's sweep re-sends the queued job once the broker is back."""
        from kombu.exceptions import OperationalError as BrokerError
        from redis.exceptions import RedisError

        from workers import submit

        try:
            submit.enqueue(kind, job_id)
        # RuntimeError: Celery's result backend gives up reconnecting with one ("must be restarted")
        except (BrokerError, RedisError, OSError, RuntimeError) as exc:
            log.warning("broker unavailable for job %s: %s", job_id, exc)
            raise ApiProblem(503, "broker-unavailable",
                             f"job {job_id} is stored but the job queue cannot be reached right now; "
                             "it will be sent when the queue is back (poll the job)",
                             headers={"Retry-After": "10"}, job=f"/v1/jobs/{job_id}") from None

    @property
    def registry(self):
        return self.store.models

    def resolve_version(self, motion: str, version: str | None) -> int:
        """The version number ``version`` (a number or an alias; default production) names.
        Unknown motion or version → 404; nothing promoted → 409."""
        ref = version or "production"
        if not _REF.match(ref):
            raise ApiProblem(422, "model-version", f"model_version {ref!r} is neither a number nor an alias")
        return self.registry.resolve(motion, ref).version

    def cached_model(self, motion: str, version: str | None) -> tuple[int, Any] | None:
        """(version number, model) without touching the database, or None when that needs a lookup: the
        model is not loaded yet, or the alias was last resolved more than ``_ALIAS_TTL`` seconds ago."""
        ref = version or "production"
        if ref.isdigit():
            number = int(ref)
        else:
            hit = self._refs.get((motion, ref))
            if hit is None or time.monotonic() - hit[1] > _ALIAS_TTL:
                return None
            number = hit[0]
        model = self._models.get((motion, str(number)))
        return None if model is None else (number, model)

    def model(self, motion: str, version: str | None) -> tuple[int, Any]:
        """(version number, LabellingModel), cached: a version is immutable, so its model is too. Which
        version an alias names is re-read at most every ``_ALIAS_TTL`` seconds."""
        ref = version or "production"
        number = self.resolve_version(motion, ref)
        self._refs[(motion, ref)] = (number, time.monotonic())
        key = (motion, str(number))
        model = self._models.get(key)
        if model is None:
            with self._models_lock:
                model = self._models.get(key)
                if model is None:
                    _mv, model = self.registry.load(motion, number)
                    while len(self._models) >= _MAX_MODELS:
                        self._models.pop(next(iter(self._models)))  # the oldest loaded
                    self._models[key] = model
        return number, model

    def _motion_out(self, mt, request: Request | None) -> MotionOut:
        base = self._base(request)
        return MotionOut(
            motion=mt.name,
            production=_s(mt.aliases.get("production")),
            candidate=_s(mt.aliases.get("candidate")),
            versions=mt.n_versions,
            links={"versions": f"{base}/v1/models/{mt.name}/versions"},
        )

    def motions(self, request: Request | None) -> list[MotionOut]:
        return [self._motion_out(mt, request) for mt in self.registry.list_motions()]

    def _motion(self, motion: str, request: Request | None) -> MotionOut:
        for mt in self.registry.list_motions():
            if mt.name == motion:
                return self._motion_out(mt, request)
        raise self._unknown_motion(motion)

    def versions(self, motion: str) -> list[ModelVersionOut]:
        return [
            ModelVersionOut(
                motion=mv.motion,
                version=str(mv.version),
                aliases=list(mv.aliases),
                created_at=mv.created,
                parent=_s(mv.parent_version),
                metrics=mv.metrics,
                sha256=mv.artifact_sha256,
                marker_model=mv.marker_model,
            )
            for mv in self.registry.list_versions(motion)
        ]

    def promote(self, motion: str, version: str, who: str, request: Request | None) -> MotionOut:
        if not version.isdigit():
            raise ApiProblem(422, "model-version", f"promote needs a version number, got {version!r}")
        self.registry.promote(motion, int(version), reason={"by": f"api:{who}"})
        self._refs.clear()
        return self._motion(motion, request)

    def rollback(self, motion: str, who: str, request: Request | None) -> MotionOut:
        self.registry.rollback(motion, reason={"by": f"api:{who}"})
        self._refs.clear()
        return self._motion(motion, request)

    def reconstruct(self, calibration: dict, frames: list[dict[str, list]]) -> list[np.ndarray]:
        """Candidate clouds (m, 3) mm of each frame from its 2D centroids per camera (thesis Algorithms
        3.1 and 3.2 in ``mocaplabel.cameras``). A malformed calibration or an unknown camera → 422."""
        from mocaplabel import cameras

        group = cameras.group_from_dict(calibration)  # CalibrationError → 422 problem
        names = tuple(group.names)
        rows = []
        for t, frame in enumerate(frames):
            unknown = sorted(set(frame) - set(names))
            if unknown:
                raise ApiProblem(
                    422,
                    "unknown-camera",
                    f"frame {t} names cameras the calibration lacks: {', '.join(unknown)} "
                    f"(calibration has {', '.join(names)})",
                )
            rows.append([np.asarray(frame.get(c, []), dtype=np.float64).reshape(-1, 2) for c in names])
        return [np.asarray(cloud) for cloud in cameras.reconstruct(rows, group)]

    def readiness(self) -> dict[str, str]:
        """{'database', 'broker', 'model'}: 'ok' or what is wrong. Never raises."""
        checks: dict[str, str] = {}
        try:
            with self.engine.connect() as conn:
                conn.execute(sa.text("SELECT 1"))
            checks["database"] = "ok"
        except Exception as exc:
            checks["database"] = f"error: {type(exc).__name__}: {exc}"[:300]
        try:
            from kombu import Connection

            with Connection(self.store_settings.broker_url, connect_timeout=2) as conn:
                conn.ensure_connection(max_retries=1, timeout=2)
            checks["broker"] = "ok"
        except Exception as exc:
            checks["broker"] = f"error: {type(exc).__name__}: {exc}"[:300]
        try:
            motion = self.api.ready_motion
            self.model(motion, None)
            checks["model"] = "ok"
        except Exception as exc:
            checks["model"] = f"error: {type(exc).__name__}: {exc}"[:300]
        return checks


def _s(value: object) -> str | None:
    return None if value is None else str(value)


def _labels_from_stored(stored: dict) -> dict:
    """The per-frame labelling the worker stored with the trial, as arrays."""
    try:
        markers = list(stored["markers"])
        assignment = np.asarray(stored["assignment"], dtype=np.int64).reshape(-1, len(markers))
        confidence = np.asarray(stored["confidence"], dtype=np.float64).reshape(-1, len(markers))
        rate = float(stored.get("rate") or 0.0)
    except (KeyError, TypeError, ValueError) as exc:
        raise ApiProblem(
            409, "report-unavailable", f"the stored labelling of this trial has no per-frame data ({exc})"
        ) from None
    return {"markers": markers, "assignment": assignment, "confidence": confidence, "rate": rate}
