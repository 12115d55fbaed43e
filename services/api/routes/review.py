"""The web app's reads and writes on trials: the clinic's list, a trial's review data, its corrections."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Depends, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from ..deps import PrincipalDep, require_principal
from ..downloads import content_disposition
from ..problems import PROBLEM_RESPONSES
from ..review import Review
from ..schemas import CorrectionsIn, CorrectionsOut
from .trials import TrialId

router = APIRouter(prefix="/v1/trials", tags=["trials"], dependencies=[Depends(require_principal)])


def get_review(request: Request) -> Review:
    return request.app.state.review


ReviewDep = Annotated[Review, Depends(get_review)]


def _responses(*codes: int) -> dict:
    return {c: PROBLEM_RESPONSES[c] for c in codes}


@router.get("", summary="The clinic's trials, newest first", responses=_responses(401, 422))
def list_trials(
    request: Request,
    review: ReviewDep,
    principal: PrincipalDep,
    status: Annotated[
        Literal["uploaded", "labelling", "labelled", "failed", "verified", "unverified", "corrected"] | None,
        Query(description="only trials in this state"),
    ] = None,
    subject: Annotated[str | None, Query(max_length=128, description="subject contains")] = None,
    session: Annotated[str | None, Query(max_length=128, description="session contains")] = None,
    q: Annotated[str | None, Query(max_length=128, description="file, subject or session contains")] = None,
    motion: Annotated[str | None, Query(max_length=64)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
) -> dict:
    items = review.list(principal, status=status, subject=subject, session=session, q=q, motion=motion,
                        limit=limit)
    return {"trials": items, "count": len(items)}


@router.get(
    "/{trial_id}/review",
    summary="A labelled trial as the review page draws it",
    description="Markers, frames as one base64 little-endian float32 array (T, channels, 3) in mm (NaN: no "
    "point), confidence (T, markers), what a clinician corrected, sticks, coverage timeline.",
    responses=_responses(401, 404, 409),
)
async def trial_review(trial_id: TrialId, request: Request, review: ReviewDep, who: PrincipalDep) -> Response:
    data = await run_in_threadpool(review.review_json, trial_id, request, who)
    return Response(data, media_type="application/json")


@router.post(
    "/{trial_id}/corrections",
    response_model=CorrectionsOut,
    summary="Correct the labels over frame ranges",
    description="Appends the corrections to the trial's list and stores the corrected C3D (the trial's "
    "ground truth once verified). Each is applied after the ones already stored.",
    responses=_responses(401, 404, 409, 422),
)
async def add_corrections(
    trial_id: TrialId, body: CorrectionsIn, review: ReviewDep, who: PrincipalDep
) -> CorrectionsOut:
    new = [c.model_dump() for c in body.corrections]
    out = await run_in_threadpool(review.correct, trial_id, new, body.base, who)
    return CorrectionsOut(**out)


@router.delete(
    "/{trial_id}/corrections/last",
    response_model=CorrectionsOut,
    summary="Undo the last correction",
    responses=_responses(401, 404, 409),
)
async def undo_correction(
    trial_id: TrialId, review: ReviewDep, who: PrincipalDep,
    base: Annotated[int | None, Query(ge=0)] = None,
) -> CorrectionsOut:
    out = await run_in_threadpool(lambda: review.correct(trial_id, [], base, who, undo=True))
    return CorrectionsOut(**out)


@router.get(
    "/{trial_id}/corrected.c3d",
    summary="The corrected C3D (labelled C3D with the clinic's corrections)",
    response_class=Response,
    responses={200: {"content": {"application/octet-stream": {}}}, **_responses(401, 404, 409)},
)
def corrected_c3d(trial_id: TrialId, review: ReviewDep, who: PrincipalDep) -> Response:
    data, name = review.corrected_c3d(trial_id, who)
    return Response(data, media_type="application/octet-stream",
                    headers={"Content-Disposition": content_disposition(name)})


_TRC = {200: {"content": {"text/plain": {}}, "description": "OpenSim's TRC layout: tab-separated, mm, Y up"}}


def _trc_response(data: bytes, name: str) -> Response:
    return Response(data, media_type="text/plain; charset=utf-8",
                    headers={"Content-Disposition": content_disposition(name)})


@router.get(
    "/{trial_id}/labelled.trc",
    summary="The labelled trial as TRC (OpenSim)",
    description="The model's markers as the labeller gave them, in OpenSim's TRC layout (mm, rotated so "
    "the trial's vertical axis is Y, an empty cell where a marker is unlabelled). A TRC holds no analogs, "
    "residuals or unlabelled points: the C3D has them.",
    response_class=Response,
    responses={**_TRC, **_responses(401, 404, 409)},
)
def labelled_trc(trial_id: TrialId, review: ReviewDep, who: PrincipalDep) -> Response:
    return _trc_response(*review.trc(trial_id, who, corrected=False))


@router.get(
    "/{trial_id}/corrected.trc",
    summary="The corrected trial as TRC (OpenSim)",
    description="As `labelled.trc`, from the trial `corrected.c3d` holds: the clinic's corrections applied, "
    "or the corrected C3D the clinic verified with. 409 `trial-not-corrected` when it has none.",
    response_class=Response,
    responses={**_TRC, **_responses(401, 404, 409)},
)
def corrected_trc(trial_id: TrialId, review: ReviewDep, who: PrincipalDep) -> Response:
    return _trc_response(*review.trc(trial_id, who, corrected=True))
