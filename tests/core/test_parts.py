"""Models by body part (issue 15): plug-in-gait-39 trained and labelled as a lower and an upper part.

The trained model is real: ``train(walkNorm trials, plug-in-gait-39, fast config)`` builds one ordinary
model per part (step 32 so the session trains it in well under a minute). For the labelling tests its
parts get the occlusion search, pair classifiers, a verifier and a subject prior, as
tests/core/test_trajectories.py upgrades the small model, because a full-solver-only model answers only
when every one of a part's markers is present and accepted."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mocaplabel import model_io
from mocaplabel.dataset import labelled_frames
from mocaplabel.errors import MarkerModelError, ModelFormatError
from mocaplabel.evaluation import make_clouds, score
from mocaplabel.labelling import Labeller, LabellingOptions
from mocaplabel.labelling.parts import merge, merge_channel_maps
from mocaplabel.markers import MarkerModel, load_marker_model
from mocaplabel.training import TrainConfig
from mocaplabel.trial import Trial
from tests.conftest import HELD_OUT_TRIALS, TRAIN_TRIALS, trained_model_bytes, walknorm_trial
from tests.support.occlusion_models import make_occlusion_capable

# the core's shipped models: version-1 files written before models by body part existed
SHIPPED = sorted((Path(__file__).resolve().parents[2] / "mocaplabel" / "data").glob("gait-*.model"))
LOWER = ("LASI", "RASI", "LPSI", "RPSI", "LTHI", "RTHI", "LKNE", "RKNE", "LTIB", "RTIB", "LANK", "RANK",
         "LHEE", "RHEE", "LTOE", "RTOE")


# -- merging ---------------------------------------------------------------------------------------------

def test_merge_puts_each_part_in_its_columns_and_settles_what_two_parts_claim() -> None:
    # whole order: 0 1 2 3; part A holds markers 0, 1, 2 (2 is an anchor), part B holds 2, 3
    cols = [np.array([0, 1, 2]), np.array([2, 3])]
    a = np.array([[5, 6, 7],    # frame 0: B agrees on the anchor (7)
                  [5, 6, 7],    # frame 1: B gives the anchor another point: it is left out
                  [5, 6, -1],   # frame 2: B gives marker 3 point 6, which A gave marker 1
                  [5, -1, -1]])
    b = np.array([[7, 8], [9, 8], [-1, 6], [-1, 8]])
    ca = np.full(a.shape, 0.9)
    cb = np.full(b.shape, 0.5)
    out, conf = merge(4, cols, [a, b], [ca, cb], "drop")
    assert out.tolist() == [[5, 6, 7, 8], [5, 6, -1, 8], [5, -1, -1, -1], [5, -1, -1, 8]]
    assert conf[0].tolist() == [0.9, 0.9, 0.9, 0.5] and conf[2, 1] == 0.0
    out, _ = merge(4, cols, [a, b], [ca, cb], "confidence")
    assert out[2].tolist() == [5, 6, -1, -1]  # point 6 stays with the more confident marker 1
    with pytest.raises(ValueError, match="conflict"):
        merge(4, cols, [a, b], [ca, cb], "vote")


def test_channel_maps_merge_like_labels_an_anchor_the_parts_disagree_on_is_unmapped() -> None:
    cols = [np.array([0, 1, 2]), np.array([2, 3])]
    assert merge_channel_maps(4, cols, [[10, 11, 12], [12, 13]]).tolist() == [10, 11, 12, 13]
    assert merge_channel_maps(4, cols, [[10, 11, 12], [14, 13]]).tolist() == [10, 11, -1, 13]
    assert merge_channel_maps(4, cols, [[10, -1, -1], [12, 13]]).tolist() == [10, -1, 12, 13]
    assert merge_channel_maps(4, cols, [None, [12, -1]]).tolist() == [-1, -1, 12, -1]
    assert merge_channel_maps(4, cols, [[10, 11, -1], [-1, 11]]).tolist() == [10, -1, -1, -1]


# -- the marker model ------------------------------------------------------------------------------------

def test_plug_in_gait_39_declares_a_lower_and_an_upper_part() -> None:
    mm = load_marker_model("plug-in-gait-39")
    assert set(mm.parts) == {"lower", "upper"}
    assert set(mm.parts["lower"]) | set(mm.parts["upper"]) == set(mm.markers)
    assert mm.part("lower").markers == LOWER and mm.part("lower").parts == {}
    walknorm = mm.without(set(mm.optional))  # what walkNorm carries: no UPA, FRM, RBAK
    assert [len(walknorm.parts[p]) for p in ("lower", "upper")] == [16, 18]
    assert MarkerModel.from_dict(mm.to_dict()) == mm
    assert "parts" not in load_marker_model("helen-hayes-15").to_dict()  # part-less documents unchanged


def test_a_part_must_name_the_models_markers_and_cover_them() -> None:
    doc = load_marker_model("plug-in-gait-lower-16").to_dict()
    with pytest.raises(MarkerModelError, match="part 'legs'"):
        MarkerModel.from_dict({**doc, "parts": {"legs": ["LKNE", "C7"]}})
    with pytest.raises(MarkerModelError, match="in no part"):
        MarkerModel.from_dict({**doc, "parts": {"legs": ["LKNE", "RKNE"]}})
    with pytest.raises(MarkerModelError, match="no part"):
        load_marker_model("plug-in-gait-39").part("arms")


# -- a trained model by body part --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def model_bytes() -> bytes:
    config = dataclasses.replace(TrainConfig.fast(), step=32)
    return trained_model_bytes(TRAIN_TRIALS, config, "plug-in-gait-39")


@pytest.fixture(scope="module")
def occlusion_model(model_bytes: bytes):
    """The trained model with each part made occlusion-capable (module docstring)."""
    m = model_io.loads(model_bytes)
    trials = [walknorm_trial(n) for n in TRAIN_TRIALS]
    for p in m.parts:
        frames, groups = labelled_frames(trials, p.marker_model, 16)
        keep = np.isfinite(frames).all(axis=(1, 2))
        frames, groups = frames[keep], groups[keep]
        make_occlusion_capable(p, frames, groups)
    return m


def _held_out_clouds(model, occlusions: int, ghosts: int):
    """A held-out subject's Plug-in Gait full-body frames (its 34 markers), every 10th, as clouds."""
    frames, _ = labelled_frames([walknorm_trial(HELD_OUT_TRIALS[1])], model.marker_model, 10)
    frames = frames[np.isfinite(frames).all(axis=(1, 2))]
    return make_clouds(frames, occlusions=occlusions, ghosts=ghosts, seed=0)


def test_training_plug_in_gait_39_builds_one_model_per_part(model_bytes: bytes) -> None:
    m = model_io.loads(model_bytes)
    assert m.marker_model.name == "plug-in-gait-39" and m.marker_model.n == 34 and not m.solvers
    assert m.parts[0].marker_model.markers == LOWER
    assert [p.solvers[0].n_model_ for p in m.parts] == [16, 18]
    assert {p.marker_model.name for p in m.parts} == {"plug-in-gait-39.lower", "plug-in-gait-39.upper"}
    assert all(len(p.solvers[0].kinds_) > 0 for p in m.parts)


def test_a_model_by_body_part_round_trips_exactly(model_bytes: bytes, tmp_path: Path) -> None:
    m = model_io.loads(model_bytes)
    path = tmp_path / "pig39.model"
    model_io.save(m, path)
    again = model_io.load(path)
    assert model_io.dumps(again) == model_bytes
    doc = json.loads(path.read_bytes())
    assert doc["version"] == 2 and len(doc["payload"]["parts"]) == 2 and "solvers" not in doc["payload"]
    cl = _held_out_clouds(m, 0, 0)
    a, _ = Labeller(m).label_frames(cl.points, cl.offsets)
    b, _ = Labeller(again).label_frames(cl.points, cl.offsets)
    assert np.array_equal(a, b)
    doc["payload"]["parts"][1]["solvers"][0]["lo"][0] += 1.0  # a part edited: the one checksum refuses it
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelFormatError, match="checksum"):
        model_io.load(path)


def test_an_old_single_model_file_still_loads_and_labels() -> None:
    if not SHIPPED:
        pytest.skip("mocaplabel/data holds no shipped gait model")
    assert json.loads(SHIPPED[0].read_bytes())["version"] == 1
    m = model_io.load(SHIPPED[0])
    assert not m.parts and m.solvers
    frames, _ = labelled_frames([walknorm_trial(HELD_OUT_TRIALS[0])], m.marker_model, 20)
    frames = frames[np.isfinite(frames).all(axis=(1, 2))]
    cl = make_clouds(frames, occlusions=0, ghosts=0, seed=0)
    a, _ = Labeller(m).label_frames(cl.points, cl.offsets)
    counts = score(a, cl.truth)["total"]
    assert counts["wrong"] == 0 and counts["correct"] > 0.5 * counts["present"]


def test_a_held_out_full_body_capture_is_labelled_by_both_parts(occlusion_model) -> None:
    cl = _held_out_clouds(occlusion_model, 0, 0)
    labeller = Labeller(occlusion_model, LabellingOptions(adapt_subject=False))
    a, conf = labeller.label_frames(cl.points, cl.offsets)
    assert a.shape == (cl.n_frames, 34)
    for cols in labeller.columns:
        counts = score(a[:, cols], cl.truth[:, cols])["total"]
        assert counts["wrong"] == 0
        assert counts["correct"] >= 0.8 * counts["present"]  # measured: 95 % (lower), 96 % (upper)
    assert ((conf > 0) == (a >= 0)).all()
    # the same frames one at a time through a stream (as gRPC streams them): the same answer
    stream = labeller.stream()
    for f in range(5):
        got, adapted = stream.label(cl.frame(f))
        assert np.array_equal(got.assignment, a[f]) and not adapted
    adapting = Labeller(occlusion_model).stream()  # every part adapts to the person on its own
    for f in range(5):
        got, _ = adapting.label(cl.frame(f))
        on = got.assignment >= 0
        assert got.assignment.shape == (34,) and (got.assignment[on] == cl.truth[f][on]).all()


def test_hidden_markers_and_ghosts_in_a_full_body_capture(occlusion_model) -> None:
    cl = _held_out_clouds(occlusion_model, 2, 2)
    labeller = Labeller(occlusion_model, LabellingOptions(adapt_subject=False))
    a, _ = labeller.label_frames(cl.points, cl.offsets)
    counts = score(a, cl.truth)["total"]
    assert counts["wrong"] <= 0.02 * counts["assigned"]  # measured: 28 of 2,082 (1.3 %)
    assert counts["correct"] >= 0.7 * counts["present"]  # measured: 84 %


def test_a_whole_full_body_trial_is_labelled_through_label_trial(occlusion_model) -> None:
    """A held-out Plug-in Gait full-body trial with its 34 markers anonymised in shuffled ``*N``
    channels, as an upload carries it: every part labels the trial (trajectory voting on its channels,
    subject adaptation), the merged labels are the trial's own channels."""
    source = walknorm_trial(HELD_OUT_TRIALS[1])
    names = list(occlusion_model.marker_model.markers)
    perm = np.random.default_rng(0).permutation(len(names))
    idx = np.array([source.labels.index(names[i]) for i in perm])
    trial = Trial(tuple(f"*{k}" for k in range(len(idx))), source.points[:120, idx], source.rate,
                  source.units, source.vertical_axis)
    truth = np.argsort(perm)  # marker m sits in channel truth[m]
    labels = Labeller(occlusion_model).label_trial(trial)
    a = labels.assignment
    on = a >= 0
    assert a.shape == (120, 34) and (a[on] == np.broadcast_to(truth, a.shape)[on]).all()
    cols = Labeller(occlusion_model).columns
    assert all(on[:, c].mean() >= 0.5 for c in cols)  # measured: 94 % (lower), 83 % (upper), none wrong
    assert set(labels.subject["parts"]) == {"lower", "upper"} and labels.subject["frames"] > 0
