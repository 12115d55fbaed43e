"""Generated protobuf/gRPC modules for ``proto/mocaplabel/v1/labelling.proto``.

The stubs are produced by grpcio-tools into ``services/rpc/gen/`` the first time this module is imported
(and again whenever the .proto or the grpcio-tools version changes), never edited by hand nor committed.
Generation writes to a temporary folder and renames it into place under a file lock, so a server and a test
importing at once never see a half-written package.

protoc names the Python import of the message module after the proto package (``mocaplabel.v1``), which
would resolve into our own ``mocaplabel`` package; the generated ``*_pb2_grpc.py`` is therefore rewritten
to a relative import, the one mechanical change made to protoc's output.
"""

from __future__ import annotations

import fcntl
import hashlib
import importlib
import os
import shutil
import tempfile
from pathlib import Path
from types import ModuleType

_HERE = Path(__file__).resolve().parent
GEN = _HERE / "gen"
PROTO_ROOT = _HERE.parents[1] / "proto"
PROTO = Path("mocaplabel/v1/labelling.proto")  # relative to PROTO_ROOT, as protoc sees it
_STAMP = GEN / "STAMP"


def _fingerprint() -> str:
    import grpc_tools

    tools = getattr(grpc_tools, "__version__", None)
    if tools is None:
        from importlib.metadata import version

        tools = version("grpcio-tools")
    return hashlib.sha256((PROTO_ROOT / PROTO).read_bytes() + tools.encode()).hexdigest()


def _generate(fingerprint: str) -> None:
    from grpc_tools import protoc

    include = str(Path(protoc.__file__).parent / "_proto")  # well-known types shipped with grpcio-tools
    tmp = Path(tempfile.mkdtemp(prefix=".gen-", dir=_HERE))
    try:
        args = [
            "grpc_tools.protoc",
            f"-I{PROTO_ROOT}",
            f"-I{include}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            str(PROTO),
        ]
        if protoc.main(args) != 0:
            raise RuntimeError(f"grpcio-tools could not compile {PROTO_ROOT / PROTO}")
        pkg = tmp / PROTO.parent
        for folder in (tmp, *(tmp / p for p in PROTO.parent.parents if str(p) != "."), pkg):
            (folder / "__init__.py").touch()
        grpc_mod = pkg / f"{PROTO.stem}_pb2_grpc.py"
        dotted = ".".join(PROTO.parent.parts)
        text = grpc_mod.read_text()
        grpc_mod.write_text(text.replace(f"from {dotted} import ", "from . import "))
        (tmp / "STAMP").write_text(fingerprint)
        old = _HERE / f".gen-old-{os.getpid()}"
        if GEN.exists():
            GEN.rename(old)
        tmp.rename(GEN)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def ensure_generated() -> None:
    """Compile the .proto into gen/ unless gen/ already holds stubs of this exact .proto and protoc."""
    if not (PROTO_ROOT / PROTO).exists():
        if _STAMP.exists():  # installed without the proto folder: trust what was generated at install
            return
        raise RuntimeError(f"neither {PROTO_ROOT / PROTO} nor generated stubs in {GEN} exist")
    fingerprint = _fingerprint()
    if _STAMP.exists() and _STAMP.read_text() == fingerprint:
        return
    with open(_HERE / ".gen.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (_STAMP.exists() and _STAMP.read_text() == fingerprint):
            _generate(fingerprint)


def _load() -> tuple[ModuleType, ModuleType]:
    ensure_generated()
    base = f"{__package__}.gen.{'.'.join(PROTO.parent.parts)}.{PROTO.stem}"
    return importlib.import_module(f"{base}_pb2"), importlib.import_module(f"{base}_pb2_grpc")


pb2, pb2_grpc = _load()
SERVICE_NAME: str = pb2.DESCRIPTOR.services_by_name["LabellingService"].full_name
