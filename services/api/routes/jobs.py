"""Jobs: the state of queued work (labelling, training, mining)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path, Request

from ..deps import BackendDep, PrincipalDep, require_principal
from ..problems import PROBLEM_RESPONSES
from ..schemas import JobOut

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], dependencies=[Depends(require_principal)])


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
