"""Marker models: which markers a labeller knows, what other labs call them, and how to derive missing ones.

File format (JSON, ``format: mocaplabel-marker-model``, ``version: 1``)::

    {
      "format": "mocaplabel-marker-model", "version": 1,
      "name": "helen-hayes-15",
      "description": "free text",
      "markers": ["LASI", "RASI", "SACR", ...],          # order = output channel order
      "optional": ["RBAK"],                               # a lab may not use these: absent is no error
      "aliases": {"LASI": ["L.ASIS", "L_IAS"], ...},      # other labs' names, case-insensitive
      "derived": {"SACR": {"mean_of": ["LPSI", "RPSI"]}}, # used only when the file lacks the marker
      "vertical": null,                                   # null: trust the file; or "x" | "y" | "z"
      "parts": {"lower": ["LASI", ...], "upper": [...]}   # optional: body parts labelled on their own
    }

Names are matched case-insensitively after stripping a Vicon ``Subject:`` prefix. The vertical axis is
never assumed: it comes from the file (C3D ``POINT:Y_SCREEN``, TRC convention) unless the model pins it.

An optional marker missing from a trial is a NaN channel, not an error: training drops an optional marker
that some training trial lacks (:meth:`MarkerModel.trained_on`), so a model only knows, and only ever
labels, the markers its training data carried.

``parts`` (optional) splits a large marker set by body part: training builds one ordinary model per part
(:meth:`MarkerModel.part`, each labelling its markers inside the whole cloud) and the labeller merges
them (:mod:`mocaplabel.labelling.parts`), because one search over 34-39 markers in 60-80 points does not
finish. Every marker belongs to at least one part; a marker in two parts is an anchor both label.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ..errors import MarkerModelError
from ..geometry import orient_up
from ..trial import Trial

FORMAT = "mocaplabel-marker-model"
VERSION = 1
_AXES = {"x": 0, "y": 1, "z": 2}


def _norm(name: str) -> str:
    return name.split(":")[-1].strip().lower()


def _parts_without(parts: dict[str, tuple[str, ...]], keep: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """``parts`` restricted to ``keep``. A part left with fewer than 2 markers cannot be a model of its
    own, so its last marker joins the largest remaining part (a marker in no part would never be
    labelled); with one part left the model is labelled whole (no parts)."""
    kept = {k: tuple(m for m in v if m in keep) for k, v in parts.items()}
    big = {k: v for k, v in kept.items() if len(v) >= 2}
    if len(big) < 2:
        return {}
    lone = [m for v in kept.values() if len(v) < 2 for m in v if not any(m in b for b in big.values())]
    host = max(big, key=lambda k: len(big[k]))
    big[host] = tuple(m for m in keep if m in big[host] or m in lone)
    return big


@dataclass(frozen=True)
class MarkerModel:
    """An ordered marker set with aliases and derivation rules (see module docstring for the file)."""

    name: str
    markers: tuple[str, ...]
    aliases: dict[str, tuple[str, ...]] = field(default_factory=dict)
    derived: dict[str, tuple[str, ...]] = field(default_factory=dict)
    vertical: str | None = None
    description: str = ""
    optional: tuple[str, ...] = ()
    parts: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.markers) < 2:
            raise MarkerModelError(f"marker model {self.name!r} needs at least 2 markers")
        if len(set(map(_norm, self.markers))) != len(self.markers):
            raise MarkerModelError(f"marker model {self.name!r} repeats a marker name")
        if self.vertical is not None and self.vertical not in _AXES:
            raise MarkerModelError(f"marker model {self.name!r}: vertical must be x, y, z or null")
        unknown = sorted(set(self.optional) - set(self.markers))
        if unknown:
            raise MarkerModelError(f"marker model {self.name!r}: optional markers {', '.join(unknown)} "
                                   "are not among its markers")
        for part, names in self.parts.items():
            if len(names) < 2 or len(set(names)) != len(names) or not set(names) <= set(self.markers):
                raise MarkerModelError(f"marker model {self.name!r}: part {part!r} must list 2 or more of "
                                       "its markers, each once")
        left = [m for m in self.markers if self.parts and not any(m in p for p in self.parts.values())]
        if left:
            raise MarkerModelError(f"marker model {self.name!r}: markers {', '.join(left)} are in no part")

    def part(self, name: str) -> MarkerModel:
        """Part ``name`` as a marker model of its own (model order kept, no parts): what one part's
        model is trained on and labels."""
        if name not in self.parts:
            raise MarkerModelError(f"marker model {self.name!r} has no part {name!r}")
        keep = tuple(m for m in self.markers if m in self.parts[name])
        return dataclasses.replace(
            self, name=f"{self.name}.{name}", markers=keep, parts={},
            optional=tuple(m for m in self.optional if m in keep),
            aliases={k: v for k, v in self.aliases.items() if k in keep},
            derived={k: v for k, v in self.derived.items() if k in keep},
            description=f"part {name} of {self.name}")

    def columns_of(self, part: MarkerModel) -> np.ndarray:
        """(part.n,) the column of each of ``part``'s markers in this model's order."""
        return np.array([self.markers.index(m) for m in part.markers], dtype=np.int64)

    @property
    def n(self) -> int:
        return len(self.markers)

    def names_for(self, marker: str) -> tuple[str, ...]:
        """Every accepted spelling of one marker, canonical first."""
        return (marker, *self.aliases.get(marker, ()))

    def _find(self, labels: dict[str, int], marker: str) -> int | None:
        for name in self.names_for(marker):
            idx = labels.get(_norm(name))
            if idx is not None:
                return idx
        return None

    def extract(self, trial: Trial) -> tuple[np.ndarray, int]:
        """Points of the model's markers in model order, and the vertical axis to use.

        Returns ((T, n, 3) float64 mm with NaN gaps, vertical axis). Raises MarkerModelError naming the
        markers the trial lacks, so a user can add an alias instead of getting silent NaN channels.
        """
        labels = {_norm(lab): i for i, lab in enumerate(trial.labels)}
        out = np.full((trial.n_frames, self.n, 3), np.nan)
        missing = []
        for j, marker in enumerate(self.markers):
            idx = self._find(labels, marker)
            if idx is not None:
                out[:, j] = trial.points[:, idx]
                continue
            parts = [self._find(labels, p) for p in self.derived.get(marker, ())]
            if parts and all(p is not None for p in parts):
                out[:, j] = np.mean([trial.points[:, p] for p in parts], axis=0)
            elif marker not in self.optional:
                missing.append(marker)
        if missing:
            raise MarkerModelError(
                f"{Path(trial.source).name if trial.source else 'trial'} lacks markers "
                f"{', '.join(missing)} of model {self.name!r} (add aliases to the marker model)"
            )
        vertical = self.vertical_axis_for(trial)
        return orient_up(out, vertical, int(trial.meta.get("vertical_sign", 1))), vertical

    def carried_by(self, trial: Trial, min_share: float = 0.5) -> tuple[str, ...]:
        """The model's markers ``trial`` carries: found (or derivable) and seen in ``min_share`` of frames."""
        pts, _ = self.extract(trial)
        seen = np.isfinite(pts).all(axis=2).mean(axis=0) if len(pts) else np.zeros(self.n)
        return tuple(m for m, s in zip(self.markers, seen, strict=True) if s >= min_share)

    def trained_on(self, trials: list[Trial] | tuple[Trial, ...]) -> MarkerModel:
        """This model without the optional markers that some of ``trials`` lack: a solver needs every one
        of its markers in its training frames, and a marker never trained on can never be labelled."""
        lacking = {m for t in trials for m in set(self.optional) - set(self.carried_by(t))}
        return self.without(lacking) if lacking else self

    def without(self, markers: set[str] | frozenset[str]) -> MarkerModel:
        """The same model with ``markers`` (optional ones only) removed; its name says so."""
        if not set(markers) <= set(self.optional):
            raise MarkerModelError(f"only optional markers can be left out, not "
                                   f"{', '.join(sorted(set(markers) - set(self.optional)))}")
        keep = tuple(m for m in self.markers if m not in markers)
        gone = [m for m in self.markers if m in markers]
        return dataclasses.replace(
            self, markers=keep, optional=tuple(m for m in self.optional if m in keep),
            parts=_parts_without(self.parts, keep),
            aliases={k: v for k, v in self.aliases.items() if k not in markers},
            description=f"{self.description} (without {', '.join(gone)}: not in the training trials)".strip())

    def vertical_axis_for(self, trial: Trial) -> int:
        """The axis that is up in ``trial``: pinned by the model, else the file's own."""
        return _AXES[self.vertical] if self.vertical else trial.vertical_axis

    def to_dict(self) -> dict:
        return {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "description": self.description,
            "markers": list(self.markers),
            "optional": list(self.optional),
            "aliases": {k: list(v) for k, v in self.aliases.items()},
            "derived": {k: {"mean_of": list(v)} for k, v in self.derived.items()},
            "vertical": self.vertical,
            # only when declared, so the documents (and model checksums) of part-less models are unchanged
            **({"parts": {k: list(v) for k, v in self.parts.items()}} if self.parts else {}),
        }

    @classmethod
    def from_dict(cls, doc: dict) -> MarkerModel:
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise MarkerModelError(f"not a marker model (expected format {FORMAT!r})")
        if doc.get("version") != VERSION:
            raise MarkerModelError(f"marker model version {doc.get('version')!r} is not supported")
        try:
            return cls(
                name=str(doc["name"]),
                markers=tuple(str(m) for m in doc["markers"]),
                aliases={str(k): tuple(map(str, v)) for k, v in doc.get("aliases", {}).items()},
                derived={str(k): tuple(map(str, v["mean_of"])) for k, v in doc.get("derived", {}).items()},
                vertical=doc.get("vertical"),
                description=str(doc.get("description", "")),
                optional=tuple(str(m) for m in doc.get("optional", ())),
                parts={str(k): tuple(map(str, v)) for k, v in doc.get("parts", {}).items()},
            )
        except (KeyError, TypeError, AttributeError) as exc:
            raise MarkerModelError(f"malformed marker model: missing or wrong field {exc}") from None


def builtin_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files(__package__).iterdir() if p.name.endswith(".json"))


# names a built-in had before; model files and scripts that use them keep working
RENAMED = {"pig-lower-16": "plug-in-gait-lower-16"}


def load_marker_model(name_or_path: str | Path) -> MarkerModel:
    """A built-in by name (``plug-in-gait-39``, ``plug-in-gait-lower-16``, ``helen-hayes-15``) or a JSON
    file by path."""
    text: str | None = None
    name_or_path = RENAMED.get(str(name_or_path), name_or_path)
    path = Path(name_or_path)
    if str(name_or_path) in builtin_names():
        text = resources.files(__package__).joinpath(f"{name_or_path}.json").read_text()
    elif path.suffix == ".json" and path.is_file():
        text = path.read_text()
    if text is None:
        raise MarkerModelError(
            f"unknown marker model {str(name_or_path)!r}: use one of {', '.join(builtin_names())} "
            "or a path to a marker-model JSON file"
        )
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MarkerModelError(f"marker model {str(name_or_path)!r} is not valid JSON: {exc}") from None
    return MarkerModel.from_dict(doc)


def with_builtin_aliases(marker_model: MarkerModel) -> MarkerModel:
    """``marker_model`` with the aliases its built-in namesake has gained since (same markers only).
    Aliases are naming, not geometry, so a model file trained before a lab's spelling was known can still
    read that lab's files; the model's own derivation rules and vertical axis are kept."""
    name = RENAMED.get(marker_model.name, marker_model.name)
    if name not in builtin_names():
        return marker_model
    builtin = load_marker_model(name)
    if not set(marker_model.markers) <= set(builtin.markers):  # a model trained without optional ones
        return marker_model
    # only the model's own markers: a model trained without an optional marker keeps no entry for it
    keys = dict.fromkeys(k for k in (*marker_model.aliases, *builtin.aliases) if k in marker_model.markers)
    merged = {k: tuple(dict.fromkeys((*marker_model.aliases.get(k, ()), *builtin.aliases.get(k, ()))))
              for k in keys}
    return dataclasses.replace(marker_model, aliases=merged)
