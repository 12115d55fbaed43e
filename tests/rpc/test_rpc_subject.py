"""gRPC StreamLabels with adapt_subject, against a real server process, on a real held-out trial.

``adapt_subject`` is a proto3 ``optional bool``: unset, a stream adapts whenever its model can (as every
other entry point does); an explicit false turns it off; true needs a model that can."""

from __future__ import annotations

from pathlib import Path

import grpc
import numpy as np
import pytest

from services.rpc.client import Labeller, cloud_pb
from services.rpc.process import ServerProcess
from services.rpc.stubs import pb2
from tests.conftest import HELD_OUT_TRIALS, complete_frames, data_path, trained_model_bytes

MOTION = "gait"
TRAIN = ("walkNorm_NP1002a07.c3d", "walkNorm_NP1003a09.c3d", "walkNorm_NP1004a05.c3d")


@pytest.fixture(scope="module")
def models():
    """Version 1: a fast full-solver model (no subject prior). Version 2: the same with pair classifiers,
    the occlusion search, a verifier and a subject prior."""
    import copy

    from mocaplabel import model_io
    from mocaplabel.model import LabellingRules
    from mocaplabel.subject import fit_subject_prior
    from mocaplabel.training.occlusion import add_pair_classifiers
    from mocaplabel.verify import fit_verifier

    plain = model_io.loads(trained_model_bytes(TRAIN))  # trained once per session
    adapt = copy.deepcopy(plain)
    frames, groups = complete_frames(TRAIN, 4)
    add_pair_classifiers(adapt.solvers[0], frames, groups)
    adapt.verifier = fit_verifier(adapt.solvers[0], frames, groups)
    adapt.subject_prior = fit_subject_prior(adapt.solvers[0], frames, groups)
    adapt.rules = LabellingRules(occlusion_search=True, occlusion_ratio=0.1, max_deviation=-3.0)
    adapt.meta["labelling_rules"] = adapt.rules.to_dict()
    return {"1": plain, "2": adapt}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, models) -> Path:
    from mocaplabel import model_io

    root = tmp_path_factory.mktemp("rpc-models")
    (root / MOTION).mkdir()
    for version, model in models.items():
        model_io.save(model, root / MOTION / f"{version}.model")
    (root / MOTION / "production").write_text("1")
    return root


@pytest.fixture(scope="module")
def clouds():
    """300 frames of a held-out person, each with 4 markers hidden and 2 ghosts, in the file's axes, and
    the truth (candidate of each marker, -1 hidden)."""
    from mocaplabel.corruption import corrupt
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    pts, vertical = load_marker_model("helen-hayes-15").extract(
        read_trial(data_path("gait-walknorm", HELD_OUT_TRIALS[0])))
    full = pts[np.isfinite(pts).all(axis=(1, 2))][:300]
    batch = corrupt(full, np.random.default_rng(11), n_occluded=4, n_ghosts=2)
    return [batch.frame(f) for f in range(batch.n_frames)], int(vertical), batch.truth


def test_adapting_stream_matches_the_core_adapter_and_says_when_it_adapted(model_dir, models, clouds):
    from mocaplabel.evaluation import score
    from mocaplabel.labelling import Labeller as CoreLabeller
    from mocaplabel.labelling import LabellingOptions

    frames, axis, truth = clouds
    stream = CoreLabeller(models["2"], LabellingOptions(adapt_subject=True)).stream()
    local = [(fl.assignment, fl.confidence, adapted)
             for fl, adapted in (stream.label(c, axis) for c in frames)]
    with ServerProcess(["--models-dir", str(model_dir), "--poll-interval", "0.2"]) as srv, \
            Labeller(srv.target, api_key=srv.key) as labeller:
        results = list(labeller.stream(frames, MOTION, version="2", vertical_axis=axis, adapt_subject=True))
        plain = list(labeller.stream(frames, MOTION, version="2", vertical_axis=axis, adapt_subject=False))
    assert [r.frame_index for r in results] == list(range(len(frames)))
    for r, (a, _conf, adapted) in zip(results, local, strict=True):
        np.testing.assert_array_equal(r.marker_candidate, a)
        assert r.adapted == adapted
    # once 20 frames are labelled (this small unmined model labels few at 4 + 2), every later one adapts
    flags = np.array([r.adapted for r in results])
    first = int(np.argmax(flags))
    assert 20 <= first < 250 and flags[first:].all()
    assert not any(r.adapted for r in plain)
    got = np.stack([r.marker_candidate for r in results])
    per_frame = np.stack([r.marker_candidate for r in plain])
    assert score(got, truth)["rates"]["fa"] <= score(per_frame, truth)["rates"]["fa"]


def test_a_stream_that_leaves_adapt_subject_unset_adapts_when_its_model_can(model_dir, models, clouds):
    """Issue 14: the default is the Labeller's (on whenever the model can adapt). Version 2 can: an unset
    field gives exactly the adapting stream; the production version 1 cannot: it labels frame by frame."""
    from mocaplabel.labelling import Labeller as CoreLabeller

    frames, axis, _ = clouds
    stream = CoreLabeller(models["2"]).stream()  # the core's own default
    local = [(fl.assignment, adapted) for fl, adapted in (stream.label(c, axis) for c in frames)]
    assert any(adapted for _a, adapted in local)

    def unset(version: str):  # the raw request: the field is never touched, so it is absent
        for i, c in enumerate(frames):
            yield pb2.StreamLabelsRequest(motion=MOTION if i == 0 else "", model_version=version if i == 0
                                          else "", frame_index=i, cloud=cloud_pb(c, axis))

    with ServerProcess(["--models-dir", str(model_dir), "--poll-interval", "0.2"]) as srv, \
            Labeller(srv.target, api_key=srv.key) as labeller:
        got = list(labeller.stub.StreamLabels(unset("2")))
        production = list(labeller.stub.StreamLabels(unset("")))
    assert [r.frame_index for r in got] == list(range(len(frames)))
    for r, (a, adapted) in zip(got, local, strict=True):
        np.testing.assert_array_equal(np.array(r.labels.marker_candidate), a)
        assert r.adapted == adapted
    assert production[0].model.version == "1" and not any(r.adapted for r in production)


def test_a_model_that_cannot_adapt_is_failed_precondition(model_dir, clouds):
    frames, axis, _ = clouds
    with ServerProcess(["--models-dir", str(model_dir), "--poll-interval", "0.2"]) as srv, \
            Labeller(srv.target, api_key=srv.key) as labeller:
        with pytest.raises(grpc.RpcError) as err:
            list(labeller.stream(frames[:5], MOTION, vertical_axis=axis, adapt_subject=True))
        assert err.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert "cannot adapt to the subject" in err.value.details()
        # the same server still labels that model's streams without adaptation (unset or off)
        for off in (None, False):
            got = list(labeller.stream(frames[:5], MOTION, vertical_axis=axis, adapt_subject=off))
            assert len(got) == 5 and not any(r.adapted for r in got)
