"""The models this server serves: loaded once per process, swapped without downtime when ``production`` moves.

A poll task asks the source every ``poll_interval`` seconds for each motion's production version (one
cheap query, run in a thread). A new version is loaded by the engine (in the worker processes, off the
event loop) while the old one keeps serving; only then is the motion's entry replaced, in one assignment
on the event loop. A stream takes a reference to the entry at open (``acquire``) and keeps labelling with
it until it closes, so a promotion mid-stream never changes the labels of an open stream; the old model is
released when its last stream closes.
"""

from __future__ import annotations

import asyncio
import collections
import itertools
import logging
import time
from dataclasses import dataclass

from mocaplabel.labelling import Labeller

from .engine import Engine, WorkerLost
from .sources import PRODUCTION, ModelSource, UnknownMotionError, VersionInfo

log = logging.getLogger(__name__)

RETRY_FAILED_LOAD_S = 30.0  # a version that failed to load (corrupt artifact) is not retried every poll


class NothingPromoted(LookupError):
    pass


class SourceUnavailable(RuntimeError):
    pass


@dataclass(frozen=True, eq=False)
class Served:
    """One loaded model version. ``key`` names it to the engine; ``adapts``: a stream that leaves
    ``adapt_subject`` unset adapts to its subject with it (the Labeller's own default)."""

    motion: str
    version: str
    key: int
    markers: tuple[str, ...]
    marker_model: str = ""
    adapts: bool = False


class Registry:
    def __init__(self, source: ModelSource, engine: Engine, poll_interval: float = 1.0, keep_unused: int = 2):
        self._source = source
        self._engine = engine
        self._poll_interval = poll_interval
        self._keep_unused = keep_unused
        self._keys = itertools.count(1)
        self._motions: set[str] = set()
        self._production: dict[str, Served] = {}
        self._loaded: dict[tuple[str, str], Served] = {}
        self._loading: dict[tuple[str, str], asyncio.Task[Served]] = {}
        self._refs: collections.Counter[int] = collections.Counter()
        self._recent: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._failed: dict[tuple[str, str], float] = {}
        self._load_errors: dict[str, str] = {}  # motion -> why its production version is not served
        self._source_error: str | None = None
        self._by_marker_model: dict[tuple[str, str, str], tuple[str, float]] = {}  # -> (version, when)
        self._task: asyncio.Task | None = None
        self.swaps = 0

    @property
    def source(self) -> ModelSource:
        """Where models come from (a stream that adapts to its subject loads its own copy)."""
        return self._source

    # -- lifecycle -----------------------------------------------------------------------------------

    async def start(self) -> None:
        await self.refresh()
        self._task = asyncio.create_task(self._poll(), name="production-poll")

    async def close(self) -> None:
        if self._task:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    async def _poll(self) -> None:
        while True:
            await asyncio.sleep(self._poll_interval)
            try:
                await self.refresh()
            except Exception:  # the poll must survive anything; the next tick tries again
                log.exception("refreshing production models failed")

    async def refresh(self) -> None:
        try:
            prod = await asyncio.to_thread(self._source.production_versions)
        except Exception as exc:
            if self._source_error is None:
                log.error("model source %s unreachable: %s", self._source.describe(), exc)
            self._source_error = f"{type(exc).__name__}: {exc}"
            return
        self._source_error = None
        self._motions = set(prod)
        for motion, version in prod.items():
            current = self._production.get(motion)
            if version is None:
                self._production.pop(motion, None)
                self._load_errors.pop(motion, None)
                continue
            if current is not None and current.version == version:
                continue
            failed_at = self._failed.get((motion, version))
            if failed_at is not None and time.monotonic() - failed_at < RETRY_FAILED_LOAD_S:
                continue
            try:
                served = await self._load(motion, version)
            except WorkerLost as exc:  # not the model's fault: try again at the next poll
                log.warning("loading %s version %s interrupted: %s", motion, version, exc)
                continue
            except Exception as exc:
                self._failed[(motion, version)] = time.monotonic()
                self._load_errors[motion] = f"version {version} could not be loaded ({exc})"
                log.error(
                    "cannot load %s version %s (still serving %s): %s",
                    motion,
                    version,
                    current.version if current else "nothing",
                    exc,
                )
                continue
            self._production[motion] = served  # the swap: one assignment, on the event loop
            if current is not None:  # kept loaded a while: a rollback then swaps back at once
                self._recent[current.key] = None
            self._load_errors.pop(motion, None)
            self.swaps += 1
            log.info(
                "%s: production is now version %s (was %s)",
                motion,
                version,
                current.version if current else "none",
            )
        for motion in set(self._production) - self._motions:
            del self._production[motion]
        self._collect()

    # -- lookups ---------------------------------------------------------------------------------------

    def _missing(self, motion: str) -> Exception:
        if motion in self._load_errors:
            return NothingPromoted(f"motion {motion!r}: production {self._load_errors[motion]}")
        if motion in self._motions:
            return NothingPromoted(f"motion {motion!r} has no {PRODUCTION} model; promote a version first")
        if self._source_error is not None:
            return SourceUnavailable(f"model source unreachable ({self._source_error})")
        known = ", ".join(sorted(self._motions)) or "none"
        return UnknownMotionError(f"unknown motion {motion!r} (known: {known})")

    def production(self, motion: str) -> Served:
        """The current production entry (no reference taken: for a single frame labelled right away)."""
        served = self._production.get(motion)
        if served is None:
            raise self._missing(motion)
        return served

    def is_production(self, served: Served) -> bool:
        return self._production.get(served.motion) is served

    async def resolve_marker_model(self, motion: str, marker_model: str, version: str = "") -> str:
        """The version of ``motion`` for ``marker_model`` (the source's ``resolve_marker_model``), looked
        up at most once per poll interval: a frame at 250 Hz must not cost a database query."""
        if motion not in self._motions:
            raise self._missing(motion)
        key, now = (motion, marker_model, version), time.monotonic()
        hit = self._by_marker_model.get(key)
        if hit is not None and now - hit[1] < self._poll_interval:
            return hit[0]
        resolved = await asyncio.to_thread(self._source.resolve_marker_model, motion, marker_model,
                                           version or PRODUCTION)
        if len(self._by_marker_model) > 256:
            self._by_marker_model.clear()
        self._by_marker_model[key] = (resolved, now)
        return resolved

    async def acquire(self, motion: str, version: str = "") -> Served:
        """Take a reference to the production model (``version`` empty) or to one version, loading it."""
        if not version:
            served = self.production(motion)
        else:
            served = self._loaded.get((motion, version))
            if served is None:
                if motion not in self._motions:
                    raise self._missing(motion)
                served = await self._load(motion, version)  # UnknownVersionError: NOT_FOUND
        self._refs[served.key] += 1
        return served

    def release(self, served: Served) -> None:
        self._refs[served.key] -= 1
        if self._refs[served.key] <= 0:
            del self._refs[served.key]
            self._recent[served.key] = None
            self._recent.move_to_end(served.key)
            self._collect()

    async def _load(self, motion: str, version: str) -> Served:
        loaded = self._loaded.get((motion, version))
        if loaded is not None:  # e.g. a rollback to a version an open stream or a recent call still holds
            return loaded
        task = self._loading.get((motion, version))
        if task is None:
            task = asyncio.create_task(self._load_now(motion, version))
            self._loading[(motion, version)] = task
            task.add_done_callback(lambda _t: self._loading.pop((motion, version), None))
        return await asyncio.shield(task)

    async def _load_now(self, motion: str, version: str) -> Served:
        key = next(self._keys)
        t0 = time.perf_counter()
        markers = await self._engine.prepare(key, motion, version)
        marker_model, adapts = await asyncio.to_thread(_traits, self._source, motion, version)
        served = Served(motion, version, key, tuple(markers), marker_model, adapts)
        self._loaded[(motion, version)] = served
        self._recent[key] = None  # not collected before its first user takes a reference
        log.info(
            "loaded %s version %s (%d markers) in %.0f ms",
            motion,
            version,
            len(markers),
            1e3 * (time.perf_counter() - t0),
        )
        return served

    def _collect(self) -> None:
        """Release versions that are not production, not used by an open stream, not recently asked for."""
        keep = {s.key for s in self._production.values()} | set(self._refs)
        for k in [k for k in self._recent if k in keep]:
            del self._recent[k]
        while len(self._recent) > self._keep_unused:
            self._recent.popitem(last=False)
        keep |= set(self._recent)
        for ident, served in list(self._loaded.items()):
            if served.key not in keep:
                del self._loaded[ident]
                asyncio.get_running_loop().create_task(self._engine.release(served.key))
                log.info("released %s version %s", served.motion, served.version)

    async def versions(self, motion: str = "") -> list[VersionInfo]:
        if motion and motion not in self._motions:
            raise self._missing(motion)
        return await asyncio.to_thread(self._source.versions, motion or None)

    def markers_of(self, motion: str, version: str) -> tuple[str, ...] | None:
        served = self._loaded.get((motion, version))
        return served.markers if served else None

    def marker_model_of(self, motion: str, version: str) -> str:
        served = self._loaded.get((motion, version))
        return served.marker_model if served else ""


def _traits(source: ModelSource, motion: str, version: str) -> tuple[str, bool]:
    """(marker model name, whether its Labeller adapts by default) of a version, from this process's copy
    of the model (the model cache: the inline engine and adapting streams hold it here anyway)."""
    labeller = Labeller(source.load(motion, version))
    return labeller.model.marker_model.name, labeller.adapts
