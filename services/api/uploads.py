"""Streaming multipart upload of one trial file, written straight to storage under a server-chosen name.

Nothing here parses the trial: the API process only checks the format's magic bytes and the C3D header's
fixed fields (point and frame counts) with the core's header reader (``struct``, no C++). The real reader
runs in a worker, because one file of the c3d.org corpus makes ezc3d kill the process that reads it.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import fcntl
import hashlib
import os
import shutil
import time
import unicodedata
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import Request

from mocaplabel.io import kind_of, parse_c3d_header, read_c3d_header

from .problems import ApiProblem

_SNIFF = 1024  # enough for the C3D header block and the first parameter block header
_MAX_FIELD = 256  # bytes of any text field (motion, model_version)
MAX_NAME = 200  # characters kept of a client's file name
# Unicode categories never kept in a stored file name: controls (NUL included), format characters (a
# right-to-left override can make "evil.exe.c3d" read otherwise), line/paragraph separators, surrogates.
_DROPPED = {"Cc", "Cf", "Zl", "Zp", "Cs", "Co", "Cn"}
_FULL = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


def safe_name(raw: bytes | str | None) -> str:
    """The client's file name as it may be stored and shown: its last path component (``/`` or ``\\``),
    UTF-8 (undecodable bytes become U+FFFD), no control or format characters, at most ``MAX_NAME``
    characters with the extension kept. Only for display: nothing is ever opened under this name."""
    if raw is None:
        return ""
    text = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else raw
    text = text.replace("\\", "/").rsplit("/", 1)[-1]
    text = "".join(ch for ch in text if unicodedata.category(ch) not in _DROPPED).strip()
    if len(text) > MAX_NAME:
        _stem, dot, ext = text.rpartition(".")
        keep = f"{dot}{ext}" if dot and len(ext) <= 10 else ""
        text = text[: MAX_NAME - len(keep)] + keep
    return text


def storage_problem(exc: OSError) -> ApiProblem:
    """A server-side storage failure as the client should see it: 507 when the disk is full, 503 when
    the folder cannot be written; never the server's path or errno text."""
    if exc.errno in _FULL:
        return ApiProblem(
            507, "insufficient-storage", "the server has no space left to store this upload; try again later",
            headers={"Retry-After": "60"},
        )
    return ApiProblem(
        503, "storage-unavailable", "the server cannot write uploads right now; try again later",
        headers={"Retry-After": "60"},
    )


class Spool:
    """This API process's own upload folder under ``root``, locked (``flock``) while the process lives.

    A process killed mid-upload leaves its folder behind with the lock released by the kernel; the next
    API to start removes every such folder, so no half-received upload outlives a crash. Live processes
    sharing ``root`` keep their locks and so their files. A folder that cannot be created leaves
    ``error`` set: the API still starts, ``/readyz`` says why and uploads get a 503/507."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.dir = self.root / f"{os.getpid()}-{uuid.uuid4().hex[:8]}"
        self.error: OSError | None = None
        self.removed = 0
        self._lock = None
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            self.removed = self.sweep()
            self.dir.mkdir()
            (self.dir / ".lock").touch()
            # read-only: an fd open for writing would keep the folder's file system from going read-only
            self._lock = open(self.dir / ".lock", "rb")  # noqa: SIM115 - held for the process's life
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            self.error = exc

    def sweep(self) -> int:
        """Remove the folders of dead API processes (lock free) and loose files older versions left at
        the top level; returns how many files went."""
        removed = 0
        for entry in self.root.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                try:
                    with open(entry / ".lock", "rb") as fh:
                        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
                        removed += sum(1 for f in entry.iterdir() if f.name != ".lock")
                        shutil.rmtree(entry, ignore_errors=True)
                except BlockingIOError:
                    continue  # a live process's folder
                except FileNotFoundError:  # died before taking its lock, or is taking it right now
                    if time.time() - entry.stat().st_mtime > 60:
                        removed += sum(1 for f in entry.iterdir())
                        shutil.rmtree(entry, ignore_errors=True)
            elif entry.is_file() and (entry.suffix in (".part", ".c3d", ".trc")):
                entry.unlink(missing_ok=True)
                removed += 1
        return removed

    def folder(self) -> Path:
        """Where this process streams uploads; raises the storage ApiProblem when it has none."""
        if self.error is not None:
            raise storage_problem(self.error)
        return self.dir

    def check(self, min_free: int) -> str:
        """'ok', or what is wrong with the folder (for /readyz; no path named)."""
        if self.error is not None:
            return f"error: upload folder unusable ({errno.errorcode.get(self.error.errno or 0, 'OSError')})"
        try:
            probe = self.dir / f".probe-{uuid.uuid4().hex}"
            with open(probe, "wb") as fh:
                fh.write(b"\0" * 4096)
                fh.flush()
                os.fsync(fh.fileno())
            probe.unlink()
            st = os.statvfs(self.dir)
        except OSError as exc:
            return f"error: upload folder not writable ({errno.errorcode.get(exc.errno or 0, 'OSError')})"
        free = st.f_bavail * st.f_frsize
        if free < min_free:
            return f"error: upload folder has {free // 2**20} MiB free, less than one upload may need"
        return "ok"


@dataclass(frozen=True)
class StoredUpload:
    """A trial file on disk. path: server-generated; original_name: the client's, for display only."""

    path: Path
    kind: str  # "c3d" or "trc"
    size: int
    sha256: str
    original_name: str
    fields: dict[str, str]


@dataclass
class _Part:
    name: str | None = None
    filename: str | None = None
    headers: dict[bytes, bytes] = field(default_factory=dict)
    text: bytearray = field(default_factory=bytearray)


def sniff_kind(head: bytes) -> str | None:
    """'c3d', 'trc' or None from a file's first bytes: the core's rule, so the API and the readers agree."""
    return kind_of(head)


def c3d_header_counts(head: bytes) -> tuple[int, int] | None:
    """(points per frame, frames) from the C3D header block (the core's one header reader), or None."""
    header = parse_c3d_header(head)
    return None if header is None else (header.n_points, header.n_frames)


def c3d_processor(path: Path) -> int | None:
    """The processor type of a stored C3D (84 Intel, 85 DEC, 86 MIPS), None when unknown."""
    header = read_c3d_header(path)
    return None if header is None else header.processor


def trc_header_counts(head: bytes) -> tuple[int, int] | None:
    """(markers, frames) from a TRC header (line 2 names the fields, line 3 holds them), or None."""
    lines = head.decode("utf-8", "replace").splitlines()
    if len(lines) < 3:
        return None
    names = [n.strip().lower() for n in lines[1].split("\t")]
    values = [v.strip() for v in lines[2].split("\t")]
    try:
        markers = int(float(values[names.index("nummarkers")]))
        frames = int(float(values[names.index("numframes")]))
    except (ValueError, IndexError):
        return None
    return markers, frames


def header_counts(kind: str, head: bytes) -> tuple[int, int] | None:
    """(points per frame, frames) a trial file declares in its header, for limits checked before queuing."""
    return c3d_header_counts(head) if kind == "c3d" else trc_header_counts(head)


class _UploadWriter:
    def __init__(self, upload_dir: Path, max_bytes: int) -> None:
        self.upload_dir = upload_dir
        self.max_bytes = max_bytes
        self.part = _Part()
        self.header_field = bytearray()
        self.header_value = bytearray()
        self.fields: dict[str, str] = {}
        self.file_seen = False
        self.head = bytearray()
        self.kind: str | None = None
        self.tmp_path: Path | None = None
        self.fh = None
        self.size = 0
        self.digest = hashlib.sha256()
        self.original_name = ""
        self.error: ApiProblem | None = None

    # python-multipart callbacks (synchronous; errors are recorded and raised by the caller)
    def on_part_begin(self) -> None:
        self.part = _Part()

    def on_header_field(self, data: bytes, start: int, end: int) -> None:
        self.header_field += data[start:end]

    def on_header_value(self, data: bytes, start: int, end: int) -> None:
        self.header_value += data[start:end]

    def on_header_end(self) -> None:
        self.part.headers[bytes(self.header_field).lower()] = bytes(self.header_value)
        self.header_field.clear()
        self.header_value.clear()

    def on_headers_finished(self) -> None:
        _, params = parse_options_header(self.part.headers.get(b"content-disposition", b""))
        self.part.name = params.get(b"name", b"").decode("utf-8", "replace") or None
        fname = params.get(b"filename")
        self.part.filename = safe_name(fname) if fname is not None else None
        if self.part.name == "file":
            if self.file_seen:
                self._fail(422, "upload-fields", "send exactly one 'file' part")
                return
            self.file_seen = True
            self.original_name = self.part.filename or ""

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        if self.error is not None:
            return
        chunk = data[start:end]
        if self.part.name == "file":
            self._file_data(chunk)
        elif self.part.name:
            self.part.text += chunk
            if len(self.part.text) > _MAX_FIELD:
                self._fail(
                    422, "upload-fields", f"field {self.part.name!r} is longer than {_MAX_FIELD} bytes"
                )

    def on_part_end(self) -> None:
        if self.error is not None:
            return
        if self.part.name == "file":
            if self.fh is None:  # file shorter than the sniff window
                self._open_checked()
        elif self.part.name:
            try:
                self.fields[self.part.name] = self.part.text.decode("utf-8").strip()
            except UnicodeDecodeError:
                self._fail(422, "upload-fields", f"field {self.part.name!r} is not UTF-8 text")

    # file part
    def _file_data(self, chunk: bytes) -> None:
        self.size += len(chunk)
        if self.size > self.max_bytes:
            self._fail(413, "upload-too-large", f"the trial file exceeds the limit of {self.max_bytes} bytes")
            return
        self.digest.update(chunk)
        if self.fh is None:
            self.head += chunk
            if len(self.head) >= _SNIFF:
                self._open_checked()
        else:
            try:
                self.fh.write(chunk)
            except OSError as exc:
                self._storage_failed(exc)

    def _open_checked(self) -> None:
        head = bytes(self.head)
        self.kind = sniff_kind(head)
        if self.kind is None:
            self._fail(
                415,
                "unsupported-trial-format",
                "the file is neither C3D (byte 2 must be 0x50) nor TRC (must start with "
                "'PathFileType'); export the trial as C3D or TRC",
            )
            return
        try:
            path = self.upload_dir / f".{uuid.uuid4().hex}.part"
            self.fh = open(path, "wb")  # noqa: SIM115 - closed in finish/abort
            self.tmp_path = path
            self.fh.write(head)
        except OSError as exc:
            self._storage_failed(exc)

    def _fail(self, status: int, slug: str, detail: str) -> None:
        if self.error is None:
            self.error = ApiProblem(status, slug, detail)

    def _storage_failed(self, exc: OSError) -> None:
        if self.error is None:
            self.error = storage_problem(exc)

    def abort(self) -> None:
        if self.fh is not None:
            with contextlib.suppress(OSError):  # a full disk refuses the last flush; the file goes anyway
                self.fh.close()
            self.fh = None
        if self.tmp_path is not None:
            with contextlib.suppress(OSError):  # the spool of a dead process is swept at the next start
                self.tmp_path.unlink(missing_ok=True)

    def finish(self) -> StoredUpload:
        if not self.file_seen:
            raise ApiProblem(422, "upload-fields", "multipart field 'file' (the C3D or TRC trial) is missing")
        if self.fh is None or self.tmp_path is None or self.kind is None:
            raise ApiProblem(422, "upload-fields", "the uploaded file is empty")
        final = self.upload_dir / f"{uuid.uuid4().hex}.{self.kind}"
        try:
            self.fh.close()  # no fsync: the file lives only until its bytes are committed to the store
            self.fh = None
            os.replace(self.tmp_path, final)  # atomic: a worker never sees a half-written upload
        except OSError as exc:
            raise storage_problem(exc) from None
        return StoredUpload(
            final, self.kind, self.size, self.digest.hexdigest(), self.original_name, dict(self.fields)
        )


async def receive_trial_upload(
    request: Request, upload_dir: Path, max_bytes: int, timeout: float | None = None
) -> StoredUpload:
    """Stream a ``multipart/form-data`` body to ``upload_dir``. Raises ApiProblem 413/415/422, 408 when
    the whole body has not arrived within ``timeout`` seconds (a slow or half-sent upload must not hold
    a connection and a ``.part`` file for as long as its client likes), 503/507 on storage errors."""
    ctype, params = parse_options_header(request.headers.get("content-type", ""))
    boundary = params.get(b"boundary")
    if ctype != b"multipart/form-data" or not boundary:
        raise ApiProblem(
            415, "multipart-required", "send the trial as multipart/form-data with fields 'file' and 'motion'"
        )
    writer = _UploadWriter(upload_dir, max_bytes)
    callbacks = {
        name: getattr(writer, name)
        for name in (
            "on_part_begin",
            "on_part_data",
            "on_part_end",
            "on_header_field",
            "on_header_value",
            "on_header_end",
            "on_headers_finished",
        )
    }
    deadline = None if timeout is None else asyncio.get_running_loop().time() + timeout
    try:
        parser = MultipartParser(boundary, callbacks)  # type: ignore[arg-type]
        chunks = request.stream().__aiter__()
        while True:
            try:
                async with asyncio.timeout_at(deadline):
                    chunk = await chunks.__anext__()
            except StopAsyncIteration:
                break
            except TimeoutError:
                raise ApiProblem(
                    408, "upload-timeout",
                    f"the upload did not arrive within {timeout:.0f} s; send it again on a faster link",
                    headers={"Connection": "close"},
                ) from None
            parser.write(chunk)
            if writer.error is not None:
                raise writer.error
        parser.finalize()
        if writer.error is not None:
            raise writer.error
        return writer.finish()
    except ApiProblem:
        writer.abort()
        raise
    except Exception as exc:  # malformed multipart framing, client disconnect, ...
        writer.abort()
        from .limits import BodyTooLarge

        if isinstance(exc, BodyTooLarge):
            raise ApiProblem(413, "upload-too-large", exc.detail) from None
        if isinstance(exc, OSError):
            raise storage_problem(exc) from None
        raise ApiProblem(422, "malformed-multipart", f"the multipart body cannot be read: {exc}") from None
