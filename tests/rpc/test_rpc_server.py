"""gRPC server process: status codes, limits, health, reflection, and the shape of the proto.

These tests need no labelling model: every refusal here happens before the solver is reached. Labelling
behaviour (labels, order, promotion mid-stream) is in test_rpc_labelling.py with a trained model.
"""

from __future__ import annotations

import grpc
import numpy as np
import pytest
from click.testing import CliRunner
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha.proto_reflection_descriptor_database import ProtoReflectionDescriptorDatabase

from services.rpc.client import Labeller, cloud_pb
from services.rpc.process import ServerProcess
from services.rpc.stubs import SERVICE_NAME, pb2

MAX_BYTES = 64 * 1024


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    models = tmp_path_factory.mktemp("models")
    (models / "gait").mkdir()  # a motion with no version promoted
    with ServerProcess(
        ["--models-dir", str(models), "--engine", "thread", "--max-message-bytes", str(MAX_BYTES)]
    ) as srv:
        yield srv


@pytest.fixture()
def labeller(server):
    with Labeller(server.target, api_key=server.key) as client:
        yield client


def _code(call) -> tuple[grpc.StatusCode, str]:
    with pytest.raises(grpc.RpcError) as info:
        call()
    return info.value.code(), info.value.details()


CLOUD = np.array([[0.0, 0.0, 900.0], [100.0, 0.0, 900.0], [0.0, 100.0, 500.0]])


def test_unknown_motion_is_not_found(labeller):
    code, details = _code(lambda: labeller.label(CLOUD, motion="juggling"))
    assert code == grpc.StatusCode.NOT_FOUND
    assert "juggling" in details and "gait" in details  # says what exists


def test_motion_without_production_is_failed_precondition(labeller):
    code, details = _code(lambda: labeller.label(CLOUD, motion="gait"))
    assert code == grpc.StatusCode.FAILED_PRECONDITION
    assert "promote" in details


def test_unknown_version_is_not_found(labeller):
    code, _ = _code(lambda: labeller.label(CLOUD, motion="gait", version="7"))
    assert code == grpc.StatusCode.NOT_FOUND


@pytest.mark.parametrize(
    ("xyz", "needle"),
    [
        ([0.0, 1.0, float("nan")], "NaN"),
        ([0.0, 1.0, float("inf")], "NaN or infinity"),
        ([0.0, 1.0], "multiple of 3"),
        ([1.0] * (3 * 300), "limit"),
    ],
)
def test_bad_frames_are_invalid_argument(labeller, xyz, needle):
    req = pb2.LabelFrameRequest(motion="gait", cloud=pb2.Cloud(xyz=xyz))
    code, details = _code(lambda: labeller.stub.LabelFrame(req))
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    assert needle in details


def test_bad_axis_is_invalid_argument(labeller):
    req = pb2.LabelFrameRequest(motion="gait", cloud=pb2.Cloud(xyz=CLOUD.ravel().tolist(), vertical_axis=9))
    code, _ = _code(lambda: labeller.stub.LabelFrame(req))
    assert code == grpc.StatusCode.INVALID_ARGUMENT


def test_stream_statuses_come_from_the_first_request(labeller):
    code, _ = _code(lambda: list(labeller.stream([CLOUD, CLOUD], motion="gait")))
    assert code == grpc.StatusCode.FAILED_PRECONDITION
    code, _ = _code(lambda: list(labeller.stream([CLOUD], motion="juggling")))
    assert code == grpc.StatusCode.NOT_FOUND


def test_message_over_the_limit_is_refused(labeller):
    req = pb2.LabelFrameRequest(motion="gait", cloud=pb2.Cloud(xyz=[1.0] * (MAX_BYTES // 8 + 10)))
    code, _ = _code(lambda: labeller.stub.LabelFrame(req))
    assert code == grpc.StatusCode.RESOURCE_EXHAUSTED


class _Context:
    def __init__(self, remaining: float | None) -> None:
        self.remaining = remaining

    def time_remaining(self) -> float | None:
        return self.remaining


@pytest.mark.parametrize("remaining", [0.0, -0.5])
def test_a_passed_deadline_is_refused_before_any_work(remaining):
    from services.rpc.server import _Abort, _check_deadline

    with pytest.raises(_Abort) as err:
        _check_deadline(_Context(remaining))
    assert err.value.code == grpc.StatusCode.DEADLINE_EXCEEDED
    _check_deadline(_Context(None))  # no deadline set
    _check_deadline(_Context(0.5))


def test_expired_deadline_is_deadline_exceeded(labeller):
    """gRPC deadlines have millisecond resolution: a 1 µs timeout (even timeout=0) reaches a handler with
    0-3 ms left (measured on this machine), so such a call may legitimately be answered before its
    deadline (here: nothing is promoted). What must hold over many calls: each ends in DEADLINE_EXCEEDED
    or the answer the server owes in time, never another error; the server's own check is tested above."""
    req = pb2.LabelFrameRequest(motion="gait", cloud=cloud_pb(CLOUD))
    codes = {_code(lambda: labeller.stub.LabelFrame(req, timeout=1e-6))[0] for _ in range(50)}
    assert codes <= {grpc.StatusCode.DEADLINE_EXCEEDED, grpc.StatusCode.FAILED_PRECONDITION}


def test_list_models(labeller):
    assert labeller.list_models() == []
    code, _ = _code(lambda: labeller.list_models("juggling"))
    assert code == grpc.StatusCode.NOT_FOUND


def test_health_answers_serving(server):
    with grpc.insecure_channel(server.target) as channel:
        stub = health_pb2_grpc.HealthStub(channel)
        for service in ("", SERVICE_NAME):
            resp = stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=5)
            assert resp.status == health_pb2.HealthCheckResponse.SERVING
        with pytest.raises(grpc.RpcError) as info:
            stub.Check(health_pb2.HealthCheckRequest(service="no.such.Service"), timeout=5)
        assert info.value.code() == grpc.StatusCode.NOT_FOUND


def test_reflection_lists_and_describes_the_service(server):
    with grpc.insecure_channel(server.target) as channel:
        db = ProtoReflectionDescriptorDatabase(channel)
        services = set(db.get_services())
        assert {SERVICE_NAME, "grpc.health.v1.Health"} <= services
        file = db.FindFileContainingSymbol(SERVICE_NAME)
        assert file.name == "mocaplabel/v1/labelling.proto"
        assert {m.name for m in file.service[0].method} == {
            "LabelFrame",
            "StreamLabels",
            "LabelFrame2D",
            "ListModels",
        }


def test_port_in_use_fails_loudly(server):
    with pytest.raises(RuntimeError, match="port in use"):
        ServerProcess(["--models-dir", "/nonexistent", "--port", str(server.port)], start_timeout=30).start()


def test_sigterm_stops_the_server_cleanly(tmp_path):
    (tmp_path / "gait").mkdir()
    srv = ServerProcess(["--models-dir", str(tmp_path), "--engine", "process", "--workers", "1"]).start()
    assert srv.stop() == 0, srv.log()


def test_cli_registers_rpc():
    from apps.cli import main

    result = CliRunner().invoke(main, ["rpc", "--help"])
    assert result.exit_code == 0
    assert "--port" in result.output


def test_proto_follows_buf_style():
    file = pb2.DESCRIPTOR
    assert file.package == "mocaplabel.v1" and file.name == "mocaplabel/v1/labelling.proto"
    service = file.services_by_name["LabellingService"]
    for method in service.methods:
        assert method.input_type.name == f"{method.name}Request"
        assert method.output_type.name == f"{method.name}Response"
    for enum in file.enum_types_by_name.values():
        prefix = "".join("_" + c if c.isupper() else c for c in enum.name).lstrip("_").upper()
        assert enum.values[0].name == f"{prefix}_UNSPECIFIED" and enum.values[0].number == 0
        assert all(v.name.startswith(prefix + "_") for v in enum.values)


def test_stubs_are_generated_from_this_proto():
    from services.rpc import stubs

    assert stubs.GEN.is_dir() and stubs._STAMP.read_text() == stubs._fingerprint()
    assert "from . import labelling_pb2" in (stubs.GEN / "mocaplabel/v1/labelling_pb2_grpc.py").read_text()


@pytest.mark.parametrize("version", ["7", "candidate"])
def test_process_engine_unknown_version_is_not_found_without_a_traceback(tmp_path, version):
    """The default engine loads in a worker process: its refusals must arrive as the same statuses,
    and no Python traceback may cross the wire."""
    (tmp_path / "gait").mkdir()
    with ServerProcess(["--models-dir", str(tmp_path), "--engine", "process", "--workers", "1"]) as srv, \
            Labeller(srv.target, api_key=srv.key) as client:
        code, details = _code(lambda: client.label(CLOUD, motion="gait", version=version))
    assert code == grpc.StatusCode.NOT_FOUND, details
    assert "Traceback" not in details


def test_not_found_is_one_family(tmp_path):
    """What a gRPC request can name and miss (motion, version, calibration) is the core's NotFoundError,
    which the server maps once to NOT_FOUND."""
    from mocaplabel.errors import NotFoundError
    from services.rpc.sources import FolderSource
    from services.rpc.twod import UnknownCalibrationError

    (tmp_path / "gait").mkdir()
    source = FolderSource(tmp_path)
    with pytest.raises(NotFoundError, match="unknown motion 'juggling'"):
        source.versions("juggling")
    with pytest.raises(NotFoundError, match="gait has no version '7'"):
        source.load("gait", "7")
    assert issubclass(UnknownCalibrationError, NotFoundError)
