"""Training-time variation: synthetic people built from real labelled frames, placed as other labs place.

A model learnt on one lab's placement has no interval for another's (walkNorm's shank wand 92 mm above
the ankle, other labs' 126-279 mm). As SOMA did for bodies, every real training subject is re-placed a
few times: each *variant* is a new synthetic person with one consistent set of targets drawn within the
measured cross-lab ranges (:mod:`mocaplabel.placement`), applied to every frame of the real subject, so
the person's own motion and its frame-to-frame changes are kept. A variant moves, in this order:

1. the whole body, scaled about the pelvis' floor point to a leg length;
2. the ASIS apart or together (pelvis width) and the sacrum along the pelvis depth;
3. the knee and everything below along the thigh (thigh length), the ankle and foot along the shank;
4. the thigh and shank wands along (height), away from (offset) and around (angle) their segment;
5. the heel and toe towards or away from the ankle;
6. white noise per coordinate up to a measured capture noise.

A variant keeps its subject's id plus ``~v<k>`` as its own group: to the interval fits, the LOSO screen
and the subject prior it is one more person, so the prior learns how far people and labs differ and
subject adaptation narrows the wide model back to the person at labelling time.

Settings (``TrainConfig.variation``, a dict so the model's meta keeps it as JSON)::

    {"variants": 2,                                   # synthetic people per real subject
     "ranges": {"shank_wand_height": [92, 279], ...}, # quantity -> [lo, hi], mm or rad (placement.py)
     "noise": [0.01, 0.48], "base_noise": 0.1}        # mm per coordinate: targets, and the data's own
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from . import placement as pl
from .errors import TrainingDataError

REQUIRED = ("LASI", "RASI", "SACR", "LTHI", "RTHI", "LKNE", "RKNE", "LTIB", "RTIB", "LANK", "RANK",
            "LHEE", "RHEE", "LTOE", "RTOE")


def ranges_from(measured: Sequence[Mapping[str, float]]) -> dict[str, list[float]]:
    """``{quantity: [min, max]}`` over measured medians (one mapping per trial, lab or subject)."""
    out = {}
    for q in pl.QUANTITIES:
        v = np.array([m[q] for m in measured if q in m and np.isfinite(m[q])])
        if len(v):
            out[q] = [float(v.min()), float(v.max())]
    return out


def _side_medians(frames: np.ndarray, markers: Sequence[str]) -> dict[str, float]:
    values = pl.measure(frames, markers)
    return {k: float(np.nanmedian(v)) if np.isfinite(v).any() else float("nan") for k, v in values.items()}


def _draw(rng: np.random.Generator, ranges: Mapping[str, Sequence[float]], q: str) -> float | None:
    r = ranges.get(q)
    return None if r is None else float(rng.uniform(r[0], r[1]))


def _wand(X: np.ndarray, ix: dict[str, int], side: str, seg: str, targets: Mapping[str, float | None],
          have: Mapping[str, float]) -> None:
    """In place: the side's ``seg`` wand moved to the target height/offset/angle (deltas on each frame)."""
    marker, origin, top = (("THI", "KNE", "ASI") if seg == "thigh" else ("TIB", "ANK", "KNE"))
    m, o, t = (X[:, ix[side + n]] for n in (marker, origin, top))
    left = pl.lateral(X, ix)
    h, r, a = pl.wand_coordinates(m, o, t, left, side)
    key = f"{side}_{seg}_wand_"
    dh, dr, da = (targets.get(seg + "_wand_" + k) for k in ("height", "offset", "angle"))
    if dh is not None:
        h = h + (dh - have[key + "height"])
    if dr is not None and have[key + "offset"] > 1e-6:
        r = r * (dr / have[key + "offset"])
    if da is not None:
        a = a + (da - have[key + "angle"])
    axis = (t - o) / np.linalg.norm(t - o, axis=1, keepdims=True)
    ref = left if side == "L" else -left
    ref = ref - np.einsum("fi,fi->f", ref, axis)[:, None] * axis
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    fwd = np.cross(left, axis)
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    X[:, ix[side + marker]] = o + h[:, None] * axis + r[:, None] * (np.cos(a)[:, None] * ref
                                                                    + np.sin(a)[:, None] * fwd)


def vary_subject(frames: np.ndarray, markers: Sequence[str], settings: Mapping, rng: np.random.Generator
                 ) -> np.ndarray:
    """One synthetic person from one real subject's canonical frames (F, n, 3): a copy with one draw of
    every target in ``settings["ranges"]`` applied to every frame (module docstring, steps 1-6)."""
    ix = pl.index(markers)
    missing = [m for m in REQUIRED if m not in ix]
    if missing:
        raise TrainingDataError(f"training-time variation needs the Helen Hayes markers; the marker model "
                                f"lacks {', '.join(missing)}")
    ranges = settings.get("ranges", {})
    X = frames.copy()
    # one person: the body quantities once, the side quantities once per side
    t_body = {q: _draw(rng, ranges, q) for q in pl.BODY_QUANTITIES}
    t_side = {s: {q: _draw(rng, ranges, q) for q in pl.SIDE_QUANTITIES} for s in pl.SIDES}

    have = _side_medians(X, markers)
    if t_body["leg_length"] is not None:  # 1. body scale about the pelvis' floor point
        c = X[:, [ix["LASI"], ix["RASI"], ix["SACR"]]].mean(axis=1, keepdims=True).copy()
        c[..., 2] = 0.0
        X = c + (t_body["leg_length"] / have["leg_length"]) * (X - c)
        have = _side_medians(X, markers)
    mid = 0.5 * (X[:, ix["LASI"]] + X[:, ix["RASI"]])
    if t_body["pelvis_width"] is not None:  # 2. pelvis
        f = t_body["pelvis_width"] / have["pelvis_width"]
        for m in ("LASI", "RASI"):
            X[:, ix[m]] = mid + f * (X[:, ix[m]] - mid)
    if t_body["pelvis_depth"] is not None:
        X[:, ix["SACR"]] = mid + (t_body["pelvis_depth"] / have["pelvis_depth"]) * (X[:, ix["SACR"]] - mid)
    have = _side_medians(X, markers)
    for s in pl.SIDES:  # 3. segment lengths: translate the distal chain along the segment
        t = t_side[s]
        for seg, a, b, moved in (("thigh", "ASI", "KNE", ("THI", "KNE", "TIB", "ANK", "HEE", "TOE")),
                                 ("shank", "KNE", "ANK", ("TIB", "ANK", "HEE", "TOE"))):
            target = t[seg + "_length"]
            if target is None:
                continue
            shift = (X[:, ix[s + b]] - X[:, ix[s + a]]) * (target / have[f"{s}_{seg}_length"] - 1.0)
            for m in moved:
                X[:, ix[s + m]] += shift
    have = _side_medians(X, markers)
    for s in pl.SIDES:  # 4. wands; 5. heel and toe
        for seg in ("thigh", "shank"):
            _wand(X, ix, s, seg, t_side[s], have)
        for m, q in (("HEE", "heel_offset"), ("TOE", "toe_offset")):
            if t_side[s][q] is not None:
                ank = X[:, ix[s + "ANK"]]
                X[:, ix[s + m]] = ank + (t_side[s][q] / have[f"{s}_{q}"]) * (X[:, ix[s + m]] - ank)
    noise = settings.get("noise")
    if noise is not None:  # 6. noise on top of what the data already carries
        target = float(rng.uniform(noise[0], noise[1]))
        extra = np.sqrt(max(target ** 2 - float(settings.get("base_noise", noise[0])) ** 2, 0.0))
        X = X + rng.normal(0.0, extra, X.shape)
    return X


def vary(frames: np.ndarray, groups: np.ndarray, markers: Sequence[str], settings: Mapping,
         seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The real frames followed by ``settings["variants"]`` synthetic people per real subject, with their
    groups (``"<subject>~v<k>"``). Frames keep their NaN (a missing marker stays missing)."""
    variants = int(settings.get("variants", 0))
    if variants <= 0 or len(frames) == 0:
        return frames, groups
    groups = np.asarray(groups)
    out_f, out_g = [frames], [groups]
    for i, subject in enumerate(dict.fromkeys(groups.tolist())):
        sel = groups == subject
        for k in range(variants):
            rng = np.random.default_rng([seed, i, k])
            with np.errstate(invalid="ignore", divide="ignore"):
                out_f.append(vary_subject(frames[sel], markers, settings, rng))
            out_g.append(np.full(int(sel.sum()), f"{subject}~v{k}"))
    return np.concatenate(out_f), np.concatenate([g.astype(str) for g in out_g])
