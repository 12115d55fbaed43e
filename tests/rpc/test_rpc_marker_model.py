"""gRPC requests pick a model by marker model (``marker_model``, issue 15), against a real server process
on a model store, with real models.

Version 1 (production) is a fast Helen Hayes model; version 2 a fast Plug-in Gait lower-body model
(16 markers) trained on two walkNorm training subjects, never promoted. The frames are the lower-body
markers of another trial of one of those subjects, in a shuffled order: this checks which model labels a
request, not how well it generalises (the benchmarks do that on held-out subjects).
"""

from __future__ import annotations

import re
from pathlib import Path

import grpc
import numpy as np
import pytest

from services.rpc.client import Labeller, cloud_pb
from services.rpc.process import ServerProcess
from services.rpc.stubs import pb2
from tests.conftest import TRAIN_TRIALS, data_path, trained_model_bytes

MOTION = "gait"
LOWER = "plug-in-gait-lower-16"


@pytest.fixture(scope="module")
def lower_model():
    """Trained once per session (``trained_model_bytes``): the same small model for every test here."""
    from mocaplabel import model_io

    return model_io.loads(trained_model_bytes(TRAIN_TRIALS[:2], marker_model=LOWER))


@pytest.fixture(scope="module")
def frames():
    """(clouds, vertical axis, truth): 40 frames of NP1002a12's 16 lower-body markers, shuffled per frame;
    truth[f][j] is the candidate index of marker j."""
    from mocaplabel.io import read_trial
    from mocaplabel.markers import load_marker_model

    assert "walkNorm_NP1002a07.c3d" in TRAIN_TRIALS[:2]
    pts, vertical = load_marker_model(LOWER).extract(read_trial(data_path("gait-walknorm",
                                                                          "walkNorm_NP1002a12.c3d")))
    full = pts[np.isfinite(pts).all(axis=(1, 2))][:200:5]
    rng = np.random.default_rng(3)
    clouds, truth = [], []
    for f in full:
        order = rng.permutation(len(f))
        clouds.append(f[order])
        truth.append(np.argsort(order))
    return clouds, int(vertical), np.array(truth)


@pytest.fixture(scope="module")
def server(tmp_path_factory, small_model_path: Path, lower_model):
    from mocaplabel import model_io
    from models_store import open_store

    url = f"sqlite:///{tmp_path_factory.mktemp('rpc-marker-model') / 'store.db'}"
    store = open_store(url, install_default=False)
    hh = store.models.register(MOTION, small_model_path.read_bytes(), marker_model="helen-hayes-15")
    store.models.promote(MOTION, hh.version)
    assert store.models.register(MOTION, model_io.dumps(lower_model), marker_model=LOWER).version == 2
    with ServerProcess(["--store", url, "--poll-interval", "0.2"]) as srv, \
            Labeller(srv.target, api_key=srv.key) as client:
        yield srv, client


def _code(fn) -> tuple[grpc.StatusCode, str]:
    with pytest.raises(grpc.RpcError) as err:
        fn()
    return err.value.code(), err.value.details()


def test_label_frame_picks_the_marker_models_model(server, frames):
    _srv, client = server
    clouds, axis, truth = frames
    from mocaplabel.markers import load_marker_model

    got = [client.label(c, MOTION, vertical_axis=axis, marker_model=LOWER) for c in clouds]
    assert {r.markers for r in got} == {tuple(load_marker_model(LOWER).markers)}
    right = np.mean([np.array_equal(r.marker_candidate, t) for r, t in zip(got, truth, strict=True)])
    assert right >= 0.9, right  # a training subject's other trial: the model knows these markers
    resp = client.stub.LabelFrame(pb2.LabelFrameRequest(motion=MOTION, marker_model=LOWER,
                                                        cloud=cloud_pb(clouds[0], axis)))
    assert (resp.model.version, resp.model.marker_model, list(resp.model.aliases)) == ("2", LOWER, [])
    resp = client.stub.LabelFrame(pb2.LabelFrameRequest(motion=MOTION, cloud=cloud_pb(clouds[0], axis)))
    assert (resp.model.version, resp.model.marker_model) == ("1", "helen-hayes-15")
    resp = client.stub.LabelFrame(pb2.LabelFrameRequest(motion=MOTION, marker_model="helen-hayes-15",
                                                        cloud=cloud_pb(clouds[0], axis)))
    assert (resp.model.version, list(resp.model.aliases)) == ("1", ["production"])


def test_a_marker_model_the_motion_has_no_model_for_is_not_found(server, frames):
    _srv, client = server
    clouds, axis, _truth = frames
    code, details = _code(lambda: client.label(clouds[0], MOTION, vertical_axis=axis,
                                               marker_model="my-lab-62"))
    assert code == grpc.StatusCode.NOT_FOUND
    assert "no model for marker model 'my-lab-62'" in details and f"helen-hayes-15, {LOWER}" in details
    code, details = _code(lambda: client.label(clouds[0], MOTION, version="1", vertical_axis=axis,
                                               marker_model=LOWER))
    assert code == grpc.StatusCode.NOT_FOUND and "is for marker model helen-hayes-15" in details
    code, _ = _code(lambda: list(client.stream(clouds[:2], MOTION, vertical_axis=axis,
                                               marker_model="my-lab-62")))
    assert code == grpc.StatusCode.NOT_FOUND
    code, _ = _code(lambda: client.label(clouds[0], "running", vertical_axis=axis, marker_model=LOWER))
    assert code == grpc.StatusCode.NOT_FOUND


def test_stream_pins_the_marker_models_model(server, frames):
    _srv, client = server
    clouds, axis, truth = frames
    results = list(client.stream(clouds, MOTION, vertical_axis=axis, marker_model=LOWER))
    assert len(results) == len(clouds) and len(results[0].markers) == 16
    right = np.mean([np.array_equal(r.marker_candidate, t) for r, t in zip(results, truth, strict=True)])
    assert right >= 0.9, right

    def switching():
        yield pb2.StreamLabelsRequest(motion=MOTION, marker_model=LOWER, cloud=cloud_pb(clouds[0], axis))
        yield pb2.StreamLabelsRequest(frame_index=1, marker_model="helen-hayes-15",
                                      cloud=cloud_pb(clouds[1], axis))

    code, details = _code(lambda: list(client.stub.StreamLabels(switching())))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "frame 1" in details


def test_list_models_names_each_versions_marker_model(server):
    _srv, client = server
    listed = {(m.version, m.marker_model) for m in client.list_models(MOTION)}
    assert listed == {("1", "helen-hayes-15"), ("2", LOWER)}


def test_a_models_folder_resolves_marker_models_by_asking_its_files(tmp_path, small_model_path, lower_model):
    """A server without a store (a lab PC): the folder's files are the record."""
    from mocaplabel import model_io
    from services.rpc.sources import FolderSource, UnknownMarkerModelError, UnknownVersionError

    (tmp_path / MOTION).mkdir()
    (tmp_path / MOTION / "1.model").write_bytes(small_model_path.read_bytes())
    model_io.save(lower_model, tmp_path / MOTION / "2.model")
    model_io.save(lower_model, tmp_path / MOTION / "10.model")
    (tmp_path / MOTION / "production").write_text("1")
    source = FolderSource(tmp_path)
    assert source.resolve_marker_model(MOTION, "helen-hayes-15") == "1"
    assert source.resolve_marker_model(MOTION, LOWER) == "10"  # the newest, by number
    assert source.resolve_marker_model(MOTION, LOWER, "2") == "2"
    with pytest.raises(UnknownVersionError, match="is for marker model plug-in-gait-lower-16"):
        source.resolve_marker_model(MOTION, "helen-hayes-15", "2")
    with pytest.raises(UnknownMarkerModelError, match=f"has models for: helen-hayes-15, {LOWER}"):
        source.resolve_marker_model(MOTION, "my-lab-62")


def test_folder_and_store_sources_agree_on_named_versions_and_lab_calibrations(tmp_path, small_model_path,
                                                                               lower_model):
    """The same three versions in a folder and in a store: 1 Helen Hayes (production), 2 lower body, 3 a
    lower-body lab calibration of one clinic (as workers/calibrate.py records it). Both sources pick 2
    for the lower body, honour a named version or refuse it (NOT_FOUND), never fall back to 3."""
    from mocaplabel import model_io
    from mocaplabel.errors import NotFoundError
    from models_store import open_store
    from services.rpc.sources import FolderSource, StoreSource, UnknownMarkerModelError, UnknownVersionError

    lab = model_io.loads(model_io.dumps(lower_model))
    lineage = {"clinic": "clinic-a", "trial_ids": ["t1"], "base_version": 2}
    lab.meta["lab_calibration"] = dict(lineage)
    folder = tmp_path / "models" / MOTION
    folder.mkdir(parents=True)
    (folder / "1.model").write_bytes(small_model_path.read_bytes())
    model_io.save(lower_model, folder / "2.model")
    model_io.save(lab, folder / "3.model")
    (folder / "production").write_text("1")
    url = f"sqlite:///{tmp_path / 'store.db'}"
    store = open_store(url, install_default=False)
    store.models.register(MOTION, small_model_path.read_bytes(), marker_model="helen-hayes-15",
                          alias="production")
    store.models.register(MOTION, model_io.dumps(lower_model), marker_model=LOWER)
    store.models.register(MOTION, model_io.dumps(lab), marker_model=LOWER, alias="candidate",
                          parent_version=2, params={"lab_calibration": lineage})
    sources = (FolderSource(tmp_path / "models"), StoreSource(url))
    for source in sources:
        assert source.resolve_marker_model(MOTION, LOWER) == "2", source
        assert source.resolve_marker_model(MOTION, LOWER, "3") == "3", source  # named: honoured
        with pytest.raises(UnknownVersionError, match="version 2 is for marker model plug-in-gait-lower-16"):
            source.resolve_marker_model(MOTION, "helen-hayes-15", "2")
        for ref in ("candidate", "9"):  # the store's alias is no gRPC version (as without marker_model)
            with pytest.raises(NotFoundError):
                source.resolve_marker_model(MOTION, LOWER, ref)
    (folder / "2.model").unlink()
    store.models.delete(MOTION, 2)
    for source in sources:
        with pytest.raises(UnknownMarkerModelError, match="lab calibration") as exc:
            source.resolve_marker_model(MOTION, LOWER)
        assert re.search(r"has models for: helen-hayes-15[;)]", str(exc.value)), (source, exc.value)
