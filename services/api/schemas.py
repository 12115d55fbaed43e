"""Request and response bodies of API v1 (what OpenAPI publishes)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

UUID_PATTERN = r"^[0-9a-fA-F]{8}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{12}$"
JobStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]

# A coordinate a body of markers can have, in mm: large enough for any capture volume, small enough that
# squares of differences stay finite. Pixels likewise.
Coord = Annotated[float, Field(ge=-1e7, le=1e7, allow_inf_nan=False)]
Pixel = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
Point3 = tuple[Coord, Coord, Coord]


class JobOut(BaseModel):
    id: str
    kind: str = Field(description="label_trial, label_2d, train, mine, …")
    status: JobStatus
    progress: float = Field(ge=0, le=1)
    created_at: datetime | None = None
    updated_at: datetime | None = None
    error: str | None = Field(None, description="why the job failed (status 'failed')")
    links: dict[str, str] = Field(default_factory=dict, description="self, trial, labelled_c3d, report …")
    result: dict | None = None
    model_version: str | None = Field(None, description="label_trial: the model version that labels it")
    marker_model: str | None = Field(
        None, description="label_trial: that version's marker model (the upload's `marker_model` picks it)"
    )


class TrialOut(BaseModel):
    id: str
    motion: str
    status: str
    original_name: str | None = None
    model_version: str | None = None
    marker_model: str | None = Field(
        None, description="the marker model of the version that labels it (null: uploaded before 0005)"
    )
    verified: bool = False
    job_id: str | None = None
    links: dict[str, str] = Field(default_factory=dict)


class Frame3D(BaseModel):
    model_config = ConfigDict(extra="forbid")
    points: list[Point3] = Field(
        description="candidates of one frame: (m, 3) x, y, z in mm, in the capture's own axes", max_length=256
    )


class LabelRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    motion: str = Field("gait", min_length=1, max_length=64, pattern=r"^[a-z][a-z0-9_.-]{0,63}$")
    model_version: str | None = Field(
        None, max_length=64, description="a version number or alias; default: production"
    )
    marker_model: str | None = Field(
        None, max_length=128, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,127}$",
        description="label with the motion's model for this marker model (e.g. plug-in-gait-39), as an "
        "upload's `marker_model`; 404 `marker-model-not-found` naming the ones it has",
    )
    vertical_axis: int = Field(2, ge=0, le=2, description="0, 1, 2 = x, y, z points up")
    frames: list[Frame3D] = Field(min_length=1, description="one or a few frames")


class FrameResult(BaseModel):
    labels: dict[str, int | None] = Field(description="marker -> index of its candidate, null if unlabelled")
    assignment: list[int] = Field(description="(n_markers,) candidate index or -1, in 'markers' order")
    confidence: list[float]


class LabelResponse(BaseModel):
    motion: str
    model_version: str
    marker_model: str | None = Field(None, description="the marker model of the version that labelled")
    markers: list[str]
    frames: list[FrameResult]


class Frame2D(BaseModel):
    model_config = ConfigDict(extra="forbid")
    cameras: dict[str, list[tuple[Pixel, Pixel]]] = Field(
        description="camera name -> (k, 2) centroids in pixels seen by that camera in this frame"
    )


class Label2DRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    motion: str = Field("gait", min_length=1, max_length=64, pattern=r"^[a-z][a-z0-9_.-]{0,63}$")
    model_version: str | None = Field(None, max_length=64)
    vertical_axis: int = Field(2, ge=0, le=2)
    calibration: dict = Field(
        description="camera calibration document: {format: mocaplabel-calibration, version: 1, units: mm, "
        "cameras: [{name, size, K, dist, R, t}]} (mocaplabel.cameras.group_to_dict)"
    )
    frames: list[Frame2D] = Field(min_length=1)


class Label2DFrameResult(FrameResult):
    points: list[tuple[float, float, float]] = Field(description="the reconstructed candidates, mm")


class Label2DResponse(BaseModel):
    motion: str
    model_version: str
    markers: list[str]
    frames: list[Label2DFrameResult]


class ModelVersionOut(BaseModel):
    motion: str
    version: str
    aliases: list[str] = Field(default_factory=list)
    created_at: datetime | None = None
    parent: str | None = None
    metrics: dict | None = None
    sha256: str | None = None
    marker_model: str | None = None


class MotionOut(BaseModel):
    motion: str
    production: str | None = None
    candidate: str | None = None
    versions: int = 0
    marker_models: dict[str, str] = Field(
        default_factory=dict,
        description="marker model -> the version an upload with that `marker_model` is labelled with "
        "(production when it is for that marker model, else the newest version for it)",
    )
    links: dict[str, str] = Field(default_factory=dict)


class PromoteRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    version: str = Field(min_length=1, max_length=64, description="version to make 'production'")
    force: bool = Field(
        False,
        description="promote even when the evaluation gate finds the version worse than the production "
        "of its marker model, or it would move production to another marker model "
        "(admin only; the forcing is recorded in the evaluation, the alias event and the audit log)",
    )


class TrainRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    params: dict = Field(default_factory=dict, description="training parameters, passed to the worker")


class CalibrateRequest(BaseModel):
    """A lab calibration: the shared model plus 1-3 of one clinic's verified trials (issue 16)."""

    model_config = ConfigDict(extra="forbid")
    clinic: str = Field(min_length=1, max_length=128, description="the clinic whose lab is calibrated")
    trial_ids: list[Annotated[str, Field(pattern=UUID_PATTERN)]] = Field(
        min_length=1, max_length=3,
        description="1 to 3 of the clinic's verified trials of this motion (POST /v1/trials/{id}/verify)",
    )
    base_version: str = Field("production", min_length=1, max_length=64,
                              description="the shared version to calibrate: a number or an alias")
    marker_model: str | None = Field(None, max_length=64,
                                     description="a built-in marker model (default: the base version's)")
    variants: int = Field(2, ge=1, le=4, description="synthetic people per real subject in the retraining")
    promote: bool = Field(False, description="ask the evaluation gate to make the candidate 'production'; "
                          "it is promoted only if the gate finds it not worse than the production of "
                          "its marker model, and production is of that marker model")


class AuditEntryOut(BaseModel):
    id: int
    time: str
    key_name: str
    clinic: str | None
    is_admin: bool
    action: str
    target: str
    detail: dict


class Health(BaseModel):
    status: Literal["ok", "unavailable"]
    checks: dict[str, str] = Field(default_factory=dict)


class CorrectionIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    op: Literal["swap", "assign", "clear"] = Field(
        description="swap: `marker` and `other` exchange their points; assign: `marker` takes the point of "
        "`other` (a marker or an unlabelled channel `*k`); clear: `marker` becomes unlabelled"
    )
    marker: str = Field(min_length=1, max_length=64, description="a marker of the trial's model")
    other: str | None = Field(None, min_length=1, max_length=64, description="marker or `*k` channel")
    frames: tuple[int, int] = Field(description="first and last frame, 0-based indices, inclusive")


class CorrectionsIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    corrections: list[CorrectionIn] = Field(default_factory=list, max_length=1000)
    base: int | None = Field(
        None, ge=0, description="how many corrections the client saw; 409 if another landed since"
    )


class CorrectionsOut(BaseModel):
    corrections: int = Field(description="corrections now stored with the trial")
    verified: bool
