"""`mocaplabel label --temporal` on a real held-out trial: gaps filled from tracklets, mistakes not spread."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from apps.cli import main
from mocaplabel.labelling import Labeller, LabellingOptions, TrialLabels
from mocaplabel.labelling.consolidate import consolidate_trial
from mocaplabel.trial import Trial
from tests.conftest import HELD_OUT_TRIALS, walknorm_trial

MARKERS = (
    "LASI", "RASI", "SACR", "LTHI", "RTHI", "LKNE", "RKNE", "LTIB", "RTIB", "LANK", "RANK", "LHEE", "RHEE",
    "LTOE", "RTOE",
)


def _anonymous(frames: int = 240) -> tuple[Trial, np.ndarray]:
    """The held-out trial as anonymous trajectories: its 15 markers in a shuffled channel order, each
    hidden in short gaps (a frame with a gap is one the full solver cannot label). Returns the trial and
    truth (T, 15): the channel of each marker, -1 where hidden."""

    src = walknorm_trial(HELD_OUT_TRIALS[0])
    pts = np.stack([src.channel(m) for m in MARKERS], axis=1)[:frames].copy()
    rng = np.random.default_rng(3)
    perm = rng.permutation(15)
    for t0 in range(5, frames - 10, 12):  # every 12 frames one marker vanishes for 1-4 frames
        pts[t0 : t0 + rng.integers(1, 5), rng.integers(15)] = np.nan
    anon = pts[:, perm]
    truth = np.where(np.isfinite(pts).all(axis=2), np.argsort(perm)[None, :], -1)
    trial = Trial(tuple(f"*{k}" for k in range(15)), anon, src.rate, "mm", src.vertical_axis, None,
                  {"vertical_sign": src.meta.get("vertical_sign", 1)})
    return trial, truth


def test_label_cli_temporal_json_marks_filled_labels(small_model_path: Path, tmp_path: Path) -> None:
    from mocaplabel.io import write_labelled_c3d

    trial, truth = _anonymous()
    anon = tmp_path / "anon.c3d"
    write_labelled_c3d(anon, marker_names=[], labelled=np.zeros((trial.n_frames, 0, 3)), extra=trial.points,
                       rate=trial.rate, source=None, vertical_axis=trial.vertical_axis)
    docs = {}
    for flag in ((), ("--temporal",)):
        js = tmp_path / f"out{len(flag)}.json"
        res = CliRunner().invoke(main, ["label", str(anon), "--model", str(small_model_path),
                                        "-o", str(tmp_path / "out.c3d"), "--json", str(js), *flag])
        assert res.exit_code == 0, res.output
        docs[bool(flag)] = json.loads(js.read_text())
    per, tmp = docs[False], docs[True]
    assert "temporal_filled" not in per and tmp["temporal"]["tracklets"] == "channels"
    a_per, a_tmp = np.array(per["assignment"]), np.array(tmp["assignment"])
    conf, filled = np.array(tmp["confidence"]), np.array(tmp["temporal_filled"], dtype=bool)
    assert a_tmp.shape == conf.shape == filled.shape == (trial.n_frames, 15)
    removed = np.array(tmp["temporal_removed"], dtype=bool)
    # filled exactly where the frame itself left a marker unlabelled and consolidation found it
    assert np.array_equal(filled, (a_per < 0) & (a_tmp >= 0))
    # a frame's own labels are never relabelled, only withdrawn where continuity contradicts them; on
    # this trial (no ghosts) none is
    assert not removed.any() and np.array_equal(a_tmp[~filled], a_per[~filled])
    gaps = (a_per < 0) & (truth >= 0)
    assert filled.sum() > 0.8 * gaps.sum() > 0
    assert (a_tmp[filled] == truth[filled]).all()
    assert ((conf[filled] > 0) & (conf[filled] <= 1)).all() and (conf[a_tmp < 0] == 0).all()
    assert "labels filled from channels tracklets" in res.output


def test_an_injected_wrong_label_splits_its_tracklet_and_is_not_spread(small_model) -> None:
    trial, truth = _anonymous()
    labels = Labeller(small_model).label_trial(trial)
    a = labels.assignment.copy()
    # a channel that is continuous over frames 100..140 (one tracklet), and its marker, labelled right
    # by the model wherever it labelled it; the frames around the gaps below carry its label
    mk = next(j for j in range(15) if (truth[100:141, j] >= 0).all())
    c = truth[100, mk]
    assert np.isin(a[100:141, mk], [-1, c]).all() and not (np.delete(a[100:141], mk, axis=1) == c).any()
    a[np.r_[100:104, 108:112, 130:141], mk] = c
    wrong = (mk + 1) % 15
    a[120, mk], a[120, wrong] = -1, c  # frame 120 calls channel c the wrong marker
    a[112:120, mk] = -1  # and the frames around it have no label for that channel at all
    a[121:130, mk] = -1
    a[104:108, mk] = -1  # a control gap with agreeing labels on both sides
    injected = type(labels)(labels.markers, a, np.where(a >= 0, labels.confidence, 0.0))
    # tracklet fills alone (no veto, no interpolation): the disagreeing tracklet is split, not forced
    out = consolidate_trial(trial, injected, "channels", veto=False, interpolate=False)
    assert out.tracklets == "channels" and not out.removed.any()
    assert (out.assignment[104:108, mk] == c).all()  # the agreeing gap is filled
    assert out.assignment[120, wrong] == c  # the frame's own (wrong) answer is kept, as labelled
    # neither side of the disagreement is forced: no label for c in the gaps next to the wrong frame
    assert (out.assignment[112:120, mk] == -1).all() and (out.assignment[121:130, mk] == -1).all()
    assert not (out.assignment[np.r_[100:120, 121:141], wrong] == c).any()
    # the default also vetoes: a point labelled ``wrong`` in one frame of its 41 is withdrawn there (never
    # relabelled by the veto); the tracklet then agrees on both sides and fills the frame with its marker
    out = consolidate_trial(trial, injected, "channels")
    assert out.removed[120, wrong] and out.removed.sum() == 1
    assert not (out.assignment[100:141, wrong] == c).any()
    assert (out.assignment[100:141, mk] == c).all()
    # and ``wrong``'s own point, which that frame left unlabelled, takes it back from its tracklet
    assert out.assignment[120, wrong] == truth[120, wrong] >= 0 and out.temporal[120, wrong]


def test_tracklet_mode_is_detected_from_the_channels(small_model) -> None:
    trial, _truth = _anonymous(120)
    rng = np.random.default_rng(0)
    shuffled = np.stack([p[rng.permutation(len(p))] for p in trial.points])
    reshuffled = Trial(trial.labels, shuffled, trial.rate, "mm", trial.vertical_axis, None, trial.meta)
    labels = Labeller(small_model, LabellingOptions(temporal=True)).label_trial(trial)
    assert labels.tracklets == "channels"
    out = Labeller(small_model, LabellingOptions(temporal=True)).label_trial(reshuffled)
    assert out.tracklets == "nearest" and out.temporal is not None


def test_a_ghost_mistaken_for_a_hidden_marker_is_not_spread_along_its_tracklet() -> None:
    """A near ghost that follows LHEE (a persistent wrong match) is taken for LHEE in the two frames where
    LHEE is hidden; the frames that labelled every marker and left the ghost out vote against it."""
    trial, truth = _anonymous(200)
    heel = MARKERS.index("LHEE")
    c_heel = int(truth[truth[:, heel] >= 0][0, heel])
    pts = trial.points.copy()
    ghost = np.full((trial.n_frames, 1, 3), np.nan)
    ghost[100:131, 0] = pts[100:131, c_heel] + [60.0, 0.0, 0.0]
    pts[110:112, c_heel] = np.nan  # LHEE hidden in 110-111
    with_ghost = Trial((*trial.labels, "*15"), np.concatenate([pts, ghost], axis=1), trial.rate, "mm",
                       trial.vertical_axis, None, trial.meta)
    truth = truth.copy()
    truth[110:112, heel] = -1
    a = truth.copy()
    a[np.flatnonzero((truth < 0).any(axis=1))] = -1  # frames with a hidden marker: nothing labelled
    a[110:112] = truth[110:112]
    a[110:112, heel] = 15  # the mistake: the ghost is LHEE there
    a[112:121] = -1  # and the frames after it labelled nothing
    labels = TrialLabels(MARKERS, a, np.where(a >= 0, 0.99, 0.0))
    out = consolidate_trial(with_ghost, labels, "channels", veto=False)
    assert not (out.assignment[np.r_[100:110, 112:131], heel] == 15).any()  # the ghost is not spread
    assert (out.assignment[112:121, heel] == c_heel).all()  # LHEE's own channel is filled after its gap
    # with the veto (default) the mistake itself goes: the ghost's tracklet was present, unlabelled,
    # while LHEE was labelled on its own channel
    out = consolidate_trial(with_ghost, labels, "channels")
    assert (out.assignment[110:112, heel] == -1).all() and out.removed[110:112, heel].all()
    assert not (out.assignment[:, heel] == 15).any()
    assert (out.assignment[112:121, heel] == c_heel).all()


def test_a_fill_with_a_rival_point_that_fits_as_well_is_undone(small_model) -> None:
    """With the model, a fill must be the only free point of its frame that the full solver's classifiers
    accept for the marker: a ghost 2 mm from LHEE fits as well, so LHEE is not filled where it is."""
    trial, truth = _anonymous(200)
    heel = MARKERS.index("LHEE")
    c_heel = int(truth[truth[:, heel] >= 0][0, heel])
    ghost = np.full((trial.n_frames, 1, 3), np.nan)
    ghost[100:131, 0] = trial.points[100:131, c_heel] + [2.0, 0.0, 0.0]
    with_ghost = Trial((*trial.labels, "*15"), np.concatenate([trial.points, ghost], axis=1), trial.rate,
                       "mm", trial.vertical_axis, None, trial.meta)
    a = truth.copy()
    a[np.flatnonzero((truth < 0).any(axis=1))] = -1  # frames with a hidden marker: nothing labelled
    a[112:121] = -1  # frames the labeller gave up on, the duplicate ghost present
    a[160:166] = -1  # and some without it
    labels = TrialLabels(MARKERS, a, np.where(a >= 0, 0.99, 0.0))
    plain = consolidate_trial(with_ghost, labels, "channels")
    checked = consolidate_trial(with_ghost, labels, "channels", model=small_model)
    rows = np.r_[112:121]
    assert (plain.assignment[rows, heel] == c_heel).any()  # the tracklet alone would fill LHEE there
    assert (checked.assignment[rows, heel] == -1).all()  # the rival point makes it ambiguous
    # fills elsewhere survive the check (where the labelled markers are enough to judge) and stay right
    kept = checked.temporal
    assert kept.sum() > 0.8 * plain.temporal[:, np.arange(15) != heel].sum()
    assert (checked.assignment[kept] == truth[kept]).all()
