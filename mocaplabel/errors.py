"""Errors a user can act on. Every boundary (CLI, REST, gRPC, workers) maps these to its own status."""

from __future__ import annotations


class MocapError(Exception):
    """Base class: the message is one readable line, safe to show to a user."""


class NotFoundError(MocapError):
    """Something a request names does not exist: a file, motion type, model version, job, trial, API key
    or calibration. The one not-found family: REST answers 404, gRPC NOT_FOUND, the CLI exit code 2."""


class TrialFormatError(MocapError):
    """A C3D/TRC/2D-frames file could not be read (malformed, unsupported, or crashed the parser)."""


class MarkerModelError(MocapError):
    """A marker model is unknown, malformed, or does not fit a trial."""


class ModelFormatError(MocapError):
    """A stored labelling model is malformed, of an unknown version, or fails its checksum."""


class CalibrationError(MocapError):
    """A camera calibration is malformed (names the camera and field)."""


class InvalidFrameError(MocapError):
    """A candidate cloud is malformed (wrong shape, NaN/inf, too many points)."""


class TrainingDataError(MocapError):
    """The labelled trials cannot train what was asked (too few complete frames or subjects)."""
