"""Tell a C3D from a TRC by content: uploads arrive with any name, and a wrong extension must not send a
text file to the C++ parser or a binary one to the text reader."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from ..errors import TrialFormatError

C3D_MAGIC = 0x50  # byte 2 of every C3D header (the first byte points at the parameter block)
TRC_TAG = b"PathFileType"


def one_line(path: Path | str, what: str) -> str:
    """'<file>: <what>' on one line, for TrialFormatError."""
    return f"{path}: {' '.join(str(what).split())}"


def kind_of(head: bytes) -> Literal["c3d", "trc"] | None:
    """'c3d', 'trc' or None from a file's first bytes (the one rule every entry point uses)."""
    if len(head) >= 2 and head[1] == C3D_MAGIC and head[0] >= 1:
        return "c3d"
    if head.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(TRC_TAG):
        return "trc"
    return None


def sniff(path: Path) -> Literal["c3d", "trc"]:
    """'c3d' or 'trc' from the first bytes of ``path``; TrialFormatError for anything else."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(512)
    except FileNotFoundError:
        raise TrialFormatError(one_line(path, "no such file")) from None
    except IsADirectoryError:
        raise TrialFormatError(one_line(path, "is a directory, not a trial file")) from None
    except OSError as exc:
        raise TrialFormatError(one_line(path, f"cannot be opened: {exc.strerror or exc}")) from None
    if not head:
        raise TrialFormatError(one_line(path, "is empty"))
    kind = kind_of(head)
    if kind is not None:
        return kind
    raise TrialFormatError(
        one_line(path, "is neither a C3D file (byte 2 is not 0x50) nor a TRC file (no 'PathFileType' header)")
    )
