"""gRPC labelling with trained models on real walkNorm frames, against a real server process.

Two models are trained on different subjects so that a promotion is visible in the labels. Every label the
server returns is compared with the labelling the same model computes in this process.
"""

from __future__ import annotations

import os
import queue
import signal
import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest

from services.rpc.client import Labeller, cloud_pb
from services.rpc.process import ServerProcess
from services.rpc.stubs import pb2
from tests.conftest import trained_model_bytes, walknorm_trial

MOTION = "gait"
TRAIN_A = ("walkNorm_NP1002a07.c3d", "walkNorm_NP1003a09.c3d")
TRAIN_B = ("walkNorm_NP1004a05.c3d", "walkNorm_NP1005a05.c3d")
# Not held out: these tests check the transport, so the frames are ones both models label (differently).
TEST_TRIAL = "walkNorm_NP1004a06.c3d"


# -- models and frames (trained once per session) ---------------------------------------------------------


def _read(name: str):
    return walknorm_trial(name)


@pytest.fixture(scope="session")
def model_bytes() -> dict[str, bytes]:
    return {"1": trained_model_bytes(TRAIN_A), "2": trained_model_bytes(TRAIN_B)}


@pytest.fixture(scope="session")
def models(model_bytes):
    from mocaplabel import model_io

    return {v: model_io.loads(b) for v, b in model_bytes.items()}


@pytest.fixture(scope="session")
def frames(models) -> tuple[list[np.ndarray], int]:
    """Clouds in the file's axes: 200 with 2 ghosts, then 200 with 4 markers hidden and 2 ghosts."""
    from mocaplabel.corruption import corrupt

    pts, vertical = models["1"].marker_model.extract(_read(TEST_TRIAL))
    full = pts[np.isfinite(pts).all(axis=(1, 2))]
    rng = np.random.default_rng(3)
    clouds = []
    for part, occluded in ((full[:200], 0), (full[200:400], 4)):
        batch = corrupt(part, rng, n_occluded=occluded, n_ghosts=2)
        clouds += [batch.frame(f) for f in range(batch.n_frames)]
    return clouds, int(vertical)


def _pipeline(model, clouds, axis) -> np.ndarray:
    """(T, n_markers) candidate of each marker per frame, by ``Labeller.label_trial`` (what the CLI runs):
    the clouds become a trial whose channels are the candidates, NaN-padded at the end."""
    from mocaplabel.labelling import Labeller
    from mocaplabel.trial import Trial

    width = max(len(c) for c in clouds)
    points = np.full((len(clouds), width, 3), np.nan)
    for t, cloud in enumerate(clouds):
        points[t, : len(cloud)] = cloud
    trial = Trial(tuple(f"C{i}" for i in range(width)), points, rate=150.0, vertical_axis=axis)
    return Labeller(model).label_trial(trial).assignment


def _local(model, clouds, axis) -> list[np.ndarray]:
    from mocaplabel.labelling import Labeller

    labeller = Labeller(model)
    return [labeller.label_frame(c, vertical_axis=axis).marker_of_candidates(len(c)) for c in clouds]


@pytest.fixture(scope="session")
def expected(models, frames):
    clouds, axis = frames
    return {v: _local(m, clouds, axis) for v, m in models.items()}


def _promote(folder: Path, version: str) -> None:
    tmp = folder / MOTION / ".production.tmp"
    tmp.write_text(version)
    tmp.replace(folder / MOTION / "production")


def _models_folder(folder: Path, model_bytes: dict[str, bytes]) -> Path:
    """A models folder with versions 1 and 2 of MOTION, version 1 in production."""
    (folder / MOTION).mkdir()
    for version, data in model_bytes.items():
        (folder / MOTION / f"{version}.model").write_bytes(data)
    _promote(folder, "1")
    return folder


@pytest.fixture()
def model_dir(tmp_path, model_bytes) -> Path:
    """A models folder of this test's own: the test may promote, add or break versions in it."""
    return _models_folder(tmp_path, model_bytes)


@pytest.fixture(scope="module")
def shared_server(tmp_path_factory, model_bytes):
    """One server (2 worker processes) on a models folder no test changes, for the tests that only send
    frames through it: a server start-up (it loads and warms every model) was most of each one's time."""
    folder = _models_folder(tmp_path_factory.mktemp("shared-models"), model_bytes)
    with _server(folder, "--workers", "2") as srv:
        yield srv


def _server(model_dir: Path, *extra: str) -> ServerProcess:
    return ServerProcess(["--models-dir", str(model_dir), "--poll-interval", "0.2", *extra])


def _wait_version(labeller: Labeller, cloud, axis, version: str, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while labeller.label(cloud, MOTION, vertical_axis=axis).version != version:
        assert time.monotonic() < deadline, f"production never became version {version}"
        time.sleep(0.05)


# -- tests ------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("engine", ["process", "thread", "inline"])
def test_unary_labels_equal_local_labelling(model_dir, frames, expected, engine):
    clouds, axis = frames
    with _server(model_dir, "--engine", engine) as srv, Labeller(srv.target, api_key=srv.key) as labeller:
        for i in range(0, len(clouds), 7):
            result = labeller.label(clouds[i], MOTION, vertical_axis=axis)
            assert result.version == "1" and result.motion == MOTION
            np.testing.assert_array_equal(result.candidate_marker, expected["1"][i])
            # the per-marker view is the same labelling read the other way
            assigned = result.marker_candidate >= 0
            np.testing.assert_array_equal(
                result.candidate_marker[result.marker_candidate[assigned]], np.flatnonzero(assigned)
            )
            np.testing.assert_array_equal(result.occluded_markers, np.flatnonzero(~assigned))
            assert np.all(result.confidence[~assigned] == 0)
            assert np.all((result.confidence >= 0) & (result.confidence <= 1))
            assert len(result.markers) == len(result.marker_candidate)


def _lag_report(path: Path) -> dict:
    import json

    return json.loads(path.read_text())


def test_inline_engine_hands_clouds_over_its_limit_to_the_workers(model_dir, frames, expected, tmp_path):
    """--inline-extra-candidates 0: the 17-candidate frames (15 markers + 2 ghosts) go to the worker, the
    13-candidate ones (4 hidden + 2 ghosts) are labelled on the loop; both paths label as the model does."""
    clouds, axis = frames
    sizes = np.array([len(c) for c in clouds])
    assert (sizes > 15).any() and (sizes <= 15).any()
    report = tmp_path / "lag.json"
    # no time budget: on a loaded machine the 13-candidate frames can exceed the default --inline-max-ms
    # and move off the loop too (the next test covers that rule); here only the size rule may act
    args = ("--engine", "inline", "--inline-extra-candidates", "0", "--inline-max-ms", "1e9")
    args += ("--workers", "1", "--lag-report", str(report))
    with _server(model_dir, *args) as srv, Labeller(srv.target, api_key=srv.key) as labeller:
        picked = range(0, len(clouds), 5)
        for i in picked:
            np.testing.assert_array_equal(
                labeller.label(clouds[i], MOTION, vertical_axis=axis).candidate_marker, expected["1"][i]
            )
        results = list(labeller.stream(clouds, MOTION, vertical_axis=axis))
        assert [r.frame_index for r in results] == list(range(len(clouds)))
        for r, e in zip(results, expected["1"], strict=True):
            np.testing.assert_array_equal(r.candidate_marker, e)
    counts = _lag_report(report)
    sent = np.concatenate([sizes[list(picked)], sizes])
    assert counts["inline_frames"] == int((sent <= 15).sum())
    assert counts["fallback_frames"] == int((sent > 15).sum())


def test_inline_engine_moves_a_slow_cloud_size_off_the_loop(model_dir, frames, expected, tmp_path):
    """Three frames over --inline-max-ms send clouds of their size and larger to the worker from then on."""
    clouds, axis = frames
    report = tmp_path / "lag.json"
    args = ("--engine", "inline", "--inline-max-ms", "1e-6", "--workers", "1", "--lag-report", str(report))
    small = [i for i, c in enumerate(clouds) if len(c) == 13][:20]
    with _server(model_dir, *args) as srv, Labeller(srv.target, api_key=srv.key) as labeller:
        for i in small:
            np.testing.assert_array_equal(
                labeller.label(clouds[i], MOTION, vertical_axis=axis).candidate_marker, expected["1"][i]
            )
        assert "clouds of 13 or more candidates of this model now go to the ProcessEngine" in srv.log()
    counts = _lag_report(report)
    assert counts["inline_frames"] == 3 and counts["fallback_frames"] == len(small) - 3


def test_stream_preserves_order_and_labels_identical_to_the_cli_pipeline(models, shared_server, frames,
                                                                         expected):
    clouds, axis = frames
    srv = shared_server
    with Labeller(srv.target, api_key=srv.key) as labeller:
        results = list(labeller.stream(clouds, MOTION, vertical_axis=axis))
    assert [r.frame_index for r in results] == list(range(len(clouds)))
    for r, e in zip(results, expected["1"], strict=True):
        np.testing.assert_array_equal(r.candidate_marker, e)
    cli = _pipeline(models["1"], clouds, axis)
    np.testing.assert_array_equal(np.stack([r.marker_candidate for r in results]), cli)
    assert (cli >= 0).any(), "the model labels nothing here: the comparison would prove little"


def test_stream_bad_frame_is_invalid_argument_after_the_good_ones(shared_server, frames, expected):
    clouds, axis = frames
    bad = 5

    def requests():
        for i in range(10):
            xyz = [1.0, float("nan"), 2.0] if i == bad else clouds[i].ravel().tolist()
            yield pb2.StreamLabelsRequest(
                motion=MOTION if i == 0 else "",
                frame_index=i,
                cloud=pb2.Cloud(xyz=xyz, vertical_axis=axis + 1),
            )

    srv = shared_server
    with Labeller(srv.target, api_key=srv.key) as labeller:
        got = []
        with pytest.raises(grpc.RpcError) as info:
            for resp in labeller.stub.StreamLabels(requests()):
                got.append(resp.frame_index)
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert f"frame {bad}" in info.value.details()
        assert got == list(range(len(got))) and len(got) <= bad
        # and a stream may not switch model midway
        switch = iter(
            [
                pb2.StreamLabelsRequest(motion=MOTION, frame_index=0, cloud=cloud_pb(clouds[0], axis)),
                pb2.StreamLabelsRequest(
                    motion=MOTION, model_version="2", frame_index=1, cloud=cloud_pb(clouds[1], axis)
                ),
            ]
        )
        with pytest.raises(grpc.RpcError) as info:
            list(labeller.stub.StreamLabels(switch))
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT


def test_promotion_mid_stream_keeps_the_open_stream_on_its_model(model_dir, frames, expected):
    clouds, axis = frames
    assert any(not np.array_equal(a, b) for a, b in zip(expected["1"], expected["2"], strict=True)), (
        "the two models label these frames identically: the test could not see a swap"
    )
    half = len(clouds) // 2
    outbox: queue.Queue = queue.Queue()

    def requests():
        i = 0
        while (cloud := outbox.get()) is not None:
            yield pb2.StreamLabelsRequest(
                motion=MOTION if i == 0 else "", frame_index=i, cloud=cloud_pb(cloud, axis)
            )
            i += 1

    with (
        _server(model_dir) as srv,
        Labeller(srv.target, api_key=srv.key) as labeller,
        Labeller(srv.target, api_key=srv.key) as other,
    ):
        responses = labeller.stub.StreamLabels(requests())
        got = []
        for cloud in clouds[:half]:
            outbox.put(cloud)
            got.append(next(responses))
        assert got[0].model.version == "1"

        _promote(model_dir, "2")
        _wait_version(other, clouds[0], axis, "2")  # the server has swapped: new calls get version 2

        for cloud in clouds[half:]:
            outbox.put(cloud)
            got.append(next(responses))
        outbox.put(None)
        assert list(responses) == []

        assert [r.frame_index for r in got] == list(range(len(clouds)))
        for r, e in zip(got, expected["1"], strict=True):
            np.testing.assert_array_equal(np.asarray(r.labels.candidate_marker), e)
        # a stream opened after the swap uses the new model
        after = list(other.stream(clouds[:50], MOTION, vertical_axis=axis))
        assert after[0].version == "2"
        for r, e in zip(after, expected["2"][:50], strict=True):
            np.testing.assert_array_equal(r.candidate_marker, e)
        # and a pinned version is served on request
        pinned = other.label(clouds[0], MOTION, version="1", vertical_axis=axis)
        assert pinned.version == "1"
        np.testing.assert_array_equal(pinned.candidate_marker, expected["1"][0])


def test_corrupt_promoted_model_keeps_the_previous_one_serving(model_dir, frames, expected):
    clouds, axis = frames
    (model_dir / MOTION / "3.model").write_bytes(b"this is not a model")
    with _server(model_dir) as srv, Labeller(srv.target, api_key=srv.key) as labeller:
        _promote(model_dir, "3")
        deadline = time.monotonic() + 30
        while "cannot load gait version 3" not in srv.log():
            assert time.monotonic() < deadline, srv.log()
            time.sleep(0.1)
        result = labeller.label(clouds[0], MOTION, vertical_axis=axis)
        assert result.version == "1"
        np.testing.assert_array_equal(result.candidate_marker, expected["1"][0])


def test_killed_worker_is_replaced(model_dir, frames, expected):
    clouds, axis = frames
    with _server(model_dir, "--workers", "1") as srv, Labeller(srv.target, api_key=srv.key) as labeller:
        labeller.label(clouds[0], MOTION, vertical_axis=axis)
        children = _worker_pids(srv.proc.pid)
        assert children
        for pid in children:
            os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 60
        while True:
            try:
                result = labeller.label(clouds[1], MOTION, vertical_axis=axis)
                break
            except grpc.RpcError as exc:
                assert exc.code() == grpc.StatusCode.UNAVAILABLE, exc.details()
                assert time.monotonic() < deadline, "the worker was never replaced"
                time.sleep(0.2)
        np.testing.assert_array_equal(result.candidate_marker, expected["1"][1])
        assert set(_worker_pids(srv.proc.pid)).isdisjoint(children)


def _worker_pids(server_pid: int) -> list[int]:
    children = Path(f"/proc/{server_pid}/task/{server_pid}/children").read_text().split()
    return [int(pid) for pid in children if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()]


def test_many_concurrent_streams_each_keep_their_order(shared_server, frames, expected):
    clouds, axis = frames
    n = 120
    errors: list[BaseException] = []

    def one(k: int) -> None:
        try:
            with Labeller(srv.target, api_key=srv.key) as labeller:
                # each stream sends its own slice so an interleaving bug would show as wrong labels
                mine = clouds[k * 30 : k * 30 + n]
                res = list(labeller.stream(mine, MOTION, vertical_axis=axis))
                assert [r.frame_index for r in res] == list(range(len(mine)))
                for r, e in zip(res, expected["1"][k * 30 : k * 30 + n], strict=True):
                    np.testing.assert_array_equal(r.candidate_marker, e)
        except BaseException as exc:
            errors.append(exc)

    srv = shared_server
    threads = [threading.Thread(target=one, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors


@pytest.mark.services
def test_store_backed_server_follows_promote_and_rollback(model_bytes, frames, expected):
    from models_store import open_store
    from tests.support.store_schema import postgres_available, postgres_schema

    if not postgres_available():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail("PostgreSQL is not answering")
        pytest.skip("PostgreSQL is not answering")
    clouds, axis = frames
    with postgres_schema(prefix="rpc") as url:
        store = open_store(url, install_default=False)
        for version in ("1", "2"):
            mv = store.models.register(MOTION, model_bytes[version], marker_model="helen-hayes-15")
            assert str(mv.version) == version
        store.models.promote(MOTION, 1)
        with (
            ServerProcess(["--store", url, "--poll-interval", "0.2"]) as srv,
            Labeller(srv.target, api_key=srv.key) as labeller,
        ):
            result = labeller.label(clouds[0], MOTION, vertical_axis=axis)
            assert result.version == "1"
            np.testing.assert_array_equal(result.candidate_marker, expected["1"][0])
            listed = {(m.version, tuple(m.aliases)) for m in labeller.list_models(MOTION)}
            assert listed == {("1", ("production",)), ("2", ())}

            store.models.promote(MOTION, 2)
            _wait_version(labeller, clouds[0], axis, "2")
            results = list(labeller.stream(clouds[:60], MOTION, vertical_axis=axis))
            assert {r.version for r in results} == {"2"}
            for r, e in zip(results, expected["2"], strict=False):
                np.testing.assert_array_equal(r.candidate_marker, e)

            store.models.rollback(MOTION)
            _wait_version(labeller, clouds[0], axis, "1")
            # the previous production stays loaded a while, so the rollback swapped it back without a reload
            assert srv.log().count("loaded gait version 1 ") == 1, srv.log()


@pytest.fixture(scope="session")
def rig(models):
    """A simulated 6-camera ring around real walkNorm frames: calibration and 2D blobs per frame."""
    from mocaplabel import cameras

    pts, vertical = models["1"].marker_model.extract(_read(TEST_TRIAL))
    pts = pts[np.isfinite(pts).all(axis=(1, 2))][:12]
    group = cameras.rig_for_trial(pts, vertical_axis=vertical)
    frames2d = cameras.simulate_capture(pts, group, seed=1)
    return group, frames2d, int(vertical)


def _request_2d(group, blobs, axis, calibration) -> object:
    return pb2.LabelFrame2DRequest(
        motion=MOTION,
        calibration=calibration,
        cameras=[
            pb2.CameraCentroids(camera=name, uv=b.ravel().tolist())
            for name, b in zip(group.names, blobs, strict=True)
        ],
        vertical_axis=axis + 1,
    )


def test_label_frame_2d_named_and_inline_calibration(model_dir, models, rig, tmp_path):
    from mocaplabel import cameras

    group, frames2d, axis = rig
    cal_dir = tmp_path / "calibrations"
    cal_dir.mkdir()
    cameras.write_calibration(group, cal_dir / "lab.json")
    inline = (cal_dir / "lab.json").read_bytes()
    with (
        _server(model_dir, "--calibrations-dir", str(cal_dir)) as srv,
        Labeller(srv.target, api_key=srv.key) as labeller,
    ):
        for t in range(frames2d.n_frames):
            blobs = frames2d.frame(t)
            local_cloud = np.asarray(cameras.reconstruct([blobs], group)[0]).reshape(-1, 3)
            for ref in (pb2.CalibrationRef(name="lab"), pb2.CalibrationRef(inline_file=inline)):
                resp = labeller.stub.LabelFrame2D(_request_2d(group, blobs, axis, ref))
                cloud = np.asarray(resp.cloud.xyz).reshape(-1, 3)
                np.testing.assert_allclose(cloud, local_cloud, atol=1e-9)
                want = _local(models["1"], [cloud], axis)[0]
                np.testing.assert_array_equal(np.asarray(resp.labels.candidate_marker), want)
                assert resp.model.version == "1"

        blobs = frames2d.frame(0)
        for ref, code in (
            (pb2.CalibrationRef(name="elsewhere"), grpc.StatusCode.NOT_FOUND),
            (
                pb2.CalibrationRef(inline_file=b'{"format": "mocaplabel-calibration"'),
                grpc.StatusCode.INVALID_ARGUMENT,
            ),
            (pb2.CalibrationRef(), grpc.StatusCode.INVALID_ARGUMENT),
        ):
            with pytest.raises(grpc.RpcError) as info:
                labeller.stub.LabelFrame2D(_request_2d(group, blobs, axis, ref))
            assert info.value.code() == code, info.value.details()
        bad = _request_2d(group, blobs, axis, pb2.CalibrationRef(name="lab"))
        bad.cameras[0].camera = "no-such-camera"
        with pytest.raises(grpc.RpcError) as info:
            labeller.stub.LabelFrame2D(bad)
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "no-such-camera" in info.value.details()
