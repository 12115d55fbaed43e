"""Trials in and out: C3D (through ezc3d, isolated in a child process) and TRC, into one Trial type;
labelled trials out as C3D (per-label confidence in the residuals) or TRC (for OpenSim).

Files are adapters at the edge of the core: everything past this package sees a ``Trial`` with points
in mm, NaN gaps, no model outputs and a known vertical axis, whatever vendor wrote the file.
"""

from ._c3d import confidence_from_residual, read_c3d, residual_from_confidence, write_labelled_c3d
from ._c3d_header import C3D_DEC, C3D_INTEL, C3D_MIPS, C3DHeader, parse_c3d_header, read_c3d_header
from ._read import read_trial
from ._sniff import kind_of
from ._trc import read_trc, write_labelled_trc
from ._worker import shutdown as shutdown_parsers
from ._write import OUTPUT_FORMATS, output_format, write_labelled

__all__ = [
    "C3D_DEC",
    "C3D_INTEL",
    "C3D_MIPS",
    "OUTPUT_FORMATS",
    "C3DHeader",
    "confidence_from_residual",
    "kind_of",
    "output_format",
    "parse_c3d_header",
    "read_c3d",
    "read_c3d_header",
    "read_trc",
    "read_trial",
    "residual_from_confidence",
    "shutdown_parsers",
    "write_labelled",
    "write_labelled_c3d",
    "write_labelled_trc",
]
