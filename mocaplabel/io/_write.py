"""One entry point for every labelled output: the format follows the file name (.trc, else C3D)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from ._c3d import write_labelled_c3d
from ._trc import write_labelled_trc

OUTPUT_FORMATS = ("c3d", "trc")


def output_format(path: Path | str) -> Literal["c3d", "trc"]:
    """'trc' for a ``.trc`` name (any case), else 'c3d': the rule every writer caller shares."""
    return "trc" if Path(path).suffix.lower() == ".trc" else "c3d"


def write_labelled(out_path: Path | str, **kwargs: Any) -> Path:
    """Write a labelled trial as C3D or TRC by ``out_path``'s suffix; the keywords are those of
    :func:`write_labelled_c3d` (the TRC writer keeps the labelled markers only)."""
    if output_format(out_path) == "trc":
        return write_labelled_trc(out_path, **kwargs)
    return write_labelled_c3d(out_path, **kwargs)
