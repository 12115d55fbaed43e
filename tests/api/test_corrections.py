"""Corrections of a labelled trial (services/api/corrections.py) on a real walkNorm trial: every correction
moves captured points between channels over exactly its frames and never loses or invents one."""

from __future__ import annotations

import numpy as np
import pytest

from services.api.corrections import Correction, CorrectionError, LabelledState, replay
from tests.conftest import data_path


@pytest.fixture(scope="module")
def state() -> LabelledState:
    """The 15 Helen Hayes markers of a real trial (first 200 frames) plus two unlabelled channels: one a
    ghost 40 mm off LKNE, one that is RANK's point in frames the labeller left RANK out."""
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    mm = load_marker_model("helen-hayes-15")
    pts, _vertical = mm.extract(read_trial(data_path("gait-walknorm", "walkNorm_NP1001a16.c3d")))
    pts = pts[:200]
    markers = list(mm.markers)
    k = markers.index("RANK")
    ghost = pts[:, markers.index("LKNE")] + np.array([40.0, 0.0, 0.0])
    left_out = np.full_like(ghost, np.nan)
    left_out[50:80] = pts[50:80, k]
    labelled = pts.copy()
    labelled[50:80, k] = np.nan
    points = np.concatenate([labelled, ghost[:, None], left_out[:, None]], axis=1)
    conf = np.where(np.isfinite(labelled).all(axis=2), 0.8, 0.0)
    return LabelledState(markers, points, conf, np.zeros(conf.shape, dtype=bool))


def _same_points(a: LabelledState, b: LabelledState) -> None:
    """Both hold the same captured points in every frame (whatever channel carries them)."""
    for t in range(a.n_frames):
        pa = a.points[t][np.isfinite(a.points[t]).all(axis=1)]
        pb = b.points[t][np.isfinite(b.points[t]).all(axis=1)]
        np.testing.assert_array_equal(np.unique(pa, axis=0), np.unique(pb, axis=0))


def test_swap_exchanges_two_markers_over_the_range_only(state):
    i, j = state.markers.index("LKNE"), state.markers.index("RKNE")
    out = replay(state, [Correction("swap", "LKNE", (10, 29), "RKNE")])
    np.testing.assert_array_equal(out.points[10:30, i], state.points[10:30, j])
    np.testing.assert_array_equal(out.points[10:30, j], state.points[10:30, i])
    np.testing.assert_array_equal(out.points[:10], state.points[:10])
    np.testing.assert_array_equal(out.points[30:], state.points[30:])
    assert (out.confidence[10:30, [i, j]] == 1.0).all() and out.manual[10:30, [i, j]].all()
    assert not out.manual[:10].any() and not out.manual[30:].any()
    assert (out.confidence[30:, i] == 0.8).all()
    _same_points(state, out)
    # swapping back restores the labelling; the samples stay marked as decided by a person
    back = replay(out, [Correction("swap", "RKNE", (10, 29), "LKNE")])
    np.testing.assert_array_equal(back.points, state.points)


def test_assign_an_unlabelled_point_to_a_left_out_marker(state):
    k = state.markers.index("RANK")
    n = len(state.markers)
    out = replay(state, [Correction("assign", "RANK", (50, 79), f"*{1}")])
    np.testing.assert_array_equal(out.points[50:80, k], state.points[50:80, n + 1])
    assert np.isnan(out.points[50:80, n + 1]).all()  # RANK had no point there: nothing goes back
    assert out.labelled()[:, k].all() and (out.confidence[50:80, k] == 1.0).all()
    assert out.points.shape == state.points.shape
    _same_points(state, out)


def test_assign_from_a_marker_leaves_it_unlabelled_and_keeps_the_replaced_point(state):
    a, b = state.markers.index("LTHI"), state.markers.index("LKNE")
    out = replay(state, [Correction("assign", "LTHI", (0, 9), "LKNE")])
    np.testing.assert_array_equal(out.points[:10, a], state.points[:10, b])
    assert np.isnan(out.points[:10, b]).all() and (out.confidence[:10, b] == 0).all()
    new = out.points[:, -1]  # LTHI's own point went to a new unlabelled channel
    assert out.points.shape[1] == state.points.shape[1] + 1
    np.testing.assert_array_equal(new[:10], state.points[:10, a])
    assert np.isnan(new[10:]).all()
    _same_points(state, out)


def test_clear_unlabels_and_keeps_the_point(state):
    a = state.markers.index("SACR")
    out = replay(state, [Correction("clear", "SACR", (100, 149))])
    assert np.isnan(out.points[100:150, a]).all() and not out.labelled()[100:150, a].any()
    assert out.manual[100:150, a].all() and (out.confidence[100:150, a] == 0).all()
    np.testing.assert_array_equal(out.points[100:150, -1], state.points[100:150, a])
    _same_points(state, out)


def test_corrections_that_do_not_fit_are_refused(state):
    bad = [
        Correction("swap", "LKNE", (0, 200), "RKNE"),  # past the last frame (199)
        Correction("swap", "LKNE", (20, 10), "RKNE"),
        Correction("swap", "LKNE", (0, 5), "LKNE"),
        Correction("swap", "NOPE", (0, 5), "RKNE"),
        Correction("assign", "*0", (0, 5), "RKNE"),  # only a marker takes a label
        Correction("clear", "*0", (0, 5)),
        Correction("assign", "LKNE", (0, 5), "*9"),
        Correction("jump", "LKNE", (0, 5)),  # type: ignore[arg-type]
    ]
    for c in bad:
        with pytest.raises(CorrectionError):
            replay(state, [c])
    assert not state.manual.any()  # the base is never changed


def test_round_trip_through_json(state):
    c = Correction("assign", "RANK", (50, 79), "*1")
    assert Correction.from_dict(c.to_dict()) == c
    assert Correction.from_dict(Correction("clear", "SACR", (1, 2)).to_dict()).other is None
