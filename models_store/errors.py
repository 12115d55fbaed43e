"""What the store refuses, as MocapError subclasses so every boundary maps them to its own status
(REST: NotFoundError → 404, AliasNotSetError/VersionInUseError → 409;
gRPC: NOT_FOUND, FAILED_PRECONDITION). NotFoundError is the core's not-found family."""

from __future__ import annotations

from mocaplabel import errors as _core
from mocaplabel.errors import MocapError, ModelFormatError


class StoreError(MocapError):
    """Base class of the store's refusals."""


class NotFoundError(StoreError, _core.NotFoundError):
    """A motion type, model version, job, trial or API key that does not exist."""


class MarkerModelNotFoundError(NotFoundError):
    """A motion has no version for the requested marker model; ``available`` names the ones it has."""

    def __init__(self, message: str, available: list[str]) -> None:
        super().__init__(message)
        self.available = available


class AliasNotSetError(StoreError):
    """A motion has no version under the requested alias (e.g. nothing promoted to production yet)."""


class VersionInUseError(StoreError):
    """A version cannot be deleted while an alias points at it."""


class RollbackError(StoreError):
    """An alias has no earlier version to go back to."""


class ArtifactCorruptError(StoreError, ModelFormatError):
    """Stored model bytes do not match the sha256 recorded at registration: refuse to load them."""


class LockHeldError(StoreError):
    """Another process holds the named lock (e.g. a retraining of the same motion is running)."""


class InvalidNameError(StoreError, ValueError):
    """A motion or alias name outside the allowed alphabet."""


class TrialBusyError(StoreError):
    """A trial cannot take a verification now: its label job is queued or running (its output would
    overwrite what the clinic sent), or the trial changed since the caller read it."""


class JobBusyError(StoreError):
    """The job is running on another worker that is still alive (its heartbeat is fresh)."""


class JobCheckpointError(StoreError):
    """A stored checkpoint cannot be read back; the job must restart from scratch."""
