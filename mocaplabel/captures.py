"""Whole captures as the labeller meets them: the model's markers among every other marker of the lab.

A capture system hands over every point it sees: a walkNorm trial has 62-80 physical markers (Plug-in
Gait full body, a foot model, thigh and shank clusters, trochanters) of which a Helen Hayes model knows
15. :func:`capture_clouds` builds the thesis protocol on such clouds (hide k of the *model's* markers,
add g ghosts, keep every other physical marker, shuffle), so evaluation measures what a clinic uploads.
"""

from __future__ import annotations

import numpy as np

from .corruption import Clouds
from .geometry import orient_up, to_canonical
from .markers import MarkerModel, _norm
from .markers.auto import physical_markers
from .trial import Trial


def capture_frames(trial: Trial, marker_model: MarkerModel, step: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(model (T, n, 3), others (T, k, 3)) canonical mm: the model's markers in model order (NaN where the
    trial lacks one) and every other physical marker of the trial (model outputs and ``*N`` left out)."""
    model_pts, vertical = marker_model.extract(trial)
    sign = int(trial.meta.get("vertical_sign", 1))
    by_name = {_norm(lab): j for j, lab in enumerate(trial.labels)}

    def find(marker: str) -> int | None:
        return next((by_name[_norm(n)] for n in marker_model.names_for(marker) if _norm(n) in by_name), None)

    used = set()
    for marker in marker_model.markers:
        j = find(marker)
        # a derived marker (SACR from both PSIS) uses its parts; otherwise they are other markers
        parts = [find(p) for p in marker_model.derived.get(marker, ())] if j is None else [j]
        used.update(x for x in parts if x is not None)
    physical = set(physical_markers(trial))
    rest = [j for j, lab in enumerate(trial.labels) if lab in physical and j not in used]
    others = orient_up(trial.points[:, rest], vertical, sign)
    return to_canonical(model_pts[::step], vertical), to_canonical(others[::step], vertical)


def capture_clouds(trial: Trial, marker_model: MarkerModel, index: int, *, occlusions: int, ghosts: int,
                   near_fraction: float = 0.5, seed: int = 0, step: int = 1, first: int | None = None,
                   ) -> Clouds:
    """Every (``step``-th, the ``first``) frame of ``trial`` as a full-capture cloud, corrupted once
    (seed ``seed * 1000 + index``): ``occlusions`` of the model's markers hidden, ``ghosts`` ghosts (half
    40-200 mm from a model marker, half anywhere in the body's box), every other physical marker kept,
    candidates shuffled. ``truth`` covers the model's markers only; the other markers are the points a
    labeller must leave alone. ``channels`` keeps each point's trajectory, as a C3D upload's ``*N``
    channels do: the model's markers 0..n-1, the others n.., each ghost a channel of its own (a stray
    blob seldom lasts); a hidden marker is a gap in its channel."""
    model_pts, others = capture_frames(trial, marker_model, step)
    model_pts, others = model_pts[:first], others[:first]
    rng = np.random.default_rng(seed * 1000 + index)
    n_frames, n = model_pts.shape[:2]
    truth = np.full((n_frames, n), -1, dtype=np.int64)
    offsets = np.zeros(n_frames + 1, dtype=np.int64)
    chunks, chan_chunks = [], []
    others_seen = np.isfinite(others).all(axis=2)
    first_ghost = n + others.shape[1]
    for f in range(n_frames):
        present = np.flatnonzero(np.isfinite(model_pts[f]).all(axis=1))
        if occlusions and len(present):
            hide = rng.choice(present, size=min(occlusions, len(present)), replace=False)
            present = np.setdiff1d(present, hide)
        pts = model_pts[f, present]
        extra = others[f][np.isfinite(others[f]).all(axis=1)]
        body = np.concatenate([pts, extra])
        ghost = np.empty((ghosts if len(pts) else 0, 3))
        for g in range(len(ghost)):
            if rng.random() < near_fraction:
                d = rng.normal(size=3)
                ghost[g] = pts[rng.integers(len(pts))] + d * rng.uniform(40.0, 200.0) / np.linalg.norm(d)
            else:
                ghost[g] = rng.uniform(body.min(axis=0) - 100.0, body.max(axis=0) + 100.0)
        cloud = np.concatenate([body, ghost])
        chans = np.concatenate([present, n + np.flatnonzero(others_seen[f]),
                                first_ghost + f * ghosts + np.arange(len(ghost))])
        perm = rng.permutation(len(cloud))
        truth[f, present] = np.argsort(perm)[: len(present)]
        chunks.append(cloud[perm])
        chan_chunks.append(chans[perm])
        offsets[f + 1] = offsets[f] + len(cloud)
    points = np.concatenate(chunks) if chunks else np.zeros((0, 3))
    channels = np.concatenate(chan_chunks).astype(np.int64) if chan_chunks else np.zeros(0, dtype=np.int64)
    return Clouds(np.ascontiguousarray(points), offsets, truth, channels)


def other_markers(trials: list[Trial] | tuple[Trial, ...], marker_model: MarkerModel, step: int = 1,
                  ) -> np.ndarray:
    """(F, k, 3) canonical mm, aligned with ``dataset.labelled_frames(trials, marker_model, step)``: each
    frame's other physical markers (NaN-padded to the trial with the most), what training mines against
    so a model learns to leave a neighbouring real marker alone."""
    parts = [capture_frames(t, marker_model, step)[1] for t in trials]
    k = max((p.shape[1] for p in parts), default=0)
    out = [np.concatenate([p, np.full((len(p), k - p.shape[1], 3), np.nan)], axis=1) for p in parts]
    return np.concatenate(out) if out else np.zeros((0, 0, 3))
