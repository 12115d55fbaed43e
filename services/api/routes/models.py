"""Model store: motions, versions, training and mining jobs, promote and rollback.

Any key reads the models; changing them (training, mining, promotion, rollback, deletion) changes what
every clinic gets, so those need an admin key (403 otherwise), and promotion goes through the
evaluation gate.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Depends, Path, Request
from fastapi.responses import JSONResponse, Response

from ..deps import AdminDep, BackendDep, require_principal
from ..problems import PROBLEM_RESPONSES, ApiProblem
from ..schemas import CalibrateRequest, JobOut, ModelVersionOut, MotionOut, PromoteRequest, TrainRequest

router = APIRouter(prefix="/v1/models", tags=["models"], dependencies=[Depends(require_principal)])
Motion = Annotated[str, Path(pattern=r"^[a-z][a-z0-9_.-]{0,63}$", description="motion type, e.g. gait")]
_R = {c: PROBLEM_RESPONSES[c] for c in (401, 403, 404, 409, 422)}


@router.get(
    "",
    response_model=list[MotionOut],
    summary="Motion types and their production/candidate versions",
    responses={401: PROBLEM_RESPONSES[401]},
)
def list_models(request: Request, backend: BackendDep) -> list[MotionOut]:
    return backend.motions(request)


@router.get(
    "/{motion}/versions",
    response_model=list[ModelVersionOut],
    summary="Versions of a motion",
    responses={c: PROBLEM_RESPONSES[c] for c in (401, 404)},
)
def list_versions(motion: Motion, backend: BackendDep) -> list[ModelVersionOut]:
    return backend.versions(motion)


def _accepted(job, request: Request, backend) -> JSONResponse:
    out: JobOut = backend.job_out(job, request)
    return JSONResponse(out.model_dump(mode="json"), status_code=202, headers={"Location": out.links["self"]})


@router.post(
    "/{motion}/train",
    status_code=202,
    response_model=JobOut,
    responses=_R,
    summary="Queue a training of the motion (admin)",
    description="Without `files` or `trial_ids` in `params`: the scheduled retraining, now (the motion's "
    "verified trials → new version → `candidate`, promoted to `production` only through the evaluation "
    "gate). With them: a training on those trials (`params` as the `train` job takes them: "
    "`files`, `trial_ids`, `marker_model`, `config`, `holdout_files`, `holdout_trial_ids`, `alias`; "
    "`alias: production` goes through the gate too).",
)
def train(
    motion: Motion,
    request: Request,
    backend: BackendDep,
    who: AdminDep,
    body: Annotated[TrainRequest | None, Body()] = None,
) -> JSONResponse:
    params = (body or TrainRequest()).params
    kind = "train" if params.get("files") or params.get("trial_ids") else "retrain"
    return _accepted(backend.submit_model_job(kind, motion, params, who), request, backend)


@router.post(
    "/{motion}/mine",
    status_code=202,
    response_model=JobOut,
    responses=_R,
    summary="Queue a genetic search for a better ensemble of the motion (admin)",
    description="`params.files`: labelled trials (relative to the workers' data folder) of at least two "
    "subjects; optional `marker_model`, `base_version`, `target`, `settings`, search parameters.",
)
def mine(
    motion: Motion,
    request: Request,
    backend: BackendDep,
    who: AdminDep,
    body: Annotated[TrainRequest | None, Body()] = None,
) -> JSONResponse:
    params = (body or TrainRequest()).params
    if not isinstance(params.get("files"), list) or not params["files"]:
        raise ApiProblem(422, "mining-files", "a mining job needs params.files: a list of labelled trials")
    return _accepted(backend.submit_model_job("mine", motion, params, who), request, backend)


@router.post(
    "/{motion}/calibrate",
    status_code=202,
    response_model=JobOut,
    responses=_R,
    summary="Queue a lab calibration: a candidate for a clinic's lab from 1-3 of its verified trials (admin)",
    description="Retrains the base version on its own training trials plus the clinic's verified trials, "
    "with its own settings and the training-time variation narrowed to the lab's placement (what "
    "`mocaplabel calibrate` builds). The new version is registered as `candidate` with its lineage (base "
    "version, clinic, trial ids); with `promote` the evaluation gate decides whether it becomes "
    "`production`. The job's result carries the lab's fit report: per placement quantity, the share of "
    "the lab's frames outside the base version's training placement. A trial that is not the clinic's "
    "answers 404, one not verified 409 `trial-not-verified`.",
)
def calibrate(
    motion: Motion, body: CalibrateRequest, request: Request, backend: BackendDep, who: AdminDep
) -> JSONResponse:
    return _accepted(backend.submit_calibration(motion, body.model_dump(), who), request, backend)


@router.post(
    "/{motion}/promote",
    response_model=MotionOut,
    responses=_R,
    summary="Point the motion's 'production' alias at a version, through the evaluation gate (admin)",
    description="The version and the production of its marker model are evaluated on the motion's held "
    "validation set (FA/FO per frame at a fixed corruption) and the evaluation is recorded. A version "
    "worse than that, or one of another marker model than the current production's (production labels "
    "every upload naming no marker model), is refused with 409 `gate-refused` (the problem carries the "
    "figures) unless `force`.",
)
def promote(
    motion: Motion, body: PromoteRequest, request: Request, backend: BackendDep, who: AdminDep
) -> MotionOut:
    return backend.promote(motion, body.version, who, request, force=body.force)


@router.post(
    "/{motion}/rollback",
    response_model=MotionOut,
    responses=_R,
    summary="Move 'production' back to the version it pointed at before (admin)",
)
def rollback(motion: Motion, request: Request, backend: BackendDep, who: AdminDep) -> MotionOut:
    return backend.rollback(motion, who, request)


@router.delete(
    "/{motion}/versions/{version}",
    status_code=204,
    response_class=Response,
    responses=_R,
    summary="Delete a version that no alias names (admin)",
)
def delete_version(
    motion: Motion,
    version: Annotated[int, Path(ge=1, le=999_999_999)],
    backend: BackendDep,
    who: AdminDep,
) -> Response:
    backend.delete_version(motion, version, who)
    return Response(status_code=204)
