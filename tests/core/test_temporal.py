"""Temporal consolidation on a real walkNorm trajectory, clouds re-shuffled every frame."""

from __future__ import annotations

import numpy as np

from mocaplabel.corruption import corrupt
from mocaplabel.temporal import (
    consolidate,
    interpolation_fills,
    interpolation_outliers,
    link_tracklets,
    tracklet_contradictions,
    tracklets_from_channels,
    tracklets_from_clouds,
)
from tests.conftest import walknorm_trial


def _clouds():
    from mocaplabel.dataset import labelled_frames
    from mocaplabel.markers import load_marker_model

    mm = load_marker_model("helen-hayes-15")
    frames, _ = labelled_frames([walknorm_trial("walkNorm_NP1003a09.c3d")], mm, 1)
    return corrupt(frames[:300], np.random.default_rng(0), n_occluded=2, n_ghosts=2)


def test_gaps_are_filled_from_agreeing_neighbours_and_mistakes_do_not_spread() -> None:
    cl = _clouds()
    rng = np.random.default_rng(1)
    per_frame = cl.truth.copy()
    per_frame[rng.random(per_frame.shape) < 0.4] = -1  # the ensemble left 40 % unlabelled
    wrong_at = (150, 3)
    per_frame[wrong_at] = (cl.truth[wrong_at] + 1) % len(cl.frame(150))  # and made one mistake
    ids = tracklets_from_clouds([cl.frame(f) for f in range(cl.n_frames)], gate=20.0)
    out = consolidate(ids, per_frame)
    filled = (per_frame < 0) & (out >= 0)
    gaps = (per_frame < 0) & (cl.truth >= 0)
    assert filled.sum() > 0.5 * gaps.sum()
    assert (out[filled] == cl.truth[filled]).mean() > 0.995
    # a frame's own answer is never overridden, and the one mistake is not spread along its tracklet
    assert (out[per_frame >= 0] == per_frame[per_frame >= 0]).all()
    assert (out[filled] != cl.truth[filled]).sum() <= 2


def test_channel_tracklets_break_at_gaps() -> None:
    present = np.array([[1, 1], [1, 0], [0, 1], [1, 1]], dtype=bool)
    ids = tracklets_from_channels(present)
    assert ids[0, 0] == ids[1, 0] != ids[3, 0] and ids[2, 0] == -1
    assert ids[0, 1] != ids[2, 1] == ids[3, 1]


def _trajectories(frames: int = 300) -> tuple[np.ndarray, float]:
    """(T, 15, 3) the 15 Helen Hayes markers of a real walkNorm trial, and its frame rate."""
    from mocaplabel.markers import load_marker_model

    src = walknorm_trial("walkNorm_NP1003a09.c3d")
    markers, _ = load_marker_model("helen-hayes-15").extract(src)
    return markers[:frames], src.rate


def test_a_tracklet_cannot_be_a_marker_that_is_elsewhere_meanwhile() -> None:
    # tracklet 0 is marker 0 throughout; tracklet 1 (a ghost) is called marker 0 in the frame where
    # tracklet 0 is absent, and present unlabelled while marker 0 is on tracklet 0
    ids = np.array([[0, 1], [0, 1], [-1, 1], [0, 1], [0, 1]])
    a = np.array([[0], [0], [1], [0], [0]])
    drop = tracklet_contradictions(ids, a, conflict_ratio=2.0)
    assert drop[:, 0].tolist() == [False, False, True, False, False]
    # four labels against one is not the default five-fold margin: neither claim is trusted then
    assert tracklet_contradictions(ids, a)[:, 0].tolist() == [True, True, True, True, True]
    # a point labelled in fewer than min_share of its frames loses that label (here 1 of 5)
    ids = np.array([[0], [0], [0], [0], [0]])
    a = np.array([[-1], [-1], [0], [-1], [-1]])
    assert tracklet_contradictions(ids, a, min_share=0.5)[2, 0]
    assert not tracklet_contradictions(ids, a, min_share=0.2).any()


def test_interpolation_keeps_every_true_label_and_catches_a_ghost_taken_for_a_hidden_marker() -> None:
    markers, rate = _trajectories()
    n = markers.shape[1]
    points = markers.copy()
    a = np.tile(np.arange(n), (len(markers), 1))
    a[~np.isfinite(markers).all(axis=2)] = -1
    assert not interpolation_outliers(points, a, rate).any()  # real motion fits its own neighbours
    # frame 150: LHEE (11) hidden, and a ghost 40 mm from it taken for it
    ghost = np.full((len(markers), 1, 3), np.nan)
    ghost[150, 0] = markers[150, 11] + [40.0, 0.0, 0.0]
    points = np.concatenate([points, ghost], axis=1)
    points[150, 11] = np.nan
    a[150, 11] = n
    drop = interpolation_outliers(points, a, rate)
    assert drop[150, 11] and drop.sum() == 1


def test_interpolation_fills_the_one_free_point_near_the_marker_path_and_nothing_else() -> None:
    markers, rate = _trajectories()
    n = markers.shape[1]
    truth = np.tile(np.arange(n), (len(markers), 1))
    a = truth.copy()
    a[100:103, 5] = -1  # the labeller left LKNE out for three frames; the point is there
    a[200:203, 9] = -1  # and LANK, whose point is hidden there, with a ghost 40 mm off in its place
    points = markers.copy()
    points[200:203, 9] = np.nan
    ghost = np.full((len(markers), 1, 3), np.nan)
    ghost[200:203, 0] = markers[200:203, 9] + [0.0, 40.0, 0.0]
    points = np.concatenate([points, ghost], axis=1)
    out = interpolation_fills(points, a, rate, window=0.05)
    assert (out[100:103, 5] == 5).all()  # filled right
    assert (out[200:203, 9] == -1).all()  # the ghost is too far from LANK's path to be taken for it
    assert np.array_equal(out[a >= 0], a[a >= 0])  # nothing else touched
    # a second point as close to the path makes the fill ambiguous: left open
    twin = np.full((len(markers), 1, 3), np.nan)
    twin[100:103, 0] = markers[100:103, 5] + [3.0, 0.0, 0.0]
    out = interpolation_fills(np.concatenate([points, twin], axis=1), a, rate, window=0.05)
    assert (out[100:103, 5] == -1).all()


def test_rival_tracklets_with_similar_claims_are_both_distrusted() -> None:
    # tracklets 0 and 1 are seen together; 0 carries marker 0 in three frames, 1 in two: neither is sure
    ids = np.array([[0, 1]] * 5)
    a = np.array([[0], [0], [1], [0], [1]])
    assert tracklet_contradictions(ids, a, conflict_ratio=2.0)[:, 0].all()
    # with ten frames against one, the stronger keeps its labels and the rival loses its one
    ids = np.array([[0, 1]] * 11)
    a = np.array([[0]] * 10 + [[1]])
    drop = tracklet_contradictions(ids, a, conflict_ratio=2.0)[:, 0]
    assert drop.tolist() == [False] * 10 + [True]


def test_tracklets_broken_by_short_gaps_are_linked_back_into_one_chain() -> None:
    markers, rate = _trajectories()
    points = markers.copy()
    points[100:102, 5] = np.nan  # LKNE hidden for two frames: its channel breaks in two tracklets
    points[200:203, 9] = np.nan  # LANK for three
    ids = tracklets_from_channels(np.isfinite(points).all(axis=2))
    assert ids[99, 5] != ids[102, 5]
    chains = link_tracklets(points, ids, rate, max_gap=0.02)
    assert chains[99, 5] == chains[102, 5] and chains[199, 9] == chains[203, 9]
    # one chain per marker, none joining two markers
    for j in range(markers.shape[1]):
        assert len(np.unique(chains[chains[:, j] >= 0, j])) == 1
    assert len(np.unique(chains[chains >= 0])) == markers.shape[1]
    # a second point where the broken one reappears makes the link ambiguous: not made
    twin = np.full((len(markers), 1, 3), np.nan)
    twin[102:120, 0] = markers[102:120, 5] + [4.0, 0.0, 0.0]
    both = np.concatenate([points, twin], axis=1)
    chains = link_tracklets(both, tracklets_from_channels(np.isfinite(both).all(axis=2)), rate)
    assert chains[99, 5] != chains[102, 5] and chains[99, 5] != chains[102, 15]
