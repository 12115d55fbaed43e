"""Client helper: numpy in, numpy out, over one gRPC channel.

    with Labeller("127.0.0.1:50051") as labeller:
        result = labeller.label(cloud, motion="gait")           # one frame, unary
        for result in labeller.stream(clouds, motion="gait"):   # many frames, one stream, in order
            ...

Clouds are (m, 3) float arrays in mm; ``result.candidate_marker`` is (m,) marker index or -1, and
``result.markers`` names the markers.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import grpc
import numpy as np

from .stubs import pb2, pb2_grpc

_AXIS_PB = {0: pb2.AXIS_X, 1: pb2.AXIS_Y, 2: pb2.AXIS_Z}


@dataclass(frozen=True, eq=False)
class Result:
    """One labelled frame. Shapes: candidate_marker (m,), marker_candidate / confidence (n_markers,)."""

    frame_index: int
    candidate_marker: np.ndarray
    marker_candidate: np.ndarray
    confidence: np.ndarray
    occluded_markers: np.ndarray
    motion: str
    version: str
    markers: tuple[str, ...]
    adapted: bool = False  # streams with adapt_subject: checked against the person profiled so far

    def names(self) -> list[str | None]:
        """Marker name of each candidate (None for ghosts)."""
        return [self.markers[i] if i >= 0 else None for i in self.candidate_marker]


def cloud_pb(cloud: np.ndarray, vertical_axis: int = 2):
    return pb2.Cloud(
        xyz=np.asarray(cloud, dtype=np.float64).ravel().tolist(), vertical_axis=_AXIS_PB[vertical_axis]
    )


def _result(labels, frame_index: int, model, adapted: bool = False) -> Result:
    return Result(
        adapted=adapted,
        frame_index=frame_index,
        candidate_marker=np.array(labels.candidate_marker, dtype=np.int64),
        marker_candidate=np.array(labels.marker_candidate, dtype=np.int64),
        confidence=np.array(labels.confidence, dtype=np.float64),
        occluded_markers=np.array(labels.occluded_markers, dtype=np.int64),
        motion=model.motion,
        version=model.version,
        markers=tuple(model.markers),
    )


class _WithKey(
    grpc.UnaryUnaryClientInterceptor,
    grpc.UnaryStreamClientInterceptor,
    grpc.StreamUnaryClientInterceptor,
    grpc.StreamStreamClientInterceptor,
):
    """Adds ``authorization: Bearer <key>`` to the metadata of every call."""

    def __init__(self, key: str) -> None:
        self._entry = ("authorization", f"Bearer {key}")

    def _details(self, details):
        return details._replace(metadata=[*(details.metadata or ()), self._entry])

    def intercept_unary_unary(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_unary_stream(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_stream_unary(self, continuation, details, requests):
        return continuation(self._details(details), requests)

    def intercept_stream_stream(self, continuation, details, requests):
        return continuation(self._details(details), requests)


class Labeller:
    """A client of LabellingService. ``api_key`` (default: ``MOCAPLABEL_API_KEY``) goes in every call's
    metadata; ``root_certificates`` (PEM bytes) makes the channel TLS, trusting that certificate."""

    def __init__(
        self,
        target: str,
        max_message_bytes: int = 4 * 1024 * 1024,
        api_key: str | None = None,
        root_certificates: bytes | None = None,
    ) -> None:
        import os

        options = [
            ("grpc.max_receive_message_length", max_message_bytes),
            ("grpc.max_send_message_length", max_message_bytes),
        ]
        if root_certificates is not None:
            creds = grpc.ssl_channel_credentials(root_certificates=root_certificates)
            self.channel = grpc.secure_channel(target, creds, options=options)
        else:
            self.channel = grpc.insecure_channel(target, options=options)
        key = api_key if api_key is not None else os.environ.get("MOCAPLABEL_API_KEY")
        # on the channel, so every call of the stub carries it (tests use ``stub`` directly too)
        calls = grpc.intercept_channel(self.channel, _WithKey(key)) if key else self.channel
        self.stub = pb2_grpc.LabellingServiceStub(calls)

    def __enter__(self) -> Labeller:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.channel.close()

    def wait_ready(self, timeout: float = 10.0) -> None:
        grpc.channel_ready_future(self.channel).result(timeout=timeout)

    def label(
        self,
        cloud: np.ndarray,
        motion: str,
        version: str = "",
        vertical_axis: int = 2,
        timeout: float | None = None,
        marker_model: str = "",
    ) -> Result:
        """One frame; ``marker_model`` picks the motion's model for that marker model."""
        resp = self.stub.LabelFrame(
            pb2.LabelFrameRequest(motion=motion, model_version=version, cloud=cloud_pb(cloud, vertical_axis),
                                  marker_model=marker_model),
            timeout=timeout,
        )
        return _result(resp.labels, 0, resp.model)

    def stream(
        self,
        clouds: Iterable[np.ndarray],
        motion: str,
        version: str = "",
        vertical_axis: int = 2,
        timeout: float | None = None,
        adapt_subject: bool | None = None,
        marker_model: str = "",
    ) -> Iterator[Result]:
        """Label frames over one stream; results come back in the order the clouds were given. An adapting
        stream (``adapt_subject`` True, or None, the default, and the model can adapt) carries one person
        and later frames are checked against them; False: every frame on its own."""

        def requests():
            for i, cloud in enumerate(clouds):
                req = pb2.StreamLabelsRequest(frame_index=i, cloud=cloud_pb(cloud, vertical_axis))
                if i == 0:
                    req.motion, req.model_version, req.marker_model = motion, version, marker_model
                    if adapt_subject is not None:  # unset: the server's default
                        req.adapt_subject = adapt_subject
                yield req

        model = None
        for resp in self.stub.StreamLabels(requests(), timeout=timeout):
            if model is None:
                model = resp.model
            yield _result(resp.labels, resp.frame_index, model, resp.adapted)

    def list_models(self, motion: str = "") -> list:
        return list(self.stub.ListModels(pb2.ListModelsRequest(motion=motion)).models)
