"""Jobs: the state of queued work (labelling, training, mining)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Request

from ..deps import BackendDep, PrincipalDep, require_principal
from ..problems import PROBLEM_RESPONSES
from ..schemas import JobOut

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], dependencies=[Depends(require_principal)])
JobId = Annotated[str, Path(pattern=r"^[0-9a-f-]{36}$")]


@router.get(
    "/{job_id}",
    response_model=JobOut,
    summary="Status, progress, result links and error of a job",
    responses={c: PROBLEM_RESPONSES[c] for c in (401, 404)},
)
def get_job(
    job_id: Annotated[str, Path(pattern=r"^[0-9a-f-]{36}$")],
    request: Request,
    backend: BackendDep,
    who: PrincipalDep,
) -> JobOut:
    """Another clinic's job answers 404, as a missing one does."""
    return backend.job_out(backend.job(job_id, who), request)


@router.delete(
    "/{job_id}",
    response_model=JobOut,
    summary="Cancel a queued or running job",
    description="The job's status becomes `cancelled` at once. A queued job never runs; a running one "
    "(a training, a mining) stops within a heartbeat interval and leaves no model version or labelled "
    "trial behind. 409 when the job has already finished.",
    responses={c: PROBLEM_RESPONSES[c] for c in (401, 404, 409)},
)
def cancel_job(job_id: JobId, request: Request, backend: BackendDep, who: PrincipalDep) -> JobOut:
    return backend.job_out(backend.cancel_job(job_id, who), request)
