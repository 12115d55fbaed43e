"""Strong classifier and tree search on real trials of subjects the model never saw."""

from __future__ import annotations

import numpy as np

from mocaplabel.corruption import corrupt
from mocaplabel.dataset import labelled_frames
from mocaplabel.labelling import Labeller
from mocaplabel.markers import load_marker_model
from mocaplabel.pool import FeaturePool, evaluate_pool
from tests.conftest import HELD_OUT_TRIALS, walknorm_trial


def _held_out_frames(step: int = 3) -> np.ndarray:
    mm = load_marker_model("helen-hayes-15")
    trials = [walknorm_trial(n) for n in HELD_OUT_TRIALS]
    frames, groups = labelled_frames(trials, mm, step)
    assert set(groups) == {"NP1022", "NP1026"}
    return frames[np.isfinite(frames).all(axis=(1, 2))]


def test_full_solver_recovers_truth_on_unseen_subjects(small_model) -> None:
    solver = small_model.solvers[0]
    frames = _held_out_frames()
    clouds = corrupt(frames, np.random.default_rng(3))
    exact = wrong = 0
    for f in range(clouds.n_frames):
        res = solver.solve(clouds.frame(f))
        assert res.nodes > 0
        a = solver.decide(clouds.frame(f), res.solutions, small_model.decide_ratio)
        exact += np.array_equal(a, clouds.truth[f])
        wrong += np.any((a >= 0) & (a != clouds.truth[f]))
    # a small model (8 subjects, fast settings); the full model's numbers are in BENCHMARKS.md
    assert exact / clouds.n_frames >= 0.85
    assert wrong / clouds.n_frames <= 0.01


def test_wide_tier_labels_frames_the_strict_tier_rejects_and_changes_nothing_else(small_model) -> None:
    """NP1012 is not among the training subjects; a few of its frames fail a classifier or two by a
    little. The wide tier must label those right and leave every frame the strict tier solved alone."""
    solver = small_model.solvers[0]
    assert solver.fallback_widen > 1.0
    mm = load_marker_model("helen-hayes-15")
    frames, _ = labelled_frames([walknorm_trial("walkNorm_NP1012a07.c3d")], mm)
    clouds = corrupt(frames[np.isfinite(frames).all(axis=(1, 2))], np.random.default_rng(8))
    s_sols, s_n, _, s_status = solver.solve_many(clouds.points, clouds.offsets, fallback=False)
    c_sols, c_n, _, _ = solver.solve_many(clouds.points, clouds.offsets)
    solved = s_n > 0
    assert np.array_equal(c_n[solved], s_n[solved]) and np.array_equal(c_sols[solved], s_sols[solved])
    rejected = np.flatnonzero(~solved & (s_status == 0))
    assert len(rejected) >= 5
    truth = clouds.truth[:, solver.order_]
    found = [any(np.array_equal(c_sols[f, k], truth[f]) for k in range(c_n[f])) for f in rejected]
    assert np.mean(found) >= 0.8
    assert not any(c_n[f] > 0 and not ok for f, ok in zip(rejected, found, strict=True))
    one = solver.solve(clouds.frame(int(rejected[0])))  # the single-frame path cascades the same way
    assert np.array_equal(one.solutions, c_sols[rejected[0], : c_n[rejected[0]]])
    assert len(solver.solve(clouds.frame(int(rejected[0])), fallback=False).solutions) == 0


def test_wide_tier_keeps_only_labellings_within_its_violation_cap(small_model) -> None:
    """A marker hidden + ghosts: a full labelling then needs a ghost in its place, which the wide tier
    may accept. Whatever it keeps must fail at most ``fallback_max_violations`` strict classifiers."""
    solver = small_model.solvers[0]
    clouds = corrupt(_held_out_frames(2), np.random.default_rng(12), n_occluded=1, n_ghosts=2)
    strict = solver.solve_many(clouds.points, clouds.offsets, fallback=False)
    sols, nsol, _, _ = solver.solve_many(list(clouds.points), list(clouds.offsets))  # lists work too
    wide = np.flatnonzero((strict[1] == 0) & (nsol > 0))
    assert len(wide) >= 3  # the case exists: this small model's wide tier does answer some such frames
    for f in wide:
        labelled = np.full((nsol[f], 15, 3), np.nan)
        labelled[:, solver.order_] = clouds.frame(f)[sols[f, : nsol[f]]]
        vals = evaluate_pool(FeaturePool(solver.kinds_, solver.idx_), labelled)
        failed = (~((vals > solver.lo_) & (vals < solver.hi_))).sum(axis=1)
        assert (failed <= solver.fallback_max_violations).all()
    assert np.array_equal(nsol[strict[1] > 0], strict[1][strict[1] > 0])


def test_typicality_score_prefers_the_truth_over_a_near_ghost(small_model) -> None:
    """With ghosts 40-200 mm from markers, a frame often has a second feasible labelling (a ghost in
    a marker's place). The covariance-aware score must pick the truth in most such frames, and at least
    as often as the per-feature (diagonal) score it replaced."""
    solver = small_model.solvers[0]
    precision = solver.score_precision_
    assert precision is not None and np.allclose(precision, precision.T)
    assert np.linalg.eigvalsh(precision).min() > 0
    clouds = corrupt(_held_out_frames(2), np.random.default_rng(9), n_ghosts=2, near_fraction=1.0)
    sols, nsol, _, _ = solver.solve_many(clouds.points, clouds.offsets)
    truth = clouds.truth[:, solver.order_]
    picks: dict[str, list[bool]] = {"covariance": [], "diagonal": []}
    try:
        for f in np.flatnonzero(nsol > 1):
            found = sols[f, : nsol[f]]
            hit = [k for k in range(len(found)) if np.array_equal(found[k], truth[f])]
            if not hit:
                continue
            for name, p in (("covariance", precision), ("diagonal", None)):
                solver.score_precision_ = p
                picks[name].append(int(np.argmin(solver.scores(clouds.frame(f), found))) == hit[0])
    finally:
        solver.score_precision_ = precision
    assert len(picks["covariance"]) >= 100
    assert np.mean(picks["covariance"]) >= 0.9
    assert np.mean(picks["covariance"]) >= np.mean(picks["diagonal"])


def test_ghosts_do_not_take_markers(small_model) -> None:
    solver = small_model.solvers[0]
    clouds = corrupt(_held_out_frames(6), np.random.default_rng(4), n_ghosts=2, near_fraction=0.0)
    n_ghost_taken = 0
    for f in range(clouds.n_frames):
        res = solver.solve(clouds.frame(f))
        a = solver.decide(clouds.frame(f), res.solutions, small_model.decide_ratio)
        truth_candidates = set(clouds.truth[f][clouds.truth[f] >= 0].tolist())
        n_ghost_taken += sum(1 for c in a if c >= 0 and c not in truth_candidates)
    assert n_ghost_taken <= clouds.n_frames * 15 * 0.002


def test_strong_classifier_rejects_permuted_labels(small_model) -> None:
    solver = small_model.solvers[0]
    frames = _held_out_frames(10)
    assert solver.accepts(frames).mean() >= 0.85
    swapped = frames.copy()
    swapped[:, [5, 6]] = frames[:, [6, 5]]  # LKNE <-> RKNE
    assert not solver.accepts(swapped).any()


def test_search_is_pruned_far_below_brute_force(small_model) -> None:
    solver = small_model.solvers[0]
    clouds = corrupt(_held_out_frames(10), np.random.default_rng(5), n_ghosts=2)
    _, _, nodes, status = solver.solve_many(clouds.points, clouds.offsets)
    assert np.median(nodes) < 1e5  # brute force: 17!/2! > 10^14 complete labellings
    assert (status == 0).mean() > 0.95


def test_occluded_frame_yields_no_full_labelling(small_model) -> None:
    """Without partial solvers, a frame missing a marker has no full labelling: the model says so."""
    frames = _held_out_frames(20)
    cloud = np.delete(frames[0], 3, axis=0)
    res = small_model.solvers[0].solve(cloud)
    assert len(res.solutions) == 0


def test_every_labelling_the_search_returns_is_accepted_by_the_strong_classifier(small_model) -> None:
    solver = small_model.solvers[0]
    clouds = corrupt(_held_out_frames(10), np.random.default_rng(6), n_ghosts=2)
    checked = 0
    for f in range(clouds.n_frames):
        res = solver.solve(clouds.frame(f))
        if len(res.solutions):
            labelled = np.full((len(res.solutions), 15, 3), np.nan)
            labelled[:, solver.order_] = clouds.frame(f)[res.solutions]
            assert solver.accepts(labelled).all()
            checked += len(res.solutions)
    assert checked > clouds.n_frames * 0.8


def test_a_full_body_frame_is_searched_within_budget_and_never_mislabelled(small_model) -> None:
    """A Plug-in Gait full-body frame holds ~60 other markers: the search is cut at the node budget and
    what it could not settle is left unlabelled, not guessed."""
    import time

    mm = load_marker_model("helen-hayes-15")
    trial = walknorm_trial(HELD_OUT_TRIALS[0])
    seen = np.isfinite(trial.points[0]).all(axis=1)
    cloud = trial.points[0][seen]
    assert len(cloud) > 60
    truth_pts, _ = mm.extract(trial)
    start = time.perf_counter()
    res = Labeller(small_model).label_frame(cloud, trial.vertical_axis)
    assert time.perf_counter() - start < 5.0
    for j, c in enumerate(res.assignment):
        if c >= 0:
            assert np.allclose(cloud[c], truth_pts[0, j]), small_model.markers[j]
