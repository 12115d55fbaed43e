"""Jobs: the state of queued work (labelling, training, mining)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request

from ..deps import BackendDep
from ..problems import PROBLEM_RESPONSES
from ..schemas import JobOut

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])


@router.get(
    "/{job_id}",
    response_model=JobOut,
    summary="Status, progress, result links and error of a job",
    responses={404: PROBLEM_RESPONSES[404]},
)
def get_job(
    job_id: Annotated[str, Path(pattern=r"^[0-9a-f-]{36}$")], request: Request, backend: BackendDep
) -> JobOut:
    return backend.job_out(backend.job(job_id), request)
