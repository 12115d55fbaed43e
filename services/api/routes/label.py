"""Synchronous labelling of one or a few frames, from 3D candidates or from 2D centroids + calibration."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.concurrency import run_in_threadpool

from mocaplabel.labelling import Labeller
from mocaplabel.trial import as_cloud

from ..deps import BackendDep, SettingsDep, require_principal
from ..problems import PROBLEM_RESPONSES, ApiProblem
from ..schemas import (
    FrameResult,
    Label2DFrameResult,
    Label2DRequest,
    Label2DResponse,
    LabelRequest,
    LabelResponse,
)

router = APIRouter(prefix="/v1/label", tags=["label"], dependencies=[Depends(require_principal)])
_RESPONSES = {c: PROBLEM_RESPONSES[c] for c in (401, 404, 409, 413, 422)}


INLINE_CANDIDATES = 64  # total candidates of a request labelled directly on the event loop


def _check_count(n: int, settings) -> None:
    if n > settings.max_sync_frames:
        raise ApiProblem(
            422,
            "too-many-frames",
            f"{n} frames in one call; the limit is {settings.max_sync_frames}: "
            "upload a trial (POST /v1/trials) for more",
        )


@router.post("", response_model=LabelResponse, summary="Label 3D frames now", responses=_RESPONSES)
async def label_frames(body: LabelRequest, backend: BackendDep, settings: SettingsDep) -> LabelResponse:
    # Labelling a frame takes tens of microseconds: done on the event loop, without a thread hop. Only a
    # model not loaded yet, or an alias not re-read for a while, goes to the database (in a thread).
    _check_count(len(body.frames), settings)
    version, model = backend.cached_model(body.motion, body.model_version, body.marker_model) or \
        await run_in_threadpool(backend.model, body.motion, body.model_version, body.marker_model)
    labeller = Labeller(model)  # single frames: never adapted to a subject
    markers = labeller.markers
    clouds = [as_cloud(f.points) for f in body.frames]  # InvalidFrameError → 422 problem

    def run() -> list[FrameResult]:
        labels = labeller.label_batch(clouds, body.vertical_axis)
        return [FrameResult(**fl.to_json(markers)) for fl in labels]

    # A body-sized frame searches in microseconds; crowded frames can take up to the node budget each,
    # which must not stall every other request on the loop: those go to a thread.
    results = run() if sum(len(c) for c in clouds) <= INLINE_CANDIDATES else await run_in_threadpool(run)
    return LabelResponse(
        motion=body.motion, model_version=str(version), marker_model=model.marker_model.name,
        markers=list(markers), frames=results,
    )


@router.post(
    "/2d",
    response_model=Label2DResponse,
    summary="Label frames from 2D centroids and a calibration",
    description="Triangulates each frame's centroids with the calibration (thesis Algorithm 3.1, "
    "3.2), then labels the reconstructed candidates.",
    responses={**_RESPONSES},
)
def label_frames_2d(body: Label2DRequest, backend: BackendDep, settings: SettingsDep) -> Label2DResponse:
    _check_count(len(body.frames), settings)
    version, labeller = backend.labeller(body.motion, body.model_version)
    markers = labeller.markers
    clouds = backend.reconstruct(body.calibration, [f.cameras for f in body.frames])
    labels = labeller.label_batch(clouds, body.vertical_axis)
    results = [Label2DFrameResult(points=[tuple(p) for p in cloud.tolist()], **fl.to_json(markers))
               for cloud, fl in zip(clouds, labels, strict=True)]
    return Label2DResponse(
        motion=body.motion, model_version=str(version), markers=list(markers), frames=results
    )
