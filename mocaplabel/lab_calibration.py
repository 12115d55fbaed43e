"""A lab calibration: a candidate model for one lab from the shared model plus a few of its labelled trials.

The shared model is wide (trained with variation over every lab's placement); a lab that shows it one to
three verified trials gets a model retrained on the shared trials plus its own, with the variation's
ranges narrowed to the placement measured in those trials. Narrowed, not collapsed: one trial is one
person, so each range is the lab's trial medians widened by the between-subject spread measured on the
shared trials (the standard deviation of their subjects' medians, :mod:`mocaplabel.placement`) — a
measured width, not a guess. The base model's own training settings are reused, so what was shipped is
what the lab's candidate is built with; lineage (base model, lab trials, ranges) rides in its meta.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from . import placement as pl
from .dataset import labelled_frames, subject_id
from .errors import TrainingDataError
from .markers import MarkerModel
from .model import LabellingModel
from .training import TrainConfig, train
from .trial import Trial

Progress = Callable[[float, str], None]


def base_config(model: LabellingModel) -> TrainConfig:
    """The :class:`TrainConfig` the model was trained with (from its meta), or the default."""
    stored = dict(model.meta.get("training", {}).get("config") or {})
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    stored = {k: v for k, v in stored.items() if k in fields}  # a newer or older file's extra keys
    if "partial_subsets" in stored:
        stored["partial_subsets"] = tuple(tuple(s) for s in stored["partial_subsets"])
    return TrainConfig(**stored)


def subject_spread(trials: Sequence[Trial], marker_model: MarkerModel, step: int) -> dict[str, float]:
    """Per quantity, the standard deviation over subjects of their median: how much people of one lab
    differ, the width a lab range keeps around the few trials it was measured on."""
    frames, groups = labelled_frames(trials, marker_model, step)
    with np.errstate(invalid="ignore"):
        per = [pl.medians(pl.measure(frames[groups == s], marker_model.markers)) for s in np.unique(groups)]
    if len(per) < 2:
        raise TrainingDataError("the shared trials hold one subject: no between-subject spread to keep")
    return {q: float(np.nanstd([p[q] for p in per], ddof=1)) for q in pl.QUANTITIES}


def lab_variation(lab_trials: Sequence[Trial], marker_model: MarkerModel, spread: dict[str, float],
                  variants: int) -> dict:
    """Variation settings narrowed to the lab: each quantity's range spans the lab trials' medians,
    widened by ``spread`` on each side; the noise range is the lab trials' own."""
    rows, noise = [], []
    for t in lab_trials:
        frames, _ = labelled_frames([t], marker_model, 1)
        with np.errstate(invalid="ignore"):
            rows.append(pl.medians(pl.measure(frames, marker_model.markers)))
        noise.append(pl.jitter(frames, marker_model.markers))
    ranges = {}
    for q in pl.QUANTITIES:
        v = [r[q] for r in rows if np.isfinite(r[q])]
        if v:
            ranges[q] = [min(v) - spread[q], max(v) + spread[q]]
    noise = [n for n in noise if np.isfinite(n)]
    out = {"variants": variants, "ranges": ranges}
    if noise:
        out.update(noise=[min(noise), max(noise)], base_noise=float(np.median(noise)))
    return out


def calibrate(base: LabellingModel, shared_trials: Sequence[Trial], lab_trials: Sequence[Trial],
              marker_model: MarkerModel, *, variants: int = 2, config: TrainConfig | None = None,
              progress: Progress | None = None, motion: str = "gait") -> LabellingModel:
    """A candidate model for the lab of ``lab_trials`` (1-3 labelled or verified trials): trained on
    ``shared_trials`` + ``lab_trials`` with the base model's settings (``config`` overrides them) and
    the variation narrowed to the lab (:func:`lab_variation`)."""
    if not lab_trials:
        raise TrainingDataError("a lab calibration needs at least one labelled trial of the lab")
    config = config or base_config(base)
    spread = subject_spread(shared_trials, marker_model, max(config.step, 1))
    variation = lab_variation(lab_trials, marker_model, spread, variants)
    lab_ids = {subject_id(t) for t in lab_trials}
    config = dataclasses.replace(config, variation=variation)
    model = train([*shared_trials, *lab_trials], marker_model, config, progress, motion=motion)
    model.meta["lab_calibration"] = {
        "base_model": {k: base.meta.get(k) for k in ("created", "code_version")},
        "base_training_trials": base.meta.get("training", {}).get("trials"),
        "lab_trials": [str(Path(*Path(t.source).parts[-2:])) if t.source else None for t in lab_trials],
        "lab_subjects": sorted(lab_ids), "variation": variation,
    }
    return model
