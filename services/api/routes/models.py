"""Model store: motions, versions, training and mining jobs, promote and rollback."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Path, Request
from fastapi.responses import JSONResponse

from ..deps import BackendDep, KeyDep
from ..problems import PROBLEM_RESPONSES, ApiProblem
from ..schemas import JobOut, ModelVersionOut, MotionOut, PromoteRequest, TrainRequest

router = APIRouter(prefix="/v1/models", tags=["models"])
Motion = Annotated[str, Path(pattern=r"^[a-z][a-z0-9_.-]{0,63}$", description="motion type, e.g. gait")]
_R = {c: PROBLEM_RESPONSES[c] for c in (401, 404, 409, 422)}


@router.get(
    "", response_model=list[MotionOut], summary="Motion types and their production/candidate versions"
)
def list_models(request: Request, backend: BackendDep) -> list[MotionOut]:
    return backend.motions(request)


@router.get(
    "/{motion}/versions",
    response_model=list[ModelVersionOut],
    summary="Versions of a motion",
    responses={404: PROBLEM_RESPONSES[404]},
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
    summary="Queue a training of the motion",
    description="Without `files` or `trial_ids` in `params`: the scheduled retraining, now (the motion's "
    "verified trials → new version → `candidate`, promoted to `production` only if not worse on held-out "
    "verified trials). With them: a training on those trials (`params` as the `train` job takes them: "
    "`files`, `trial_ids`, `marker_model`, `config`, `holdout_files`, `holdout_trial_ids`, `alias`).",
)
def train(
    motion: Motion,
    request: Request,
    backend: BackendDep,
    _key: KeyDep,
    body: Annotated[TrainRequest | None, Body()] = None,
) -> JSONResponse:
    params = (body or TrainRequest()).params
    kind = "train" if params.get("files") or params.get("trial_ids") else "retrain"
    return _accepted(backend.submit_model_job(kind, motion, params), request, backend)


@router.post(
    "/{motion}/mine",
    status_code=202,
    response_model=JobOut,
    responses=_R,
    summary="Queue a genetic search for a better ensemble of the motion",
    description="`params.files`: labelled trials (relative to the workers' data folder) of at least two "
    "subjects; optional `marker_model`, `base_version`, `target`, `settings`, search parameters.",
)
def mine(
    motion: Motion,
    request: Request,
    backend: BackendDep,
    _key: KeyDep,
    body: Annotated[TrainRequest | None, Body()] = None,
) -> JSONResponse:
    params = (body or TrainRequest()).params
    if not isinstance(params.get("files"), list) or not params["files"]:
        raise ApiProblem(422, "mining-files", "a mining job needs params.files: a list of labelled trials")
    return _accepted(backend.submit_model_job("mine", motion, params), request, backend)


@router.post(
    "/{motion}/promote",
    response_model=MotionOut,
    responses=_R,
    summary="Point the motion's 'production' alias at a version",
)
def promote(
    motion: Motion, body: PromoteRequest, request: Request, backend: BackendDep, key: KeyDep
) -> MotionOut:
    return backend.promote(motion, body.version, key, request)


@router.post(
    "/{motion}/rollback",
    response_model=MotionOut,
    responses=_R,
    summary="Move 'production' back to the version it pointed at before",
)
def rollback(motion: Motion, request: Request, backend: BackendDep, key: KeyDep) -> MotionOut:
    return backend.rollback(motion, key, request)
