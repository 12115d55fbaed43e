"""Attacks on the gRPC server process: calls without a key or with a revoked one, another clinic's
calibration, garbage bytes mid-stream, an out-of-range version, and plaintext against a TLS server."""

from __future__ import annotations

import datetime
import ipaddress

import grpc
import numpy as np
import pytest

from models_store.store import open_store
from services.rpc.client import Labeller, cloud_pb
from services.rpc.process import ServerProcess
from services.rpc.stubs import SERVICE_NAME, pb2
from tests.conftest import data_path
from tests.support.store_schema import postgres_available, postgres_schema

GAIT_TRIAL = ("gait-walknorm", "walkNorm_NP1022a05.c3d")
STREAM = f"/{SERVICE_NAME}/StreamLabels"
UNARY = f"/{SERVICE_NAME}/LabelFrame"


@pytest.fixture(scope="module")
def shipped_model():
    from models_store.default import default_model_files

    return default_model_files("gait")[0]


@pytest.fixture(scope="module")
def rig(shipped_model):
    """A real frame of a held-out trial and a simulated 6-camera ring filming it (2D blobs)."""
    from mocaplabel import cameras, model_io
    from mocaplabel.io import read_trial

    model = model_io.load(shipped_model)
    pts, vertical = model.marker_model.extract(read_trial(data_path(*GAIT_TRIAL)))
    pts = pts[np.isfinite(pts).all(axis=(1, 2))][:3]
    group = cameras.rig_for_trial(pts, vertical_axis=vertical)
    return pts, int(vertical), group, cameras.simulate_capture(pts, group, seed=1)


@pytest.fixture(scope="module")
def server(tmp_path_factory, shipped_model, rig):
    """A folder-backed server whose calibrations folder holds clinic A's own rig calibration."""
    from mocaplabel import cameras

    root = tmp_path_factory.mktemp("rpc-security")
    (root / "models" / "gait").mkdir(parents=True)
    (root / "models" / "gait" / "1.model").write_bytes(shipped_model.read_bytes())
    (root / "models" / "gait" / "production").write_text("1")
    own = root / "calibrations" / "clinics" / "clinic-a"
    own.mkdir(parents=True)
    cameras.write_calibration(rig[2], own / "gait-lab-a.json")
    args = ["--models-dir", str(root / "models"), "--calibrations-dir", str(root / "calibrations"),
            "--engine", "thread"]
    with ServerProcess(args) as srv:
        keys = open_store(srv.keys_url, install_default=False).api_keys
        srv.clinic_keys = {c: keys.create(f"{c}-rpc", clinic=c)[1] for c in ("clinic-a", "clinic-b")}
        srv.key_store = keys
        yield srv


def _code(call) -> tuple[grpc.StatusCode, str]:
    with pytest.raises(grpc.RpcError) as info:
        call()
    return info.value.code(), info.value.details()


def test_every_call_without_a_valid_key_is_unauthenticated(server, rig):
    pts, axis, _group, _blobs = rig
    cloud = pts[0]
    for key in ("", "mcl_guessed-key"):
        with Labeller(server.target, api_key=key or None) as client:
            if not key:
                client.stub = client.stub.__class__(client.channel)  # no key even from the environment
            calls = {
                "LabelFrame": lambda c=client: c.label(cloud, motion="gait", vertical_axis=axis),
                "StreamLabels": lambda c=client: list(c.stream([cloud, cloud], motion="gait")),
                "ListModels": lambda c=client: c.list_models(),
                "LabelFrame2D": lambda c=client: c.stub.LabelFrame2D(pb2.LabelFrame2DRequest(motion="gait")),
            }
            for name, call in calls.items():
                code, details = _code(call)
                assert code == grpc.StatusCode.UNAUTHENTICATED, (name, key, code, details)
                assert "API key" in details
    # health stays open for probes
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    with grpc.insecure_channel(server.target) as ch:
        assert health_pb2_grpc.HealthStub(ch).Check(health_pb2.HealthCheckRequest()).status == 1


def test_a_clinic_key_labels_and_a_revoked_one_stops_within_seconds(server, rig):
    import time

    pts, axis, _group, _blobs = rig
    rec, key = server.key_store.create("leaver", clinic="clinic-a")
    with Labeller(server.target, api_key=key) as client:
        res = client.label(pts[0], motion="gait", vertical_axis=axis)
        assert (res.marker_candidate >= 0).sum() >= 13  # a real frame, labelled
        server.key_store.revoke(rec.id)
        deadline = time.monotonic() + 10  # keys are trusted for 5 s after a check
        while True:
            try:
                client.label(pts[0], motion="gait", vertical_axis=axis)
            except grpc.RpcError as exc:
                assert exc.code() == grpc.StatusCode.UNAUTHENTICATED
                break
            assert time.monotonic() < deadline, "revoked key still accepted after 10 s"
            time.sleep(0.5)


def _request_2d(group, blobs, axis, name):
    return pb2.LabelFrame2DRequest(
        motion="gait",
        calibration=pb2.CalibrationRef(name=name),
        cameras=[pb2.CameraCentroids(camera=c, uv=b.ravel().tolist()) for c, b in zip(group.names, blobs,
                                                                                       strict=True)],
        vertical_axis=axis + 1,
    )


def test_another_clinics_calibration_is_not_found_and_not_listed(server, rig):
    _pts, axis, group, frames2d = rig
    req = _request_2d(group, frames2d.frame(0), axis, "gait-lab-a")
    with Labeller(server.target, api_key=server.clinic_keys["clinic-a"]) as a:
        resp = a.stub.LabelFrame2D(req)
        assert len(resp.cloud.xyz) >= 13 * 3 and (np.asarray(resp.labels.marker_candidate) >= 0).sum() >= 13
    for key in (server.clinic_keys["clinic-b"], server.key):  # another clinic; an admin (no clinic)
        with Labeller(server.target, api_key=key) as other:
            code, details = _code(lambda o=other: o.stub.LabelFrame2D(req))
            assert code == grpc.StatusCode.NOT_FOUND and "gait-lab-a" in details
            assert "known: none" in details  # A's calibration names are not revealed either


def test_garbage_frames_are_invalid_argument_never_internal(server, rig):
    pts, axis, _group, _blobs = rig
    good = pb2.StreamLabelsRequest(motion="gait", frame_index=0, cloud=cloud_pb(pts[0], axis))
    with server.channel() as ch:
        md = (("authorization", f"Bearer {server.clinic_keys['clinic-a']}"),)
        stream = ch.stream_stream(STREAM, request_serializer=None,
                                  response_deserializer=pb2.StreamLabelsResponse.FromString)
        # a valid frame, then bytes no protobuf parser accepts (an unterminated length-delimited field)
        responses = stream(iter([good.SerializeToString(), b"\x0a\xff\xff\xff\xff\x0f"]), metadata=md,
                           timeout=60)
        got = []
        with pytest.raises(grpc.RpcError) as info:
            for resp in responses:
                got.append(resp)
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT, info.value.details()
        assert "DecodeError" in info.value.details() and len(got) <= 1
        unary = ch.unary_unary(UNARY, request_serializer=None,
                               response_deserializer=pb2.LabelFrameResponse.FromString)
        code, _details = _code(lambda: unary(b"\x1a\x05\x0a\xff\xff", metadata=md, timeout=60))
        assert code == grpc.StatusCode.INVALID_ARGUMENT


def test_out_of_range_version_on_postgres_is_not_found(rig):
    """The issue: model_version '99999999999' on the PostgreSQL store gave INTERNAL DataError."""
    if not postgres_available():
        pytest.skip("PostgreSQL is not answering on 127.0.0.1:5432")
    pts, axis, _group, _blobs = rig
    with postgres_schema() as url:
        open_store(url)  # migrated, with the shipped gait model in production
        with ServerProcess(["--store", url, "--engine", "thread"]) as srv, \
                Labeller(srv.target, api_key=srv.key) as client:
            for version in ("99999999999", "2147483648", "7"):
                code, details = _code(lambda v=version: client.label(pts[0], motion="gait", version=v,
                                                                     vertical_axis=axis))
                assert code == grpc.StatusCode.NOT_FOUND, (version, code, details)
                assert "DataError" not in details


def _self_signed(folder):
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (
        x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
        .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=1))
        .add_extension(x509.SubjectAlternativeName([x509.DNSName("localhost"),
                                                    x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
                       critical=False)
        .sign(key, hashes.SHA256())
    )
    cert_path, key_path = folder / "server.crt", folder / "server.key"
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return cert_path, key_path


def test_tls_from_settings_and_plaintext_is_refused(tmp_path, shipped_model, rig):
    pts, axis, _group, _blobs = rig
    (tmp_path / "models" / "gait").mkdir(parents=True)
    (tmp_path / "models" / "gait" / "1.model").write_bytes(shipped_model.read_bytes())
    (tmp_path / "models" / "gait" / "production").write_text("1")
    cert, key = _self_signed(tmp_path)
    env = {"MOCAPLABEL_RPC_TLS_CERT": str(cert), "MOCAPLABEL_RPC_TLS_KEY": str(key)}
    with ServerProcess(["--models-dir", str(tmp_path / "models"), "--engine", "thread"], env=env) as srv:
        with Labeller(srv.target, api_key=srv.key, root_certificates=cert.read_bytes()) as client:
            assert (client.label(pts[0], motion="gait", vertical_axis=axis).marker_candidate >= 0).sum() >= 13
        with Labeller(srv.target, api_key=srv.key) as plain:
            code, _details = _code(lambda: plain.label(pts[0], motion="gait", vertical_axis=axis, timeout=5))
            assert code in (grpc.StatusCode.UNAVAILABLE, grpc.StatusCode.DEADLINE_EXCEEDED)
