"""Where the server's labelling models come from: the model store, or a plain folder of model files.

A source is picklable (it holds a URL or a path, never an open connection) because each labelling worker
process opens its own. ``production_versions`` is called every poll interval, so it must be one cheap query.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from mocaplabel import model_io
from mocaplabel.errors import NotFoundError
from mocaplabel.model import LabellingModel
from models_store.cache import MODELS, store_model

PRODUCTION = "production"


class UnknownMotionError(NotFoundError):
    """The source has no motion type of that name (gRPC NOT_FOUND)."""


class UnknownVersionError(NotFoundError):
    """The motion exists but has no version of that name (gRPC NOT_FOUND)."""


class UnknownMarkerModelError(NotFoundError):
    """The motion has no version for that marker model (gRPC NOT_FOUND); the message names those it has."""


@dataclass(frozen=True)
class VersionInfo:
    motion: str
    version: str
    aliases: tuple[str, ...]
    marker_model: str = ""  # empty: not known without loading the version (a models folder)


class ModelSource(Protocol):
    def production_versions(self) -> dict[str, str | None]:
        """Every motion type -> the version its ``production`` alias points at (None: nothing promoted)."""

    def versions(self, motion: str | None = None) -> list[VersionInfo]:
        """Versions of one motion (or all), for ListModels."""

    def load(self, motion: str, version: str) -> LabellingModel:
        """The model of one version; raises UnknownMotionError / UnknownVersionError."""

    def resolve_marker_model(self, motion: str, marker_model: str, version: str = PRODUCTION) -> str:
        """The version of ``motion`` for ``marker_model``: ``version`` (a name or ``production``) when it
        is for that marker model, else (production only) the newest version for it that is no lab
        calibration (nor, in the store, refused by the gate). Raises UnknownMarkerModelError naming the
        marker models the motion has, UnknownVersionError when a named version is missing or for another
        marker model: a named version is never substituted."""

    def describe(self) -> str:
        """One line for logs: where the models come from."""


@dataclass(frozen=True)
class FolderSource:
    """``ROOT/<motion>/<version>.model`` files; ``ROOT/<motion>/production`` names the promoted version.

    For a server that runs without a model store (a lab PC next to the capture system). Promotion is an
    atomic rename of a new ``production`` file over the old one.
    """

    root: Path

    def _motion_dir(self, motion: str) -> Path:
        path = self.root / motion
        if not motion or "/" in motion or motion.startswith(".") or not path.is_dir():
            raise UnknownMotionError(f"unknown motion {motion!r}")
        return path

    def production_versions(self) -> dict[str, str | None]:
        out: dict[str, str | None] = {}
        for path in sorted(self.root.iterdir()):
            if path.is_dir() and not path.name.startswith("."):
                alias = path / PRODUCTION
                out[path.name] = alias.read_text().strip() or None if alias.exists() else None
        return out

    def versions(self, motion: str | None = None) -> list[VersionInfo]:
        prod = self.production_versions()
        motions = [motion] if motion else list(prod)
        out = []
        for name in motions:
            folder = self._motion_dir(name)
            for file in sorted(folder.glob("*.model")):
                aliases = (PRODUCTION,) if prod.get(name) == file.stem else ()
                out.append(VersionInfo(name, file.stem, aliases))
        return out

    def load(self, motion: str, version: str) -> LabellingModel:
        """From the process's model cache, keyed by the file's path, size and modification time (a file
        replaced under the same name is a new model)."""
        file = self._motion_dir(motion) / f"{version}.model"
        if "/" in version or not file.exists():
            raise UnknownVersionError(f"{motion} has no version {version!r}")
        stat = file.stat()
        key = ("file", str(file.resolve()), stat.st_size, stat.st_mtime_ns)
        return MODELS.model(key, lambda: model_io.load(file))

    def resolve_marker_model(self, motion: str, marker_model: str, version: str = PRODUCTION) -> str:
        """A folder records no marker model beside its files: each candidate version is loaded (from the
        model cache) and asked. A named version must be that marker model's (UnknownVersionError, as
        :meth:`load` answers for a missing one); only ``production`` falls back to the newest (highest
        number) other file, never a lab calibration (``meta["lab_calibration"]``: one lab's model). A
        folder keeps no gate records: its files were put there by hand, so none counts as refused."""
        folder = self._motion_dir(motion)
        if version != PRODUCTION:
            have = self.load(motion, version).marker_model.name
            if have != marker_model:
                raise UnknownVersionError(
                    f"{motion} version {version} is for marker model {have}, not {marker_model}")
            return version
        prod = self.production_versions().get(motion)
        if prod and self.load(motion, prod).marker_model.name == marker_model:
            return prod
        stems = sorted((f.stem for f in folder.glob("*.model")),
                       key=lambda s: (s.isdigit(), int(s) if s.isdigit() else 0, s), reverse=True)
        seen, labs = set(), []
        for stem in stems:
            model = self.load(motion, stem)
            name = model.marker_model.name
            if model.meta.get("lab_calibration"):
                labs += [stem] if name == marker_model else []
                continue
            if name == marker_model:
                return stem
            seen.add(name)
        why = f" that may serve every upload ({', '.join(labs)}: lab calibrations)" if labs else ""
        raise UnknownMarkerModelError(f"{motion} has no model for marker model {marker_model!r}{why} (it "
                                      f"has models for: {', '.join(sorted(seen)) or 'none'})")

    def describe(self) -> str:
        return f"model folder {self.root}"


_STORES: dict[str | None, object] = {}  # one Store per URL per process (a worker opens its own)


@dataclass(frozen=True)
class StoreSource:
    """The model store (``models_store``) by database URL; None: the store's own settings."""

    url: str | None = None

    def _store(self):
        store = _STORES.get(self.url)
        if store is None:
            from models_store import open_store  # late: a folder-backed server runs without the store

            store = _STORES[self.url] = open_store(self.url)
        return store

    def production_versions(self) -> dict[str, str | None]:
        return self._store().production_versions()

    def versions(self, motion: str | None = None) -> list[VersionInfo]:
        from models_store import NotFoundError

        store = self._store()
        motions = [motion] if motion else [m.name for m in store.models.list_motions()]
        out = []
        for name in motions:
            try:
                listed = store.models.list_versions(name)
            except NotFoundError:
                raise UnknownMotionError(f"unknown motion {name!r}") from None
            out += [VersionInfo(v.motion, str(v.version), tuple(v.aliases), v.marker_model) for v in listed]
        return out

    def resolve_marker_model(self, motion: str, marker_model: str, version: str = PRODUCTION) -> str:
        """The store's ``resolve_for`` (its not-found errors are the core's family: NOT_FOUND)."""
        from models_store.errors import MarkerModelNotFoundError, NotFoundError

        if version != PRODUCTION and not version.isdigit():  # as load: the same request without it
            raise UnknownVersionError(f"{motion} versions are numbers, not {version!r}")
        if version.isdigit() and len(version) > 9:
            raise UnknownVersionError(f"{motion} has no version {version}")
        try:
            return str(self._store().models.resolve_for(motion, marker_model, version).version)
        except MarkerModelNotFoundError as exc:
            raise UnknownMarkerModelError(str(exc)) from None
        except NotFoundError as exc:  # a missing version or one of another marker model, as the folder's
            raise UnknownVersionError(str(exc)) from None

    def load(self, motion: str, version: str) -> LabellingModel:
        from models_store import NotFoundError

        if not version.isdigit():
            raise UnknownVersionError(f"{motion} versions are numbers, not {version!r}")
        if len(version) > 9:  # beyond the store's integer column: cannot exist
            raise UnknownVersionError(f"{motion} has no version {version}")
        try:
            return store_model(self._store(), motion, int(version))[1]
        except NotFoundError as exc:
            raise UnknownVersionError(str(exc)) from None

    def describe(self) -> str:
        return f"model store {self._store().url}"
