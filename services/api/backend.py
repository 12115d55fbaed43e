"""What the routes need from the model store and the job queue, behind one object.

The tables are ``models_store.schema``'s. The few queries the API needs that the store's own modules
do not offer (a trial and its job created together, a trial's metadata without its blobs) are written
here, on those tables; everything about model versions goes through the store's own functions.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import threading
import time
import uuid
from typing import Any

import numpy as np
import sqlalchemy as sa
from fastapi import Request

from mocaplabel.errors import NotFoundError
from mocaplabel.labelling import Labeller, LabellingOptions, UnsupportedOptionError
from models_store import db as store_db
from models_store import gate
from models_store.audit import Principal
from models_store.cache import MODELS, store_model
from models_store.errors import MarkerModelNotFoundError
from models_store.registry import ModelVersion
from models_store.schema import jobs, motion_types, trials
from models_store.settings import Settings as StoreSettings
from models_store.store import Store, open_store

from .config import ApiSettings
from .problems import ApiProblem, scrub_paths
from .schemas import JobOut, ModelVersionOut, MotionOut, TrialOut
from .trial_meta import read_upload, upload_meta
from .uploads import StoredUpload

_ALIAS_TTL = 2.0  # seconds a resolved alias is trusted by the synchronous labeller
_MAX_PLOTS = 64  # rendered report plots kept per API process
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
        self._refs: dict[tuple[str, str, str | None], tuple[int, float]] = {}  # (motion, ref, marker model)
        self._shas: dict[tuple[str, int], str] = {}  # (motion, version) -> artifact sha256: MODELS' key
        self._keys: dict[str, tuple[Principal, float]] = {}
        self._plots: dict[str, dict[str, str]] = {}
        self._plots_lock = threading.Lock()

    # -- API keys -------------------------------------------------------------------------------
    def cached_principal(self, key: str) -> Principal | None:
        """The caller of a key checked less than ``_KEY_TTL`` seconds ago (no database access), else None."""
        hit = self._keys.get(hashlib.sha256(key.encode()).hexdigest())
        if hit is not None and time.monotonic() - hit[1] < _KEY_TTL:
            return hit[0]
        return None

    def check_key(self, key: str) -> Principal | None:
        """Look the key up in the store (only its sha256 is kept, here as there)."""
        record = self.store.api_keys.verify(key)
        digest = hashlib.sha256(key.encode()).hexdigest()
        if record is None:
            self._keys.pop(digest, None)
            return None
        if len(self._keys) > 10_000:
            self._keys.clear()
        who = Principal(record.name, record.clinic, record.is_admin)
        self._keys[digest] = (who, time.monotonic())
        return who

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
                links["labelled_trc"] = f"{base}/v1/trials/{trial_id}/labelled.trc"
                links["report"] = f"{base}/v1/trials/{trial_id}/report"
                links["report_html"] = f"{base}/v1/trials/{trial_id}/report.html"
        if job.get("motion"):
            links["models"] = f"{base}/v1/models/{job['motion']}/versions"
        params = job.get("params") or {}
        labelling = job["kind"] == "label_trial"  # which model labels it: decided at upload, in params
        return JobOut(
            model_version=_s(params.get("model_version")) if labelling else None,
            marker_model=params.get("marker_model") if labelling else None,
            id=job["id"],
            kind=job["kind"],
            status=job["status"],
            progress=float(job.get("progress") or 0),
            created_at=store_db.as_utc(job.get("created")),
            updated_at=store_db.as_utc(job.get("finished") or job.get("started") or job.get("created")),
            error=_client_error(job.get("error")),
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
                labelled_trc=f"{base}/v1/trials/{tid}/labelled.trc",
                report=f"{base}/v1/trials/{tid}/report",
                report_html=f"{base}/v1/trials/{tid}/report.html",
            )
        if trial.get("corrected"):
            links.update(corrected_c3d=f"{base}/v1/trials/{tid}/corrected.c3d",
                         corrected_trc=f"{base}/v1/trials/{tid}/corrected.trc")
        mv = trial.get("model_version")
        return TrialOut(
            marker_model=trial.get("marker_model"),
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
    # Another clinic's record answers exactly as a missing one: 404 with the same text, and the same
    # work (the owner is part of the query, so its row is never read), so neither the answer nor its
    # timing tells a caller what other clinics hold.
    def job(self, job_id: str, who: Principal) -> dict:
        q = sa.select(jobs).where(jobs.c.id == job_id)
        with self.engine.connect() as conn:
            row = conn.execute(q if who.is_admin else q.where(jobs.c.clinic == who.clinic)).first()
        if row is None:
            raise NotFoundError(f"no job {job_id}")
        return dict(row._mapping)

    def trial(self, trial_id: str, who: Principal) -> dict:
        q = sa.select(*_TRIAL_META).where(trials.c.id == trial_id)
        with self.engine.connect() as conn:
            row = conn.execute(q if who.is_admin else q.where(trials.c.clinic == who.clinic)).first()
        if row is None:
            raise NotFoundError(f"no trial {trial_id}")
        return dict(row._mapping)

    def require_labelled(self, trial: dict) -> None:
        if trial["status"] != "labelled":
            state = "failed" if trial["status"] == "failed" else "not labelled yet"
            raise ApiProblem(
                409,
                "trial-not-labelled",
                f"trial {trial['id']} is {state}; poll its job "
                f"/v1/jobs/{trial.get('job_id')} until 'succeeded'",
            )

    def labelled_c3d(self, trial_id: str, who: Principal) -> bytes:
        trial = self.trial(trial_id, who)
        self.require_labelled(trial)
        with self.engine.connect() as conn:
            data = conn.execute(sa.select(trials.c.labelled_c3d).where(trials.c.id == trial_id)).scalar()
        if data is None:
            raise ApiProblem(409, "trial-not-labelled", f"trial {trial_id} has no labelled C3D")
        self.store.audit.record(who, "trial.download", trial_id, {"what": "labelled.c3d"})
        return bytes(data)

    def motion_exists(self, conn: sa.Connection, motion: str) -> bool:
        return (
            conn.execute(sa.select(motion_types.c.name).where(motion_types.c.name == motion)).first()
            is not None
        )

    def _unknown_motion(self, motion: str) -> NotFoundError:
        return NotFoundError(f"no motion type {motion!r}; GET /v1/models lists the known ones")

    # -- report -----------------------------------------------------------------------------------
    def report(self, trial_id: str, who: Principal, request: Request | None) -> tuple[dict, dict]:
        """(report JSON, labels for the plots) of a labelled trial."""
        from . import report as report_mod

        trial = self.trial(trial_id, who)
        self.require_labelled(trial)
        stored = trial.get("report") or {}
        labels = labels_from_stored(stored)
        about = {
            "trial_id": trial_id,
            "motion": trial["motion"],
            "original_name": trial["original_name"],
            "model_version": trial.get("model_version"),
            "marker_model": trial.get("marker_model"),
            "verified": bool(trial.get("verified")),
        }
        data = report_mod.build_report(
            labels["markers"], labels["assignment"], labels["confidence"], labels["rate"], **about
        )
        # temporal consolidation: what it filled and withdrew; subject adaptation: the person's profile;
        # why the upload went to another marker model than production's (markers.choice)
        for key in ("temporal", "subject_adaptation", "explanation", "marker_model_choice"):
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
            with self._plots_lock:
                while len(self._plots) >= _MAX_PLOTS:
                    self._plots.pop(next(iter(self._plots)))
                self._plots[trial_id] = plots
        return plots

    # -- writes -----------------------------------------------------------------------------------
    def submit_trial(self, upload: StoredUpload, motion: str, version: str | None,
                     temporal: bool = False, adapt_subject: bool | None = None,
                     who: Principal | None = None, idempotency: tuple[str, str] | None = None,
                     marker_model: str | None = None) -> dict:
        """Store the upload as a trial, create its labelling job (per frame, or with temporal
        consolidation; adapted to the subject or not, None: whenever the model can) and queue it.
        ``marker_model`` picks the motion's model for that marker model (the store's ``resolve_for``);
        the marker model of the version used is recorded on the trial and in the job's params.
        Options the model version cannot honour (subject adaptation without a prior) → 409, nothing
        stored: the job's Labeller is built here first, so no job is queued that can only fail. The
        trial and its job belong to ``who``'s clinic (None: refused).

        ``idempotency`` = (caller, Idempotency-Key): the trial and job ids are derived from it, so the
        database's primary key makes a retry (after a lost answer, a crash of this process, or two
        retries racing) find the first upload's job instead of storing the trial twice. The job keeps
        the request's fingerprint (:func:`request_fingerprint`): the same key with another file or other
        options is refused with 422 rather than answered with a job that is not what was asked."""
        if who is None:
            raise ValueError("submit_trial needs the caller")
        fingerprint = request_fingerprint(upload.sha256, motion, version, marker_model, temporal,
                                          adapt_subject, upload.fields.get("session"))
        if idempotency is not None:
            trial_id, job_id = _idempotent_ids(*idempotency)
            first = self._replay(trial_id, fingerprint, upload, motion, who)
            if first is not None:
                return first
        else:
            trial_id, job_id = str(uuid.uuid4()), str(uuid.uuid4())
        mv = self.resolve(motion, version, marker_model)
        trial = read_upload(upload.path)
        choice = None
        if marker_model is None and version is None and trial is not None:
            # a full-body capture sent to a small production model: the motion's full-body model (the
            # store's one rule, as `mocaplabel label --motion` applies it)
            mv, choice = self.registry.for_capture(motion, trial)
        resolved = mv.version
        self.labeller(motion, str(resolved), LabellingOptions(adapt_subject=adapt_subject, temporal=temporal))
        data = upload.path.read_bytes()
        now = store_db.utcnow()
        params = {"trial_id": trial_id, "model_version": resolved, "marker_model": mv.marker_model,
                  "format": upload.kind, "temporal": bool(temporal), "adapt_subject": adapt_subject,
                  "meta": upload_meta(trial, upload.fields),  # subject, session: the trial list
                  "request_fingerprint": fingerprint}
        if choice:
            params["marker_model_choice"] = choice
        # The worker picks the reader from the name's suffix: make it agree with the sniffed content.
        name = upload.original_name or f"upload.{upload.kind}"
        if not name.lower().endswith("." + upload.kind):
            name = f"{name}.{upload.kind}"
        try:
            self._insert_trial(trial_id, job_id, motion, name, data, upload.sha256, mv, params, now, who)
        except sa.exc.IntegrityError:
            first = None if idempotency is None else self._replay(trial_id, fingerprint, upload, motion, who)
            if first is None:
                raise
            return first  # a retry with the same key won the race
        self._enqueue("label_trial", job_id)
        return self.job(job_id, who)

    def _replay(self, trial_id: str, fingerprint: str, upload: StoredUpload, motion: str,
                who: Principal) -> dict | None:
        """The job of the trial a first upload with this idempotency key stored (marked ``replayed``),
        None when there is none; 422 when that key came with another request: another file, motion or
        options (the IETF httpapi Idempotency-Key draft: a key reused for a different payload is 422).
        A job stored before fingerprints were kept is compared on its file and motion only."""
        with self.engine.connect() as conn:
            row = conn.execute(
                sa.select(trials.c.input_sha256, trials.c.motion, trials.c.job_id, jobs.c.params)
                .select_from(trials.outerjoin(jobs, jobs.c.id == trials.c.job_id))
                .where(trials.c.id == trial_id)
            ).first()
        if row is None:
            return None
        stored = (row.params or {}).get("request_fingerprint")
        same = stored == fingerprint if stored else (row.input_sha256, row.motion) == (upload.sha256, motion)
        if not same:
            raise ApiProblem(
                422, "idempotency-key-reused",
                "this Idempotency-Key was already used for a different request (another file, motion or "
                "options); resend that request unchanged to get its job, or use a new key for a new one",
                title="Idempotency-Key is already used",
            )
        job = self.job(row.job_id, who)
        if job["status"] == "queued":
            # the first request may have died between its commit and its message: send it (again);
            # a worker runs a job id once, so a second message is harmless
            self._enqueue("label_trial", job["id"])
        return {**job, "replayed": True}

    def _insert_trial(self, trial_id: str, job_id: str, motion: str, name: str, data: bytes, sha256: str,
                      mv: ModelVersion, params: dict, now, who: Principal) -> None:
        """The trial and its queued labelling job, in one transaction."""
        resolved = mv.version
        with self.engine.begin() as conn:
            conn.execute(
                trials.insert().values(
                    id=trial_id,
                    motion=motion,
                    original_name=name[-255:],
                    input_data=data,
                    input_sha256=sha256,
                    status="uploaded",
                    model_version=resolved,
                    marker_model=mv.marker_model,
                    job_id=job_id,
                    verified=False,
                    corrected=False,
                    created=now,
                    clinic=who.clinic,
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
                    clinic=who.clinic,
                )
            )
            self.store.audit.record(who, "trial.upload", trial_id,
                                    {"job": job_id, "motion": motion, "model_version": resolved,
                                     "marker_model": mv.marker_model}, conn=conn)

    def submit_model_job(self, kind: str, motion: str, params: dict, who: Principal) -> dict:
        from workers.limits import JobParamsError, check_params

        try:
            check_params(kind, params)
        except JobParamsError as exc:
            raise ApiProblem(422, "job-params", str(exc), title="Job parameters out of bounds",
                             errors=exc.errors) from None
        with self.engine.connect() as conn:
            if not self.motion_exists(conn, motion):
                raise self._unknown_motion(motion)
        # who asked for it travels with the job: the worker promotes through the gate in its name
        params = {"motion": motion, **params, "requested_by": who.key_name}
        job = self.store.jobs.create(kind, params, motion=motion)
        self.store.audit.record(who, f"model.{kind}", motion, {"job": job.id})
        self._enqueue(kind, job.id)
        return self.job(job.id, who)

    def submit_calibration(self, motion: str, body: dict, who: Principal) -> dict:
        """Check what a lab calibration needs before queueing it (a job that can only fail is never
        queued): the motion, the base version, a built-in marker model, and each trial the clinic's own
        verified trial of this motion. Another clinic's trial answers as a missing one (404)."""
        from mocaplabel.markers import builtin_names
        from workers.calibrate import TrialMotionError, TrialNotVerifiedError, lab_trial_ids

        with self.engine.connect() as conn:
            if not self.motion_exists(conn, motion):
                raise self._unknown_motion(motion)
        if len(set(body["trial_ids"])) != len(body["trial_ids"]):
            raise ApiProblem(422, "job-params", "trial_ids names a trial twice")
        if body.get("marker_model") and body["marker_model"] not in builtin_names():
            raise ApiProblem(422, "marker-model", f"unknown marker model {body['marker_model']!r}: use "
                             f"one of {', '.join(builtin_names())}")
        base = self.resolve_version(motion, body["base_version"])  # 404 / 409 when it names none
        try:
            lab_trial_ids(self.store, body["clinic"], motion, body["trial_ids"])
        except TrialNotVerifiedError as exc:
            raise ApiProblem(409, "trial-not-verified", str(exc)) from None
        except TrialMotionError as exc:
            raise ApiProblem(422, "trial-motion", str(exc)) from None
        params = {"motion": motion, **body, "base_version": base, "requested_by": who.key_name}
        job = self.store.jobs.create("calibrate", params, motion=motion)
        self.store.audit.record(who, "model.calibrate", motion,
                                {"job": job.id, "clinic": body["clinic"], "trials": body["trial_ids"]})
        self._enqueue("calibrate", job.id)
        return self.job(job.id, who)

    def cancel_job(self, job_id: str, who: Principal) -> dict:
        """Cancel a queued or running job: its row says ``cancelled`` at once (a worker that gets its
        message acknowledges it without running; one running it stops at its next heartbeat, writing
        nothing), and the broker is asked to drop the message. 409 when the job had already finished."""
        self.job(job_id, who)  # another clinic's job, or none: 404
        if not self.store.jobs.cancel(job_id, by=f"api:{who.key_name}"):
            status = self.job(job_id, who)["status"]
            raise ApiProblem(409, "job-finished", f"job {job_id} is already {status}")
        try:
            from workers.app import app

            app.control.revoke(job_id)
        except Exception as exc:  # the database already says cancelled; the worker honours that
            log.warning("could not revoke job %s at the broker: %s", job_id, exc)
        self.store.audit.record(who, "job.cancel", job_id)
        return self.job(job_id, who)

    def label_job_busy(self, trial: dict) -> bool:
        """Whether the trial's label job is still queued or running (its output is yet to come)."""
        if not trial.get("job_id"):
            return False
        with self.engine.connect() as conn:
            status = conn.execute(sa.select(jobs.c.status).where(jobs.c.id == trial["job_id"])).scalar()
        return status in ("queued", "running")

    def require_clinic(self, trial: dict, who: Principal) -> None:
        """Only the trial's own clinic makes it ground truth (it then feeds every clinic's retraining)."""
        if who.clinic is None or trial.get("clinic") != who.clinic:
            raise ApiProblem(403, "clinic-required",
                             f"only the clinic that uploaded trial {trial['id']} may verify it")

    def verify(self, trial_id: str, corrected: bytes | None, who: Principal,
               detail: dict | None = None, report: dict | None = None,
               expect_status: str | None = None) -> dict:
        """Mark the trial verified, with ``corrected`` as its ground truth when given; audit-logged with
        ``detail`` (what the clinic sent). ``report`` is stored in the same transaction (the store's
        verify: 409 while the trial's label job is queued or running, or its status is not
        ``expect_status`` any more)."""
        trial = self.trial(trial_id, who)
        self.require_clinic(trial, who)
        if corrected is None:
            self.require_labelled(trial)
        self.store.trials.verify(trial_id, corrected, report, expect_status=expect_status)
        self.store.audit.record(who, "trial.verify", trial_id,
                                {"corrected": corrected is not None, **(detail or {})})
        return self.trial(trial_id, who)

    def delete_trial(self, trial_id: str, who: Principal) -> None:
        """Erase the trial, its input, outputs, report and jobs; audit-logged in the same transaction."""
        trial = self.trial(trial_id, who)

        def work(conn: sa.Connection) -> None:
            if self.store.trials.delete(trial_id, conn=conn):
                detail = {"clinic": trial.get("clinic"), "job": trial.get("job_id")}
                self.store.audit.record(who, "trial.delete", trial_id, detail, conn=conn)

        store_db.run_with_retry(self.engine, work)
        with self._plots_lock:
            self._plots.pop(trial_id, None)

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
        return self.resolve(motion, version).version

    def resolve(self, motion: str, version: str | None, marker_model: str | None = None) -> ModelVersion:
        """The version ``version`` names (default production), for ``marker_model`` when given (the
        store's ``resolve_for``). Unknown motion or version → 404; a marker model the motion has no model
        for → 404 ``marker-model-not-found`` listing the ones it has; nothing promoted → 409."""
        ref = version or "production"
        if not _REF.match(ref):
            raise ApiProblem(422, "model-version", f"model_version {ref!r} is neither a number nor an alias")
        if marker_model is None:
            return self.registry.resolve(motion, ref)
        try:
            return self.registry.resolve_for(motion, marker_model, ref)
        except MarkerModelNotFoundError as exc:
            raise _no_marker_model(exc) from None

    def cached_model(self, motion: str, version: str | None, marker_model: str | None = None,
                     ) -> tuple[int, Any] | None:
        """(version number, model) without touching the database, or None when that needs a lookup: the
        model is not loaded yet, or the alias (or, with ``marker_model``, which version serves that marker
        model) was last resolved more than ``_ALIAS_TTL`` seconds ago."""
        ref = version or "production"
        if ref.isdigit() and marker_model is None:
            number = int(ref)
        else:
            hit = self._refs.get((motion, ref, marker_model))
            if hit is None or time.monotonic() - hit[1] > _ALIAS_TTL:
                return None
            number = hit[0]
        sha = self._shas.get((motion, number))
        model = None if sha is None else MODELS.peek(("sha256", sha))
        return None if model is None else (number, model)

    def model(self, motion: str, version: str | None, marker_model: str | None = None) -> tuple[int, Any]:
        """(version number, LabellingModel) from the process's model cache (``models_store.cache``): a
        version is immutable, so its model is too. Which version an alias names is re-read at most every
        ``_ALIAS_TTL`` seconds by :meth:`cached_model` callers. ``marker_model``: the motion's model for
        it (the store's ``resolve_for``; none → 404 ``marker-model-not-found``)."""
        ref = version or "production"
        if not _REF.match(ref):
            raise ApiProblem(422, "model-version", f"model_version {ref!r} is neither a number nor an alias")
        try:  # compiled on first use, as before
            mv, model = store_model(self.store, motion, ref, warmed=False, marker_model=marker_model)
        except MarkerModelNotFoundError as exc:
            raise _no_marker_model(exc) from None
        self._refs[(motion, ref, marker_model)] = (mv.version, time.monotonic())
        self._shas[(motion, mv.version)] = mv.artifact_sha256
        return mv.version, model

    def labeller(self, motion: str, version: str | None, options: LabellingOptions | None = None,
                 marker_model: str | None = None) -> tuple[int, Labeller]:
        """(version number, Labeller) of a model version (for ``marker_model`` when given) with
        ``options``; options it cannot honour → 409 naming the version (other bad options: 422 through the
        MocapError handler)."""
        number, model = (self.cached_model(motion, version, marker_model)
                         or self.model(motion, version, marker_model))
        try:
            return number, Labeller(model, options)
        except UnsupportedOptionError as exc:
            adapting = "subject" in str(exc)
            raise ApiProblem(
                409,
                "subject-adaptation-unavailable" if adapting else "option-unsupported",
                f"model version {number} of {motion!r} cannot honour these options: {exc}; "
                + ("upload without adapt_subject, or " if adapting else "") + "name a model_version that can",
                title="Model cannot adapt to the subject" if adapting else "Model cannot honour the options",
                model_version=str(number),
            ) from None

    def _motion_out(self, mt, request: Request | None) -> MotionOut:
        base = self._base(request)
        return MotionOut(
            motion=mt.name,
            production=_s(mt.aliases.get("production")),
            candidate=_s(mt.aliases.get("candidate")),
            versions=mt.n_versions,
            marker_models={m: str(v) for m, v in self.registry.marker_model_versions(mt.name).items()},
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

    def promote(self, motion: str, version: str, who: Principal, request: Request | None,
                force: bool = False) -> MotionOut:
        """Through the evaluation gate (models_store.gate): refused with 409 and both versions' figures
        when the candidate is worse than production, unless an admin forces it (recorded)."""
        if not version.isdigit() or len(version) > 9:
            raise ApiProblem(422, "model-version", f"promote needs a version number, got {version!r}")
        try:
            gate.promote(self.store, motion, int(version), who, force=force, reason={"via": "api"})
        except gate.GateRefusedError as exc:
            raise ApiProblem(409, "gate-refused", str(exc), title="Candidate is worse than production",
                             evaluation=exc.evaluation.to_dict()) from None
        except gate.GateError as exc:
            raise ApiProblem(409, "gate-unavailable", str(exc), title="Cannot evaluate it") from None
        self._refs.clear()
        return self._motion(motion, request)

    def rollback(self, motion: str, who: Principal, request: Request | None) -> MotionOut:
        """Back to the version production named before: one that already served (no new evaluation)."""
        mv = self.registry.rollback(motion, reason={"by": gate.who(who)})
        self.store.audit.record(who, "model.rollback", f"{motion}/v{mv.version}")
        self._refs.clear()
        return self._motion(motion, request)

    def delete_version(self, motion: str, version: int, who: Principal) -> None:
        self.registry.delete(motion, version)
        self.store.audit.record(who, "model.delete", f"{motion}/v{version}")
        self._shas.pop((motion, int(version)), None)  # its artifact may stay cached: keyed by checksum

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
            checks["database"] = _unready("database", exc)
        try:
            from kombu import Connection

            with Connection(self.store_settings.broker_url, connect_timeout=2) as conn:
                conn.ensure_connection(max_retries=1, timeout=2)
            checks["broker"] = "ok"
        except Exception as exc:
            checks["broker"] = _unready("broker", exc)
        try:
            motion = self.api.ready_motion
            self.model(motion, None)
            checks["model"] = "ok"
        except Exception as exc:
            checks["model"] = _unready("model", exc)
        return checks


def _no_marker_model(exc: MarkerModelNotFoundError) -> ApiProblem:
    """404 naming the marker models the motion has models for (a typo or an untrained marker model)."""
    return ApiProblem(404, "marker-model-not-found", str(exc), title="No model for this marker model",
                      marker_models=exc.available)


def _client_error(error: str | None) -> str | None:
    """A job's error as a client may read it: the worker's copy named as the file they sent, and no
    other server path."""
    return scrub_paths(_WORKER_PATH.sub("the uploaded file", error)) if error else None


def _unready(what: str, exc: Exception) -> str:
    """What /readyz (which needs no key) says of a failed check: the kind of error only; the message,
    which can name hosts, users and server paths, goes to the log."""
    log.warning("readiness: %s check failed: %s: %s", what, type(exc).__name__, exc)
    return f"error: {type(exc).__name__}"


_IDEMPOTENCY_NS = uuid.UUID("6f1d2c3e-8f5b-5c1a-9d57-7a0e4b2f9c11")


def _idempotent_ids(caller: str, key: str) -> tuple[str, str]:
    """(trial id, job id) of an upload with this caller's Idempotency-Key: the same on every retry."""
    trial, job = (str(uuid.uuid5(_IDEMPOTENCY_NS, f"{kind}\0{caller}\0{key}")) for kind in ("trial", "job"))
    return trial, job


def request_fingerprint(sha256: str, motion: str, version: str | None, marker_model: str | None,
                        temporal: bool, adapt_subject: bool | None, session: str | None) -> str:
    """sha256 of what decides an upload's outcome: the file's digest and its options, normalised (an
    absent field and an empty one are the same request; ``model_version`` unset differs from
    ``production``, because only an unset one lets the capture choose its marker model)."""
    doc = {"file": sha256, "motion": motion, "model_version": version or None,
           "marker_model": marker_model or None, "temporal": bool(temporal), "adapt_subject": adapt_subject,
           "session": (session or "").strip() or None}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _s(value: object) -> str | None:
    return None if value is None else str(value)


def labels_from_stored(stored: dict) -> dict:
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
