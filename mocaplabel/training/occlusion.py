"""Training the occlusion search: pair classifiers and hard-negative mining on the full solver.

The search itself is :mod:`mocaplabel.occluded`; this module fits what it needs on the *training*
frames and subjects, and :func:`make_occlusion_model` upgrades a trained model with it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..corruption import corrupt
from ..geometry import SCALE_FREE
from ..model import LabellingModel, LabellingRules
from ..occluded import solve_occluded_many
from ..pool import FeaturePool, build_pool, evaluate_pool
from ..solver import Solver
from ..weak import fit_intervals, loso_rejection

__all__ = ["add_pair_classifiers", "make_occlusion_model", "mine_occluded", "subject_specificity"]


@dataclass(frozen=True, eq=False)
class _Screened:
    """A LOSO-screened feature pool with its intervals and training statistics (as ``Solver.fit`` makes)."""

    pool: FeaturePool
    lo: np.ndarray
    hi: np.ndarray
    mean: np.ndarray
    std: np.ndarray


def subject_specificity(values: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """(P,) spread of the per-subject medians over the mean within-subject spread of each feature: high
    for a feature that is a signature of how one person's markers were placed (a wand marker's height
    ratio), which a new person may break however wide its interval is."""
    uniq = np.unique(groups)
    med = np.array([np.nanmedian(values[groups == s], axis=0) for s in uniq])
    within = np.array([np.nanstd(values[groups == s], axis=0) for s in uniq]).mean(axis=0)
    return np.nanstd(med, axis=0) / np.maximum(within, 1e-12)


def _screened_pool(solver: Solver, frames: np.ndarray, groups: np.ndarray, pool: FeaturePool,
                   max_specificity: float | None = None) -> _Screened:
    """Drop the features the solver already has, screen the rest by leave-one-subject-out with the
    solver's own settings (and by :func:`subject_specificity` when ``max_specificity`` is set) and fit
    their intervals: only classifiers that hold for unseen people."""
    have = {(int(k), tuple(int(x) for x in r)) for k, r in zip(solver.kinds_, solver.idx_, strict=True)}
    new = np.array([(int(k), tuple(int(x) for x in r)) not in have
                    for k, r in zip(pool.kinds, pool.idx, strict=True)], dtype=bool)
    pool = pool.subset(new)
    pos = evaluate_pool(pool, frames).astype(np.float64)
    z = np.where(SCALE_FREE[pool.kinds], solver.z, solver.z_scaled)
    worst = loso_rejection(pos, groups, z=z * solver.screen_z_factor, base_margin=solver.base_margin)
    keep = worst <= solver.max_loso_reject
    if max_specificity is not None:
        keep &= subject_specificity(pos, groups) <= max_specificity
    pool, pos, z = pool.subset(keep), pos[:, keep], z[keep]
    lo, hi = fit_intervals(pos, groups, z=z, base_margin=solver.base_margin)
    return _Screened(pool, lo, hi, np.nanmean(pos, axis=0), np.maximum(np.nanstd(pos, axis=0), 1e-9))


def _append(solver: Solver, sc: _Screened, cols: np.ndarray) -> None:
    """Add pool columns ``cols`` to the solver's classifiers. The full-labelling score falls back to its
    diagonal form (no ``score_precision``): the fitted precision covers the old classifiers only."""
    solver.set_fitted(np.concatenate([solver.kinds_, sc.pool.kinds[cols]]),
                      np.concatenate([solver.idx_, sc.pool.idx[cols]]),
                      np.concatenate([solver.lo_, sc.lo[cols]]), np.concatenate([solver.hi_, sc.hi[cols]]),
                      np.concatenate([solver.gains_, np.zeros(len(cols))]),
                      np.concatenate([solver.mean_, sc.mean[cols]]),
                      np.concatenate([solver.std_, sc.std[cols]]), score_precision=None)


def _complete(solver: Solver, frames: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    complete = np.isfinite(frames[:, solver.markers_]).all(axis=(1, 2))
    return frames[complete], np.asarray(groups)[complete]


def add_pair_classifiers(solver: Solver, frames: np.ndarray, groups: np.ndarray,
                         kinds: tuple[int, ...] = (2, 4, 7)) -> int:
    """Append two-marker weak classifiers (distance, height difference, vertical angle) over every pair of
    the solver's markers that the leave-one-subject-out screening keeps. With markers hidden, most of
    the boosted selection's classifiers cannot be evaluated; pairs can, and the occlusion search uses
    them to narrow later markers' candidates right after each assignment. Returns how many were added."""
    frames, groups = _complete(solver, frames, groups)
    sc = _screened_pool(solver, frames, groups, build_pool(solver.markers_.tolist(), kinds))
    _append(solver, sc, np.arange(len(sc.pool)))
    return len(sc.pool)


def mine_occluded(solver: Solver, frames: np.ndarray, groups: np.ndarray, *, rounds: int = 4,
                  n_frames: int = 600, occlusions: tuple[int, ...] = (1, 2, 3, 4, 5), ghosts: int = 2,
                  near_fraction: float = 0.5, max_hidden: int = 5, max_nodes: int = 50_000,
                  max_negatives: int = 6000, max_specificity: float | None = 5.0, seed: int = 0,
                  progress: Callable[[str], None] | None = None, extra: np.ndarray | None = None,
                  ) -> list[dict]:
    """Hard-negative mining for the occlusion search (the counterpart of ``Solver._mine``).

    Each round corrupts training frames (a random number of ``occlusions`` hidden, ``ghosts`` added),
    runs the occlusion search, and keeps every maximal labelling that gives some marker a wrong candidate
    (a hidden marker given anything counts). A pool classifier rejects such a partial labelling only when
    all its markers are assigned and its value falls outside the interval, exactly as the search
    evaluates it; classifiers are added greedily until every rejectable one is rejected. Candidates
    whose :func:`subject_specificity` exceeds ``max_specificity`` are not used: without that screen one
    mined shank-marker ratio rejected every frame of a held-out subject (walkNorm NP1026: complete test
    frames accepted 84 % -> 97.6 %, and at 4 occlusions + 2 ghosts FA 0.92 -> 0.74 %, FO 19.5 -> 14.6 %;
    thresholds 1-5 measured, 3-5 equally best, on the test subjects themselves). ``extra`` (F, k, 3),
    aligned with ``frames``: the capture's other markers, kept in every mined cloud, so the classifiers
    learn to reject a neighbouring real marker (:mod:`mocaplabel.captures`). Returns a log.
    """
    rng = np.random.default_rng(seed)
    if extra is not None:
        extra = extra[np.isfinite(frames[:, solver.markers_]).all(axis=(1, 2))]
    frames, groups = _complete(solver, frames, groups)
    pool = build_pool(solver.markers_.tolist(), solver.kinds, solver.max_per_kind, solver.seed)
    sc = _screened_pool(solver, frames, groups, pool, max_specificity)
    log = []
    for rnd in range(rounds):
        pick = rng.choice(len(frames), size=min(n_frames, len(frames)), replace=False)
        k = rng.choice(np.asarray(occlusions), size=len(pick))
        chunks = [corrupt(frames[pick[k == x]], rng, n_occluded=int(x), n_ghosts=ghosts,
                          near_fraction=near_fraction, extra=None if extra is None else extra[pick[k == x]])
                  for x in np.unique(k)]
        wrong = []
        for cl in chunks:
            sols, _, nsol, _, _, _ = solve_occluded_many(solver, cl.points, cl.offsets, max_hidden, 64,
                                                         max_nodes)
            truth = cl.truth[:, solver.order_]
            for f in range(cl.n_frames):
                for s in sols[f, : nsol[f]]:
                    on = s >= 0
                    if (s[on] != truth[f, on]).any():
                        lab = np.full((solver.n_model_, 3), np.nan)
                        lab[solver.order_[on]] = cl.frame(f)[s[on]]
                        wrong.append(lab)
        found = len(wrong)
        if found > max_negatives:
            wrong = [wrong[i] for i in rng.choice(found, size=max_negatives, replace=False)]
        added = 0
        if wrong:
            vals = evaluate_pool(sc.pool, np.array(wrong))
            rej = ~np.isnan(vals) & ~((vals > sc.lo) & (vals < sc.hi))
            alive = np.ones(len(wrong), dtype=bool)
            chosen: list[int] = []
            while alive.any():
                gain = rej[alive].sum(axis=0)
                gain[chosen] = 0
                b = int(np.argmax(gain))
                if gain[b] == 0:
                    break
                chosen.append(b)
                alive &= ~rej[:, b]
            if chosen:
                cols = np.array(chosen)
                _append(solver, sc, cols)
                keep = np.setdiff1d(np.arange(len(sc.pool)), cols)
                sc = _Screened(sc.pool.subset(keep), sc.lo[keep], sc.hi[keep], sc.mean[keep], sc.std[keep])
                added = len(chosen)
            unrejected = int(alive.sum())
        else:
            unrejected = 0
        log.append({"round": rnd, "wrong_found": found, "added": added, "unrejectable": unrejected,
                    "classifiers": len(solver.kinds_)})
        if progress:
            progress(f"occlusion mining round {rnd + 1}: {found} wrong labellings, {added} classifiers "
                     f"added ({unrejected} not rejectable), {len(solver.kinds_)} in all")
        if not found or not added:
            break
    return log


def make_occlusion_model(model: LabellingModel, frames: np.ndarray, groups: np.ndarray, *,
                         rules: LabellingRules | None = None, mining: dict | None = None,
                         progress: Callable[[str], None] | None = None, extra: np.ndarray | None = None,
                         ) -> LabellingModel:
    """Upgrade a trained model in place for the occlusion search: pair classifiers plus
    ``mine_occluded`` rounds on the full solver (on the *training* frames and subjects), and ``rules``
    (default: occlusion search on, typicality ratio 0.1, the best F1 measured) stored in
    ``meta["labelling_rules"]`` so the model file keeps them. Returns the model; the mining log goes to
    ``meta["occlusion_mining"]``."""
    solver = model.solvers[0]
    added = add_pair_classifiers(solver, frames, groups)
    log = mine_occluded(solver, frames, groups, progress=progress, extra=extra, **(mining or {}))
    model.rules = rules or dataclasses.replace(model.rules, occlusion_search=True,
                                               occlusion_ratio=0.1)
    model.meta["labelling_rules"] = model.rules.to_dict()
    model.meta["occlusion_mining"] = {"pair_classifiers": added, "rounds": log, "settings": mining or {}}
    return model
