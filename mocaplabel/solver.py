"""Solver = strong classifier + tree search over a set of markers (thesis §4.4-4.5.1).

``Solver(markers=...)`` follows scikit-learn's contract: parameters in ``__init__``, learning in
``fit(frames, groups)``, fitted state in attributes ending in ``_``. A solver over all markers of the
model is the full solver; over a subset it is a partial solver.

Training (``fit``):
1. pool of features over the solver's markers, intervals with leave-one-subject-out margins;
2. greedy boosted selection (§4.4.1) against wrong labellings made by permuting labels (severity 2..n)
   until ``target_accuracy`` of them is rejected;
3. hard-negative mining: run the search on shuffled training clouds with ghosts, take every wrong
   labelling it accepts as a negative, select classifiers until all are rejected, repeat until the
   search finds none. Random permutations alone leave most wrong labellings a search meets accepted.

Searching (``solve``/``solve_many``) is a two-tier cascade. A new person's frame that no labelling
passes usually fails one or two classifiers by a few percent of their interval (measured on held-out
walkNorm subjects: at most 14 %), so such frames, and only those, are searched again with every interval
widened ``fallback_widen`` times about its centre. The strict tier keeps its speed and its rejection of
wrong labellings; the wide tier only ever sees frames that would otherwise get no labelling at all, and a
labelling it finds is kept only when it fails at most ``fallback_max_violations`` strict classifiers (a
ghost standing in for a hidden marker often fails more; a rescued true frame failed at most 3 on the three
held-out splits measured).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .corruption import corrupt, permuted_negatives
from .errors import TrainingDataError
from .geometry import SCALE_FREE
from .kernels import cosine_plan
from .pool import ALL_KINDS, FeaturePool, build_pool, evaluate_pool
from .search import search, search_many
from .weak import fit_intervals, loso_rejection

Progress = Callable[[float, str], None]


@dataclass(frozen=True, eq=False)
class SolveResult:
    """solutions (k, n_markers) candidate indices in the solver's marker order; nodes; status bits."""

    solutions: np.ndarray
    nodes: int
    status: int


def marker_order(n_model: int, markers: np.ndarray, idx_sets: list[set[int]]) -> np.ndarray:
    """Order markers so classifiers complete as early as possible (earlier-selected ones count more)."""
    weights = [1.0 / (1.0 + 0.02 * j) for j in range(len(idx_sets))]
    order: list[int] = []
    chosen: set[int] = set()
    remaining = [int(m) for m in markers]
    while remaining:
        best, best_score = remaining[0], -1.0
        for m in remaining:
            trial = chosen | {m}
            done = sum(w for s, w in zip(idx_sets, weights, strict=True) if m in s and s <= trial)
            touch = sum(w for s, w in zip(idx_sets, weights, strict=True) if m in s)
            score = done * 1000.0 + touch
            if score > best_score:
                best, best_score = m, score
        order.append(best)
        chosen.add(best)
        remaining.remove(best)
    return np.array(order, dtype=np.int64)


# Search nodes per frame and solver when labelling, for the labelling matrix and the occlusion search
# alike (``LabellingOptions.node_budget``). A typical frame needs ~1-2k; one with dozens of stray points
# can need millions. A search cut short may have missed the true labelling, so its answer is dropped
# (the markers reported occluded), never trusted.
NODE_BUDGET = 100_000


class Solver:
    """Strong classifier over ``markers`` (model indices) and the tree search that uses it."""

    def __init__(
        self,
        markers: list[int] | None = None,
        *,
        kinds: tuple[int, ...] = ALL_KINDS,
        max_per_kind: int | None = 1500,
        n_negatives: int = 20000,
        target_accuracy: float = 0.999,
        max_classifiers: int = 400,
        z: float = 4.0,
        z_scaled: float = 6.0,
        base_margin: float = 0.02,
        max_loso_reject: float = 0.0,
        screen_z_factor: float = 0.5,
        mining_rounds: int = 10,
        mining_frames: int = 1500,
        mining_ghosts: int = 2,
        mining_near_fraction: float = 0.0,
        mining_occlusions: int = 0,
        mining_whole_clouds: bool = False,
        prefix_levels: int = 10,
        prefix_negatives: int = 20000,
        prefix_min_gain: float = 0.005,
        max_solutions: int = 16,
        max_nodes: int = 200_000,
        fallback_widen: float = 1.25,
        fallback_max_violations: int = 3,
        score_shrinkage: float = 0.3,
        seed: int = 0,
    ) -> None:
        self.markers = markers
        self.kinds = kinds
        self.max_per_kind = max_per_kind
        self.n_negatives = n_negatives
        self.target_accuracy = target_accuracy
        self.max_classifiers = max_classifiers
        self.z = z
        self.z_scaled = z_scaled
        self.base_margin = base_margin
        self.max_loso_reject = max_loso_reject
        self.screen_z_factor = screen_z_factor
        self.mining_rounds = mining_rounds
        self.mining_frames = mining_frames
        self.mining_ghosts = mining_ghosts
        self.mining_near_fraction = mining_near_fraction
        self.mining_occlusions = mining_occlusions
        self.mining_whole_clouds = mining_whole_clouds
        self.prefix_levels = prefix_levels
        self.prefix_negatives = prefix_negatives
        self.prefix_min_gain = prefix_min_gain
        self.max_solutions = max_solutions
        self.max_nodes = max_nodes
        self.fallback_widen = fallback_widen
        self.fallback_max_violations = fallback_max_violations
        self.score_shrinkage = score_shrinkage
        self.seed = seed

    # ------------------------------------------------------------------ fitting
    def fit(self, frames: np.ndarray, groups: np.ndarray, progress: Progress | None = None) -> Solver:
        """Learn from correctly labelled canonical frames (F, n_model, 3) with subject ids (F,)."""
        rng = np.random.default_rng(self.seed)
        n_model = frames.shape[1]
        markers = np.arange(n_model) if self.markers is None else np.array(sorted(self.markers))
        complete = np.isfinite(frames[:, markers]).all(axis=(1, 2))
        frames, groups = frames[complete], np.asarray(groups)[complete]
        if len(frames) < 10:
            raise TrainingDataError(
                f"only {len(frames)} frames have every marker of {markers.tolist()}: at least 10 are needed"
            )
        report = progress or (lambda _f, _m: None)

        pool = build_pool(markers.tolist(), self.kinds, self.max_per_kind, self.seed)
        pos = evaluate_pool(pool, frames)
        z = np.where(SCALE_FREE[pool.kinds], self.z, self.z_scaled)
        # screen with narrower intervals than the final ones: a feature must hold every held-out subject
        # with room to spare, or a new subject a little further out would break it
        worst = loso_rejection(pos, groups, z=z * self.screen_z_factor, base_margin=self.base_margin)
        keep = worst <= self.max_loso_reject
        pool, pos, z = pool.subset(keep), pos[:, keep], z[keep]
        lo, hi = fit_intervals(pos, groups, z=z, base_margin=self.base_margin)
        self._pos_mean = np.nanmean(pos, axis=0).astype(np.float64)
        self._pos_std = np.maximum(np.nanstd(pos, axis=0).astype(np.float64), 1e-9)
        self.pool_screened_out_ = int((~keep).sum())
        report(0.1, f"pool of {len(pool)} weak classifiers ({self.pool_screened_out_} dropped by LOSO)")

        neg_pts, _ = permuted_negatives(frames, markers, self.n_negatives, rng)
        rej_rand = ~self._accepts(evaluate_pool(pool, neg_pts), lo, hi)
        alive_rand = np.ones(len(rej_rand), dtype=bool)
        rej_hard = np.zeros((0, len(pool)), dtype=bool)
        alive_hard = np.zeros(0, dtype=bool)
        selected: list[int] = []
        gains: list[float] = []
        self.markers_ = markers
        self.n_model_ = n_model
        self.pool_size_ = len(pool) + self.pool_screened_out_
        self.mining_log_: list[dict] = []
        unrejectable = 0

        for rnd in range(self.mining_rounds + 1):
            while len(selected) < self.max_classifiers:
                need_rand = alive_rand.mean() > 1.0 - self.target_accuracy
                if not (need_rand or alive_hard.any()):
                    break
                gain = rej_rand[alive_rand].sum(axis=0).astype(np.float64)
                if alive_hard.any():
                    gain += (len(rej_rand) + 1.0) * rej_hard[alive_hard].sum(axis=0)
                gain[selected] = -1.0
                p = int(np.argmax(gain))
                if gain[p] <= 0:  # no feature of the pool rejects what is left: stop selecting
                    unrejectable += int(alive_hard.sum())
                    alive_hard[:] = False
                    break
                selected.append(p)
                gains.append(float(rej_rand[alive_rand, p].sum()) / len(rej_rand))
                alive_rand &= ~rej_rand[:, p]
                alive_hard &= ~rej_hard[:, p]
            self._set_classifiers(pool, lo, hi, selected, gains)
            self.random_accuracy_ = float(1.0 - alive_rand.mean())
            if rnd == self.mining_rounds:
                break
            hard = self._mine(frames, rng)
            self.mining_log_.append({"round": rnd, "classifiers": len(selected), "wrong_found": len(hard)})
            report(0.1 + 0.85 * (rnd + 1) / (self.mining_rounds + 1),
                   f"mining round {rnd + 1}: {len(selected)} classifiers, {len(hard)} wrong labellings found")
            if len(hard) == 0 or len(selected) >= self.max_classifiers:
                break
            rej_new = ~self._accepts(evaluate_pool(pool, hard), lo, hi)
            rej_hard = np.concatenate([rej_hard[alive_hard], rej_new])
            alive_hard = np.ones(len(rej_hard), dtype=bool)
        self.unrejectable_ = unrejectable
        if self.prefix_levels:
            self._select_for_speed(pool, pos, lo, hi, frames, rng, selected, gains)
        self.score_precision_ = self._score_precision(pos[:, np.array(selected, dtype=np.int64)])
        self.train_acceptance_ = float(self.accepts(frames).mean())
        report(1.0, f"{len(selected)} classifiers selected from {len(pool)}")
        return self

    def _select_for_speed(self, pool: FeaturePool, pos: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          frames: np.ndarray, rng: np.random.Generator, selected: list[int],
                          gains: list[float]) -> None:
        """Add classifiers that prune the first levels of the search.

        The search spends its time in nodes that pass the few classifiers completed early and fail
        deep down. For each prefix of the marker order, wrong partial labellings (prefix markers given
        other markers' points of the same frame, as the search meets them) are rejected greedily by
        features over that prefix, until a further one would remove less than ``prefix_min_gain`` of
        what is left. Intervals
        are the same LOSO-screened ones, so accuracy on true frames is unchanged."""
        n_markers = len(self.markers_)
        for k in range(2, min(self.prefix_levels, n_markers) + 1):
            prefix = self.order_[:k]
            inside = np.isin(pool.idx, prefix).all(axis=1) & np.isin(pool.idx, prefix[-1]).any(axis=1)
            cols = np.flatnonzero(inside)
            cols = cols[~np.isin(cols, selected)]
            if not len(cols):
                continue
            n = self.prefix_negatives
            src = rng.integers(len(frames), size=n)
            pick = np.argsort(rng.random((n, n_markers)), axis=1)[:, :k]  # distinct markers' points
            wrong = (self.markers_[pick] != prefix[None, :]).any(axis=1)
            lab = np.full((n, self.n_model_, 3), np.nan)
            lab[:, prefix] = frames[src[:, None], self.markers_[pick]]
            lab, n = lab[wrong], int(wrong.sum())
            sub = pool.subset(cols)
            rej = ~self._accepts(evaluate_pool(sub, lab), lo[cols], hi[cols])
            # already selected classifiers over this prefix reject some of them
            done = [j for j in selected if set(pool.idx[j]) <= set(prefix.tolist())]
            alive = np.ones(n, dtype=bool)
            if done:
                prev = pool.subset(np.array(done))
                alive &= self._accepts(evaluate_pool(prev, lab), lo[done], hi[done]).all(axis=1)
            while alive.any():
                gain = rej[alive].sum(axis=0)
                b = int(np.argmax(gain))
                if gain[b] < self.prefix_min_gain * alive.sum():
                    break
                selected.append(int(cols[b]))
                gains.append(float(gain[b]) / n)
                alive &= ~rej[:, b]
                rej[:, b] = False
            self._set_classifiers(pool, lo, hi, selected, gains)

    def _score_precision(self, values: np.ndarray) -> np.ndarray | None:
        """Inverse of the shrunk covariance of the standardised selected features on the training frames.

        The features overlap (many share markers), so a labelling that moves one marker shifts dozens of
        them together; the diagonal score counts that shift many times over and misses the
        correlations a true body keeps. Shrinking towards the diagonal keeps the inverse stable."""
        lam = self.score_shrinkage
        if lam >= 1.0 or values.shape[1] < 2:
            return None
        z = np.nan_to_num((values - self.mean_) / self.std_)
        cov = np.atleast_2d(np.cov(z, rowvar=False))
        shrunk = (1.0 - lam) * cov + lam * np.diag(np.diag(cov)) + 1e-9 * np.eye(len(cov))
        return np.linalg.inv(shrunk)

    @staticmethod
    def _accepts(values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        return (values > lo) & (values < hi)

    def _set_classifiers(self, pool: FeaturePool, lo: np.ndarray, hi: np.ndarray, selected: list[int],
                         gains: list[float]) -> None:
        sel = np.array(selected, dtype=np.int64)
        kinds = pool.kinds[sel]
        idx = pool.idx[sel]
        self.set_fitted(kinds, idx, lo[sel], hi[sel], np.array(gains), self._pos_mean[sel],
                        self._pos_std[sel])

    def set_fitted(self, kinds: np.ndarray, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   gains: np.ndarray, mean: np.ndarray, std: np.ndarray,
                   score_precision: np.ndarray | None = None) -> None:
        """Install a strong classifier (in selection order) and derive the search plan from it."""
        idx_sets = [set(map(int, r)) for r in idx]
        order = marker_order(self.n_model_, self.markers_, idx_sets)
        pos = {int(m): i for i, m in enumerate(order)}
        level = np.array([max(pos[int(x)] for x in s) for s in idx_sets], dtype=np.int64)
        by_level = np.argsort(level, kind="stable")
        self.kinds_ = np.ascontiguousarray(kinds, dtype=np.int64)
        self.idx_ = np.ascontiguousarray(idx, dtype=np.int64)
        self.lo_ = np.ascontiguousarray(lo, dtype=np.float64)
        self.hi_ = np.ascontiguousarray(hi, dtype=np.float64)
        self.gains_ = np.asarray(gains, dtype=np.float64)
        self.mean_ = np.asarray(mean, dtype=np.float64)
        self.std_ = np.asarray(std, dtype=np.float64)
        self.score_precision_ = None if score_precision is None else \
            np.asarray(score_precision, dtype=np.float64)
        self.order_ = order
        ptr = np.searchsorted(level[by_level], np.arange(len(order) + 1)).astype(np.int64)
        self.plan_ = self._make_plan(self.lo_, self.hi_, by_level, ptr)
        self.fallback_plan_ = None
        if self.fallback_widen > 1.0:
            mid, half = (self.hi_ + self.lo_) / 2, (self.hi_ - self.lo_) / 2
            w = self.fallback_widen
            self.fallback_plan_ = self._make_plan(mid - w * half, mid + w * half, by_level, ptr)

    def _make_plan(self, lo: np.ndarray, hi: np.ndarray, by_level: np.ndarray, ptr: np.ndarray) -> tuple:
        plan_kinds, plan_lo, plan_hi = cosine_plan(self.kinds_[by_level], lo[by_level], hi[by_level])
        return plan_kinds, self.idx_[by_level], plan_lo, plan_hi, ptr

    def _mine(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Wrong labellings the current search accepts, as labelled frames (K, n_model, 3).

        Clouds hold the solver's markers plus ghosts; a partial solver may instead mine on whole clouds
        (every marker of the model present, ``mining_occlusions`` of them hidden), as it meets them."""
        pick = rng.choice(len(frames), size=min(self.mining_frames, len(frames)), replace=False)
        clouds = corrupt(frames[pick], rng, n_occluded=self.mining_occlusions, n_ghosts=self.mining_ghosts,
                         markers=None if self.mining_whole_clouds else self.markers_,
                         near_fraction=self.mining_near_fraction)
        # strict tier only: what the wide tier finds on top is rejected by the strict intervals already
        sols, nsol, _, _ = self.solve_many(clouds.points, clouds.offsets, fallback=False)
        out = []
        for f in range(clouds.n_frames):
            truth = clouds.truth[f, self.order_]
            cloud = clouds.frame(f)
            for s in range(nsol[f]):
                if not np.array_equal(sols[f, s], truth):
                    labelled = np.full((self.n_model_, 3), np.nan)
                    labelled[self.order_] = cloud[sols[f, s]]
                    out.append(labelled)
        return np.array(out).reshape(-1, self.n_model_, 3)

    # ------------------------------------------------------------------ using
    @property
    def reads_(self) -> np.ndarray:
        """(n_model, P) bool: whether weak classifier j reads model marker m."""
        out = np.zeros((self.n_model_, len(self.kinds_)), dtype=bool)
        for slot in range(self.idx_.shape[1]):
            out[self.idx_[:, slot], np.arange(len(self.kinds_))] = True
        return out

    def accepts(self, labelled: np.ndarray) -> np.ndarray:
        """Strong classifier on labelled canonical frames (F, n_model, 3): all weak classifiers pass."""
        pool = FeaturePool(self.kinds_, self.idx_)
        return self._accepts(evaluate_pool(pool, labelled), self.lo_, self.hi_).all(axis=1)

    def solve(self, cloud: np.ndarray, max_solutions: int | None = None,
              max_nodes: int | None = None, fallback: bool = True) -> SolveResult:
        """All accepted labellings of one canonical cloud (m, 3), up to ``max_solutions``, within
        ``max_nodes`` node evaluations per tier (status bits say when a limit cut the search short)."""
        cloud = np.ascontiguousarray(cloud, dtype=np.float64)
        res = self._solve_one(self.plan_, cloud, max_solutions, max_nodes)
        if fallback and self.fallback_plan_ is not None and not len(res.solutions) and res.status == 0:
            wide = self._solve_one(self.fallback_plan_, cloud, max_solutions, max_nodes)
            res = SolveResult(self._within_violations(cloud, wide.solutions), res.nodes + wide.nodes,
                              wide.status)
        return res

    def _solve_one(self, plan: tuple, cloud: np.ndarray, max_solutions: int | None,
                   max_nodes: int | None) -> SolveResult:
        k = max_solutions or self.max_solutions
        kinds, idx, lo, hi, ptr = plan
        sols = np.full((k, len(self.order_)), -1, dtype=np.int64)
        nsol, nodes, status = search(cloud, self.order_, ptr, kinds, idx, lo, hi, self.n_model_, k,
                                     max_nodes or self.max_nodes, sols)
        return SolveResult(sols[:nsol], int(nodes), int(status))

    def solve_many(self, points: np.ndarray, offsets: np.ndarray, max_solutions: int | None = None,
                   max_nodes: int | None = None, fallback: bool = True):
        """Batch search; see :func:`mocaplabel.search.search_many`. Frames the strict tier finds no
        labelling for (and did not cut short) are searched again by the wide tier."""
        points = np.ascontiguousarray(points, dtype=np.float64)
        offsets = np.asarray(offsets, dtype=np.int64)
        k = max_solutions or self.max_solutions
        sols, nsol, nodes, status = self._search_batch(self.plan_, points, offsets, k, max_nodes)
        if not fallback or self.fallback_plan_ is None:
            return sols, nsol, nodes, status
        redo = np.flatnonzero((nsol == 0) & (status == 0))
        if len(redo):
            lengths = offsets[redo + 1] - offsets[redo]
            sub_off = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
            sub_pts = np.concatenate([points[offsets[f]:offsets[f + 1]] for f in redo])
            s2, n2, d2, st2 = self._search_batch(self.fallback_plan_, sub_pts, sub_off, k, max_nodes)
            for i, f in enumerate(redo):
                kept = self._within_violations(points[offsets[f]:offsets[f + 1]], s2[i, : n2[i]])
                s2[i, : len(kept)], s2[i, len(kept):], n2[i] = kept, -1, len(kept)
            sols[redo], nsol[redo], status[redo] = s2, n2, st2
            nodes[redo] += d2
        return sols, nsol, nodes, status

    def _within_violations(self, cloud: np.ndarray, solutions: np.ndarray) -> np.ndarray:
        """The wide tier's labellings that fail at most ``fallback_max_violations`` strict classifiers."""
        if not len(solutions):
            return solutions
        failed = (~self._accepts(self._values(cloud, solutions), self.lo_, self.hi_)).sum(axis=1)
        return solutions[failed <= self.fallback_max_violations]

    def _values(self, cloud: np.ndarray, solutions: np.ndarray) -> np.ndarray:
        """(k, classifiers) feature values of each labelling (candidate indices in search order)."""
        labelled = np.full((len(solutions), self.n_model_, 3), np.nan)
        labelled[:, self.order_] = cloud[solutions]
        return evaluate_pool(FeaturePool(self.kinds_, self.idx_), labelled).astype(np.float64)

    def _search_batch(self, plan: tuple, points: np.ndarray, offsets: np.ndarray, k: int,
                      max_nodes: int | None):
        kinds, idx, lo, hi, ptr = plan
        return search_many(points, np.asarray(offsets, dtype=np.int64), self.order_, ptr, kinds, idx, lo,
                           hi, self.n_model_, k, max_nodes or self.max_nodes)

    def scores(self, cloud: np.ndarray, solutions: np.ndarray) -> np.ndarray:
        """How typical each feasible labelling looks, lower is more plausible: the squared Mahalanobis
        distance of its standardised features from the training frames' (per feature), or their mean
        squared deviation when the solver has no covariance (``score_shrinkage`` 1, older files)."""
        z = np.nan_to_num((self._values(cloud, solutions) - self.mean_) / self.std_, nan=1e3)
        if self.score_precision_ is None:
            return np.mean(z**2, axis=1)
        return np.einsum("ij,jk,ik->i", z, self.score_precision_, z) / z.shape[1]

    def decide(self, cloud: np.ndarray, solutions: np.ndarray, ratio: float = 0.0) -> np.ndarray:
        """(n_model,) labelling from the feasible ones. One: take it. Several: take the most typical
        when its score beats the runner-up by ``ratio`` (0 disables), else keep only what all agree on."""
        if len(solutions) > 1 and ratio > 0:
            sc = self.scores(cloud, solutions)
            best = np.argsort(sc)[:2]
            if sc[best[0]] * (1.0 + ratio) < sc[best[1]]:
                solutions = solutions[best[:1]]
        return self.consensus(solutions)

    def consensus(self, solutions: np.ndarray) -> np.ndarray:
        """(n_model,) candidate per model marker where every solution agrees, -1 elsewhere (the safe rule
        for several feasible labellings); all -1 when there is none."""
        out = np.full(self.n_model_, -1, dtype=np.int64)
        if len(solutions):
            agree = (solutions == solutions[0]).all(axis=0)
            out[self.order_[agree]] = solutions[0, agree]
        return out
