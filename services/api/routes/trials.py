"""Trials: upload (queues a labelling job), labelled C3D, QA report, verify, erase.

A trial belongs to the clinic whose key uploaded it; another clinic's trial answers 404 everywhere."""

from __future__ import annotations

import re
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import ValidationError

from mocaplabel.io import C3D_MIPS

from .. import report as report_mod
from ..deps import BackendDep, PrincipalDep, SettingsDep, require_principal
from ..downloads import content_disposition, download_name
from ..problems import PROBLEM_RESPONSES, ApiProblem
from ..schemas import CorrectionsIn, JobOut, TrialOut
from ..uploads import c3d_processor, header_counts, receive_trial_upload

router = APIRouter(prefix="/v1/trials", tags=["trials"], dependencies=[Depends(require_principal)])

TrialId = Annotated[str, Path(pattern=r"^[0-9a-f-]{36}$", description="trial id (UUID)")]
_MOTION = re.compile(r"^[a-z][a-z0-9_.-]{0,63}$")
_MARKER_MODEL = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,127}$")

_BOOLEANS = {"true": True, "1": True, "false": False, "0": False}
_UPLOAD_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["file", "motion"],
                "properties": {
                    "file": {"type": "string", "format": "binary", "description": "the trial, C3D or TRC"},
                    "motion": {
                        "type": "string",
                        "pattern": _MOTION.pattern,
                        "description": "motion type, e.g. gait",
                        "example": "gait",
                    },
                    "model_version": {
                        "type": "string",
                        "pattern": r"^(\d{1,9}|[a-z][a-z0-9_.-]{0,31})$",
                        "description": "version number or alias; default production",
                    },
                    "marker_model": {
                        "type": "string",
                        "pattern": r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,127}$",
                        "description": "the marker model the trial's markers follow, e.g. helen-hayes-15 or "
                        "plug-in-gait-39 (`mocaplabel label --markers`): the motion's model for that marker "
                        "model labels it (its production version when production is one, else its newest "
                        "that passed the gate or has been production, else its newest never evaluated; never "
                        "a lab calibration nor a gate-refused version; with model_version that version, or "
                        "404/409 as without marker_model). "
                        "404 `marker-model-not-found` naming the marker models the motion has. Absent: the "
                        "motion's production model, unless (with no model_version either) the capture holds "
                        "more than 1.5x production's markers and a larger shipped marker model fits it: then "
                        "that one, and the job's `marker_model_choice` says why",
                        "example": "helen-hayes-15",
                    },
                    "temporal": {
                        "type": "string",
                        "enum": ["true", "false", "1", "0"],
                        "default": "false",
                        "description": "consolidate over time after per-frame labelling (`mocaplabel label "
                        "--temporal`): labels continuity contradicts are withdrawn, gaps filled from "
                        "tracklets and each marker's path",
                    },
                    "adapt_subject": {
                        "type": "string",
                        "enum": ["true", "false", "1", "0"],
                        "description": "verify every frame's labels against the trial's own person, "
                        "estimated from its labelled frames (`mocaplabel label --adapt-subject`); needs an "
                        "occlusion-search model version with a fitted subject prior (409 otherwise). "
                        "Absent: on whenever the model version can adapt",
                    },
                },
            }
        }
    },
}


def _responses(*codes: int) -> dict:
    return {c: PROBLEM_RESPONSES[c] for c in codes}


_IDEMPOTENCY_KEY = re.compile(r"^[\x21-\x7e]{1,255}$")


def _receive(request: Request, settings):
    """The upload streamed into this process's spool folder, within the upload time limit."""
    return receive_trial_upload(
        request, request.app.state.spool.folder(), settings.max_upload_bytes, settings.upload_timeout
    )


def _idempotency_key(request: Request) -> str | None:
    """The ``Idempotency-Key`` header (1-255 visible ASCII characters), None when absent; 422 otherwise."""
    raw = request.headers.get("idempotency-key")
    if raw is None:
        return None
    if not _IDEMPOTENCY_KEY.match(raw):
        raise ApiProblem(422, "idempotency-key", "Idempotency-Key must be 1-255 visible ASCII characters")
    return raw


def _boolean_field(fields: dict[str, str], name: str) -> bool | None:
    """A true/false/1/0 multipart field; None when absent, 422 when it is anything else."""
    raw = fields.get(name)
    if raw is None:
        return None
    value = _BOOLEANS.get(raw.strip().lower())
    if value is None:
        raise ApiProblem(422, "upload-fields", f"'{name}' must be true, false, 1 or 0")
    return value


def check_trial_file(upload, settings) -> None:
    """The guards every trial file the server keeps passes before it is stored, an upload's or a corrected
    C3D a clinic verifies with: a processor the reader supports (415) and the header's points per frame and
    frames within the server's limits (422), checked on the header before anything parses the file."""
    if upload.kind == "c3d" and c3d_processor(upload.path) == C3D_MIPS:
        raise ApiProblem(
            415,
            "unsupported-c3d-processor",
            "this C3D was written for an SGI/MIPS processor (big-endian), which the reader does not "
            "support; export it again as an Intel (PC) C3D",
        )
    with open(upload.path, "rb") as fh:
        counts = header_counts(upload.kind, fh.read(4096))
    if counts is not None:
        n_points, n_frames = counts
        if n_points > settings.max_points_per_frame:
            raise ApiProblem(
                422,
                "too-many-points",
                f"the file declares {n_points} points per frame; the limit is "
                f"{settings.max_points_per_frame}",
            )
        if n_frames > settings.max_frames_per_trial:
            raise ApiProblem(
                422,
                "too-many-frames",
                f"the file declares {n_frames} frames; the limit is "
                f"{settings.max_frames_per_trial}; split the trial",
            )


@router.post(
    "",
    status_code=202,
    response_model=JobOut,
    summary="Upload a trial to be labelled",
    description="Streams the file to storage (size cap enforced while it arrives, 413; the whole upload "
    "must arrive within the server's upload time limit, 408), checks the C3D or TRC magic (415) and queues "
    "a labelling job. Poll the `Location` (`/v1/jobs/{id}`). With an `Idempotency-Key` header a retry of "
    "the same upload (same key, same file, same options) answers with the first upload's job instead of "
    "storing the trial again (the same key with another file or other options: 422). Storage failures on "
    "the server: 503/507. Options: "
    "`marker_model` (label with the motion's model for that marker model; 404 naming the ones it has), "
    "`temporal` (consolidate over time) and `adapt_subject` (verify the labels against the trial's own "
    "person; refused with 409 `subject-adaptation-unavailable` when the model version has no subject "
    "prior or no occlusion search).",
    openapi_extra={"requestBody": _UPLOAD_BODY},
    responses=_responses(401, 404, 408, 409, 413, 415, 422, 503, 507),
)
async def upload_trial(
    request: Request, backend: BackendDep, settings: SettingsDep, who: PrincipalDep
) -> Response:
    idempotency = _idempotency_key(request)
    upload = await _receive(request, settings)
    try:
        motion = upload.fields.get("motion", "")
        if not motion:
            raise ApiProblem(422, "upload-fields", "multipart field 'motion' (e.g. 'gait') is missing")
        if not _MOTION.match(motion):
            raise ApiProblem(
                422,
                "upload-fields",
                "'motion' must be 1-64 lower-case letters, digits, '_', '.' or '-', starting with a letter",
            )
        version = upload.fields.get("model_version") or None
        marker_model = upload.fields.get("marker_model") or None
        if marker_model is not None and not _MARKER_MODEL.match(marker_model):
            raise ApiProblem(
                422,
                "upload-fields",
                "'marker_model' must be 1-128 letters, digits, '_', '.', '+' or '-' (e.g. 'plug-in-gait-39')",
            )
        temporal = bool(_boolean_field(upload.fields, "temporal"))
        adapt_subject = _boolean_field(upload.fields, "adapt_subject")  # None: on when the model can adapt
        check_trial_file(upload, settings)
        scope = (who.key_name, idempotency) if idempotency else None
        job = await run_in_threadpool(
            backend.submit_trial, upload, motion, version, temporal, adapt_subject, who, scope, marker_model
        )
    finally:
        upload.path.unlink(missing_ok=True)
    out = backend.job_out(job, request)
    headers = {"Location": out.links["self"]}
    if job.get("replayed"):
        headers["Idempotent-Replayed"] = "true"
    return JSONResponse(out.model_dump(mode="json"), status_code=202, headers=headers)


@router.get(
    "/{trial_id}", response_model=TrialOut, summary="A trial and its links", responses=_responses(401, 404)
)
def get_trial(trial_id: TrialId, request: Request, backend: BackendDep, who: PrincipalDep) -> TrialOut:
    return backend.trial_out(backend.trial(trial_id, who), request)


@router.delete(
    "/{trial_id}",
    status_code=204,
    response_class=Response,
    summary="Erase a trial with its input, outputs, report and jobs",
    description="A clinic erases its own trials (another clinic's id answers 404); an admin any. "
    "Recorded in the audit log.",
    responses=_responses(401, 404),
)
def delete_trial(trial_id: TrialId, backend: BackendDep, who: PrincipalDep) -> Response:
    backend.delete_trial(trial_id, who)
    return Response(status_code=204)


@router.get(
    "/{trial_id}/labelled.c3d",
    summary="The labelled C3D",
    response_class=Response,
    responses={200: {"content": {"application/octet-stream": {}}}, **_responses(401, 404, 409)},
)
def labelled_c3d(trial_id: TrialId, backend: BackendDep, who: PrincipalDep) -> Response:
    data = backend.labelled_c3d(trial_id, who)
    name = download_name(backend.trial(trial_id, who).get("original_name"), trial_id, "labelled.c3d")
    return Response(data, media_type="application/octet-stream",
                    headers={"Content-Disposition": content_disposition(name)})


@router.get(
    "/{trial_id}/report",
    summary="QA report: per-marker coverage and confidence",
    description="JSON by default; `Accept: text/html` (or `/report.html`) gives the page with plots.",
    responses={200: {"content": {"application/json": {}, "text/html": {}}}, **_responses(401, 404, 409)},
)
def report(trial_id: TrialId, request: Request, backend: BackendDep, who: PrincipalDep) -> Response:
    accept = request.headers.get("accept", "")
    if "text/html" in accept and "application/json" not in accept.split(",")[0]:
        return report_html(trial_id, request, backend, who)
    return JSONResponse(backend.report(trial_id, who, request)[0])


@router.get(
    "/{trial_id}/report.html",
    summary="QA report page with plots",
    response_class=HTMLResponse,
    responses=_responses(401, 404, 409),
)
def report_html(trial_id: TrialId, request: Request, backend: BackendDep, who: PrincipalDep) -> HTMLResponse:
    data, labels = backend.report(trial_id, who, request)
    plots = backend.cached_plots(trial_id, labels)
    names = {"labelled_c3d": "labelled C3D", "report_json": "report (JSON)", "trial": "trial (JSON)"}
    links = {names[k]: v for k, v in data.get("links", {}).items() if k in names}
    return HTMLResponse(report_mod.render_html(data, plots, links))


_VERIFY_BODY = {
    "required": False,
    "content": {
        "application/json": {"schema": {"$ref": "#/components/schemas/CorrectionsIn"}},
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "properties": {
                    "file": {
                        "type": "string",
                        "format": "binary",
                        "description": "the corrected labelled C3D; omit to confirm the labels",
                    }
                },
            }
        }
    },
}


@router.post(
    "/{trial_id}/verify",
    response_model=TrialOut,
    summary="Mark a trial as ground truth",
    description="The trial joins its motion's retraining set: as labelled (no body; with the corrections "
    "already stored, if any), with corrections (JSON, as `POST /corrections`, applied then verified in one "
    "step) or with a corrected C3D (multipart `file`). A corrected C3D must be this trial's: readable, the "
    "same frames, a channel per model marker (422 `corrected-c3d-invalid` / `corrected-c3d-mismatch`). It "
    "then is the trial: `corrected.c3d`/`.trc` and the review page are that file, retraining reads it, the "
    "corrections made before it stay listed with the file after them (`corrected_files` of the review), "
    "and further corrections are refused (409 `trial-corrected-by-file`): send a new file instead. A file is "
    "held to the upload's checks (415 `unsupported-c3d-processor`, 422 `too-many-points`/`too-many-frames`); "
    "while the trial's label job is queued or running it is refused (409 `trial-labelling`); a failed "
    "trial's file is checked against its input's frames and its model's markers.",
    openapi_extra={"requestBody": _VERIFY_BODY},
    responses=_responses(401, 403, 404, 409, 413, 415, 422),
)
async def verify(
    trial_id: TrialId, request: Request, backend: BackendDep, settings: SettingsDep, who: PrincipalDep
) -> TrialOut:
    await run_in_threadpool(backend.trial, trial_id, who)  # 404 before reading another clinic's upload
    content_type = request.headers.get("content-type", "")
    if content_type.startswith("application/json"):
        raw = bytearray()
        async for chunk in request.stream():  # the path admits a C3D's size; JSON gets the JSON cap
            raw += chunk
            if len(raw) > settings.max_json_bytes:
                raise ApiProblem(413, "body-too-large",
                                 f"request body exceeds the limit of {settings.max_json_bytes} bytes")
        try:
            body = CorrectionsIn.model_validate_json(bytes(raw))
        except ValidationError as exc:
            errs = exc.errors()[:3]
            where = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'body'}: {e['msg']}" for e in errs)
            raise ApiProblem(422, "correction-invalid", f"the corrections are malformed ({where})") from None
        new = [c.model_dump() for c in body.corrections]
        review = request.app.state.review
        await run_in_threadpool(lambda: review.correct(trial_id, new, body.base, who, verify=True))
        return backend.trial_out(backend.trial(trial_id, who), request)
    if content_type.startswith("multipart/"):
        upload = await _receive(request, settings)
        try:
            if upload.kind != "c3d":
                raise ApiProblem(415, "unsupported-trial-format", "a corrected trial must be a C3D file")
            check_trial_file(upload, settings)
            corrected = upload.path.read_bytes()
        finally:
            upload.path.unlink(missing_ok=True)
        review = request.app.state.review
        await run_in_threadpool(review.verify_file, trial_id, corrected, upload.original_name, who)
        return backend.trial_out(backend.trial(trial_id, who), request)
    trial = await run_in_threadpool(backend.verify, trial_id, None, who)  # as stored, corrections kept
    return backend.trial_out(trial, request)
