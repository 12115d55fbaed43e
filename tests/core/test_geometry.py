"""Table 4.1 functions: hand-computed values, numba and numpy agreeing on real frames, axis handling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mocaplabel.geometry import N_POINTS, feature_value, feature_values, from_canonical, to_canonical
from mocaplabel.kernels import ANGLE_KINDS, PAIR_KINDS, cosine_plan
from mocaplabel.kernels import FeatureKind as K
from mocaplabel.pool import build_pool, evaluate_pool
from tests.conftest import walknorm_trial

# A right triangle in the horizontal plane plus a point 2 above A: canonical frame, z up.
A, B, C, D = (0.0, 0.0, 0.0), (3.0, 0.0, 0.0), (0.0, 4.0, 0.0), (0.0, 0.0, 2.0)
CLOUD = np.array([A, B, C, D])
HAND = {
    (K.ANGLE, (0, 1, 2, 0)): math.pi / 2,        # angle at A between AB and AC
    (K.DIST, (0, 1, 0, 0)): 3.0,                 # |AB|
    (K.DIST, (1, 2, 1, 1)): 5.0,                 # |BC| (3-4-5)
    (K.SEG_RATIO, (0, 1, 0, 2)): 2 * (3 - 4) / (3 + 4),  # |AB| vs |AC|
    (K.HEIGHT_DIFF, (3, 0, 3, 3)): 2.0,          # D is 2 above A
    (K.DIST_RATIO, (0, 1, 2, 0)): 3.0 / 4.0,     # |AB| / |AC|
    (K.SEG_ANGLE, (0, 1, 0, 3)): math.pi / 2,    # AB is horizontal, AD vertical
    (K.VERT_ANGLE, (0, 3, 0, 0)): 0.0,           # AD is vertical
    (K.VERT_ANGLE, (0, 1, 0, 0)): math.pi / 2,   # AB is horizontal
    (K.TRI_AREA, (0, 1, 2, 0)): 6.0,             # area 1/2 * 3 * 4
    (K.TRI_NORMAL_Z, (0, 1, 2, 0)): 12.0,        # (AB x AC)_z = 3*4, counter-clockwise seen from above
    (K.TRI_NORMAL_Z, (0, 2, 1, 0)): -12.0,       # clockwise
}


@pytest.mark.parametrize(("kind", "idx"), list(HAND))
def test_feature_values_match_hand_computed(kind: int, idx: tuple[int, ...]) -> None:
    want = HAND[(kind, idx)]
    assert feature_value(kind, CLOUD, *idx) == pytest.approx(want, abs=1e-12)
    pts = tuple(CLOUD[None, i] for i in idx)
    assert feature_values(kind, pts)[0] == pytest.approx(want, abs=1e-12)


def test_canonical_frame_is_a_cyclic_permutation() -> None:
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5, 3))
    for axis in (0, 1, 2):
        can = to_canonical(pts, axis)
        assert np.array_equal(can[:, 2], pts[:, axis])
        assert np.array_equal(from_canonical(can, axis), pts)
        # a cyclic permutation keeps handedness: the cross product commutes with it
        assert np.allclose(np.cross(can[0], can[1]), to_canonical(np.cross(pts[0], pts[1]), axis))


def test_numba_and_numpy_agree_on_a_real_walknorm_frame() -> None:
    from mocaplabel.markers import load_marker_model

    trial = walknorm_trial("walkNorm_NP1001a16.c3d")
    pts, vertical = load_marker_model("helen-hayes-15").extract(trial)
    frames = to_canonical(pts[:20], vertical)
    pool = build_pool(range(15), max_per_kind=200)
    vec = evaluate_pool(pool, frames)
    for f in (0, 19):
        one = np.array([feature_value(k, frames[f], *i) for k, i in zip(pool.kinds, pool.idx, strict=True)])
        assert np.allclose(vec[f], one, rtol=1e-5, atol=1e-3)
    # a real pelvis: ASIS width of an adult or child is 150-350 mm, SACR lies behind and between them
    lasi, rasi = 0, 1
    width = feature_value(2, frames[0], lasi, rasi, lasi, lasi)
    assert 150.0 < width < 350.0


def test_pool_sizes_follow_the_combinatorics() -> None:
    pool = build_pool(range(15))
    counts = np.bincount(pool.kinds, minlength=10)
    assert counts[2] == counts[4] == counts[7] == 105
    assert counts[8] == counts[9] == 455
    assert counts[1] == counts[5] == 15 * 91
    assert counts[3] == counts[6] == 105 * 104 // 2
    thesis = build_pool(range(15), kinds=(2, 4, 9))
    assert len(thesis) == 665  # the thesis' pool of g2, g4 and g9


def test_cosine_plan_accepts_exactly_what_the_angle_interval_accepts() -> None:
    from mocaplabel.kernels import cosine_plan

    rng = np.random.default_rng(0)
    cloud = rng.normal(size=(8, 3)) * 100.0
    kinds = np.tile([1, 6, 7], 300)
    lo = rng.uniform(-0.5, 3.5, kinds.size)
    hi = lo + rng.uniform(0.0, 2.0, kinds.size)
    k2, lo2, hi2 = cosine_plan(kinds, lo, hi)
    assert set(k2.tolist()) == {11, 16, 17}
    for j in range(kinds.size):
        ia, ib, ic, id_ = rng.choice(8, 4, replace=False)
        v = feature_value(int(kinds[j]), cloud, ia, ib, ic, id_)
        c = feature_value(int(k2[j]), cloud, ia, ib, ic, id_)
        assert (lo[j] < v < hi[j]) == (lo2[j] < c < hi2[j])


def test_degenerate_geometry_is_nan_in_both_implementations() -> None:
    """Two coincident candidates make angles and ratios undefined: both paths must reject them."""
    cloud = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    for kind, idx in [(1, (0, 1, 2, 0)), (3, (0, 1, 0, 1)), (5, (0, 2, 1, 0)), (6, (0, 1, 2, 3)),
                      (7, (0, 1, 0, 0)), (11, (0, 1, 2, 0)), (16, (0, 1, 2, 3)), (17, (0, 1, 0, 0))]:
        v = feature_value(kind, cloud, *idx)
        assert np.isnan(v), kind
        if kind < 10:
            assert np.isnan(feature_values(kind, tuple(cloud[None, i] for i in idx))[0]), kind


def test_feature_kinds_have_names_that_fit_their_pool() -> None:
    """Each named kind fills the marker slots N_POINTS says (the rest repeat A), the pair kinds read two,
    and only the angle kinds are rewritten as cosines by the search plan."""
    pool = build_pool(range(15), max_per_kind=300)
    assert set(pool.kinds.tolist()) == {int(k) for k in K}
    for kind in K:
        rows = pool.idx[pool.kinds == kind]
        n = N_POINTS[kind]
        assert len(rows) and np.all(rows[:, n:] == rows[:, :1]), kind.name  # unused slots repeat A
        assert np.all(rows[:, 0] != rows[:, 1]), kind.name
        assert (N_POINTS[kind] == 2) == (kind in PAIR_KINDS), kind.name
    kinds = np.array(list(K), dtype=np.int64)
    rewritten, _lo, _hi = cosine_plan(kinds, np.zeros(len(kinds)), np.ones(len(kinds)))
    assert set(kinds[rewritten != kinds].tolist()) == {int(k) for k in ANGLE_KINDS}


def test_named_kinds_on_a_real_frame() -> None:
    """g2 and g4 by name on a walkNorm frame: the ASIS width and the sacrum-to-ankle height."""
    from mocaplabel.markers import load_marker_model

    trial = walknorm_trial("walkNorm_NP1001a16.c3d")
    markers = load_marker_model("helen-hayes-15")
    pts, vertical = markers.extract(trial)
    frame = to_canonical(pts[0], vertical)
    lasi, rasi, sacr, lank = (markers.markers.index(m) for m in ("LASI", "RASI", "SACR", "LANK"))
    assert feature_value(K.DIST, frame, lasi, rasi, lasi, lasi) == pytest.approx(
        np.linalg.norm(frame[lasi] - frame[rasi]))
    height = feature_value(K.HEIGHT_DIFF, frame, sacr, lank, sacr, sacr)
    assert height == pytest.approx(frame[sacr, 2] - frame[lank, 2]) and 400 < height < 1200  # mm, upright
