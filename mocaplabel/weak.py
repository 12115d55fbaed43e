"""Interval weak classifiers (thesis eq. 4.4) built for people the model never saw.

Plain min/max intervals learnt on some subjects reject most frames of others (measured here: ~36 % of a
held-out subject's frames survive). Two things fix that:

* **Tolerance intervals over subjects.** Each training subject contributes its own min and max of a
  feature; a new subject's min is modelled as drawn from the same population, so the interval is
  ``mean(min_s) - z*std(min_s)`` .. ``mean(max_s) + z*std(max_s)`` (never tighter than the pooled
  min/max, plus a small base margin). Features that differ between people widen by themselves.
* **Leave-one-subject-out screening.** The same interval learnt without subject s must accept subject
  s's frames; features that fail any held-out subject by more than ``max_loso_reject`` are dropped from
  the pool, so the boosted selection cannot pick a classifier that only fits the subjects it saw.
"""

from __future__ import annotations

import numpy as np

FEW_SUBJECTS_MARGIN = 0.3  # fraction of the range added on each side when fewer than 3 subjects


def _subject_extremes(values: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    uniq = np.unique(groups)
    mins = np.array([np.nanmin(values[groups == s], axis=0) for s in uniq], dtype=np.float64)
    maxs = np.array([np.nanmax(values[groups == s], axis=0) for s in uniq], dtype=np.float64)
    return uniq, mins, maxs


def _interval(
    mins: np.ndarray, maxs: np.ndarray, z: float | np.ndarray, base_margin: float
) -> tuple[np.ndarray, np.ndarray]:
    lo = mins.min(axis=0)
    hi = maxs.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    if len(mins) >= 3:
        lo = np.minimum(lo, mins.mean(axis=0) - z * mins.std(axis=0, ddof=1))
        hi = np.maximum(hi, maxs.mean(axis=0) + z * maxs.std(axis=0, ddof=1))
    else:  # too few people to estimate between-subject spread: fall back to a wide fixed margin
        lo, hi = lo - FEW_SUBJECTS_MARGIN * span, hi + FEW_SUBJECTS_MARGIN * span
    span = np.maximum(hi - lo, 1e-9)
    return lo - base_margin * span, hi + base_margin * span


def fit_intervals(
    values: np.ndarray, groups: np.ndarray, *, z: float | np.ndarray = 4.0, base_margin: float = 0.02
) -> tuple[np.ndarray, np.ndarray]:
    """Intervals (lo, hi), each (P,), from correct frames ``values`` (F, P) of subjects ``groups`` (F,).
    ``z`` may be per feature: scale-dependent features (distances, heights, areas) vary more between
    people than angles and ratios do, and get a larger one."""
    _, mins, maxs = _subject_extremes(values, groups)
    return _interval(mins, maxs, z, base_margin)


def loso_rejection(
    values: np.ndarray, groups: np.ndarray, *, z: float | np.ndarray = 4.0, base_margin: float = 0.02
) -> np.ndarray:
    """(P,) worst held-out-subject rejection rate of each feature under leave-one-subject-out."""
    uniq, mins, maxs = _subject_extremes(values, groups)
    worst = np.zeros(values.shape[1])
    if len(uniq) < 3:
        return worst
    for i, s in enumerate(uniq):
        rest = np.arange(len(uniq)) != i
        lo, hi = _interval(mins[rest], maxs[rest], z, base_margin)
        v = values[groups == s]
        rate = (~((v > lo) & (v < hi))).mean(axis=0)
        np.maximum(worst, rate, out=worst)
    return worst


def accepts(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(F, P) bool: the weak classifiers that accept each frame (NaN is never accepted)."""
    return (values > lo) & (values < hi)
