"""Versioned labelling models per motion type: register, list, show, load, promote, rollback, delete.

A version is immutable once registered. Aliases (``production``, ``candidate``, …) are the only thing
that moves, and every move is appended to ``alias_events`` so rollback walks back the promotions and an
auditor can see why each one happened.
"""

from __future__ import annotations

import functools
import hashlib
import re
import subprocess
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

import sqlalchemy as sa
from sqlalchemy.engine import Connection, Engine

from .artifacts import ArtifactStore
from .db import as_utc, run_with_retry, utcnow
from .errors import (
    AliasNotSetError,
    InvalidNameError,
    MarkerModelNotFoundError,
    NotFoundError,
    RollbackError,
    VersionInUseError,
)
from .schema import alias_events, aliases, model_versions, motion_types

if TYPE_CHECKING:
    from mocaplabel.model_io import LabellingModel
    from mocaplabel.trial import Trial

PRODUCTION = "production"
CANDIDATE = "candidate"
_NAME = re.compile(r"^[a-z][a-z0-9_.-]{0,63}$")


@dataclass(frozen=True)
class ModelVersion:
    """One registered model. ``training_files``: [{"name", "sha256"}]; ``aliases``: those pointing here."""

    motion: str
    version: int
    marker_model: str
    params: dict
    training_files: list
    code_version: str
    metrics: dict
    parent_version: int | None
    created: datetime
    artifact_sha256: str
    artifact_size: int
    source_job_id: str | None = None
    note: str = ""
    aliases: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        doc = asdict(self)
        doc["created"] = self.created.isoformat()
        doc["aliases"] = list(self.aliases)
        return doc


@dataclass(frozen=True)
class MotionType:
    name: str
    description: str
    created: datetime
    n_versions: int
    aliases: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {**asdict(self), "created": self.created.isoformat()}


@dataclass(frozen=True)
class AliasEvent:
    motion: str
    alias: str
    action: str
    from_version: int | None
    to_version: int
    reason: dict
    created: datetime


def check_name(kind: str, name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise InvalidNameError(
            f"{kind} name {name!r} is not allowed: use 1-64 lower-case letters, digits, '.', '_' or '-', "
            "starting with a letter"
        )
    return name


@functools.lru_cache(maxsize=1)
def current_code_version() -> str:
    """``mocaplabel`` version plus the git commit when running from a checkout."""
    from mocaplabel import __version__

    try:
        sha = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        sha = ""
    return f"{__version__}+g{sha}" if sha else __version__


def file_hashes(paths: Iterable[str | Path], root: Path | None = None) -> list[dict]:
    """[{"name": path relative to ``root`` (or the file name), "sha256"}] of training files, sorted."""
    out = []
    for p in map(Path, paths):
        h = hashlib.sha256()
        with p.open("rb") as fh:
            for chunk in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(chunk)
        try:
            name = str(p.resolve().relative_to(root.resolve())) if root else p.name
        except ValueError:
            name = p.name
        out.append({"name": name, "sha256": h.hexdigest()})
    return sorted(out, key=lambda d: d["name"])


def _is_number(ref: int | str) -> bool:
    return isinstance(ref, int) or (isinstance(ref, str) and ref.isdigit())


def _version_from_row(row, alias_names: tuple[str, ...] = ()) -> ModelVersion:
    return ModelVersion(
        motion=row.motion,
        version=row.version,
        marker_model=row.marker_model,
        params=row.params or {},
        training_files=row.training_files or [],
        code_version=row.code_version,
        metrics=row.metrics or {},
        parent_version=row.parent_version,
        created=as_utc(row.created),
        artifact_sha256=row.artifact_sha256,
        artifact_size=row.artifact_size,
        source_job_id=row.source_job_id,
        note=row.note or "",
        aliases=alias_names,
    )


def _train_hint(motion: str, marker_model: str) -> str:
    """How to get a model for ``marker_model``: a train command only when ``train --markers`` takes that
    name (a built-in marker model); else the names it does take."""
    from mocaplabel.markers import builtin_names

    names = builtin_names()
    if marker_model in names:
        return f"train one: `mocaplabel train --motion {motion} --markers {marker_model} FILES`"
    return f"{marker_model!r} is not a built-in marker model either (built in: {', '.join(names)})"


class ModelRegistry:
    def __init__(self, engine: Engine, artifacts: ArtifactStore) -> None:
        self.engine = engine
        self.artifacts = artifacts

    # -- motion types -----------------------------------------------------------------------------
    def ensure_motion(self, motion: str, description: str = "") -> None:
        check_name("motion", motion)
        run_with_retry(self.engine, lambda conn: self._ensure_motion(conn, motion, description))

    @staticmethod
    def _ensure_motion(conn: Connection, motion: str, description: str = "") -> None:
        if conn.execute(sa.select(motion_types.c.name).where(motion_types.c.name == motion)).first() is None:
            conn.execute(motion_types.insert().values(name=motion, description=description, created=utcnow()))

    def list_motions(self) -> list[MotionType]:
        with self.engine.connect() as conn:
            counts = dict(
                conn.execute(
                    sa.select(model_versions.c.motion, sa.func.count()).group_by(model_versions.c.motion)
                ).all()
            )
            alias_map: dict[str, dict[str, int]] = {}
            for row in conn.execute(sa.select(aliases)):
                alias_map.setdefault(row.motion, {})[row.name] = row.version
            rows = conn.execute(sa.select(motion_types).order_by(motion_types.c.name)).all()
        return [
            MotionType(
                r.name, r.description, as_utc(r.created), counts.get(r.name, 0), alias_map.get(r.name, {})
            )
            for r in rows
        ]

    def has_motion(self, motion: str) -> bool:
        with self.engine.connect() as conn:
            return self._motion_exists(conn, motion)

    @staticmethod
    def _motion_exists(conn: Connection, motion: str) -> bool:
        return (
            conn.execute(sa.select(motion_types.c.name).where(motion_types.c.name == motion)).first()
            is not None
        )

    # -- versions ---------------------------------------------------------------------------------
    def register(
        self,
        motion: str,
        artifact: bytes,
        *,
        marker_model: str,
        params: dict | None = None,
        training_files: list | None = None,
        code_version: str | None = None,
        metrics: dict | None = None,
        parent_version: int | None = None,
        source_job_id: str | None = None,
        note: str = "",
        alias: str | None = None,
        reason: dict | None = None,
    ) -> ModelVersion:
        """Add the next version of ``motion`` (created if new) holding ``artifact``.

        Concurrent registrations each get their own number: the (motion, version) unique key makes the
        loser of a race roll back and retry, and the version row and its bytes commit together. With
        ``source_job_id`` the call is idempotent: a job that registers twice gets its first version back.
        ``alias`` moves that alias to the new version in the same transaction.
        """
        check_name("motion", motion)
        if alias is not None:
            check_name("alias", alias)
        if not isinstance(artifact, bytes | bytearray) or not artifact:
            raise ValueError("artifact must be non-empty bytes (the output of mocaplabel.model_io.dumps)")
        artifact = bytes(artifact)
        sha = self.artifacts.prepare(artifact)
        values = {
            "motion": motion,
            "marker_model": marker_model,
            "params": params or {},
            "training_files": training_files or [],
            "code_version": code_version or current_code_version(),
            "metrics": metrics or {},
            "parent_version": parent_version,
            "artifact_sha256": sha,
            "artifact_size": len(artifact),
            "source_job_id": source_job_id,
            "note": note,
        }

        def work(conn: Connection) -> int:
            if source_job_id is not None:
                done = conn.execute(
                    sa.select(model_versions.c.version).where(model_versions.c.source_job_id == source_job_id)
                ).scalar()
                if done is not None:
                    return done
            self._ensure_motion(conn, motion)
            if parent_version is not None and not self._version_exists(conn, motion, parent_version):
                raise NotFoundError(f"parent version {motion} v{parent_version} does not exist")
            self.artifacts.put(conn, artifact, sha)
            nxt = conn.execute(
                sa.select(sa.func.coalesce(sa.func.max(model_versions.c.version), 0) + 1).where(
                    model_versions.c.motion == motion
                )
            ).scalar_one()
            conn.execute(model_versions.insert().values(version=nxt, created=utcnow(), **values))
            if alias is not None:
                self._move_alias(conn, motion, alias, nxt, "promote", reason or {"by": "register"})
            return nxt

        version = run_with_retry(self.engine, work, attempts=12)
        return self.get(motion, version)

    @staticmethod
    def _version_exists(conn: Connection, motion: str, version: int) -> bool:
        q = sa.select(model_versions.c.id).where(
            model_versions.c.motion == motion, model_versions.c.version == version
        )
        return conn.execute(q).first() is not None

    def _aliases_of(self, conn: Connection, motion: str) -> dict[int, tuple[str, ...]]:
        out: dict[int, list[str]] = {}
        for row in conn.execute(
            sa.select(aliases).where(aliases.c.motion == motion).order_by(aliases.c.name)
        ):
            out.setdefault(row.version, []).append(row.name)
        return {k: tuple(v) for k, v in out.items()}

    def list_versions(self, motion: str) -> list[ModelVersion]:
        with self.engine.connect() as conn:
            if not self._motion_exists(conn, motion):
                raise NotFoundError(f"unknown motion type {motion!r} (see `mocaplabel models list`)")
            names = self._aliases_of(conn, motion)
            rows = conn.execute(
                sa.select(model_versions)
                .where(model_versions.c.motion == motion)
                .order_by(model_versions.c.version)
            ).all()
        return [_version_from_row(r, names.get(r.version, ())) for r in rows]

    def get(self, motion: str, version: int) -> ModelVersion:
        with self.engine.connect() as conn:
            return self._get(conn, motion, version)

    def _get(self, conn: Connection, motion: str, version: int) -> ModelVersion:
        row = conn.execute(
            sa.select(model_versions).where(
                model_versions.c.motion == motion, model_versions.c.version == version
            )
        ).first()
        if row is None:
            if not self._motion_exists(conn, motion):
                raise NotFoundError(f"unknown motion type {motion!r} (see `mocaplabel models list`)")
            raise NotFoundError(f"{motion} has no version {version} (see `mocaplabel models show {motion}`)")
        return _version_from_row(row, self._aliases_of(conn, motion).get(version, ()))

    def resolve(self, motion: str, ref: int | str = PRODUCTION) -> ModelVersion:
        """The version ``ref`` names: an int (or digits) is a version number, anything else an alias."""
        with self.engine.connect() as conn:
            return self._resolve(conn, motion, ref)

    def _resolve(self, conn: Connection, motion: str, ref: int | str) -> ModelVersion:
        if isinstance(ref, int) or (isinstance(ref, str) and ref.isdigit()):
            return self._get(conn, motion, int(ref))
        row = conn.execute(
            sa.select(aliases.c.version).where(aliases.c.motion == motion, aliases.c.name == ref)
        ).first()
        if row is None:
            if not self._motion_exists(conn, motion):
                raise NotFoundError(f"unknown motion type {motion!r} (see `mocaplabel models list`)")
            raise AliasNotSetError(
                f"{motion} has no {ref} version yet "
                f"(promote one: `mocaplabel models promote {motion} VERSION`)"
            )
        return self._get(conn, motion, row.version)

    def resolve_for(self, motion: str, marker_model: str, ref: int | str = PRODUCTION) -> ModelVersion:
        """The version of ``motion`` for ``marker_model``. A motion keeps one model per marker model side
        by side; aliases still move one version.

        An explicit ``ref`` (a number, or an alias other than ``production``) must name a version of that
        marker model: an unset alias raises AliasNotSetError and a missing version NotFoundError, as
        :meth:`resolve` does, and one of another marker model NotFoundError; nothing is substituted, so a
        typo never labels with a model nobody asked for. Only the default ``production``, when it is
        unset or another marker model's, falls back to :meth:`_fallback_for`'s pick."""
        with self.engine.connect() as conn:
            return self._resolve_for(conn, motion, marker_model, ref)

    def _resolve_for(self, conn: Connection, motion: str, marker_model: str, ref: int | str) -> ModelVersion:
        if ref != PRODUCTION:
            mv = self._resolve(conn, motion, ref)  # AliasNotSetError / NotFoundError go through
            if mv.marker_model != marker_model:
                raise NotFoundError(
                    f"{motion} version {mv.version}{'' if _is_number(ref) else f' ({ref})'} is for marker "
                    f"model {mv.marker_model}, not {marker_model}"
                )
            return mv
        try:
            mv = self._resolve(conn, motion, ref)
        except AliasNotSetError:
            mv = None
        if mv is not None and mv.marker_model == marker_model:
            return mv
        return self._get(conn, motion, self._fallback_for(conn, motion, marker_model))

    def _fallback_for(self, conn: Connection, motion: str, marker_model: str) -> int:
        """The version an upload naming ``marker_model`` gets when production is another marker model's:
        the newest that passed the evaluation gate or has been production, else the newest never
        evaluated. Never a lab calibration (``params.lab_calibration``: one clinic's lab, not everyone's)
        nor one the gate refused. None: MarkerModelNotFoundError naming what the motion has."""
        picks, skipped = self._fallback_picks(conn, motion)
        if marker_model in picks:
            return picks[marker_model]
        has = sorted(picks)
        why = "; ".join(f"v{v} {reason}" for v, reason in skipped.get(marker_model, []))
        raise MarkerModelNotFoundError(
            f"{motion} has no model for marker model {marker_model!r}"
            f"{f' that may serve every upload ({why})' if why else ''} (it has models for: "
            f"{', '.join(has) or 'none'}; {_train_hint(motion, marker_model)})",
            has,
        )

    def production_for(self, motion: str, marker_model: str, excluding: int | None = None,
                       ) -> ModelVersion | None:
        """The version that labels ``marker_model``'s uploads by default, leaving out version
        ``excluding``: production when it is that marker model's, else :meth:`_fallback_for`'s pick among
        the other versions; None when there is none (only lab calibrations, refused versions, or nothing).

        What the evaluation gate compares a candidate with: the model it would replace for those uploads,
        never another marker model's (their figures are on other markers)."""
        with self.engine.connect() as conn:
            try:
                prod = self._resolve(conn, motion, PRODUCTION)
            except AliasNotSetError:
                prod = None
            if prod is not None and prod.marker_model == marker_model and prod.version != excluding:
                return prod
            picks, _skipped = self._fallback_picks(conn, motion, excluding)
            return self._get(conn, motion, picks[marker_model]) if marker_model in picks else None

    def _fallback_picks(
        self, conn: Connection, motion: str, excluding: int | None = None
    ) -> tuple[dict[str, int], dict[str, list[tuple[int, str]]]]:
        """(marker model -> its fallback version, marker model -> [(version, why it is not one)]), the
        version ``excluding`` left out.

        Refused: the latest evaluation of the version failed and no admin forced it. Trusted: it passed
        (or was forced) or an alias event ever made it production."""
        from .schema import evaluations  # the gate's table (0003); the gate itself imports this module

        mv_, ev_, ae_ = model_versions.c, evaluations.c, alias_events.c
        rows = conn.execute(
            sa.select(mv_.version, mv_.marker_model, mv_.params, mv_.created).where(mv_.motion == motion)
        ).all()
        rows = [r for r in rows if r.version != excluding]
        # a deleted newest version's number is given again: its records must not pass to the new one
        born = {r.version: as_utc(r.created) for r in rows}

        def current(version: int, created: datetime) -> bool:
            return version in born and as_utc(created) >= born[version]

        latest: dict[int, bool] = {}
        for version, passed, forced, created in conn.execute(
            sa.select(ev_.version, ev_.passed, ev_.forced, ev_.created)
            .where(ev_.motion == motion)
            .order_by(ev_.id)
        ):
            if current(version, created):
                latest[version] = bool(passed) or bool(forced)
        was_production = {
            version
            for version, created in conn.execute(
                sa.select(ae_.to_version, ae_.created).where(ae_.motion == motion, ae_.name == PRODUCTION)
            )
            if current(version, created)
        }
        trusted: dict[str, int] = {}
        untested: dict[str, int] = {}
        skipped: dict[str, list[tuple[int, str]]] = {}
        for r in sorted(rows, key=lambda r: r.version, reverse=True):
            lab = (r.params or {}).get("lab_calibration")
            if lab:
                # the worker records {clinic, trial_ids, ...}; `mocaplabel calibrate --register` True
                clinic = lab.get("clinic") if isinstance(lab, dict) else None
                whose = f"{clinic}'s" if clinic else "a"
                skipped.setdefault(r.marker_model, []).append((r.version, f"is {whose} lab calibration"))
            elif latest.get(r.version) is False:
                skipped.setdefault(r.marker_model, []).append((r.version, "was refused by the gate"))
            elif latest.get(r.version) or r.version in was_production:
                trusted.setdefault(r.marker_model, r.version)
            else:
                untested.setdefault(r.marker_model, r.version)
        return {**untested, **trusted}, skipped

    def marker_models(self, motion: str) -> list[str]:
        """The marker models ``motion`` has at least one version for, sorted (404 for an unknown motion)."""
        with self.engine.connect() as conn:
            if not self._motion_exists(conn, motion):
                raise NotFoundError(f"unknown motion type {motion!r} (see `mocaplabel models list`)")
            return self._marker_models(conn, motion)

    def marker_model_versions(self, motion: str, ref: int | str = PRODUCTION) -> dict[str, int]:
        """Each marker model ``motion`` has a version for -> the version :meth:`resolve_for` picks for it
        (what an upload naming that marker model is labelled with)."""
        with self.engine.connect() as conn:
            out = {}
            for m in self._marker_models(conn, motion):
                try:
                    out[m] = self._resolve_for(conn, motion, m, ref).version
                except MarkerModelNotFoundError:  # only lab calibrations or refused versions: none
                    continue
            return out

    def for_capture(self, motion: str, trial: Trial) -> tuple[ModelVersion, str | None]:
        """(version, why or None) for a whole trial whose request names no marker model and no version:
        production, unless the capture is far larger than production's marker model and the motion has a
        larger built-in one that fits (``mocaplabel.markers.choice``); ``why`` then says so in words.

        The one place this decision is made: the REST upload and ``mocaplabel label --motion`` both call
        it, so a file gets the same model whichever way it comes in. Only marker models an upload may get
        are candidates (:meth:`marker_model_versions`: no lab calibration, none the gate refused)."""
        from mocaplabel.markers.choice import choose_marker_model

        with self.engine.connect() as conn:
            mv = self._resolve(conn, motion, PRODUCTION)
        usable = self.marker_model_versions(motion)
        chosen, why = choose_marker_model(trial, mv.marker_model, list(usable))
        if chosen == mv.marker_model:
            return mv, None
        return self.get(motion, usable[chosen]), why

    @staticmethod
    def _marker_models(conn: Connection, motion: str) -> list[str]:
        mv_ = model_versions.c
        rows = conn.execute(sa.select(mv_.marker_model).where(mv_.motion == motion).distinct()).scalars()
        return sorted(rows)

    def load_bytes(self, motion: str, ref: int | str = PRODUCTION, marker_model: str | None = None,
                   ) -> tuple[ModelVersion, bytes]:
        """The version (for ``marker_model``, when given: :meth:`resolve_for`) and its artifact bytes,
        checked against the recorded sha256."""
        with self.engine.connect() as conn:
            mv = self._resolve_for(conn, motion, marker_model, ref) if marker_model else \
                self._resolve(conn, motion, ref)
            return mv, self.artifacts.get(conn, mv.artifact_sha256)

    def load(self, motion: str, ref: int | str = PRODUCTION, marker_model: str | None = None,
             ) -> tuple[ModelVersion, LabellingModel]:
        """The version and its model, ready to label. Corrupted bytes raise ArtifactCorruptError."""
        mv, data = self.load_bytes(motion, ref, marker_model)
        from mocaplabel import model_io

        return mv, model_io.loads(data)

    # -- aliases ----------------------------------------------------------------------------------
    def _move_alias(
        self, conn: Connection, motion: str, alias: str, version: int, action: str, reason: dict
    ) -> int | None:
        cur = conn.execute(
            sa.select(aliases.c.version).where(aliases.c.motion == motion, aliases.c.name == alias)
        ).scalar()
        now = utcnow()
        if cur is None:
            conn.execute(aliases.insert().values(motion=motion, name=alias, version=version, updated=now))
        else:
            conn.execute(
                aliases.update()
                .where(aliases.c.motion == motion, aliases.c.name == alias)
                .values(version=version, updated=now)
            )
        conn.execute(
            alias_events.insert().values(
                motion=motion,
                name=alias,
                action=action,
                from_version=cur,
                to_version=version,
                reason=reason,
                created=now,
            )
        )
        return cur

    def promote(
        self, motion: str, version: int, alias: str = PRODUCTION, reason: dict | None = None
    ) -> ModelVersion:
        """Point ``alias`` at ``version`` (recording the previous one for rollback)."""
        check_name("alias", alias)

        def work(conn: Connection) -> None:
            self._get(conn, motion, version)  # raises NotFoundError
            self._move_alias(conn, motion, alias, version, "promote", reason or {"by": "promote"})

        run_with_retry(self.engine, work)
        return self.get(motion, version)

    def rollback(self, motion: str, alias: str = PRODUCTION, reason: dict | None = None) -> ModelVersion:
        """Move ``alias`` back to the version it named before the current one was promoted."""

        def work(conn: Connection) -> int:
            current = self._resolve(conn, motion, alias).version
            previous = conn.execute(
                sa.select(alias_events.c.from_version)
                .where(
                    alias_events.c.motion == motion,
                    alias_events.c.name == alias,
                    alias_events.c.action == "promote",
                    alias_events.c.to_version == current,
                )
                .order_by(alias_events.c.id.desc())
                .limit(1)
            ).scalar()
            if previous is None:
                raise RollbackError(f"{motion} {alias} (v{current}) has no earlier version to roll back to")
            if not self._version_exists(conn, motion, previous):
                raise RollbackError(f"{motion} {alias} would roll back to v{previous}, which was deleted")
            self._move_alias(conn, motion, alias, previous, "rollback", reason or {"by": "rollback"})
            return previous

        return self.get(motion, run_with_retry(self.engine, work))

    def alias_history(self, motion: str) -> list[AliasEvent]:
        with self.engine.connect() as conn:
            rows = conn.execute(
                sa.select(alias_events).where(alias_events.c.motion == motion).order_by(alias_events.c.id)
            ).all()
        return [
            AliasEvent(r.motion, r.name, r.action, r.from_version, r.to_version, r.reason, as_utc(r.created))
            for r in rows
        ]

    # -- deletion ---------------------------------------------------------------------------------
    def delete(self, motion: str, version: int) -> None:
        """Delete a version (and its artifact when no other version shares it); refused while aliased."""

        def work(conn: Connection) -> Path | None:
            mv = self._get(conn, motion, version)
            if mv.aliases:
                raise VersionInUseError(
                    f"{motion} v{version} is {', '.join(mv.aliases)}: promote another version first"
                )
            conn.execute(
                model_versions.delete().where(
                    model_versions.c.motion == motion, model_versions.c.version == version
                )
            )
            shared = conn.execute(
                sa.select(model_versions.c.id).where(model_versions.c.artifact_sha256 == mv.artifact_sha256)
            ).first()
            return None if shared else self.artifacts.delete(conn, mv.artifact_sha256)

        path = run_with_retry(self.engine, work)
        if path is not None:
            path.unlink(missing_ok=True)
