"""Trials in and out: C3D (through ezc3d, isolated in a child process) and TRC, into one Trial type.

Files are adapters at the edge of the core: everything past this package sees a ``Trial`` with points
in mm, NaN gaps, no model outputs and a known vertical axis, whatever vendor wrote the file.
"""

from ._c3d import read_c3d, write_labelled_c3d
from ._c3d_header import C3D_DEC, C3D_INTEL, C3D_MIPS, C3DHeader, parse_c3d_header, read_c3d_header
from ._read import read_trial
from ._sniff import kind_of
from ._trc import read_trc
from ._worker import shutdown as shutdown_parsers

__all__ = [
    "C3D_DEC",
    "C3D_INTEL",
    "C3D_MIPS",
    "C3DHeader",
    "kind_of",
    "parse_c3d_header",
    "read_c3d",
    "read_c3d_header",
    "read_trc",
    "read_trial",
    "shutdown_parsers",
    "write_labelled_c3d",
]
