"""What differs between labs and people, measured on labelled frames: marker placement along and around
each segment, segment lengths, pelvis width, body scale, and the capture's noise.

Every quantity is read from ``helen-hayes-15`` markers (by name) in canonical frames (vertical = axis 2),
in mm or rad, per frame; a lab's or a person's value is the median over its frames. These medians are
what :mod:`mocaplabel.variation` draws synthetic people from, so its ranges are measured, never guessed.

Segment frames (per side): the thigh axis runs knee -> ASIS, the shank axis ankle -> knee. A wand
marker's *height* is its distance along the axis from the distal joint marker, its *offset* its distance
from the axis, its *angle* where it sits around the axis: 0 = straight lateral (the pelvis' left-right
direction), positive = towards the front, for either side.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

SIDES = ("L", "R")
# (quantity, unit); per-side quantities are named "<side>_<name>" in the arrays below
SIDE_QUANTITIES = (
    "thigh_length", "shank_length",
    "thigh_wand_height", "thigh_wand_offset", "thigh_wand_angle",
    "shank_wand_height", "shank_wand_offset", "shank_wand_angle",
    "heel_offset", "toe_offset",
)
BODY_QUANTITIES = ("pelvis_width", "pelvis_depth", "leg_length")
QUANTITIES = BODY_QUANTITIES + SIDE_QUANTITIES
ANGLES = frozenset({"thigh_wand_angle", "shank_wand_angle"})
# pairs of markers on one rigid body: their distance changes only by noise (and skin) between frames
RIGID_PAIRS = (("LASI", "RASI"), ("LASI", "SACR"), ("RASI", "SACR"), ("LANK", "LHEE"), ("RANK", "RHEE"),
               ("LHEE", "LTOE"), ("RHEE", "RTOE"))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def index(markers: Sequence[str]) -> dict[str, int]:
    """Marker name -> column, for the Helen Hayes names a model has."""
    return {m: i for i, m in enumerate(markers)}


def lateral(frames: np.ndarray, idx: dict[str, int]) -> np.ndarray:
    """(F, 3) unit vector right ASIS -> left ASIS, horizontal: the body's left, per frame."""
    d = frames[:, idx["LASI"]] - frames[:, idx["RASI"]]
    d = d.copy()
    d[:, 2] = 0.0
    return _unit(d)


def wand_coordinates(marker: np.ndarray, origin: np.ndarray, top: np.ndarray, left: np.ndarray,
                     side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(height, offset, angle) of ``marker`` in the segment frame from ``origin`` towards ``top``, each (F,).
    ``left``: the body's left (F, 3); the lateral reference is ``left`` for side L and ``-left`` for R."""
    axis = _unit(top - origin)
    rel = marker - origin
    height = np.einsum("fi,fi->f", rel, axis)
    radial = rel - height[:, None] * axis
    ref = left if side == "L" else -left
    ref = _unit(ref - np.einsum("fi,fi->f", ref, axis)[:, None] * axis)
    forward = _unit(np.cross(left, axis))  # left x up = forward, for either side
    angle = np.arctan2(np.einsum("fi,fi->f", radial, forward), np.einsum("fi,fi->f", radial, ref))
    return height, np.linalg.norm(radial, axis=1), angle


def measure(frames: np.ndarray, markers: Sequence[str]) -> dict[str, np.ndarray]:
    """Per-frame quantities of canonical frames (F, n, 3) with the Helen Hayes ``markers`` (by name):
    ``{quantity: (F,)}``, per-side quantities as ``"L_thigh_length"`` etc. NaN where a marker is missing."""
    ix = index(markers)
    P = lambda m: frames[:, ix[m]]  # noqa: E731
    left = lateral(frames, ix)
    out: dict[str, np.ndarray] = {
        "pelvis_width": np.linalg.norm(P("LASI") - P("RASI"), axis=1),
        "pelvis_depth": np.linalg.norm(P("SACR") - 0.5 * (P("LASI") + P("RASI")), axis=1),
    }
    legs = []
    for s in SIDES:
        asi, thi, kne, tib, ank, hee, toe = (P(s + m) for m in
                                             ("ASI", "THI", "KNE", "TIB", "ANK", "HEE", "TOE"))
        out[f"{s}_thigh_length"] = np.linalg.norm(kne - asi, axis=1)
        out[f"{s}_shank_length"] = np.linalg.norm(ank - kne, axis=1)
        for seg, marker, origin, top in (("thigh", thi, kne, asi), ("shank", tib, ank, kne)):
            coords = wand_coordinates(marker, origin, top, left, s)
            for name, value in zip(("height", "offset", "angle"), coords, strict=True):
                out[f"{s}_{seg}_wand_{name}"] = value
        out[f"{s}_heel_offset"] = np.linalg.norm(hee - ank, axis=1)
        out[f"{s}_toe_offset"] = np.linalg.norm(toe - ank, axis=1)
        legs.append(out[f"{s}_thigh_length"] + out[f"{s}_shank_length"])
    out["leg_length"] = 0.5 * (legs[0] + legs[1])
    return out


def medians(values: dict[str, np.ndarray]) -> dict[str, float]:
    """Median of each quantity over frames, both sides pooled into one value per quantity
    (``"shank_wand_height"``: the median over left and right frames)."""
    out = {}
    for q in QUANTITIES:
        v = values[q] if q in BODY_QUANTITIES else np.concatenate([values[f"{s}_{q}"] for s in SIDES])
        v = v[np.isfinite(v)]
        out[q] = float(np.median(v)) if len(v) else float("nan")
    return out


def jitter(frames: np.ndarray, markers: Sequence[str]) -> float:
    """Capture noise (mm, per coordinate) of consecutive canonical frames (T, n, 3) of one trial: the
    frame-to-frame jitter of rigid distances. The second difference of a distance removes its slow
    (skin, posture) change and leaves 6 sigma_d^2 of white noise; sigma_d = sqrt(2) sigma per coordinate.
    Robust: 1.4826 x the median absolute second difference, the median over the rigid pairs."""
    ix = index(markers)
    per_pair = []
    for a, b in RIGID_PAIRS:
        if a not in ix or b not in ix:
            continue
        d = np.linalg.norm(frames[:, ix[a]] - frames[:, ix[b]], axis=1)
        dd = d[2:] - 2 * d[1:-1] + d[:-2]
        dd = dd[np.isfinite(dd)]
        if len(dd) >= 10:
            per_pair.append(1.4826 * np.median(np.abs(dd)) / np.sqrt(6.0) / np.sqrt(2.0))
    return float(np.median(per_pair)) if per_pair else float("nan")


def outside_share(values: dict[str, np.ndarray], ranges: dict[str, Sequence[float]]) -> dict[str, float]:
    """Per quantity, the share of frames (both sides pooled) whose value lies outside ``ranges``
    (``{quantity: [lo, hi]}``, e.g. what a model's training labs span): how far a new lab's placement
    sits from what the model has seen, so a clinic knows when to calibrate."""
    out = {}
    for q, (lo, hi) in ranges.items():
        v = values[q] if q in BODY_QUANTITIES else np.concatenate([values[f"{s}_{q}"] for s in SIDES])
        v = v[np.isfinite(v)]
        if len(v):
            out[q] = float(((v < lo) | (v > hi)).mean())
    return out
