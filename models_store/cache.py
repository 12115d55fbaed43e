"""The one cache of loaded models of a process: the API, the workers and gRPC all use it.

Loading a model parses megabytes of JSON and compiles nothing, but labelling its first frame compiles
(or loads from numba's cache) the search kernels; both belong to start-up, not to a request. Models are
kept by a key that names their content (the artifact's sha256 for the store, the file's path, size and
modification time for a folder), so a key can never stand for two different models, whichever store or
folder it came from. A caller builds its Labeller from the cached model (cheap: options are checked,
nothing is copied).
"""

from __future__ import annotations

import contextlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable

import numpy as np

from mocaplabel.errors import MocapError
from mocaplabel.labelling import Labeller, LabellingOptions
from mocaplabel.model import LabellingModel

from .registry import PRODUCTION, ModelVersion
from .store import Store

_SIZE = 8  # loaded models kept per process (the oldest used goes first)


def warm(model: LabellingModel) -> None:
    """Label one made-up cloud so compiled kernels are ready before the first real frame arrives."""
    rng = np.random.default_rng(0)
    n = model.marker_model.n
    cloud = rng.normal(scale=(150.0, 150.0, 400.0), size=(n + 2, 3)) + np.array([0.0, 0.0, 900.0])
    # a made-up cloud may be refused (compiling was the point); anything else, such as a job's time limit
    # raised while the kernels compile, must reach the caller
    with contextlib.suppress(MocapError, ValueError):
        Labeller(model, LabellingOptions(adapt_subject=False)).label_frame(cloud)


class ModelCache:
    """Thread-safe LRU of loaded (and warmed) models by content key."""

    def __init__(self, size: int = _SIZE) -> None:
        self._size = size
        self._models: OrderedDict[Hashable, LabellingModel] = OrderedDict()
        self._lock = threading.Lock()
        self._loading: dict[Hashable, threading.Lock] = {}

    def peek(self, key: Hashable) -> LabellingModel | None:
        """The model of ``key`` if it is loaded (never loads)."""
        with self._lock:
            model = self._models.get(key)
            if model is not None:
                self._models.move_to_end(key)
            return model

    def model(self, key: Hashable, load: Callable[[], LabellingModel], *, warmed: bool = True,
              ) -> LabellingModel:
        """The model of ``key``, loaded by ``load()`` once, however many threads ask; ``warmed``: and its
        kernels compiled before it is returned (a process that labels frames soon; the API, which mostly
        checks options and queues jobs, does not pay for it)."""
        model = self.peek(key)
        if model is not None:
            return model
        with self._lock:
            gate = self._loading.setdefault(key, threading.Lock())
        with gate:  # one load per key; other keys load meanwhile
            model = self.peek(key)
            if model is None:
                model = load()
                if warmed:
                    warm(model)
                with self._lock:
                    self._models[key] = model
                    while len(self._models) > self._size:
                        self._models.popitem(last=False)
            with self._lock:
                self._loading.pop(key, None)
        return model

    def clear(self) -> None:
        with self._lock:
            self._models.clear()


MODELS = ModelCache()  # the process's cache: every transport of this process shares it


def store_model(store: Store, motion: str, ref: int | str = PRODUCTION, *, warmed: bool = True,
                marker_model: str | None = None) -> tuple[ModelVersion, LabellingModel]:
    """(version, model) that ``ref`` (a number or an alias; for ``marker_model`` when given: the store's
    ``resolve_for``) names in ``store``, through :data:`MODELS`: the alias is resolved on every call (one
    query), the model loaded once per artifact."""
    models = store.models
    mv = models.resolve_for(motion, marker_model, ref) if marker_model else models.resolve(motion, ref)
    return mv, MODELS.model(("sha256", mv.artifact_sha256), lambda: store.models.load(motion, mv.version)[1],
                            warmed=warmed)
